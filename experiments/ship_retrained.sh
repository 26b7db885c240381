#!/bin/bash
# The shipped h36m-10-25 and cmu-demo-10-25: three means at the compute-optimal size
# (docs/results/compute-optimal-size.md: the cpu preset, one member per job, MINUTES of one thread each,
# the recipe the ablations kept), then Student-t covariance heads fitted onto the means (the recipe of
# docs/results/covariance-heads.md: heads only, starting at the means' errors), recalibrated on
# validation, evaluated there (docs/results/h36m.md, docs/results/cmu.md) and shipped:
#   experiments/ship_retrained.sh h36m|cmu [members|heads|ship|all]      (default: all)
# members: trains members $MEMBERS (default "0 1 2") one after another with experiments/size_sweep.sh (RECIPE:
#   their train flags, default the dataset's recipe below; resumed where they stopped, restored on a new
#   machine from experiments/carried/ where an unfinished member's checkpoint is committed); two cores:
#   run MEMBERS=0 and MEMBERS=1 side by side, then MEMBERS=2. Human3.6M: runs/size-cpu-mK, the size
#   sweep's own runs (member 0 is its cpu curve); CMU:
#   runs/cmu-cpu-mK on runs/cmu-split (experiments/cmu_split.py; val = each action's highest-numbered
#   file, the demo clip among them).
# heads: assembles the means (runs/ship-D-paper) and fits member K's heads (runs/ship-D-student-mK) for K in
#   $MEMBERS; heads of different members can run side by side too.
# ship: assembles the heads (runs/ship-D-student), recalibrates (S = 0), evaluates (JSON under docs/results/),
#   and copies the weights into the package (experiments/ship_model.py). Every finished step is skipped on a rerun.
set -euo pipefail
detgn=${DETGN:-.venv/bin/detgn}
here=$(dirname "$0")
# shellcheck source=experiments/steps.sh
source "$here/steps.sh"
dataset=${1:?h36m or cmu}
stage=${2:-all}
read -r -a members <<< "${MEMBERS:-0 1 2}"

case $dataset in
  h36m)
    data=(--dataset h36m --root "${DETGN_DATA:-data}/h36m")
    train=()
    minutes=${MINUTES:-90}
    recipe=${RECIPE:---uncertainty paper --dropout 0}  # experiments/size_sweep.sh's: the ablations' recipe
    means_prefix=size
    heads_budget=(--epochs 3 --samples-per-epoch 4800)
    calib=(--subjects S11 --protocol mao256 --online-step 0.1)  # the step experiments/online_step.py chose
    name=h36m-10-25
    ;;
  cmu)
    [[ -d runs/cmu-split ]] || .venv/bin/python "$here/cmu_split.py" "${DETGN_DATA:-data}/cmu" runs/cmu-split
    data=(--dataset cmu --root runs/cmu-split)
    train=(--train-subjects train --val-subjects val --val-protocol all)
    minutes=${MINUTES:-60}
    # CMU's training split is small: dropout 0 alone overfits it, augmentation does not (docs/results/cmu.md)
    recipe=${RECIPE:---uncertainty paper --dropout 0 --augment mirror rotate}
    means_prefix=cmu
    heads_budget=(--epochs 6 --samples-per-epoch 4800)
    # every validation window of the actions but walking: the demo clip (walking_5) stays out of the fit
    calib=(--subjects val --protocol all --actions basketball basketball_signal directing_traffic jumping
      running soccer --online-step 0.3)
    name=cmu-demo-10-25
    ;;
  *) echo "ship_retrained.sh: unknown dataset '$dataset' (h36m or cmu)" >&2; exit 2 ;;
esac
# names of their own: a skipped step must never find another experiment's folder
means=runs/ship-$dataset-paper
heads=runs/ship-$dataset-student

if [[ $stage == members || $stage == all ]]; then
  for k in "${members[@]}"; do
    RECIPE=$recipe PREFIX=$means_prefix DATA="${data[*]} ${train[*]}" "$here/size_sweep.sh" cpu "$minutes" "$k"
  done
fi
if [[ $stage == heads || $stage == all ]]; then
  [[ -f $means/best.safetensors ]] ||
    "$detgn" assemble --runs "runs/$means_prefix-cpu-m0" "runs/$means_prefix-cpu-m1" "runs/$means_prefix-cpu-m2" \
      --out "$means"
  for k in "${members[@]}"; do
    train_step "$heads-m$k" "${data[@]}" "${train[@]}" --heads-from "$means" --member "$k" "${heads_budget[@]}"
  done
fi
if [[ $stage == ship || $stage == all ]]; then
  [[ -f $heads/best.safetensors ]] || "$detgn" assemble --runs "$heads-m0" "$heads-m1" "$heads-m2" --out "$heads"
  [[ -f $heads/calibration.json ]] || "$detgn" calibrate --model "$heads" "${data[@]}" "${calib[@]}"
  if [[ $dataset == h36m ]]; then
    SAMPLES=0 bash "$here/eval_h36m.sh" "$heads" 25 docs/results/h36m-10-25
  else
    out=docs/results/cmu-demo-10-25-tgn
    mkdir -p "$out"
    for baseline in zero-velocity constant-velocity; do
      "$detgn" eval --model "$baseline" "${data[@]}" --subjects val --protocol all --json "$out/$baseline-all.json" > /dev/null
    done
    "$detgn" eval --model "$heads" "${data[@]}" --subjects val --protocol all --uncertainty --json "$out/ensemble-all.json"
    "$detgn" eval --model "$heads" "${data[@]}" --subjects val --protocol srnn8 --json "$out/ensemble-srnn8.json"
  fi
  .venv/bin/python "$here/ship_model.py" "$heads" "$name"
fi
