# Everything but the TLS Secrets (made from real certificates: README.md). Render and apply from
# the repository root; the ConfigMap reads configs/default.toml, outside this folder, hence the
# load restrictor (`kubectl apply -k` has no such flag):
#   kubectl kustomize --load-restrictor=LoadRestrictionsNone ops/k8s | kubectl apply -f -
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: opg
labels:
  - pairs:
      app.kubernetes.io/part-of: opg
resources:
  - namespace.yaml
  - learner-service.yaml
  - learner-statefulset.yaml
  - actors-deployment.yaml
# One configuration for both sides (an actor host whose configuration differs from the learner
# host's is refused). The name gets a hash of the content, so a change rolls both workloads.
configMapGenerator:
  - name: opg-config
    files:
      - opg.toml=../../configs/default.toml
images:
  - name: opg
    newName: opg
    newTag: dev
