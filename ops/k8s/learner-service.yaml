# Headless Service of the learner StatefulSet: gives its pod the stable DNS name
# opg-learner-0.opg-learner (.<namespace>.svc.cluster.local) that actor pods connect to and
# that the learner's certificate names. Only the Zenoh router's QUIC port (UDP, TLS 1.3) is exposed; metrics
# stay on the pod's loopback.
apiVersion: v1
kind: Service
metadata:
  name: opg-learner
  labels:
    app.kubernetes.io/name: opg
    app.kubernetes.io/component: learner
spec:
  clusterIP: None
  # Only a ready learner (its router listening) is published in DNS; actor pods retry until then.
  publishNotReadyAddresses: false
  selector:
    app.kubernetes.io/name: opg
    app.kubernetes.io/component: learner
  ports:
    - name: zenoh-quic
      port: 7447
      targetPort: zenoh-quic
      protocol: UDP
