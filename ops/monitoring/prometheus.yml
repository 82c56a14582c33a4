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
