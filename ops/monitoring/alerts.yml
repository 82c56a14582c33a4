# Alert rules for an OPG run (Prometheus rule file; see prometheus.yml).
groups:
  - name: opg
    rules:
      - alert: OpgProcessDown
        expr: up{job=~"opg-.*"} == 0
        for: 1m
        labels:
          severity: critical
        annotations:
          summary: "{{ $labels.process }} of run {{ $labels.run }} is not answering"
          description: >-
            Its metrics endpoint has not answered for a minute. opg-launch restarts crashed
            processes with back-off; a process that stays down has used up its restarts or hangs.
            See logs/{{ $labels.process }}.log in the run directory.

      - alert: OpgLearnerNoUpdates
        expr: increase(opg_learner_updates_total[5m]) == 0
        for: 5m
        labels:
          severity: warning
        annotations:
          summary: "The learner of run {{ $labels.run }} made no update in 10 minutes"
          description: >-
            Replay is not handing out batches (too little data, or the samples-per-insert limiter
            waiting on stalled actors), or the learner is stuck. Check
            opg_learner_batches_not_ready_total by reason.

      - alert: OpgReplayNotGrowing
        expr: increase(opg_replay_inserts_total[5m]) == 0
        for: 5m
        labels:
          severity: warning
        annotations:
          summary: "Replay of run {{ $labels.run }} took no transition in 10 minutes"
          description: >-
            No actor is delivering transitions: actors down, waiting for the learner's weights, or
            blocked. Check opg_actor_actions_total and the actor logs.

      - alert: OpgActorHostLost
        expr: opg_bridge_host_up{job="opg-bridge"} == 0
        for: 30s
        labels:
          severity: critical
        annotations:
          summary: "Actor host {{ $labels.host }} of run {{ $labels.run }} is gone"
          description: >-
            Its link to the learner host closed or timed out (its liveliness token went away).
            Training goes on with the other hosts; when the host comes back under the same
            name (`opg-launch --role actors --host {{ $labels.host }}`) it rejoins with its actor
            ids and the current weights. See logs/bridge.log on both hosts.

      - alert: OpgActorHostLagging
        expr: opg_bridge_policy_lag_versions{job="opg-bridge"} > 20
        for: 5m
        labels:
          severity: warning
        annotations:
          summary: "Actor host {{ $labels.host }} acts on weights 20 or more versions old"
          description: >-
            Its bridge fetches each announced version once; a long lag means the link is slow
            or the fetches fail. Check opg_bridge_weights_fetch_seconds on that host (the
            opg-hosts job) and its bridge log.
