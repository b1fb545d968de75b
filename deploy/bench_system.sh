#!/usr/bin/env bash
# Whole-system training throughput: env steps/s and learner updates/s with 1 and 2 actor
# processes, and with 1 throttled (`actor.tick_sleep_ms` 1, the `_throttled` lines), measured in
# one run each on this machine (the default config, stop rules off; the rates are totals over
# the whole run, start-up included; with the insert gate env steps = updates x 100 / 16 wherever
# the learner is the limit). Prints `BENCH <name> <value>` lines.
#
#   deploy/bench_system.sh [seconds per run, default 30]
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
seconds=${1:-30}
(cd "$root" && cargo build --release -p replay -p learner -p actor >/dev/null 2>&1)
# actors:name:extra --set
for spec in "1:actors1:" "2:actors2:" "1:actors1_throttled:actor.tick_sleep_ms=1"; do
  IFS=: read -r actors name extra <<< "$spec"
  sets=()
  [[ -n "$extra" ]] && sets=(--set "$extra")
  dir=$(mktemp -d)
  port_base=$((52000 + RANDOM % 5000))
  LOCAL_SH_BIN_DIR="$root/target/release" "$root/deploy/local.sh" --run-dir "$dir" --actors "$actors" \
    --set "run.replay_addresses=[\"127.0.0.1:$port_base\"]" --set "run.learner_address=\"127.0.0.1:$((port_base + 1))\"" \
    --set learner.episode_budget=100000000 --set learner.stop_mean_return=1e12 --set learner.updates_max=100000000 \
    --set learner.checkpoint_every_updates=1000000 "${sets[@]}" \
    > "$dir/local.log" 2>&1 &
  pid=$!
  sleep "$seconds"
  kill -TERM "$pid" 2>/dev/null || true
  wait "$pid" || true
  inserts=$(grep -o '"inserts_total": *[0-9]*' "$dir/replay-summary.json" | grep -o '[0-9]*$')
  updates=$(grep -o '"updates": *[0-9]*' "$dir/learner-summary.json" | grep -o '[0-9]*$')
  echo "BENCH system_env_steps_per_s_$name $(awk -v n="$inserts" -v s="$seconds" 'BEGIN{printf "%.0f", n/s}')"
  echo "BENCH system_updates_per_s_$name $(awk -v n="$updates" -v s="$seconds" 'BEGIN{printf "%.0f", n/s}')"
  rm -rf "$dir"
done
