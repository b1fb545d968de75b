#!/usr/bin/env bash
# deploy/soak.sh: a long run under deploy/local.sh that watches every process's memory.
#
#   deploy/soak.sh [--duration S] [--every S] [local.sh arguments...]
#
# Starts deploy/local.sh with the other arguments (--config, --actors, --set, --run-dir, ...;
# default run dir runs/soak-<time>), learner.wall_time_max_s = S + 300 and learner.updates_max
# = 1e9 (given last, so the run outlives the soak; the config's other stop rules still apply: a
# run that ends early is reported and soak.sh exits 1). Every --every seconds (default 60) it samples each process's
# resident memory (VmRSS in /proc/<pid>/status, the pids from <run-dir>/pids, which local.sh
# keeps current across restarts) into <run-dir>/soak.csv (time_s,process,pid,rss_kib). After
# --duration seconds (default 3600) it stops local.sh with SIGINT (the ordered stop) and prints,
# per process, from the samples after the warm-up (the first 10 % of the run): the first, last
# and max RSS, and the least-squares line's growth over that span in % and MiB/hour.
#
# Verdict: "memory flat" when every process grew less than 5 % and less than 20 MiB/h after the
# warm-up, else "memory grew: <process>..." and exit 1. Ctrl-C stops local.sh the same way and
# prints the table of what was sampled. The output of local.sh goes to <run-dir>/local.sh.log.
set -euo pipefail

root=$(cd "$(dirname "$0")/.." && pwd)
duration_s=3600
every_s=60
warmup_pct=10
flat_pct_max=5
flat_mib_per_h_max=20
start_timeout_s=1800 # local.sh may build in release first
stop_timeout_s=120   # local.sh stops actors (10 s), the learner (30 s), replay, prometheus
run_dir=""
pass=()

die() { echo "soak.sh: $*" >&2; exit 2; }
while [ $# -gt 0 ]; do
  case "$1" in
    --duration) duration_s=${2:?--duration needs seconds}; shift 2 ;;
    --every) every_s=${2:?--every needs seconds}; shift 2 ;;
    --run-dir) run_dir=${2:?--run-dir needs a folder}; shift 2 ;;
    -h|--help) sed -n '2,18p' "$0"; exit 0 ;;
    *) pass+=("$1"); shift ;;
  esac
done
case "$duration_s" in ''|*[!0-9]*) die "--duration must be a whole number of seconds, got '$duration_s'" ;; esac
case "$every_s" in ''|*[!0-9]*) die "--every must be a whole number of seconds, got '$every_s'" ;; esac
[ "$duration_s" -ge 10 ] || die "--duration must be at least 10 s, got $duration_s"
[ "$every_s" -ge 1 ] || die "--every must be at least 1 s, got $every_s"
[ "$every_s" -le "$duration_s" ] || die "--every ($every_s s) must not exceed --duration ($duration_s s)"
for a in ${pass[@]+"${pass[@]}"}; do
  [ "$a" != --resume ] || die "--resume: a soak starts a run of its own (drop --resume)"
done

[ -n "$run_dir" ] || run_dir="$root/runs/soak-$(date +%Y%m%d-%H%M%S)"
mkdir -p "$run_dir"
run_dir=$(cd "$run_dir" && pwd)
csv="$run_dir/soak.csv"
out="$run_dir/local.sh.log"
echo "time_s,process,pid,rss_kib" > "$csv"

# local.sh traps SIGINT, but a background job of a script starts with SIGINT ignored: reset it.
# local.sh also dies with soak.sh (and its children with it).
launch=()
stop_signal=INT
if env --default-signal=INT true 2>/dev/null; then
  launch=(env --default-signal=INT)
else
  stop_signal=TERM # same ordered stop in local.sh
fi
if setpriv --pdeathsig TERM true 2>/dev/null; then launch+=(setpriv --pdeathsig TERM); fi
exec {nap_fd}<> <(:)
nap() { read -r -t "$1" -u "$nap_fd" _ || true; }
# Alive and not a zombie: inside a trap handler bash reaps no child until the handler ends.
alive() {
  local stat
  kill -0 "$1" 2>/dev/null && read -r stat 2>/dev/null < "/proc/$1/stat" || return 1
  stat=${stat##*) }
  [ "${stat%% *}" != Z ]
}

${launch[@]+"${launch[@]}"} bash "$root/deploy/local.sh" ${pass[@]+"${pass[@]}"} --run-dir "$run_dir" \
  --set "learner.wall_time_max_s=$((duration_s + 300))" --set learner.updates_max=1000000000 > "$out" 2>&1 {nap_fd}>&- &
local_pid=$!
echo "soak.sh: local.sh pid $local_pid, output $out; sampling every $every_s s for $duration_s s into $csv"

stopped=0
stop_local() {
  [ "$stopped" = 0 ] || return 0
  stopped=1
  local i
  if alive "$local_pid"; then
    kill -"$stop_signal" "$local_pid" 2>/dev/null || true
    for ((i = 0; i < stop_timeout_s * 10; i++)); do alive "$local_pid" || break; nap 0.1; done
    if alive "$local_pid"; then
      echo "soak.sh: local.sh did not stop in $stop_timeout_s s; killing it (its children get SIGTERM)" >&2
      kill -KILL "$local_pid" 2>/dev/null || true
    fi
  fi
  local_status=0
  wait "$local_pid" 2>/dev/null || local_status=$?
}

report() { # prints the table and the verdict; returns 1 when memory grew
  awk -F, -v warm=$((duration_s * warmup_pct / 100)) -v pct_max="$flat_pct_max" -v mib_max="$flat_mib_per_h_max" '
    NR == 1 || $1 < warm { next }
    {
      p = $2
      if (!(p in n)) { order[++np] = p; first[p] = $4; t0[p] = $1; max[p] = 0 }
      n[p]++; last[p] = $4; t1[p] = $1
      if ($4 > max[p]) max[p] = $4
      if (!((p, $3) in seen)) { seen[p, $3] = 1; pids[p]++ }
      sx[p] += $1; sy[p] += $4; sxx[p] += $1 * $1; sxy[p] += $1 * $4
    }
    END {
      printf "%-12s %5s %4s %12s %12s %12s %9s %9s\n", "process", "n", "pids", "first_MiB", "last_MiB", "max_MiB", "growth_%", "MiB/h"
      bad = ""
      for (i = 1; i <= np; i++) {
        p = order[i]
        d = n[p] * sxx[p] - sx[p] * sx[p]
        if (n[p] < 2 || d <= 0) {
          printf "%-12s %5d %4d %12.1f %12.1f %12.1f %9s %9s\n", p, n[p], pids[p], first[p] / 1024, last[p] / 1024, max[p] / 1024, "n/a", "n/a"
          continue
        }
        slope = (n[p] * sxy[p] - sx[p] * sy[p]) / d            # KiB per second
        icpt = (sy[p] - slope * sx[p]) / n[p]
        y0 = icpt + slope * t0[p]
        growth = y0 > 0 ? 100 * slope * (t1[p] - t0[p]) / y0 : 0
        mib_h = slope * 3600 / 1024
        printf "%-12s %5d %4d %12.1f %12.1f %12.1f %9.2f %9.2f\n", p, n[p], pids[p], first[p] / 1024, last[p] / 1024, max[p] / 1024, growth, mib_h
        if (growth >= pct_max || mib_h >= mib_max) bad = bad " " p
      }
      if (np == 0) { print "no samples after the warm-up"; exit 2 }
      if (bad == "") printf "memory flat (every process: growth < %s %% and < %s MiB/h after the warm-up)\n", pct_max, mib_max
      else { printf "memory grew:%s (threshold: growth < %s %% and < %s MiB/h after the warm-up)\n", bad, pct_max, mib_max; exit 1 }
    }' "$csv"
}

# shellcheck disable=SC2329 # called by the trap below
on_signal() {
  echo "soak.sh: interrupted; stopping local.sh"
  stop_local
  report || true
  exit 130
}
trap on_signal INT TERM
trap 'stop_local' EXIT

# Wait for the run to be up (local.sh prints its summary once every process started).
for ((i = 0; i < start_timeout_s * 2; i++)); do
  alive "$local_pid" || break
  grep -q '^local.sh: running' "$out" 2>/dev/null && [ -s "$run_dir/pids" ] && break
  nap 0.5
done
if ! alive "$local_pid" || ! [ -s "$run_dir/pids" ]; then
  stop_local
  echo "soak.sh: local.sh did not start the run (exit ${local_status:-?}); its output:" >&2
  tail -n 30 "$out" >&2
  exit 1
fi
grep -E '^(local.sh: running|  (run dir|pids) )' "$out" || true

sample() { # time_s
  local name p rss
  while read -r name p; do
    [ -n "$p" ] || continue
    rss=$(awk '/^VmRSS:/{print $2}' "/proc/$p/status" 2>/dev/null || true)
    [ -z "$rss" ] || echo "$1,$name,$p,$rss" >> "$csv"
  done < "$run_dir/pids"
}

start=$SECONDS
next=0
ended_early=0
while :; do
  elapsed=$((SECONDS - start))
  [ "$elapsed" -lt "$duration_s" ] || break
  if ! alive "$local_pid"; then ended_early=1; break; fi
  if [ "$elapsed" -ge "$next" ]; then
    [ -s "$run_dir/pids" ] && sample "$elapsed"
    next=$((next + every_s))
  fi
  nap 1
done
[ "$ended_early" = 1 ] || sample $((SECONDS - start))
stop_local
trap - EXIT
samples=$(($(wc -l < "$csv") - 1))
echo "soak.sh: $samples samples over $((SECONDS - start)) s in $csv; local.sh exit $local_status"
verdict=0
report || verdict=1
if [ "$ended_early" = 1 ]; then
  echo "soak.sh: local.sh ended after $elapsed s, before --duration $duration_s s (see $out)" >&2
  exit 1
fi
exit "$verdict"
