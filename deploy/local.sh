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
#                   [--only all|host|learner] [--actor-id-base B]
#                   [--metrics-port P | --no-metrics] [--metrics-host IP]
#                   [--prometheus [--prometheus-port P]] [--scrape-interval DURATION]
#                   [--max-restarts N] [--restart-window S] [--restart-backoff S] [--no-restart]
#
# Roles (--only, default all): `host` starts the replay server and the actors only (one host of a
# multi-host run; actors reach the learner at run.learner_address) and runs until SIGINT/SIGTERM,
# supervising them; `learner` starts only the learner (it reaches replay at run.replay_addresses)
# and ends when it finishes. Actors get ids B..B+N-1 (--actor-id-base B, default 0; ids are unique
# run-wide). local.sh sets run.actors_max=B+N+1 unless a --set gives it (the config file's value
# is not used when actors start; --only learner keeps the config's); it must be above B+N-1.
# Addresses: replay listens on replay.listen_address, else the single entry of
# run.replay_addresses; the learner on learner.listen_address, else run.learner_address (each from
# the last --set of it, else the config file); local.sh waits until that address answers.
# EXPLORE_AUTH_TOKEN, when set, passes to every process unchanged.
#
# Supervision: a process that exits without being asked to (replay, learner with a non-zero exit,
# actor-i, prometheus) is restarted with the same arguments after a backoff of S s
# (--restart-backoff, default 1), doubling up to 30 s, back to S once it had stayed up 60 s; the
# learner with --resume when <run-dir>/checkpoints holds a ckpt-*.bin, else fresh. At most
# --max-restarts (default 5) per process in --restart-window seconds (default 600); past that the
# run is stopped in order and local.sh exits 1. Each restart is one "local.sh: restart: ..." line
# on stderr and one line in <run-dir>/restarts.log; a restarted process's log is appended to after
# a "==== local.sh: restart K of NAME at DATE ====" line (a --resume run appends from its first
# start). Each process gets EXPLORE_RESTARTS=<its restarts so far>, exported as the gauge
# explore_process_restarts. <run-dir>/pids holds "NAME PID" per running process. --no-restart: no
# restarts; a dead replay or actor is only reported and the learner's exit, whatever its code,
# ends the run with it (--only host: the run ends, exit 1, once every process has exited).
# Children run under `setpriv --pdeathsig TERM`: if local.sh dies, even by SIGKILL, they get
# SIGTERM and shut down in order (without setpriv they start without it, with a warning).
#
# Metrics: every process serves Prometheus text on 127.0.0.1 (--metrics-host IP: on IP, an
# address of this host): replay on P (default 9400), the learner on P+1, actor i on P+2+i (i its
# id; the ports of the processes started are checked free first and printed). The run dir gets
# prometheus-targets.json (file_sd targets with role/actor labels, the processes started) and
# prometheus.yml (deploy/prometheus.yml pointing at that file). --prometheus also starts a
# Prometheus server (`prometheus` on PATH, or $PROMETHEUS) on 127.0.0.1:9095 (--prometheus-port)
# with its data in the run dir's prometheus/, stopped with the run; --scrape-interval (default 5s)
# goes into the run's prometheus.yml.
#
# Environment: LOCAL_SH_BIN_DIR=DIR uses prebuilt replay/learner/actor binaries from DIR;
# PROMETHEUS=FILE the Prometheus binary; EXPLORE_AUTH_TOKEN (see above).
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
only=all
actor_id_base=0
metrics_host=127.0.0.1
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
    --only) only=${2:?--only needs all, host or learner}; shift 2 ;;
    --actor-id-base) actor_id_base=${2:?--actor-id-base needs a number}; shift 2 ;;
    --metrics-port) metrics_port=${2:?--metrics-port needs a port}; shift 2 ;;
    --metrics-host) metrics_host=${2:?--metrics-host needs an IPv4 address}; shift 2 ;;
    --no-metrics) metrics=0; shift ;;
    --prometheus) prometheus=1; shift ;;
    --prometheus-port) prometheus_port=${2:?--prometheus-port needs a port}; shift 2 ;;
    --scrape-interval) scrape_interval=${2:?--scrape-interval needs a duration such as 1s}; shift 2 ;;
    --max-restarts) max_restarts=${2:?--max-restarts needs a count}; shift 2 ;;
    --restart-window) restart_window_s=${2:?--restart-window needs seconds}; shift 2 ;;
    --restart-backoff) backoff_first_s=${2:?--restart-backoff needs seconds}; shift 2 ;;
    --no-restart) restart=0; shift ;;
    -h|--help) awk 'NR > 1 && !/^#/ {exit} NR > 1' "$0"; exit 0 ;;
    *) die "unknown argument: $1 (see --help)" ;;
  esac
done
[ -f "$config" ] || die "config file not found: $config"
case "$max_restarts" in ''|*[!0-9]*) die "--max-restarts must be a non-negative integer, got '$max_restarts'" ;; esac
case "$restart_window_s" in ''|*[!0-9]*) die "--restart-window must be a positive number of seconds, got '$restart_window_s'" ;; esac
[ "$restart_window_s" -ge 1 ] || die "--restart-window must be at least 1 s, got $restart_window_s"
case "$backoff_first_s" in ''|*[!0-9]*) die "--restart-backoff must be a non-negative integer of seconds, got '$backoff_first_s'" ;; esac
[ "$backoff_first_s" -le "$backoff_max_s" ] || backoff_max_s=$backoff_first_s
case "$only" in all|host|learner) ;; *) die "--only must be all, host or learner, got '$only'" ;; esac
case "$actor_id_base" in ''|*[!0-9]*) die "--actor-id-base must be a non-negative integer, got '$actor_id_base'" ;; esac
# What this role starts.
with_replay=1 with_learner=1 with_actors=1
case "$only" in host) with_learner=0 ;; learner) with_replay=0 with_actors=0 ;; esac
config=$(cd "$(dirname "$config")" && pwd)/$(basename "$config")

# Settings as the processes will read them: the last --set of a field, else the config file.
set_value() { # section key: the value of the last --set of it, raw; status 1 when none
  local s k v found=1
  for s in "${sets[@]+"${sets[@]}"}"; do
    k=${s%%=*}; k=${k//[[:space:]]/}
    [ "$k" = "$1.$2" ] && { v=${s#*=}; found=0; }
  done
  [ "$found" = 0 ] && printf '%s\n' "$v"
}
raw_setting() { # section key: the raw TOML value (comments dropped; a list may span lines in the file)
  local v
  if v=$(set_value "$1" "$2"); then printf '%s\n' "$v"; return; fi
  awk -v sec="$1" -v key="$2" '
    function uncomment(l,   i, c, q, out) { # drops a # comment outside quotes
      q = ""; out = ""
      for (i = 1; i <= length(l); i++) {
        c = substr(l, i, 1)
        if (q == "" && c == "#") break
        if (q == "" && (c == "\"" || c == "\047")) q = c
        else if (q == "\"" && c == "\\") { out = out c; i++; c = substr(l, i, 1) }
        else if (c == q) q = ""
        out = out c
      }
      return out
    }
    function depth(l,   t) { t = l; gsub(/"[^"]*"|\047[^\047]*\047/, "", t); return gsub(/\[/, "", t) - gsub(/\]/, "", t) }
    { line = uncomment($0) }
    d > 0 { d += depth(line); if (want) { v = v " " line; if (d <= 0) { print v; exit } } next }
    line ~ /^[ \t]*\[/ { t = line; gsub(/[][ \t]/, "", t); s = (t == sec); next }
    line ~ /^[ \t]*[A-Za-z0-9_-]+[ \t]*=/ {
      k = line; sub(/[ \t]*=.*/, "", k); gsub(/[ \t]/, "", k)
      v = line; sub(/^[^=]*=[ \t]*/, "", v); d = depth(v); want = s && k == key
      if (want && d <= 0) { print v; exit }
    }' "$config"
}
setting() { # section key default: a scalar (quotes dropped), else default
  local v
  v=$(raw_setting "$1" "$2")
  v=${v//\"/}; v=${v//\'/}
  v=${v#"${v%%[![:space:]]*}"}; v=${v%"${v##*[![:space:]]}"}
  echo "${v:-$3}"
}
toml_list() { # raw TOML value: its entries, one a line, quotes and spaces dropped (a bare string is one entry)
  local v=$1 e
  v=${v//[[:space:]]/}; v=${v#[}; v=${v%]}
  local IFS=,
  for e in $v; do
    e=${e//\"/}; e=${e//\'/}
    [ -z "$e" ] || printf '%s\n' "$e"
  done
}
# Where replay listens: replay.listen_address, else the single entry of run.replay_addresses.
replay_listen_address() {
  local v entries=()
  v=$(setting replay listen_address "")
  if [ -n "$v" ]; then echo "$v"; return; fi
  mapfile -t entries < <(toml_list "$(raw_setting run replay_addresses)")
  case ${#entries[@]} in
    0) echo 127.0.0.1:50061 ;;
    1) echo "${entries[0]}" ;;
    *) die "run.replay_addresses lists ${#entries[@]} shards (${entries[*]}): say which this replay is with --set replay.listen_address=\"IP:PORT\"" ;;
  esac
}
# Where the learner listens: learner.listen_address, else run.learner_address.
learner_listen_address() {
  local v
  v=$(setting learner listen_address "")
  if [ -n "$v" ]; then echo "$v"; else setting run learner_address 127.0.0.1:50062; fi
}
replay_address="" learner_address=""
[ "$with_replay" = 0 ] || replay_address=$(replay_listen_address) || exit 2
[ "$with_learner" = 0 ] || learner_address=$(learner_listen_address) || exit 2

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
# Actor ids B..B+N-1 must be below run.actors_max: local.sh's B+N+1 unless a --set gives it.
actors_max_set=()
if [ "$with_actors" = 0 ]; then
  actors=0
else
  if actors_max=$(set_value run actors_max); then
    actors_max=${actors_max//[[:space:]\"]/}
    case "$actors_max" in ''|*[!0-9]*) die "run.actors_max must be a positive integer, got '$actors_max'" ;; esac
  else
    actors_max=$((actor_id_base + actors + 1))
    actors_max_set=(--set "run.actors_max=$actors_max")
  fi
  [ "$actors_max" -gt $((actor_id_base + actors - 1)) ] ||
    die "run.actors_max is $actors_max: actor ids $actor_id_base..$((actor_id_base + actors - 1)) (--actor-id-base $actor_id_base, $actors actor(s)) must be below it; raise it with --set run.actors_max=$((actor_id_base + actors))"
fi

# Metrics ports and the Prometheus binary, checked before anything starts.
port_busy() { # port [host]
  (exec 3<>"/dev/tcp/${2:-127.0.0.1}/$1") 2>/dev/null
}
check_port() { # port what [host]
  local host=${3:-127.0.0.1}
  case "$1" in ''|*[!0-9]*) die "$2 must be a port number, got '$1'" ;; esac
  [ "$1" -ge 1 ] && [ "$1" -le 65535 ] || die "$2 must be in [1, 65535], got $1"
  ! port_busy "$1" "$host" || die "$2 $1 is in use on $host (pick another with --metrics-port / --prometheus-port)"
}
[ "$prometheus" = 0 ] || [ "$metrics" = 1 ] || die "--prometheus needs metrics (drop --no-metrics)"
case "$scrape_interval" in [1-9]*[smh]) ;; *) die "--scrape-interval must be a duration such as 1s or 15s, got '$scrape_interval'" ;; esac
if [ "$metrics" = 1 ]; then
  case "$metrics_port" in ''|*[!0-9]*) die "--metrics-port must be a port number, got '$metrics_port'" ;; esac
  awk -v a="$metrics_host" 'BEGIN{n=split(a,o,"."); if(n!=4)exit 1; for(i=1;i<=4;i++) if(o[i]!~/^[0-9]+$/||o[i]>255)exit 1}' ||
    die "--metrics-host must be an IPv4 address, got '$metrics_host'"
  # An address no interface here has would hang the port checks and fail the binds.
  case "$metrics_host" in
    127.*|0.0.0.0) ;;
    *) ! command -v ip > /dev/null || ip -o -4 addr show | awk -v a="$metrics_host" '{split($4, p, "/")} p[1] == a {f=1} END{exit !f}' ||
      die "--metrics-host $metrics_host is not an address of this host (ip -4 addr)" ;;
  esac
  # The ports of what this role starts: replay P, learner P+1, actor i P+2+i.
  metrics_ports=()
  [ "$with_replay" = 0 ] || metrics_ports+=("$metrics_port")
  [ "$with_learner" = 0 ] || metrics_ports+=($((metrics_port + 1)))
  for ((a = actor_id_base; a < actor_id_base + actors; a++)); do metrics_ports+=($((metrics_port + 2 + a))); done
  for p in "${metrics_ports[@]}"; do check_port "$p" "metrics port" "$metrics_host"; done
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
common=(--config "$config" --set "run.service_prefix=\"$prefix\"" ${actors_max_set[@]+"${actors_max_set[@]}"})
for s in "${sets[@]+"${sets[@]}"}"; do common+=(--set "$s"); done
# local.sh owns the metrics ports: its own --set come last and win over the config's.
metrics_sets=()
if [ "$metrics" = 1 ]; then
  metrics_sets=(--set "replay.metrics_address=\"$metrics_host:$metrics_port\""
    --set "learner.metrics_address=\"$metrics_host:$((metrics_port + 1))\""
    --set "actor.metrics_address=\"$metrics_host:$((metrics_port + 2))\"")
  run_name=$(basename "$run_dir")
  targets=()
  [ "$with_replay" = 0 ] ||
    targets+=("$(printf '{"targets": ["%s:%s"], "labels": {"role": "replay", "run": "%s"}}' "$metrics_host" "$metrics_port" "$run_name")")
  [ "$with_learner" = 0 ] ||
    targets+=("$(printf '{"targets": ["%s:%s"], "labels": {"role": "learner", "run": "%s"}}' "$metrics_host" "$((metrics_port + 1))" "$run_name")")
  for ((a = actor_id_base; a < actor_id_base + actors; a++)); do
    targets+=("$(printf '{"targets": ["%s:%s"], "labels": {"role": "actor", "actor": "%s", "run": "%s"}}' \
      "$metrics_host" "$((metrics_port + 2 + a))" "$a" "$run_name")")
  done
  {
    echo "["
    for ((i = 0; i < ${#targets[@]}; i++)); do
      printf '  %s%s\n' "${targets[$i]}" "$([ $((i + 1)) -lt ${#targets[@]} ] && echo ,)"
    done
    echo "]"
  } > "$run_dir/prometheus-targets.json.tmp"
  mv "$run_dir/prometheus-targets.json.tmp" "$run_dir/prometheus-targets.json"
  sed -e "s|^\( *- \)prometheus-targets\.json\$|\1$run_dir/prometheus-targets.json|" \
    -e "s|^\( *\)\(scrape_interval\|evaluation_interval\): .*|\1\2: $scrape_interval|" \
    "$root/deploy/prometheus.yml" > "$run_dir/prometheus.yml"
fi
common+=("${metrics_sets[@]+"${metrics_sets[@]}"}")

# EXPLORE_AUTH_TOKEN (the gRPC token, when set) reaches every child through the environment
# unchanged; local.sh never prints it.
[ -z "${EXPLORE_AUTH_TOKEN+x}" ] || export EXPLORE_AUTH_TOKEN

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
if [ "$prometheus" = 1 ]; then
  mkdir -p "$run_dir/prometheus"
  start prometheus
  wait_port prometheus "127.0.0.1:$prometheus_port"
fi
if [ "$with_replay" = 1 ]; then
  start replay
  wait_port replay "$replay_address"
fi
if [ "$with_learner" = 1 ]; then
  start learner
  wait_port learner "$learner_address"
fi
for ((a = actor_id_base; a < actor_id_base + actors; a++)); do start "actor-$a"; done
nap 0.5
for n in "${names[@]}"; do alive "${pid[$n]}" || failed_start "$n"; done

metrics_lines() {
  if [ "$metrics" = 0 ]; then echo "  metrics      off (--no-metrics)"; return; fi
  local m="http://$metrics_host" line=""
  [ "$with_replay" = 0 ] || line="replay $m:$metrics_port/metrics  "
  [ "$with_learner" = 0 ] || line+="learner $m:$((metrics_port + 1))/metrics"
  echo "  metrics      ${line%"${line##*[! ]}"}"
  [ "$actors" = 0 ] || echo "               actors $m:$((metrics_port + 2 + actor_id_base))/metrics .. $m:$((metrics_port + 1 + actor_id_base + actors))/metrics (actor i on port $((metrics_port + 2)) + i)"
  echo "  targets      $run_dir/prometheus-targets.json (file_sd; prometheus --config.file=$run_dir/prometheus.yml)"
  if [ "$prometheus" = 1 ]; then
    echo "  prometheus   http://127.0.0.1:$prometheus_port  (data $run_dir/prometheus, log $run_dir/logs/prometheus.log)"
  fi
}
supervision_line() {
  if [ "$restart" = 0 ]; then echo "  restarts     off (--no-restart)"; return; fi
  echo "  restarts     at most $max_restarts per process in ${restart_window_s} s; backoff ${backoff_first_s} s doubling to ${backoff_max_s} s (log $run_dir/restarts.log)"
}
grpc_line() {
  local line=""
  [ "$with_replay" = 0 ] || line="replay gRPC  $replay_address    "
  [ "$with_learner" = 0 ] || line+="learner gRPC $learner_address"
  echo "  ${line%"${line##*[! ]}"}"
}
log_names() {
  local l=()
  [ "$with_replay" = 0 ] || l+=(replay)
  [ "$with_learner" = 0 ] || l+=(learner)
  [ "$actors" = 0 ] || l+=(actor-N)
  if [ "${#l[@]}" = 1 ]; then echo "${l[0]}"; else (IFS=,; echo "{${l[*]}}"); fi
}
role_line() {
  case "$only" in
    host) echo "; --only host: replay and actors ${actor_id_base}..$((actor_id_base + actors - 1)), learner at $(setting run learner_address 127.0.0.1:50062)" ;;
    learner) echo "; --only learner" ;;
  esac
}
cat <<TXT
local.sh: running $actors actor(s) on $cores core(s); shared-memory prefix $prefix$(role_line)
  run dir      $run_dir
  logs         $run_dir/logs/$(log_names).log
  checkpoints  $run_dir/checkpoints
  episodes     $run_dir/episodes.csv
$(grpc_line)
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

# Supervise until the learner finishes (exit 0), a restart bound is reached, or a signal (--only
# host: until a signal or a restart bound).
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
      if [ "$with_learner" = 0 ] && [ "${#reported[@]}" -ge "${#names[@]}" ]; then
        echo "local.sh: every process exited (--no-restart); stopping" >&2
        finish 1
      fi
      continue
    fi
    on_exit "$n" "$status"
  done
  nap 0.5
done
