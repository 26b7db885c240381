#!/bin/bash
# The shipped handover-giver-receiver-10-25 (a giver's forecast, the receiver as context), retrained:
#   experiments/ship_handover.sh [members|heads|ship|all]      (default: all)
# members: three cpu-preset members of the means (paper mode, dropout 0: the recipe that won the equal-budget
#   comparison against dropout 0 + rotate, docs/results/handover-recipe/), early stop after 8 epochs without
#   a validation gain, at most 30 min of one thread each; two can run side by side (MEMBERS="1 2").
# heads: Student-t heads fitted onto the frozen means per member, twice: on the train part (the means' own,
#   in-sample errors) and on the val part (errors the means did not train on).
# ship: assembles both, calibrates each on val (online step 0.2; the margin chosen on val among MARGINS by
#   experiments/online_step.py: the part's recordings are 2-3 s, so the update aims a little above p to cover
#   each of them), evaluates both on the test part with the baselines (JSON under docs/results/handover-10-25/),
#   and ships the val-fitted heads.
# Every finished step is skipped on a rerun.
set -euo pipefail
detgn=${DETGN:-.venv/bin/detgn}
here=$(dirname "$0")
# shellcheck source=experiments/steps.sh
source "$here/steps.sh"
stage=${1:-all}
read -r -a members <<< "${MEMBERS:-0 1 2}"
data=(--dataset handover --root "${DETGN_DATA:-data}/handover" --target giver --context receiver)
out=docs/results/handover-10-25

if [[ $stage == members || $stage == all ]]; then
  for k in "${members[@]}"; do
    train_step "runs/ho-cpu-A-m$k" "${data[@]}" --preset cpu --member "$k" --uncertainty paper --dropout 0 \
      --epochs 1000 --patience 8 --samples-per-epoch 19200 --max-minutes 30 --val-stride 10
  done
fi
if [[ $stage == heads || $stage == all ]]; then
  [[ -f runs/ho-means/best.safetensors ]] ||
    "$detgn" assemble --runs runs/ho-cpu-A-m0 runs/ho-cpu-A-m1 runs/ho-cpu-A-m2 --out runs/ho-means
  for fit in train val; do
    for k in "${members[@]}"; do
      train_step "runs/ho-heads-$fit-m$k" "${data[@]}" --heads-from runs/ho-means --member "$k" \
        --train-subjects "$fit" --epochs 6 --samples-per-epoch 4800 --val-stride 10
    done
  done
fi
if [[ $stage == ship || $stage == all ]]; then
  mkdir -p "$out"
  for fit in train val; do
    run=runs/ho-heads-$fit
    [[ -f $run/best.safetensors ]] ||
      "$detgn" assemble --runs "$run-m0" "$run-m1" "$run-m2" --out "$run"
    if [[ ! -f $run/calibration.json ]]; then
      read -r -a margins <<< "${MARGINS:-0 0.002 0.004 0.006 0.008}"
      .venv/bin/python "$here/online_step.py" "$run" "$run/online-steps-val.json" "${data[@]:0:4}" --subjects val \
        --steps 0.2 --margins "${margins[@]}"
      margin=$(.venv/bin/python -c 'import json, sys; print(json.load(open(sys.argv[1]))["chosen_margin"])' \
        "$run/online-steps-val.json")
      "$detgn" calibrate --model "$run" "${data[@]:0:4}" --subjects val --protocol all --online-step 0.2 \
        --online-margin "$margin"
    fi
    for part in val test; do
      "$detgn" eval --model "$run" "${data[@]}" --subjects "$part" --protocol all --uncertainty \
        $([[ $part == test ]] && echo --online --volume) --json "$out/heads-$fit-$part.json" > /dev/null
    done
  done
  for baseline in zero-velocity constant-velocity; do
    "$detgn" eval --model "$baseline" "${data[@]}" --subjects test --protocol all --json "$out/$baseline-test.json" > /dev/null
  done
  .venv/bin/python "$here/ship_model.py" runs/ho-heads-val handover-giver-receiver-10-25
fi
