# Prometheus config that scrapes a deploy/local.sh run: replay, the learner and every actor.
#
# The targets come from file-based service discovery: local.sh writes them, with `role`
# (actor | replay | learner), `actor` (the actor id) and `run` (the run dir's name) labels, to
# <run-dir>/prometheus-targets.json. A relative path in `files` is resolved against the folder of
# this config file, so:
#   - local.sh writes <run-dir>/prometheus.yml, a copy of this file whose `files` entry is the
#     absolute path of that run's targets file; `deploy/local.sh --prometheus` starts Prometheus
#     with it, or run `prometheus --config.file=<run-dir>/prometheus.yml` yourself;
#   - to use this file directly, copy it next to a targets file, or edit `files` (the last path
#     segment may hold one `*`, e.g. /abs/path/runs/latest/prometheus-*.json).
# Prometheus re-reads the targets file when it changes (and every refresh_interval).
global:
  scrape_interval: 5s
  evaluation_interval: 5s

scrape_configs:
  - job_name: explore
    metrics_path: /metrics
    # The processes label their own series with role (and actor); keep those, not exported_*.
    honor_labels: true
    file_sd_configs:
      - refresh_interval: 10s
        files:
          - prometheus-targets.json
