#!/usr/bin/env bash
# deploy/faults.sh: the fault drill, as a user would run it. Starts deploy/local.sh (the default
# config unless --config is passed; any local.sh argument passes through), lets it train for
# --warmup seconds, then kills with SIGKILL, one at a time: the replay, the learner, actor 0.
# After each kill it prints how long until the process was back and until training went on (the
# new replay: the learner sampled 10 batches from it; the new learner: it published weights newer
# than those it resumed with; the new actor: it stepped and the learner published newer weights),
# with what the restart restored (replay's snapshot rows, the learner's resumed update and its
# newest checkpoint). Last, it kills local.sh itself with
# SIGKILL and checks that no process of the run and no new shared-memory file is left.
# Exits 1 if a step did not recover within --within seconds.
#
#   deploy/faults.sh [--warmup S (90)] [--within S (30)] [--run-dir DIR] [local.sh arguments...]
#
# Needs built release binaries (it passes --no-build) and free ports: it takes the metrics block
# 9700.. and gRPC 50171/50172 unless told otherwise with --metrics-port / --set run.*_address.
set -euo pipefail

root=$(cd "$(dirname "$0")/.." && pwd)
warmup_s=90
within_s=30
run_dir=""
metrics_port=9700
pass=()
die() { echo "faults.sh: $*" >&2; exit 2; }
while [ $# -gt 0 ]; do
  case "$1" in
    --warmup) warmup_s=${2:?--warmup needs seconds}; shift 2 ;;
    --within) within_s=${2:?--within needs seconds}; shift 2 ;;
    --run-dir) run_dir=${2:?--run-dir needs a folder}; shift 2 ;;
    --metrics-port) metrics_port=${2:?--metrics-port needs a port}; shift 2 ;;
    -h|--help) sed -n '2,14p' "$0"; exit 0 ;;
    *) pass+=("$1"); shift ;;
  esac
done
for v in "$warmup_s" "$within_s" "$metrics_port"; do
  case "$v" in ''|*[!0-9]*) die "--warmup, --within and --metrics-port take whole numbers, got '$v'" ;; esac
done
run_dir=${run_dir:-$root/runs/faults-$(date +%Y%m%d-%H%M%S)}
mkdir -p "$run_dir"

shm_count() { find /dev/shm -maxdepth 1 -name 'iox2_*' ! -name '*.global_mgmt' 2>/dev/null | wc -l; }
metric() { # port name: the first sample's value, empty if none
  local port=$1 name=$2 line
  exec 3<>"/dev/tcp/127.0.0.1/$port" 2>/dev/null || return 0
  printf 'GET /metrics HTTP/1.0\r\nHost: 127.0.0.1\r\n\r\n' >&3
  while IFS= read -r -t 5 line <&3; do
    case "$line" in "$name "*|"$name{"*) echo "${line##* }"; break ;; esac
  done
  exec 3>&-
}
version() { local v; v=$(metric $((metrics_port + 1)) explore_learner_weight_version); echo "${v%.*}"; }
pid_of() { awk -v n="$1" '$1 == n {print $2}' "$run_dir/pids" 2>/dev/null; }
now() { date +%s.%N; }
since() { awk -v a="$1" -v b="$(now)" 'BEGIN{printf "%.1f", b - a}'; }

shm_before=$(shm_count)
env --default-signal=INT "$root/deploy/local.sh" --no-build --run-dir "$run_dir" --metrics-port "$metrics_port" \
  --set 'run.replay_addresses=["127.0.0.1:50171"]' --set 'run.learner_address="127.0.0.1:50172"' \
  ${pass[@]+"${pass[@]}"} > "$run_dir/local.sh.log" 2>&1 &
local_pid=$!
trap 'kill -INT "$local_pid" 2>/dev/null || true' EXIT
echo "faults.sh: local.sh pid $local_pid, run dir $run_dir; training $warmup_s s first"
for ((i = 0; i < warmup_s; i++)); do
  kill -0 "$local_pid" 2>/dev/null || { tail -n 20 "$run_dir/local.sh.log" >&2; die "local.sh ended early"; }
  sleep 1
done
failed=0

for victim in replay learner actor-0; do
  old=$(pid_of "$victim")
  [ -n "$old" ] || die "no $victim in $run_dir/pids"
  before=$(version)
  checkpoint=$(find "$run_dir/checkpoints" -name 'ckpt-*.bin' 2>/dev/null | sed 's/.*ckpt-0*\([0-9]*\)\.bin/\1/' | sort -n | tail -n 1)
  t0=$(now)
  kill -KILL "$old"
  back="" again="" v="" start=""
  for ((i = 0; i < within_s * 10; i++)); do
    new=$(pid_of "$victim")
    if [ -z "$back" ] && [ -n "$new" ] && [ "$new" != "$old" ] && kill -0 "$new" 2>/dev/null; then back=$(since "$t0"); fi
    if [ -n "$back" ]; then
      v=$(version)
      case "$victim" in
        replay) progress=$(metric "$metrics_port" explore_replay_batches_total); progress=${progress%.*}; step=10 ;;
        actor-*) steps=$(metric $((metrics_port + 2)) explore_actor_env_steps_total); progress=""
                 [ "${steps%.*}" -gt 0 ] 2>/dev/null && progress=$v; step=1 ;;
        *) progress=$v; step=1 ;;
      esac
      if [ -n "$progress" ]; then
        [ -n "$start" ] || start=$progress
        if [ "$progress" -ge $((start + step)) ]; then again=$(since "$t0"); break; fi
      fi
    fi
    sleep 0.1
  done
  case "$victim" in
    replay) what=restored$(grep 'replay restored from snapshot' "$run_dir/logs/replay.log" | tail -n 1 | grep -o ' rows=[0-9]*\| seconds="[0-9.]*"' | tr -d '\n"' || true) ;;
    learner) what="resumed at update $(grep ' resuming' "$run_dir/logs/learner.log" | tail -n 1 | grep -o ' updates=[0-9]*' | cut -d= -f2 || true) (newest checkpoint ${checkpoint:-none})" ;;
    actor-*) what=$(grep -q 'warm-up is over' "$run_dir/logs/actor-0.log" && echo "no random warm-up after the restart" || echo "random warm-up redone") ;;
    *) what="" ;;
  esac
  if [ -n "$again" ]; then
    echo "faults.sh: $victim killed: back after ${back} s, training again after ${again} s (weights v$v); $what"
  else
    echo "faults.sh: $victim killed: NOT training again within $within_s s (back: ${back:-no}); $what"
    failed=1
  fi
done

pids=$(awk '{print $2}' "$run_dir/pids")
t0=$(now)
kill -KILL "$local_pid"
wait "$local_pid" 2>/dev/null || true
trap - EXIT
left=""
for ((i = 0; i < 150; i++)); do
  left=""
  for p in $pids; do kill -0 "$p" 2>/dev/null && left="$left $p"; done
  [ -z "$left" ] && break
  sleep 0.1
done
shm_after=$(shm_count)
if [ -z "$left" ] && [ "$shm_after" -le "$shm_before" ]; then
  echo "faults.sh: local.sh killed: every process gone after $(since "$t0") s, no shared memory left"
else
  echo "faults.sh: local.sh killed: still running:${left:- none}; shared-memory files $shm_before -> $shm_after"
  failed=1
fi
exit "$failed"
