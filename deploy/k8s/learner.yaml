# The learner: one per run. It samples every replay shard (run.replay_addresses, the headless
# Service explore-replay) and serves the weights to every actor on gRPC port 50062. Its run
# directory (checkpoints, rounds/, best/, final/, episodes.csv, ...) is on the PVC at /data/run,
# so a restarted or rescheduled learner resumes from its newest checkpoint
# (--resume-if-checkpoint; a first start with no checkpoint starts fresh).
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: explore-learner
  labels:
    app.kubernetes.io/name: explore
    app.kubernetes.io/component: learner
spec:
  serviceName: explore-learner
  replicas: 1
  selector:
    matchLabels:
      app.kubernetes.io/name: explore
      app.kubernetes.io/component: learner
  template:
    metadata:
      labels:
        app.kubernetes.io/name: explore
        app.kubernetes.io/component: learner
      annotations:
        prometheus.io/scrape: "true"
        prometheus.io/port: "9401"
        prometheus.io/path: /metrics
    spec:
      # SIGTERM: the learner finishes its update and writes a checkpoint before it exits.
      terminationGracePeriodSeconds: 60
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        fsGroupChangePolicy: OnRootMismatch
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: learner
          image: explore:latest
          imagePullPolicy: IfNotPresent
          command:
            - learner
            - --config
            - /etc/explore/run.toml
            - --run-dir
            - /data/run
            - --resume-if-checkpoint
          env:
            - name: EXPLORE_AUTH_TOKEN
              valueFrom:
                secretKeyRef:
                  name: explore-auth
                  key: token
          ports:
            - name: grpc
              containerPort: 50062
              protocol: TCP
            - name: metrics
              containerPort: 9401
              protocol: TCP
          readinessProbe:
            tcpSocket:
              port: 50062
            initialDelaySeconds: 2
            periodSeconds: 5
          livenessProbe:
            httpGet:
              path: /metrics
              port: 9401
            initialDelaySeconds: 30
            periodSeconds: 10
            timeoutSeconds: 5
            failureThreshold: 6
          resources:
            requests:
              cpu: "2"
              memory: 1Gi
            limits:
              cpu: "4"
              memory: 4Gi
          securityContext:
            allowPrivilegeEscalation: false
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: run-config
              mountPath: /etc/explore
              readOnly: true
            - name: data
              mountPath: /data
      volumes:
        - name: run-config
          configMap:
            name: explore-run
  volumeClaimTemplates:
    - metadata:
        name: data
      spec:
        accessModes: ["ReadWriteOnce"]
        resources:
          requests:
            storage: 10Gi
