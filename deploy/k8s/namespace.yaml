# Every object of deploy/k8s lives in this namespace (kustomization.yaml sets it).
apiVersion: v1
kind: Namespace
metadata:
  name: explore
  labels:
    app.kubernetes.io/name: explore
