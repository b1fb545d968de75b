#!/usr/bin/env bash
# deploy/local.sh: train on one host. Starts the replay server, the learner and N actors
# (N = actors_per_core x cores, or --actors; actors_per_core from --actors-per-core, else a
# --set actor.actors_per_core=X, else the config file), prints where logs and checkpoints go,
# and supervises them.
# The learner's finish (exit 0) or Ctrl-C stops everything in order (actors, learner, replay,
# prometheus), leaving no process and no iceoryx2 shared memory behind. A failed first start
# stops the rest and exits non-zero with that process's error.
#
#   deploy/local.sh [--config FILE] [--actors-per-core X | --actors N] [--run-dir DIR] [--resume]
#                   [--set section.field=value]... [--no-build] [--debug]
#                   [--metrics-port P | --no-metrics] [--prometheus [--prometheus-port P]]
#                   [--scrape-interval DURATION]
#                   [--max-restarts N] [--restart-window S] [--no-restart]
#
# Supervision: a process that exits without being asked to (replay, learner with a non-zero exit,
# actor-i, prometheus) is restarted with the same arguments after a backoff of 1 s, doubling up to
# 30 s, back to 1 s once it had stayed up 60 s; the learner with --resume when
# <run-dir>/checkpoints holds a ckpt-*.bin, else fresh. At most --max-restarts (default 5) per
# process in --restart-window seconds (default 600); past that the run is stopped in order and
# local.sh exits 1. Each restart is one "local.sh: restart: ..." line on stderr and one line in
# <run-dir>/restarts.log; a restarted process's log is appended to after a "==== local.sh:
# restart K of NAME at DATE ====" line (a --resume run appends from its first start). Each process
# gets EXPLORE_RESTARTS=<its restarts so far>, exported as the gauge explore_process_restarts.
# <run-dir>/pids holds "NAME PID" per running process. --no-restart: no restarts; a dead replay
# or actor is only reported and the learner's exit, whatever its code, ends the run with it.
# Children run under `setpriv --pdeathsig TERM`: if local.sh dies, even by SIGKILL, they get
# SIGTERM and shut down in order (without setpriv they start without it, with a warning).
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
restart=1
max_restarts=5
restart_window_s=600
# Backoff before a restart: first, cap, and the uptime after which it starts over from the first.
backoff_first_s=1
backoff_max_s=30
stable_after_s=60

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
    --max-restarts) max_restarts=${2:?--max-restarts needs a count}; shift 2 ;;
    --restart-window) restart_window_s=${2:?--restart-window needs seconds}; shift 2 ;;
    --no-restart) restart=0; shift ;;
    -h|--help) sed -n '2,39p' "$0"; exit 0 ;;
    *) die "unknown argument: $1 (see --help)" ;;
  esac
done
[ -f "$config" ] || die "config file not found: $config"
case "$max_restarts" in ''|*[!0-9]*) die "--max-restarts must be a non-negative integer, got '$max_restarts'" ;; esac
case "$restart_window_s" in ''|*[!0-9]*) die "--restart-window must be a positive number of seconds, got '$restart_window_s'" ;; esac
[ "$restart_window_s" -ge 1 ] || die "--restart-window must be at least 1 s, got $restart_window_s"
config=$(cd "$(dirname "$config")" && pwd)/$(basename "$config")

# Binaries.
if [ -n "${LOCAL_SH_BIN_DIR:-}" ]; then
  bin="$LOCAL_SH_BIN_DIR"
else
  bin="$root/target/$profile"
  if [ "$build" = 1 ]; then
    flag=()
    [ "$profile" != release ] || flag=(--release)
    echo "local.sh: building ($profile) ..."
    (cd "$root" && cargo build ${flag[@]+"${flag[@]}"} -p replay -p learner -p actor)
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

# Children die with local.sh: setpriv sets their parent-death signal, then execs the binary (the
# pid stays the one local.sh forked).
pdeath=()
if setpriv --pdeathsig TERM true 2>/dev/null; then
  pdeath=(setpriv --pdeathsig TERM)
else
  echo "local.sh: warning: setpriv --pdeathsig not available (util-linux); children would outlive a killed local.sh" >&2
fi
# A sleep without a child process (read on a pipe nobody writes times out), so that no stray
# sleep outlives a killed local.sh and signal traps run at once.
exec {nap_fd}<> <(:)
nap() { read -r -t "$1" -u "$nap_fd" _ || true; }
now_s() { now=${EPOCHREALTIME%[.,]*}; }

declare -A pid=() restarts=() started_at=() exits=() due=() delay=() reported=()
names=()       # in start order
stopping=0

# Alive and not a zombie: inside a trap handler bash reaps no child until the handler ends.
alive() {
  local stat
  kill -0 "$1" 2>/dev/null && read -r stat 2>/dev/null < "/proc/$1/stat" || return 1
  stat=${stat##*) }
  [ "${stat%% *}" != Z ]
}
stop_one() { # pid name timeout_s
  local p=$1 name=$2 t=$3 waited=0
  [ -n "$p" ] || return 0
  alive "$p" || { wait "$p" 2>/dev/null || true; return 0; }
  kill -TERM "$p" 2>/dev/null || true
  while alive "$p" && [ "$waited" -lt $((t * 10)) ]; do nap 0.1; waited=$((waited + 1)); done
  if alive "$p"; then echo "local.sh: $name did not stop in ${t}s; killing it" >&2; kill -KILL "$p" 2>/dev/null || true; fi
  wait "$p" 2>/dev/null || true
}
stop_all() {
  [ "$stopping" = 1 ] && return
  stopping=1
  local n
  for n in "${names[@]+"${names[@]}"}"; do case "$n" in actor-*) stop_one "${pid[$n]:-}" "$n" 10 ;; esac; done
  for n in "${names[@]+"${names[@]}"}"; do [ "$n" != learner ] || stop_one "${pid[$n]:-}" learner 30; done
  for n in "${names[@]+"${names[@]}"}"; do [ "$n" != replay ] || stop_one "${pid[$n]:-}" replay 60; done
  for n in "${names[@]+"${names[@]}"}"; do [ "$n" != prometheus ] || stop_one "${pid[$n]:-}" prometheus 10; done
  rm -f "$run_dir/pids"
  return 0
  # Shared memory: every process removes its own on a clean exit (SIGTERM). What a killed
  # process leaves is removed by the next iceoryx2 node that starts (dead-node cleanup), which
  # the replay server also runs periodically while the run lasts.
}
on_signal() { echo "local.sh: stopping (signal)"; stop_all; exit 130; }
trap on_signal INT TERM
trap 'stop_all' EXIT

command_of() { # name: sets cmd to the process's command line
  case "$1" in
    prometheus) cmd=("$prometheus_bin" --config.file="$run_dir/prometheus.yml"
      --storage.tsdb.path="$run_dir/prometheus" --web.listen-address="127.0.0.1:$prometheus_port") ;;
    replay) cmd=("$bin/replay" "${common[@]}" --run-dir "$run_dir") ;;
    learner)
      cmd=("$bin/learner" "${common[@]}" --run-dir "$run_dir")
      if [ "${restarts[learner]:-0}" -gt 0 ]; then
        # A restart resumes from the newest checkpoint when there is one.
        ! compgen -G "$run_dir/checkpoints/ckpt-*.bin" > /dev/null || cmd+=(--resume)
      elif [ "$resume" = 1 ]; then
        cmd+=(--resume)
      fi ;;
    actor-*) cmd=("$bin/actor" "${common[@]}" --run-dir "$run_dir" --actor-id "${1#actor-}") ;;
  esac
}
write_pids() {
  local n
  for n in "${names[@]}"; do printf '%s %s\n' "$n" "${pid[$n]:-}"; done > "$run_dir/pids.tmp"
  mv "$run_dir/pids.tmp" "$run_dir/pids"
}
start() { # name: (re)starts it; output to logs/<name>.log (appended on a restart or --resume)
  local name=$1 log="$run_dir/logs/$1.log" n=${restarts[$1]:-0}
  local cmd=()
  command_of "$name"
  if [ "$n" -gt 0 ]; then
    echo "==== local.sh: restart $n of $name at $(date '+%F %T %z') ====" >> "$log"
  elif [ "$resume" = 1 ]; then
    echo "==== local.sh: start of $name (--resume) at $(date '+%F %T %z') ====" >> "$log"
  else
    : > "$log"
  fi
  EXPLORE_RESTARTS=$n ${pdeath[@]+"${pdeath[@]}"} "${cmd[@]}" >> "$log" 2>&1 {nap_fd}>&- &
  [ -n "${pid[$name]+x}" ] || names+=("$name")
  pid[$name]=$!
  now_s; started_at[$name]=$now
  write_pids
}
failed_start() { # name
  echo "local.sh: $1 failed to start:" >&2
  tail -n 20 "$run_dir/logs/$1.log" >&2 || true
  stop_all
  exit 1
}
wait_port() { # name address
  local name=$1 address=$2 i
  local host=${address%:*} port=${address##*:}
  for ((i = 0; i < 300; i++)); do
    alive "${pid[$name]}" || failed_start "$name"
    (exec 3<>"/dev/tcp/$host/$port") 2>/dev/null && return 0
    nap 0.1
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
  start prometheus
  wait_port prometheus "127.0.0.1:$prometheus_port"
fi
start replay
wait_port replay "$replay_address"
start learner
wait_port learner "$learner_address"
for ((a = 0; a < actors; a++)); do start "actor-$a"; done
nap 0.5
for n in "${names[@]}"; do alive "${pid[$n]}" || failed_start "$n"; done

metrics_lines() {
  if [ "$metrics" = 0 ]; then echo "  metrics      off (--no-metrics)"; return; fi
  echo "  metrics      replay http://127.0.0.1:$metrics_port/metrics  learner http://127.0.0.1:$((metrics_port + 1))/metrics"
  echo "               actors http://127.0.0.1:$((metrics_port + 2))/metrics .. http://127.0.0.1:$((metrics_port + 1 + actors))/metrics (actor i on port $((metrics_port + 2)) + i)"
  echo "  targets      $run_dir/prometheus-targets.json (file_sd; prometheus --config.file=$run_dir/prometheus.yml)"
  if [ "$prometheus" = 1 ]; then
    echo "  prometheus   http://127.0.0.1:$prometheus_port  (data $run_dir/prometheus, log $run_dir/logs/prometheus.log)"
  fi
}
supervision_line() {
  if [ "$restart" = 0 ]; then echo "  restarts     off (--no-restart)"; return; fi
  echo "  restarts     at most $max_restarts per process in ${restart_window_s} s; backoff ${backoff_first_s} s doubling to ${backoff_max_s} s (log $run_dir/restarts.log)"
}
cat <<TXT
local.sh: running $actors actor(s) on $cores core(s); shared-memory prefix $prefix
  run dir      $run_dir
  logs         $run_dir/logs/{replay,learner,actor-N}.log
  checkpoints  $run_dir/checkpoints
  episodes     $run_dir/episodes.csv
  replay gRPC  $replay_address    learner gRPC $learner_address
$(metrics_lines)
$(supervision_line)
  pids         $(for n in "${names[@]}"; do printf '%s=%s ' "$n" "${pid[$n]}"; done)
TXT

finish() { # status: stop the rest in order and exit
  stop_all
  trap - EXIT
  echo "local.sh: done; run dir $run_dir"
  exit "$1"
}
describe_exit() { # status: "code C" or "code C, signal NAME"
  local s=$1 signame
  if [ "$s" -gt 128 ] && signame=$(kill -l $((s - 128)) 2>/dev/null); then
    echo "code $s, signal $signame"
  else
    echo "code $s"
  fi
}
# A process exited on its own: schedule its restart, or stop the run when its bound is used up.
on_exit() { # name status
  local name=$1 status=$2 up recent=() t what
  now_s
  up=$((now - ${started_at[$name]}))
  what="$name exited ($(describe_exit "$status")) after $up s"
  for t in ${exits[$name]:-}; do [ $((now - t)) -ge "$restart_window_s" ] || recent+=("$t"); done
  if [ "${#recent[@]}" -ge "$max_restarts" ]; then
    echo "local.sh: $what; restart bound reached ($max_restarts in $restart_window_s s, --max-restarts/--restart-window): stopping the run" >&2
    printf '%s %s exit=%s uptime_s=%s bound_reached max=%s window_s=%s\n' "$(date '+%F %T %z')" "$name" "$status" "$up" \
      "$max_restarts" "$restart_window_s" >> "$run_dir/restarts.log"
    finish 1
  fi
  recent+=("$now")
  exits[$name]="${recent[*]}"
  local d=${delay[$name]:-$backoff_first_s}
  [ "$up" -lt "$stable_after_s" ] || d=$backoff_first_s
  due[$name]=$((now + d))
  delay[$name]=$((d * 2 > backoff_max_s ? backoff_max_s : d * 2))
  restarts[$name]=$((${restarts[$name]:-0} + 1))
  echo "local.sh: restart: $what; restart ${#recent[@]}/$max_restarts in $restart_window_s s window, in $d s" >&2
  printf '%s %s exit=%s uptime_s=%s restart=%s in_window=%s/%s window_s=%s delay_s=%s\n' "$(date '+%F %T %z')" "$name" "$status" \
    "$up" "${restarts[$name]}" "${#recent[@]}" "$max_restarts" "$restart_window_s" "$d" >> "$run_dir/restarts.log"
}

# Supervise until the learner finishes (exit 0), a restart bound is reached, or a signal.
while :; do
  for n in "${names[@]}"; do
    if [ -n "${due[$n]:-}" ]; then
      now_s
      if [ "$now" -ge "${due[$n]}" ]; then unset "due[$n]"; start "$n"; fi
      continue
    fi
    p=${pid[$n]}
    alive "$p" && continue
    [ -z "${reported[$n]:-}" ] || continue
    status=0
    wait "$p" 2>/dev/null || status=$?
    if [ "$n" = learner ] && { [ "$status" = 0 ] || [ "$restart" = 0 ]; }; then
      echo "local.sh: learner finished (exit $status); stopping the rest"
      finish "$status"
    fi
    if [ "$restart" = 0 ]; then
      echo "local.sh: $n exited ($(describe_exit "$status"); see its log)" >&2
      reported[$n]=1
      continue
    fi
    on_exit "$n" "$status"
  done
  nap 0.5
done
