#!/usr/bin/env bash
# deploy/local.sh: train on one host. Starts the replay server, the learner and N actors
# (N = actors_per_core x cores, or --actors; actors_per_core from --actors-per-core, else a
# --set actor.actors_per_core=X, else the config file), prints where logs and checkpoints go,
# and waits.
# The learner's finish or Ctrl-C stops everything in order (actors, learner, replay), leaving no
# process and no iceoryx2 shared memory behind. A failed start stops the rest and exits non-zero
# with that process's error.
#
#   deploy/local.sh [--config FILE] [--actors-per-core X | --actors N] [--run-dir DIR] [--resume]
#                   [--set section.field=value]... [--no-build] [--debug]
#                   [--metrics-port P | --no-metrics] [--prometheus [--prometheus-port P]]
#                   [--scrape-interval DURATION]
#
# Metrics: every process serves Prometheus text on 127.0.0.1: replay on P (default 9400), the
# learner on P+1, actor i on P+2+i (the ports are checked free first and printed). The run dir
# gets prometheus-targets.json (file_sd targets with role/actor labels) and prometheus.yml
# (deploy/prometheus.yml pointing at that file). --prometheus also starts a Prometheus server
# (`prometheus` on PATH, or $PROMETHEUS) on 127.0.0.1:9095 (--prometheus-port) with its data in
# the run dir's prometheus/, stopped with the run; --scrape-interval (default 5s) goes into the
# run's prometheus.yml.
#
# Environment: LOCAL_SH_BIN_DIR=DIR uses prebuilt replay/learner/actor binaries from DIR;
# PROMETHEUS=FILE the Prometheus binary.
set -euo pipefail

root=$(cd "$(dirname "$0")/.." && pwd)
config="$root/configs/default.toml"
actors_per_core=""
actors=""
run_dir=""
resume=0
build=1
profile=release
sets=()
metrics=1
metrics_port=9400
prometheus=0
prometheus_port=9095
scrape_interval=5s

die() { echo "local.sh: $*" >&2; exit 2; }
while [ $# -gt 0 ]; do
  case "$1" in
    --config) config=${2:?--config needs a file}; shift 2 ;;
    --actors-per-core) actors_per_core=${2:?--actors-per-core needs a number}; shift 2 ;;
    --actors) actors=${2:?--actors needs a count}; shift 2 ;;
    --run-dir) run_dir=${2:?--run-dir needs a folder}; shift 2 ;;
    --resume) resume=1; shift ;;
    --set) sets+=("${2:?--set needs section.field=value}"); shift 2 ;;
    --no-build) build=0; shift ;;
    --debug) profile=debug; shift ;;
    --metrics-port) metrics_port=${2:?--metrics-port needs a port}; shift 2 ;;
    --no-metrics) metrics=0; shift ;;
    --prometheus) prometheus=1; shift ;;
    --prometheus-port) prometheus_port=${2:?--prometheus-port needs a port}; shift 2 ;;
    --scrape-interval) scrape_interval=${2:?--scrape-interval needs a duration such as 1s}; shift 2 ;;
    -h|--help) sed -n '2,24p' "$0"; exit 0 ;;
    *) die "unknown argument: $1 (see --help)" ;;
  esac
done
[ -f "$config" ] || die "config file not found: $config"
config=$(cd "$(dirname "$config")" && pwd)/$(basename "$config")

# Binaries.
if [ -n "${LOCAL_SH_BIN_DIR:-}" ]; then
  bin="$LOCAL_SH_BIN_DIR"
else
  bin="$root/target/$profile"
  if [ "$build" = 1 ]; then
    flag=$([ "$profile" = release ] && echo --release || true)
    echo "local.sh: building ($profile) ..."
    (cd "$root" && cargo build $flag -p replay -p learner -p actor)
  fi
fi
for b in replay learner actor; do
  [ -x "$bin/$b" ] || die "missing binary $bin/$b (build it, or drop --no-build)"
done

# How many actors.
cores=$(nproc)
if [ -z "$actors" ]; then
  if [ -z "$actors_per_core" ]; then
    # A --set of it wins over the file (the last one, as the processes read them).
    for s in ${sets[@]+"${sets[@]}"}; do
      case "$s" in actor.actors_per_core=*) actors_per_core=${s#actor.actors_per_core=} ;; esac
    done
  fi
  if [ -z "$actors_per_core" ]; then
    actors_per_core=$(awk '/^\[actor\]/{s=1;next} /^\[/{s=0} s && /^actors_per_core[ \t]*=/{gsub(/[^0-9.]/,"",$0); print; exit}' "$config")
    actors_per_core=${actors_per_core:-0.5}
  fi
  awk -v a="$actors_per_core" 'BEGIN{exit !(a ~ /^([0-9]+\.?[0-9]*|\.[0-9]+)$/ && a + 0 > 0)}' ||
    die "actors_per_core must be a positive number, got '$actors_per_core'"
  actors=$(awk -v a="$actors_per_core" -v c="$cores" 'BEGIN{n=int(a*c+0.5); if(n<1)n=1; print n}')
fi
case "$actors" in ''|*[!0-9]*) die "--actors must be a positive integer, got '$actors'" ;; esac
[ "$actors" -ge 1 ] || die "--actors must be at least 1"

# Metrics ports and the Prometheus binary, checked before anything starts.
port_busy() { (exec 3<>"/dev/tcp/127.0.0.1/$1") 2>/dev/null; }
check_port() { # port what
  case "$1" in ''|*[!0-9]*) die "$2 must be a port number, got '$1'" ;; esac
  [ "$1" -ge 1 ] && [ "$1" -le 65535 ] || die "$2 must be in [1, 65535], got $1"
  ! port_busy "$1" || die "$2 $1 is in use on 127.0.0.1 (pick another with --metrics-port / --prometheus-port)"
}
[ "$prometheus" = 0 ] || [ "$metrics" = 1 ] || die "--prometheus needs metrics (drop --no-metrics)"
case "$scrape_interval" in [1-9]*[smh]) ;; *) die "--scrape-interval must be a duration such as 1s or 15s, got '$scrape_interval'" ;; esac
if [ "$metrics" = 1 ]; then
  case "$metrics_port" in ''|*[!0-9]*) die "--metrics-port must be a port number, got '$metrics_port'" ;; esac
  for ((p = metrics_port; p < metrics_port + actors + 2; p++)); do check_port "$p" "metrics port"; done
fi
if [ "$prometheus" = 1 ]; then
  prometheus_bin=${PROMETHEUS:-$(command -v prometheus || true)}
  [ -n "$prometheus_bin" ] || { [ -x /usr/bin/prometheus ] && prometheus_bin=/usr/bin/prometheus; }
  [ -n "$prometheus_bin" ] && [ -x "$prometheus_bin" ] ||
    die "--prometheus: no prometheus binary found (install it: apt-get install prometheus; or set PROMETHEUS=/path/to/prometheus)"
  check_port "$prometheus_port" "--prometheus-port"
fi

# The run directory and the run's own shared-memory prefix.
if [ -z "$run_dir" ]; then
  [ "$resume" = 0 ] || die "--resume needs --run-dir (the run to continue)"
  run_dir="$root/runs/$(date +%Y%m%d-%H%M%S)"
fi
mkdir -p "$run_dir/logs" "$run_dir/checkpoints"
run_dir=$(cd "$run_dir" && pwd)
cp "$config" "$run_dir/config.toml"
printf '%s\n' "${sets[@]+"${sets[@]}"}" > "$run_dir/overrides.txt"
prefix="explore-$$-$(date +%s)"
common=(--config "$config" --set "run.service_prefix=\"$prefix\"" --set "run.actors_max=$((actors + 1))")
for s in "${sets[@]+"${sets[@]}"}"; do common+=(--set "$s"); done
# local.sh owns the metrics ports: its own --set come last and win over the config's.
metrics_sets=()
if [ "$metrics" = 1 ]; then
  metrics_sets=(--set "replay.metrics_address=\"127.0.0.1:$metrics_port\""
    --set "learner.metrics_address=\"127.0.0.1:$((metrics_port + 1))\""
    --set "actor.metrics_address=\"127.0.0.1:$((metrics_port + 2))\"")
  run_name=$(basename "$run_dir")
  {
    echo "["
    printf '  {"targets": ["127.0.0.1:%s"], "labels": {"role": "replay", "run": "%s"}},\n' "$metrics_port" "$run_name"
    printf '  {"targets": ["127.0.0.1:%s"], "labels": {"role": "learner", "run": "%s"}}' "$((metrics_port + 1))" "$run_name"
    for ((a = 0; a < actors; a++)); do
      printf ',\n  {"targets": ["127.0.0.1:%s"], "labels": {"role": "actor", "actor": "%s", "run": "%s"}}' \
        "$((metrics_port + 2 + a))" "$a" "$run_name"
    done
    printf '\n]\n'
  } > "$run_dir/prometheus-targets.json.tmp"
  mv "$run_dir/prometheus-targets.json.tmp" "$run_dir/prometheus-targets.json"
  sed -e "s|^\( *- \)prometheus-targets\.json\$|\1$run_dir/prometheus-targets.json|" \
    -e "s|^\( *\)\(scrape_interval\|evaluation_interval\): .*|\1\2: $scrape_interval|" \
    "$root/deploy/prometheus.yml" > "$run_dir/prometheus.yml"
fi
common+=("${metrics_sets[@]+"${metrics_sets[@]}"}")

pids=()
names=()
stopping=0

alive() { kill -0 "$1" 2>/dev/null; }
stop_one() { # pid name timeout_s
  local pid=$1 name=$2 t=$3 waited=0
  alive "$pid" || { wait "$pid" 2>/dev/null || true; return; }
  kill -TERM "$pid" 2>/dev/null || true
  while alive "$pid" && [ "$waited" -lt $((t * 10)) ]; do sleep 0.1; waited=$((waited + 1)); done
  if alive "$pid"; then echo "local.sh: $name did not stop in ${t}s; killing it" >&2; kill -KILL "$pid" 2>/dev/null || true; fi
  wait "$pid" 2>/dev/null || true
}
stop_all() {
  [ "$stopping" = 1 ] && return
  stopping=1
  local i
  for i in "${!names[@]}"; do
    case "${names[$i]}" in actor-*) stop_one "${pids[$i]}" "${names[$i]}" 10 ;; esac
  done
  for i in "${!names[@]}"; do
    if [ "${names[$i]}" = learner ]; then stop_one "${pids[$i]}" learner 30; fi
  done
  for i in "${!names[@]}"; do
    if [ "${names[$i]}" = replay ]; then stop_one "${pids[$i]}" replay 10; fi
  done
  for i in "${!names[@]}"; do
    if [ "${names[$i]}" = prometheus ]; then stop_one "${pids[$i]}" prometheus 10; fi
  done
  return 0
  # Shared memory: every process removes its own on a clean exit (SIGTERM). What a killed
  # process leaves is removed by the next iceoryx2 node that starts (dead-node cleanup), which
  # the replay server also runs periodically while the run lasts.
}
on_signal() { echo "local.sh: stopping (signal)"; stop_all; exit 130; }
trap on_signal INT TERM
trap 'stop_all' EXIT

start() { # name args...
  local name=$1; shift
  "$@" > "$run_dir/logs/$name.log" 2>&1 &
  pids+=($!)
  names+=("$name")
}
failed_start() { # name
  echo "local.sh: $1 failed to start:" >&2
  tail -n 20 "$run_dir/logs/$1.log" >&2 || true
  stop_all
  exit 1
}
wait_port() { # name pid address
  local name=$1 pid=$2 address=$3 i
  local host=${address%:*} port=${address##*:}
  for i in $(seq 1 300); do
    alive "$pid" || failed_start "$name"
    (exec 3<>"/dev/tcp/$host/$port") 2>/dev/null && return 0
    sleep 0.1
  done
  echo "local.sh: $name did not open $address in 30 s" >&2
  failed_start "$name"
}
setting() { # section key default: from --set overrides, else the config file
  local section=$1 key=$2 default=$3 s v
  for s in "${sets[@]+"${sets[@]}"}"; do
    [ "${s%%=*}" = "$section.$key" ] && { v=${s#*=}; echo "${v//\"/}"; return; }
  done
  v=$(awk -v sec="[$section]" -v key="$key" '$0==sec{s=1;next} /^\[/{s=0} s && $1==key {sub(/^[^=]*=[ \t]*/,""); gsub(/"/,""); sub(/[ \t]*#.*/,""); print; exit}' "$config")
  echo "${v:-$default}"
}

replay_address=$(setting run replay_address 127.0.0.1:50061)
learner_address=$(setting run learner_address 127.0.0.1:50062)

if [ "$prometheus" = 1 ]; then
  mkdir -p "$run_dir/prometheus"
  start prometheus "$prometheus_bin" --config.file="$run_dir/prometheus.yml" \
    --storage.tsdb.path="$run_dir/prometheus" --web.listen-address="127.0.0.1:$prometheus_port"
  wait_port prometheus "${pids[0]}" "127.0.0.1:$prometheus_port"
fi
start replay "$bin/replay" "${common[@]}" --run-dir "$run_dir"
wait_port replay "${pids[-1]}" "$replay_address"
learner_args=("${common[@]}" --run-dir "$run_dir")
[ "$resume" = 1 ] && learner_args+=(--resume)
start learner "$bin/learner" "${learner_args[@]}"
wait_port learner "${pids[-1]}" "$learner_address"
learner_pid=${pids[-1]}
for ((a = 0; a < actors; a++)); do
  start "actor-$a" "$bin/actor" "${common[@]}" --run-dir "$run_dir" --actor-id "$a"
done
sleep 0.5
for i in "${!names[@]}"; do alive "${pids[$i]}" || failed_start "${names[$i]}"; done

metrics_lines() {
  if [ "$metrics" = 0 ]; then echo "  metrics      off (--no-metrics)"; return; fi
  echo "  metrics      replay http://127.0.0.1:$metrics_port/metrics  learner http://127.0.0.1:$((metrics_port + 1))/metrics"
  echo "               actors http://127.0.0.1:$((metrics_port + 2))/metrics .. http://127.0.0.1:$((metrics_port + 1 + actors))/metrics (actor i on port $((metrics_port + 2)) + i)"
  echo "  targets      $run_dir/prometheus-targets.json (file_sd; prometheus --config.file=$run_dir/prometheus.yml)"
  if [ "$prometheus" = 1 ]; then
    echo "  prometheus   http://127.0.0.1:$prometheus_port  (data $run_dir/prometheus, log $run_dir/logs/prometheus.log)"
  fi
}
cat <<TXT
local.sh: running $actors actor(s) on $cores core(s); shared-memory prefix $prefix
  run dir      $run_dir
  logs         $run_dir/logs/{replay,learner,actor-N}.log
  checkpoints  $run_dir/checkpoints
  episodes     $run_dir/episodes.csv
  replay gRPC  $replay_address    learner gRPC $learner_address
$(metrics_lines)
  pids         $(for i in "${!names[@]}"; do printf '%s=%s ' "${names[$i]}" "${pids[$i]}"; done)
TXT

# Wait for the learner to finish; report actors that die on the way.
declare -A reported=()
while alive "$learner_pid"; do
  for i in "${!names[@]}"; do
    if [ -z "${reported[$i]:-}" ] && ! alive "${pids[$i]}" && [ "${names[$i]}" != learner ]; then
      echo "local.sh: ${names[$i]} exited (see its log)" >&2
      reported[$i]=1
    fi
  done
  sleep 0.5
done
status=0
wait "$learner_pid" || status=$?
echo "local.sh: learner finished (exit $status); stopping the rest"
stop_all
trap - EXIT
echo "local.sh: done; run dir $run_dir"
exit "$status"
