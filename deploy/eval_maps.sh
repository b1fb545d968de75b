#!/usr/bin/env bash
# Evaluates a trained run on maps unlike its training rooms, without retraining: held-out
# procedural rooms at 0.05 m and 0.03 m cells (once with the sim itself at that cell size, once
# as ROS map files at that cell size resampled at load onto the run's 0.1 m grid), and larger
# floors of 30 x 15 m and 30 x 50 m with episode.max_steps scaled by the floor area against the
# default rooms (12-22 x 10-16 m, 221 m^2 on average, 300 steps). Each setting runs the run's
# policy (--controller ddpg) and frontier-gain on the same episodes, under the run's
# learner-config.toml, and the script prints one markdown table (rows: setting x controller),
# then the share of the policy's steps whose path-length feature (observation.distance_scale_m)
# is saturated at 1.
#
#   deploy/eval_maps.sh [run-dir] [out-dir]   (defaults runs/latest, results/eval-maps; a few
#                                               minutes on 2 cores)
#
# Environment: HELDOUT (rooms per setting, default 50), BIG_HELDOUT (30 x 50 m floors, default
# HELDOUT), SEED (evaluation seed, default 1), NO_BUILD=1 (use target/release/{eval,sim} as built).
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
run=${1:-$root/runs/latest}
out=${2:-$root/results/eval-maps}
[[ -f $run/learner-config.toml ]] || { echo "eval_maps.sh: $run has no learner-config.toml" >&2; exit 1; }
run=$(cd "$run" && pwd)
mkdir -p "$out"
out=$(cd "$out" && pwd)
cd "$root"
[[ ${NO_BUILD:-0} == 1 ]] || cargo build --release -p eval -p sim --bin eval --bin sim
eval_bin="$root/target/release/eval"
sim_bin="$root/target/release/sim"
heldout=${HELDOUT:-50}
big_heldout=${BIG_HELDOUT:-$heldout}
seed=${SEED:-1}
config="$run/learner-config.toml"

# The held-out rooms of `eval run --maps heldout` as ROS map files at 0.05 m and 0.03 m.
for r in 0.05 0.03; do
  rm -rf "$out/maps/rooms-$r"
  "$sim_bin" export-maps --config "$config" --heldout "$heldout" --seed "$seed" --resolution "$r" \
    --dir "$out/maps/rooms-$r" > /dev/null
done

steps_for() { # width_m height_m: 300 steps per 221 m^2 (the default rooms' mean area)
  awk -v w="$1" -v h="$2" 'BEGIN { printf "%d\n", 300 * w * h / (17 * 13) + 0.5 }'
}
big() { # width_m height_m
  echo --set "world.procedural.width_min_m=$1" --set "world.procedural.width_max_m=$1" \
    --set "world.procedural.height_min_m=$2" --set "world.procedural.height_max_m=$2" \
    --set "episode.max_steps=$(steps_for "$1" "$2")"
}

# name|label|eval arguments (word-split)
settings=(
  "rooms-0.1|held-out rooms, 0.1 m cells (as trained)|--maps heldout --heldout $heldout"
  "sim-0.05|held-out rooms, sim at 0.05 m cells|--maps heldout --heldout $heldout --set world.resolution_m=0.05"
  "sim-0.03|held-out rooms, sim at 0.03 m cells|--maps heldout --heldout $heldout --set world.resolution_m=0.03"
  "file-0.05|held-out rooms as 0.05 m map files, resampled to 0.1 m|--maps $out/maps/rooms-0.05 --episodes 1"
  "file-0.03|held-out rooms as 0.03 m map files, resampled to 0.1 m|--maps $out/maps/rooms-0.03 --episodes 1"
  "floor-30x15|30 x 15 m floors, $(steps_for 30 15) steps|--maps heldout --heldout $heldout $(big 30 15)"
  "floor-30x50|30 x 50 m floors, $(steps_for 30 50) steps|--maps heldout --heldout $big_heldout $(big 30 50)"
)
rows=()
for s in "${settings[@]}"; do
  IFS='|' read -r name label args <<< "$s"
  # shellcheck disable=SC2086
  "$eval_bin" run --run "$run" --controller ddpg $args --seed "$seed" --quiet --trace --out "$out/$name-ddpg" \
    > "$out/$name-ddpg.txt" 2> "$out/$name-ddpg.log"
  # shellcheck disable=SC2086
  "$eval_bin" run --config "$config" --controller frontier-gain $args --seed "$seed" --quiet \
    --out "$out/$name-frontier-gain" > "$out/$name-frontier-gain.txt" 2> "$out/$name-frontier-gain.log"
  rows+=("$label|DDPG ($(basename "$run"))=$out/$name-ddpg" "$label|frontier, gain per metre=$out/$name-frontier-gain")
done
"$eval_bin" report --long "setting,controller" "${rows[@]}" | tee "$out/table.md"

echo
echo "| setting | DDPG steps with the path-length feature at 1 |"
echo "|---|---|"
for s in "${settings[@]}"; do
  IFS='|' read -r name label _ <<< "$s"
  awk -F, -v label="$label" 'NR == 1 { for (i = 1; i <= NF; i++) if ($i == "frontier_distance") c = i; next }
    { n++; if ($c >= 0.9999) k++ } END { printf "| %s | %.1f %% |\n", label, 100 * k / n }' "$out/$name-ddpg/steps.csv"
done | tee "$out/saturation.md"
