# Headless: explore-replay.explore.svc.cluster.local resolves to every ready host pod, one
# replay shard each (run.replay_addresses; the learner re-resolves it every 5 s, so a scaled or
# restarted host joins and leaves by itself). It is also explore-host's governing Service.
apiVersion: v1
kind: Service
metadata:
  name: explore-replay
  labels:
    app.kubernetes.io/name: explore
    app.kubernetes.io/component: host
spec:
  clusterIP: None
  publishNotReadyAddresses: false
  selector:
    app.kubernetes.io/name: explore
    app.kubernetes.io/component: host
  ports:
    - name: grpc
      port: 50061
      targetPort: grpc
      protocol: TCP
    - name: metrics
      port: 9400
      targetPort: metrics
      protocol: TCP
