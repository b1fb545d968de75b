# Headless: explore-learner.explore.svc.cluster.local resolves to the ready learner pod
# (run.learner_address, where every actor subscribes to the weights).
apiVersion: v1
kind: Service
metadata:
  name: explore-learner
  labels:
    app.kubernetes.io/name: explore
    app.kubernetes.io/component: learner
spec:
  clusterIP: None
  publishNotReadyAddresses: false
  selector:
    app.kubernetes.io/name: explore
    app.kubernetes.io/component: learner
  ports:
    - name: grpc
      port: 50062
      targetPort: grpc
      protocol: TCP
    - name: metrics
      port: 9401
      targetPort: metrics
      protocol: TCP
