# TEMPLATE, not applied by kustomization.yaml: the shape of the two TLS Secrets the pods mount
# at /etc/opg/tls (the files `opg-launch --tls-dir` reads). Make them from real certificates
# instead of editing this file (README.md, "Certificates"):
#   ops/tls/make-certs.sh certs learner=DNS:opg-learner-0.opg-learner,... actors
#   kubectl -n opg create secret generic opg-tls-learner --from-file=certs/learner/
#   kubectl -n opg create secret generic opg-tls-actors --from-file=certs/actors/
# Each holds ca.pem (the run's CA), host.pem and host.key (that side's certificate and key).
apiVersion: v1
kind: Secret
metadata:
  name: opg-tls-learner
  namespace: opg
  labels:
    app.kubernetes.io/name: opg
    app.kubernetes.io/component: learner
type: Opaque
stringData:
  ca.pem: |
    -----BEGIN CERTIFICATE-----
    REPLACE: certs/learner/ca.pem from ops/tls/make-certs.sh
    -----END CERTIFICATE-----
  host.pem: |
    -----BEGIN CERTIFICATE-----
    REPLACE: certs/learner/host.pem (names opg-learner-0.opg-learner)
    -----END CERTIFICATE-----
  host.key: |
    -----BEGIN PRIVATE KEY-----
    REPLACE: certs/learner/host.key
    -----END PRIVATE KEY-----
---
apiVersion: v1
kind: Secret
metadata:
  name: opg-tls-actors
  namespace: opg
  labels:
    app.kubernetes.io/name: opg
    app.kubernetes.io/component: actors
type: Opaque
stringData:
  ca.pem: |
    -----BEGIN CERTIFICATE-----
    REPLACE: certs/actors/ca.pem (the same CA)
    -----END CERTIFICATE-----
  host.pem: |
    -----BEGIN CERTIFICATE-----
    REPLACE: certs/actors/host.pem (shared by every actor pod)
    -----END CERTIFICATE-----
  host.key: |
    -----BEGIN PRIVATE KEY-----
    REPLACE: certs/actors/host.key
    -----END PRIVATE KEY-----
