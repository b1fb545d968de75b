# A scrape config for a Prometheus of your own (this folder runs none): it finds the pods of
# namespace explore through the Kubernetes API (the Prometheus needs get/list/watch on pods
# there), keeps those annotated prometheus.io/scrape: "true" and scrapes every container port
# named metrics or metrics-N: replay (9400) and the actors (9402..) of each host pod, the learner
# (9401). Each target gets role (replay | learner | actor), pod and container labels; the
# processes' own role and actor labels win (honor_labels), as in deploy/prometheus.yml.
#   kubectl -n explore get configmap explore-prometheus -o jsonpath='{.data.prometheus\.yml}'
apiVersion: v1
kind: ConfigMap
metadata:
  name: explore-prometheus
  labels:
    app.kubernetes.io/name: explore
    app.kubernetes.io/component: monitoring
data:
  prometheus.yml: |
    global:
      scrape_interval: 5s
      evaluation_interval: 5s

    scrape_configs:
      - job_name: explore
        honor_labels: true
        kubernetes_sd_configs:
          - role: pod
            namespaces:
              names: [explore]
        relabel_configs:
          # Pods that ask to be scraped, and of them every container port named metrics*.
          - source_labels: [__meta_kubernetes_pod_annotation_prometheus_io_scrape]
            regex: "true"
            action: keep
          - source_labels: [__meta_kubernetes_pod_container_port_name]
            regex: metrics(-[0-9]+)?
            action: keep
          - source_labels: [__meta_kubernetes_pod_annotation_prometheus_io_path]
            regex: (.+)
            target_label: __metrics_path__
          # role from the container: replay, learner, actors -> actor.
          - source_labels: [__meta_kubernetes_pod_container_name]
            regex: (replay|learner)
            target_label: role
          - source_labels: [__meta_kubernetes_pod_container_name]
            regex: actors
            replacement: actor
            target_label: role
          - source_labels: [__meta_kubernetes_namespace]
            target_label: namespace
          - source_labels: [__meta_kubernetes_pod_name]
            target_label: pod
          - source_labels: [__meta_kubernetes_pod_container_name]
            target_label: container
          - source_labels: [__meta_kubernetes_pod_node_name]
            target_label: node
