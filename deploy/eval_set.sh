# The README's evaluation set, shared by deploy/results.sh and deploy/rounds.sh (sourced): the
# simple and obstacles rooms from the paper's start plus 30 seeded random starts each, and 50
# held-out procedural rooms, evaluation seed 1.
eval_set=(--maps simple,obstacles,heldout --heldout 50 --episodes 30 --seed 1)
