#!/usr/bin/env bash
# Evaluates every validation round's policy of a training run (learner.validate_rounds_kept > 0
# keeps them in <run-dir>/rounds/) on the README's evaluation set, one line per round next to
# the round's validation numbers: how much the policy moves between rounds, and what another
# selection rule would have picked. Extra arguments go to `eval run` (e.g. --set ...).
#
#   deploy/rounds.sh RUN_DIR [eval run args...]      (about 6 s per round on 2 cores)
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
run=${1:?usage: deploy/rounds.sh RUN_DIR [eval run args...]}
shift
source "$root/deploy/eval_set.sh"
eval_bin="$root/target/release/eval"
[[ -x "$eval_bin" ]] || (cd "$root" && cargo build --release -p eval)
[[ -d "$run/rounds" ]] || { echo "rounds.sh: no $run/rounds (train with --set learner.validate_rounds_kept=N)" >&2; exit 1; }
printf '%-9s %-22s | %-24s | %-24s | %-24s\n' updates "validation: cov, m" "simple: cov, m, %/m" \
  "obstacles: cov, m, %/m" "heldout: cov, m, %/m"
errors=$(mktemp)
trap 'rm -f "$errors"' EXIT
# Zero-padded update counts: the glob's order is the rounds' order.
for checkpoint in "$run"/rounds/ckpt-*.bin; do
  updates=$((10#$(basename "$checkpoint" .bin | sed 's/^ckpt-//')))
  validation=$(awk -F, -v u="$updates" '$1 == u { printf "%.4f, %.1f", $3, $6 }' "$run/validation.csv")
  if ! table=$("$eval_bin" run --run "$run" --checkpoint "$checkpoint" "${eval_set[@]}" --quiet "$@" 2>"$errors"); then
    cat "$errors" >&2
    exit 1
  fi
  groups=$(awk '$1 == "ddpg" { printf "| %-24s ", $4 ", " $8 ", " $13 }' <<<"$table")
  printf '%-9s %-22s %s\n' "$updates" "$validation" "$groups"
done
