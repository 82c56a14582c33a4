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
