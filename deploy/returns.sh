#!/usr/bin/env bash
# The discounted return of a policy or a classical explorer, term by term of the training
# reward: which part of the reward one controller earns more of than another. The reward does
# not move the robot, so each term's share comes from the same episodes evaluated with every
# other term set to 0 (`--set reward.<term>=0`); the shares add up to the whole return.
# Per episode, sum over steps of gamma^(step-1) x reward (steps.csv of `eval run --trace`),
# then the mean over the episodes.
#
#   deploy/returns.sh RUN_DIR|CONTROLLER [eval run args...]
#   deploy/returns.sh frontier-nearest --maps obstacles --episodes 100 --seed 2
#
# GAMMA (default 0.995, agent.gamma) sets the discount; CONFIG (default configs/default.toml)
# the run file a controller is evaluated with (a run directory brings its own).
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
what=${1:?usage: deploy/returns.sh RUN_DIR|CONTROLLER [eval run args...]}
shift
gamma=${GAMMA:-0.995}
eval_bin="$root/target/release/eval"
[[ -x "$eval_bin" ]] || (cd "$root" && cargo build --release -p eval)
if [[ -d "$what" ]]; then
  source_args=(--run "$what")
else
  source_args=(--controller "$what" --config "${CONFIG:-$root/configs/default.toml}")
fi
# Every weighted term of [reward] (sim/src/config.rs RewardConfig).
terms=(k_linear q_angular d_range f_explored collision_penalty explored_bonus step_cost clearance_penalty
  frontier_progress arc_penalty)
out=$(mktemp -d)
trap 'rm -rf "$out"' EXIT
# Mean over episodes of the discounted return in <dir>/steps.csv; also the mean metres.
discounted() {
  awk -F, -v g="$gamma" '
    NR == 1 { for (i = 1; i <= NF; i++) col[$i] = i; next }
    { key = $col["map"] "," $col["start"] "," $col["seed"]
      if (!(key in ret)) { n++; ret[key] = 0 }
      ret[key] += g ^ ($col["step"] - 1) * $col["reward"]; metres += $col["distance_m"] }
    END { if (n == 0) { print "returns.sh: no steps" > "/dev/stderr"; exit 1 }
          s = 0; for (k in ret) s += ret[k]; printf "%.3f %.2f %d\n", s / n, metres / n, n }' "$1/steps.csv"
}
run_eval() {
  local dir=$1
  shift
  if ! "$eval_bin" run "${source_args[@]}" --trace --quiet --out "$dir" "$@" >"$dir.log" 2>&1; then
    cat "$dir.log" >&2
    exit 1
  fi
}
run_eval "$out/all" "$@"
read -r whole metres episodes < <(discounted "$out/all")
printf '%s: discounted return %s (gamma %s), %s m per episode, %s episodes\n' "$what" "$whole" "$gamma" "$metres" "$episodes"
for term in "${terms[@]}"; do
  sets=()
  for other in "${terms[@]}"; do
    [[ $other == "$term" ]] || sets+=(--set "reward.$other=0")
  done
  run_eval "$out/$term" "$@" "${sets[@]}"
  read -r share _ _ < <(discounted "$out/$term")
  printf '  %-18s %9s\n' "$term" "$share"
done
