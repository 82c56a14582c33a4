# Prometheus scrape configuration for a local OPG run. opg-launch writes a copy of this file and
# of alerts.yml into the run directory, next to prometheus-targets.json (file service discovery:
# the processes listen on loopback at free ports and the launcher lists them there, updating the
# list when a process restarts). Start Prometheus on a run with:
#
#   prometheus --config.file=runs/<run>/prometheus.yml --storage.tsdb.path=runs/<run>/prometheus
#
# Relative paths below resolve against the run directory (where this copy lives).
global:
  scrape_interval: 5s
  evaluation_interval: 5s

rule_files:
  - alerts.yml

scrape_configs:
  - job_name: opg
    file_sd_configs:
      - files: [prometheus-targets.json]
        refresh_interval: 5s
    # The targets file sets job (opg-replay, opg-learner, opg-actor), process and run labels.
    honor_labels: true

  # Learner host of a multi-host run (opg-launch --listen): the actor hosts' processes, as the
  # learner host's bridge serves them at /hosts/metrics after they crossed the TLS link. Every
  # sample carries its host and process labels; no actor host opens a port beyond loopback.
  - job_name: opg-hosts
    metrics_path: /hosts/metrics
    file_sd_configs:
      - files: [prometheus-targets.json]
        refresh_interval: 5s
    relabel_configs:
      - source_labels: [process]
        regex: bridge
        action: keep
    honor_labels: true
