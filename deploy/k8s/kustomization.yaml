# kubectl apply -k deploy/k8s: the whole system in namespace explore. Set the image you pushed
# under images (or: cd deploy/k8s && kustomize edit set image explore=REGISTRY/explore:TAG).
# deploy/k8s/validate.sh checks that resources lists every manifest of this folder.
apiVersion: kustomize.config.k8s.io/v1beta1
kind: Kustomization
namespace: explore
resources:
  - namespace.yaml
  - configmap-run.yaml
  - configmap-prometheus.yaml
  - secret.yaml
  - learner.yaml
  - learner-service.yaml
  - host.yaml
  - replay-service.yaml
images:
  - name: explore
    newName: explore
    newTag: latest
