# The hosts: one pod per node (the required anti-affinity), each one replay shard and
# ACTORS_PER_POD actors. Actors hand their transitions to the replay of their own pod over
# iceoryx2 shared memory, so the containers share /dev/shm and /tmp/iceoryx2 (memory-backed
# emptyDirs) and one process namespace (iceoryx2 finds dead nodes by their processes); /data
# (disk) holds replay's snapshots, the actors' summaries and recordings, and survives container
# restarts (not the pod's deletion). Actor ids are unique across pods: pod explore-host-K runs
# ids K*ACTORS_PER_POD .. K*ACTORS_PER_POD+ACTORS_PER_POD-1, so run.actors_max in run.toml must
# be at least replicas x ACTORS_PER_POD. A pod's actors serve /metrics on ACTOR_METRICS_PORT,
# ACTOR_METRICS_PORT+1, ... (the container ports metrics-0, metrics-1, ...): list one port per
# actor when ACTORS_PER_POD changes.
apiVersion: apps/v1
kind: StatefulSet
metadata:
  name: explore-host
  labels:
    app.kubernetes.io/name: explore
    app.kubernetes.io/component: host
spec:
  serviceName: explore-replay
  replicas: 2
  podManagementPolicy: Parallel
  selector:
    matchLabels:
      app.kubernetes.io/name: explore
      app.kubernetes.io/component: host
  template:
    metadata:
      labels:
        app.kubernetes.io/name: explore
        app.kubernetes.io/component: host
      annotations:
        # Annotation-based scrapers see replay's port only; configmap-prometheus.yaml scrapes
        # every container port named metrics*.
        prometheus.io/scrape: "true"
        prometheus.io/port: "9400"
        prometheus.io/path: /metrics
    spec:
      affinity:
        podAntiAffinity:
          requiredDuringSchedulingIgnoredDuringExecution:
            - topologyKey: kubernetes.io/hostname
              labelSelector:
                matchLabels:
                  app.kubernetes.io/name: explore
                  app.kubernetes.io/component: host
      shareProcessNamespace: true
      # SIGTERM: replay writes a last snapshot (up to about 15 s for a full 2 M-row store).
      terminationGracePeriodSeconds: 60
      securityContext:
        runAsNonRoot: true
        runAsUser: 10001
        runAsGroup: 10001
        fsGroup: 10001
        seccompProfile:
          type: RuntimeDefault
      containers:
        - name: replay
          image: explore:latest
          imagePullPolicy: IfNotPresent
          command:
            - replay
            - --config
            - /etc/explore/run.toml
            - --run-dir
            - /data/host
          env:
            - name: EXPLORE_AUTH_TOKEN
              valueFrom:
                secretKeyRef:
                  name: explore-auth
                  key: token
          ports:
            - name: grpc
              containerPort: 50061
              protocol: TCP
            - name: metrics
              containerPort: 9400
              protocol: TCP
          readinessProbe:
            tcpSocket:
              port: 50061
            initialDelaySeconds: 2
            periodSeconds: 5
          livenessProbe:
            httpGet:
              path: /metrics
              port: 9400
            initialDelaySeconds: 30
            periodSeconds: 10
            timeoutSeconds: 5
            failureThreshold: 6
          resources:
            requests:
              cpu: "1"
              memory: 1536Mi
            limits:
              cpu: "2"
              memory: 3Gi
          securityContext:
            allowPrivilegeEscalation: false
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: run-config
              mountPath: /etc/explore
              readOnly: true
            - name: shm
              mountPath: /dev/shm
            - name: iceoryx2
              mountPath: /tmp/iceoryx2
            - name: data
              mountPath: /data
        - name: actors
          image: explore:latest
          imagePullPolicy: IfNotPresent
          # Starts ACTORS_PER_POD actors with ids ordinal x ACTORS_PER_POD + i (the ordinal from the
          # pod's name). Kubernetes replaces $(NAME) of a container env var in a command: the
          # script writes ${NAME}, and $((...)) is left alone.
          command:
            - bash
            - -c
            - |
              set -euo pipefail
              n=$ACTORS_PER_POD
              first=$ACTOR_METRICS_PORT
              ordinal=${POD_NAME##*-}
              case "$ordinal" in
                '' | *[!0-9]*) echo "actors: no ordinal at the end of the pod name '$POD_NAME'" >&2; exit 1 ;;
              esac
              base=$((ordinal * n))
              # Actor <id> serves on actor.metrics_address's port + id: a base of first - base
              # puts this pod's actors on first, first + 1, ... (it must stay a valid port).
              if [ "$base" -ge "$first" ]; then
                echo "actors: first actor id $base does not fit below port $first" >&2; exit 1
              fi
              pids=()
              stop() {
                kill -TERM "${pids[@]}" 2>/dev/null || true
                wait
                exit 143
              }
              trap stop TERM INT
              for ((i = 0; i < n; i++)); do
                id=$((base + i))
                echo "actors: actor $id, metrics on port $((first + i))"
                actor --config /etc/explore/run.toml --run-dir /data/host --actor-id "$id" \
                  --set "actor.metrics_address=\"0.0.0.0:$((first - base))\"" &
                pids+=("$!")
              done
              # The first actor to exit ends the container (the others are stopped), so the
              # kubelet restarts all of them together.
              status=0
              wait -n || status=$?
              echo "actors: an actor exited with status $status; stopping the others" >&2
              kill -TERM "${pids[@]}" 2>/dev/null || true
              wait
              exit "$status"
          env:
            - name: ACTORS_PER_POD
              value: "4"
            - name: ACTOR_METRICS_PORT
              value: "9402"
            - name: POD_NAME
              valueFrom:
                fieldRef:
                  fieldPath: metadata.name
            - name: EXPLORE_AUTH_TOKEN
              valueFrom:
                secretKeyRef:
                  name: explore-auth
                  key: token
          ports:
            - name: metrics-0
              containerPort: 9402
              protocol: TCP
            - name: metrics-1
              containerPort: 9403
              protocol: TCP
            - name: metrics-2
              containerPort: 9404
              protocol: TCP
            - name: metrics-3
              containerPort: 9405
              protocol: TCP
          livenessProbe:
            httpGet:
              path: /metrics
              port: 9402
            initialDelaySeconds: 30
            periodSeconds: 10
            timeoutSeconds: 5
            failureThreshold: 6
          resources:
            requests:
              cpu: "4"
              memory: 512Mi
            limits:
              cpu: "8"
              memory: 2Gi
          securityContext:
            allowPrivilegeEscalation: false
            capabilities:
              drop: ["ALL"]
          volumeMounts:
            - name: run-config
              mountPath: /etc/explore
              readOnly: true
            - name: shm
              mountPath: /dev/shm
            - name: iceoryx2
              mountPath: /tmp/iceoryx2
            - name: data
              mountPath: /data
      volumes:
        - name: run-config
          configMap:
            name: explore-run
        - name: shm
          emptyDir:
            medium: Memory
            sizeLimit: 1Gi
        - name: iceoryx2
          emptyDir:
            medium: Memory
            sizeLimit: 64Mi
        - name: data
          emptyDir:
            sizeLimit: 10Gi
