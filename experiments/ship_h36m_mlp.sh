#!/bin/bash
# The shipped h36m-10-25: mlp-backbone means, Student-t heads fitted on held-out time blocks, calibrated on
# other held-out blocks of the five training subjects, checked on S11 (which fitted neither):
#   experiments/ship_h36m_mlp.sh [members|heads|calibrate|eval|ship|all]      (default: all)
# members: members $MEMBERS (default "0 1 2"; two cores: MEMBERS=0 and MEMBERS=1 side by side, then 2), each
#   an independent job on the train blocks of S1 S6 S7 S8 S9 (detgn.data.windows.TimeBlocks; S11 picks the
#   epoch), EPOCHS (default 36) epochs of 19,200 windows, resumed where it stopped.
# heads: assembles the means and fits member K's Student-t heads on the heads blocks (errors the means never
#   trained on), every other weight frozen.
# calibrate: assembles the heads and fits the conformal factors on the calibration blocks of all five training
#   subjects (protocol all), with the online step chosen on S11.
# eval: S11 (srnn8, mao256 with uncertainty and the online replay, all) into docs/results/h36m-10-25.
# ship: copies the weights into the package (experiments/ship_model.py). Finished steps are skipped.
set -euo pipefail
detgn=${DETGN:-.venv/bin/detgn}
here=$(dirname "$0")
# shellcheck source=experiments/steps.sh
source "$here/steps.sh"
stage=${1:-all}
read -r -a members <<< "${MEMBERS:-0 1 2}"
data=(--dataset h36m --root "${DETGN_DATA:-./data}/h36m")
training=(--train-subjects S1 S6 S7 S8 S9 --val-subjects S11)
means=runs/ship-h36m-mlp-means
heads=runs/ship-h36m-mlp-heads
if [[ $stage == members || $stage == all ]]; then
  for k in "${members[@]}"; do
    train_step "$means-m$k" "${data[@]}" "${training[@]}" --preset mlp --member "$k" --blocks train \
      --uncertainty paper --dropout 0 --epochs "${EPOCHS:-36}" --patience 10 --samples-per-epoch 19200
  done
fi
if [[ $stage == heads || $stage == all ]]; then
  [[ -f $means/best.safetensors ]] || "$detgn" assemble --runs "$means-m0" "$means-m1" "$means-m2" --out "$means"
  for k in "${members[@]}"; do
    train_step "$heads-m$k" "${data[@]}" "${training[@]}" --heads-from "$means" --member "$k" --blocks heads \
      --epochs 40 --patience 5 --samples-per-epoch 4800
  done
fi
if [[ $stage == calibrate || $stage == all ]]; then
  [[ -f $heads/best.safetensors ]] || "$detgn" assemble --runs "$heads-m0" "$heads-m1" "$heads-m2" --out "$heads"
  if [[ ! -f $heads/calibration.json ]]; then
    .venv/bin/python "$here/online_step.py" "$heads" "$heads/online-steps-S11.json" "${data[@]}" --subjects S11 \
      --steps 0.05 0.1 0.2
    "$detgn" calibrate --model "$heads" "${data[@]}" --subjects S1 S6 S7 S8 S9 --protocol all \
      --blocks calibration --online-step "${ONLINE_STEP:-0.1}"
  fi
fi
if [[ $stage == eval || $stage == all ]]; then
  out=docs/results/h36m-10-25
  SAMPLES=0 bash "$here/eval_h36m.sh" "$heads" 25 "$out"
  "$detgn" eval --model "$heads" "${data[@]}" --subjects S11 --protocol mao256 --uncertainty --online --volume \
    --json "$out/ensemble-mao256-online.json"
fi
if [[ $stage == ship || $stage == all ]]; then
  .venv/bin/python "$here/ship_model.py" "$heads" h36m-10-25
fi
