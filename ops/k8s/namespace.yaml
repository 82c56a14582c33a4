# The run's namespace. kustomization.yaml puts every object in it; to use another, change
# `namespace:` there and this name together (the learner's certificate names its service in
# the namespace's DNS domain too: see README.md).
apiVersion: v1
kind: Namespace
metadata:
  name: opg
  labels:
    app.kubernetes.io/name: opg
