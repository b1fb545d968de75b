# The shared gRPC token (key `token`), given to every container as EXPLORE_AUTH_TOKEN. The
# placeholder below is too short to be a token (at least 16 characters), so the processes refuse
# to start until a real one replaces it:
#   kubectl -n explore create secret generic explore-auth --from-literal=token=$(openssl rand -hex 32) \
#     --dry-run=client -o yaml | kubectl apply -f -
#   kubectl -n explore rollout restart statefulset explore-learner explore-host
# (or, before the first `kubectl apply -k`, just
#   kubectl -n explore create secret generic explore-auth --from-literal=token=$(openssl rand -hex 32)
# and drop this file from kustomization.yaml, so that applying never puts the placeholder back).
# Never commit a real token here.
apiVersion: v1
kind: Secret
metadata:
  name: explore-auth
  labels:
    app.kubernetes.io/name: explore
    app.kubernetes.io/component: auth
type: Opaque
stringData:
  token: CHANGE-ME
