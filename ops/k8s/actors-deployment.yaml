# Actor hosts: each pod runs `opg-launch --role actors` (two actors and a bridge) and joins the
# learner pod over mutual TLS. The pod's name is its host name in the run (--host, from the
# Downward API), so every pod is a host of its own; all pods share one certificate of the run's
# CA (the learner checks the CA, not the certificate's name against the pod's).
apiVersion: apps/v1
kind: Deployment
metadata:
  name: opg-actors
  labels:
    app.kubernetes.io/name: opg
    app.kubernetes.io/component: actors
spec:
  replicas: 2
  selector:
    matchLabels:
      app.kubernetes.io/name: opg
      app.kubernetes.io/component: actors
  strategy:
    type: RollingUpdate
    rollingUpdate:
      maxSurge: 1
      maxUnavailable: 1
  template:
    metadata:
      labels:
        app.kubernetes.io/name: opg
        app.kubernetes.io/component: actors
    spec:
      # SIGTERM stops the actors, then the bridge, which waits up to 20 s for the learner host
      # to acknowledge what it sent.
      terminationGracePeriodSeconds: 45
      automountServiceAccountToken: false
      enableServiceLinks: false
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: launch
          image: opg:dev
          imagePullPolicy: IfNotPresent
          command: ["/opt/opg/bin/opg-launch"]
          args:
            - --config
            - /etc/opg/config/opg.toml
            - --run-dir
            - /tmp/run
            - --role
            - actors
            - --actors
            - "2"
            - --host
            - $(POD_NAME)
            # The learner pod's name under its headless Service, as its certificate names it
            # (resolved through the pod's DNS search path, so in any namespace).
            - --connect
            - quic/opg-learner-0.opg-learner:7447
            - --tls-dir
            - /etc/opg/tls
          env:
            - name: POD_NAME
              valueFrom:
                fieldRef:
                  fieldPath: metadata.name
          # No probe: an actor host serves nothing. Its launcher restarts its processes itself
          # and exits when they keep failing (the container then restarts); the learner host
          # reports a host that goes (opg_bridge_host_up, alert OpgActorHostLost).
          resources:
            requests:
              cpu: "2"
              memory: 2Gi
            limits:
              cpu: "3"
              memory: 4Gi
          securityContext:
            allowPrivilegeEscalation: false
            readOnlyRootFilesystem: true
            capabilities:
              drop: ["ALL"]
          volumeMounts:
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
            secretName: opg-tls-actors
            defaultMode: 0440
        - name: shm
          emptyDir:
            medium: Memory
            sizeLimit: 512Mi
        # The actor host's run directory (/tmp/run: logs), iceoryx2's node files and HOME.
        - name: tmp
          emptyDir:
            sizeLimit: 1Gi
