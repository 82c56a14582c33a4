# The learner host: one pod running `opg-launch --actors 0 --listen quic/0.0.0.0:7447` (replay,
# the learner, the evaluator and the bridge that actor pods join). Its run directory (checkpoints,
# replay snapshots, curves, logs, the bridge's host register) is a PersistentVolumeClaim kept
# across restarts and rescheduling; opg-launch-resumable adds --resume once it holds a checkpoint.
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: opg-learner
  labels:
    app.kubernetes.io/name: opg
    app.kubernetes.io/component: learner
spec:
  serviceName: opg-learner
  replicas: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: opg
      app.kubernetes.io/component: learner
  updateStrategy:
    type: RollingUpdate
  # The run directory is the run: keep its volume when the StatefulSet goes or shrinks.
  persistentVolumeClaimRetentionPolicy:
    whenDeleted: Retain
    whenScaled: Retain
  template:
    metadata:
      labels:
        app.kubernetes.io/name: opg
        app.kubernetes.io/component: learner
    spec:
      # SIGTERM stops the launch in order: the bridge (after acknowledging what it took), the
      # learner (final checkpoint), replay (snapshot, up to replay.capacity_bytes).
      terminationGracePeriodSeconds: 120
      automountServiceAccountToken: false
      enableServiceLinks: false
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        fsGroupChangePolicy: OnRootMismatch
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: launch
          image: opg:dev
          imagePullPolicy: IfNotPresent
          command: ["/opt/opg/bin/opg-launch-resumable"]
          args:
            - --config
            - /etc/opg/config/opg.toml
            - --run-dir
            - /data/run
            - --actors
            - "0"
            - --listen
            - quic/0.0.0.0:7447
            - --tls-dir
            - /etc/opg/tls
          env:
            # libtorch's intra-op threads (learner.threads = 0 takes its default, which counts
            # the node's cores, not this container's share): keep equal to the CPU limit - 1.
            - name: OMP_NUM_THREADS
              value: "3"
          ports:
            - name: zenoh-quic
              containerPort: 7447
              protocol: UDP
          # Ready once the Zenoh router's QUIC socket is bound to UDP 7447 (0x1D17), read from
          # the pod's own socket table: Kubernetes has no UDP probe.
          readinessProbe:
            exec:
              command: ["sh", "-c", "grep -q ':1D17 00000000:0000 07' /proc/net/udp"]
            initialDelaySeconds: 5
            periodSeconds: 10
            failureThreshold: 3
          resources:
            requests:
              cpu: "4"
              memory: 6Gi
            limits:
              cpu: "4"
              memory: 10Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: data
              mountPath: /data
            - name: config
              mountPath: /etc/opg/config
              readOnly: true
            - name: tls
              mountPath: /etc/opg/tls
              readOnly: true
            - name: shm
              mountPath: /dev/shm
            - name: tmp
              mountPath: /tmp
      volumes:
        - name: config
          configMap:
            name: opg-config
        - name: tls
          secret:
            secretName: opg-tls-learner
            defaultMode: 0440
        # iceoryx2's shared memory between the pod's processes (a few MB in use, ~90 MB of
        # sparse files per actor-sized service set); counted against the memory limit.
        - name: shm
          emptyDir:
            medium: Memory
            sizeLimit: 1Gi
        # iceoryx2's node files (/tmp/iceoryx2) and HOME; the root filesystem is read-only.
        - name: tmp
          emptyDir:
            sizeLimit: 1Gi
  volumeClaimTemplates:
    - metadata:
        name: data
        labels:
          app.kubernetes.io/name: opg
          app.kubernetes.io/component: learner
      spec:
        accessModes: ["ReadWriteOnce"]
        resources:
          requests:
            storage: 20Gi
