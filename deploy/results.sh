#!/usr/bin/env bash
# Reproduces the README's results table: trains the paper preset (configs/paper.toml) and the
# default (configs/default.toml) with deploy/local.sh, timing each run from launch to exit,
# evaluates both, the classical explorers (frontier nearest/largest/gain, GWO, random walk) and the
# path follower on the default config's frontier features alone (nothing learned) on the
# simple room, the obstacles room (the paper's start plus 30 random starts each) and 50
# held-out procedural rooms, evaluation seed 1, and prints the markdown table.
#
#   deploy/results.sh [output folder, default results/]    (about 20 minutes on 2 cores)
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
out=${1:-$root/results}
mkdir -p "$out"
out=$(cd "$out" && pwd)
cd "$root"
cargo build --release -p replay -p learner -p actor -p eval
eval_bin="$root/target/release/eval"
source "$root/deploy/eval_set.sh"
common=("${eval_set[@]}" --quiet)

train() { # name config
  local name=$1 config=$2 start end
  rm -rf "$out/$name-run"
  start=$(date +%s.%N)
  "$root/deploy/local.sh" --no-build --no-metrics --config "$config" --run-dir "$out/$name-run" > "$out/$name-train.log" 2>&1
  end=$(date +%s.%N)
  "$eval_bin" run --run "$out/$name-run" "${common[@]}" --out "$out/$name" | tee "$out/$name.txt"
  awk -v a="$start" -v b="$end" 'BEGIN { printf "%.0f\n", b - a }' > "$out/$name/training_s"
  "$eval_bin" curve --episodes "$out/$name-run/episodes.csv" --out "$out/$name/training-curve.png"
}

train paper "$root/configs/paper.toml"
train default "$root/configs/default.toml"
for c in frontier-nearest frontier-largest frontier-gain gwo random follower; do
  "$eval_bin" run --controller "$c" "${common[@]}" --out "$out/$c" | tee "$out/$c.txt"
done
"$eval_bin" report "DDPG, paper preset (configs/paper.toml)=$out/paper" "DDPG, default=$out/default" \
  "frontier, nearest=$out/frontier-nearest" "frontier, largest=$out/frontier-largest" \
  "frontier, gain per metre=$out/frontier-gain" "GWO=$out/gwo" \
  "random walk=$out/random" "path follower on the frontier features=$out/follower" | tee "$out/table.md"
