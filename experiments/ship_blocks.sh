#!/bin/bash
# The shipped h36m-10-25 and cmu-demo-10-25: means of one preset (PRESET: mlp, the default, or cpu, the
# TGN), Student-t heads fitted on held-out time blocks, calibrated on other held-out blocks of the training data, checked on validation data that fitted
# neither (Human3.6M: S11; CMU: the val part of experiments/cmu_split.py, the demo clip among it):
#   [PRESET=cpu] [WIDTH=192] [FRAMES=50] [LAYOUT=1in20] experiments/ship_blocks.sh h36m|cmu [members|heads|calibrate|eval|ship|all]      (default: all)
# members: members $MEMBERS (default "0 1 2"; two cores: MEMBERS=0 and MEMBERS=1 side by side, then 2), each
#   an independent job on the train blocks of the training data (detgn.data.blocks.TimeBlocks; validation
#   picks the epoch), EPOCHS (default 36) epochs of 19,200 windows, resumed where it stopped; SCHEDULE=cosine
#   takes the learning rate to zero over the EPOCHS instead of x 0.96 per epoch. LAYOUT: the time blocks'
#   --block-layout (default 1in10), passed to every stage.
# heads: assembles the means and fits member K's Student-t heads on the heads blocks (errors the means never
#   trained on), every other weight frozen.
# calibrate: assembles the heads and fits the conformal factors on the calibration blocks of the training
#   data (protocol all), with the online step chosen on validation (experiments/online_step.py: the step
#   that meets the streaming criteria there with the highest per-recording coverage; ONLINE_STEP overrides).
# eval: validation into docs/results/NAME or $OUT (offline, uncertainty, the online replay).
# ship: copies the weights into the package (experiments/ship_model.py). Finished steps are skipped.
set -euo pipefail
detgn=${DETGN:-.venv/bin/detgn}
here=$(dirname "$0")
# shellcheck source=experiments/steps.sh
source "$here/steps.sh"
dataset=${1:?h36m or cmu}
stage=${2:-all}
read -r -a members <<< "${MEMBERS:-0 1 2}"
preset=${PRESET:-mlp}
arch=(--preset "$preset")
[[ -n ${WIDTH:-} ]] && arch+=(--width "$WIDTH")
# FRAMES: observed frames other than the paper's 10 (a second model, h36m-FRAMES-25)
frames=()
[[ -n ${FRAMES:-} ]] && frames=(--input-frames "$FRAMES")
arch+=("${frames[@]}")
schedule=(--patience 10)
# a cosine schedule ends the run itself: no early stop before its last, smallest steps
[[ -n ${SCHEDULE:-} ]] && schedule=(--schedule "$SCHEDULE" --patience 1000)
arch+=("${schedule[@]}")
layout=(--block-layout "${LAYOUT:-1in10}")
# the run folders name what differs from the shipped recipe
tag=$preset${WIDTH:+-w$WIDTH}${FRAMES:+-n$FRAMES}${SCHEDULE:+-$SCHEDULE${EPOCHS:-36}}${LAYOUT:+-$LAYOUT}
case $dataset in
  h36m)
    data=(--dataset h36m --root "${DETGN_DATA:-./data}/h36m")
    fit=(--subjects S1 S6 S7 S8 S9)
    training=(--train-subjects S1 S6 S7 S8 S9 --val-subjects S11)
    val=(--subjects S11)
    recipe=()
    steps=(0.05 0.1 0.2)
    name=h36m-${FRAMES:-10}-25
    ;;
  cmu)
    [[ -d runs/cmu-split ]] || .venv/bin/python "$here/cmu_split.py" "${DETGN_DATA:-./data}/cmu" runs/cmu-split
    data=(--dataset cmu --root runs/cmu-split)
    fit=(--subjects train)
    training=(--train-subjects train --val-subjects val --val-protocol all)
    val=(--subjects val)
    # CMU's training split is small: augmentation keeps it from overfitting; val averages over actions,
    # one of which holds half the training frames: draw every action equally often (docs/results/cmu.md)
    recipe=(--augment mirror rotate --balance actions)
    steps=(0.1 0.2 0.3)
    name=cmu-demo-10-25
    ;;
  *) echo "ship_blocks.sh: unknown dataset '$dataset' (h36m or cmu)" >&2; exit 2 ;;
esac
means=runs/ship-$dataset-$tag-means
heads=runs/ship-$dataset-$tag-heads
if [[ $stage == members || $stage == all ]]; then
  for k in "${members[@]}"; do
    train_step "$means-m$k" "${data[@]}" "${training[@]}" "${arch[@]}" --member "$k" --blocks train \
      "${layout[@]}" --uncertainty paper --dropout 0 "${recipe[@]}" --epochs "${EPOCHS:-36}" \
      --samples-per-epoch 19200
  done
fi
if [[ $stage == heads || $stage == all ]]; then
  [[ -f $means/best.safetensors ]] || "$detgn" assemble --runs "$means-m0" "$means-m1" "$means-m2" --out "$means"
  for k in "${members[@]}"; do
    train_step "$heads-m$k" "${data[@]}" "${training[@]}" --heads-from "$means" "${frames[@]}" --member "$k" --blocks heads \
      "${layout[@]}" --epochs 40 --patience 5 --samples-per-epoch 4800
  done
fi
if [[ $stage == calibrate || $stage == all ]]; then
  [[ -f $heads/best.safetensors ]] || "$detgn" assemble --runs "$heads-m0" "$heads-m1" "$heads-m2" --out "$heads"
  if [[ ! -f $heads/calibration.json ]]; then
    "$detgn" calibrate --model "$heads" "${data[@]}" "${fit[@]}" --protocol all --blocks calibration "${layout[@]}"
    .venv/bin/python "$here/online_step.py" "$heads" "$heads/online-steps-val.json" "${data[@]}" "${val[@]}" \
      --steps "${steps[@]}"
    step=${ONLINE_STEP:-$(.venv/bin/python -c 'import json, sys; print(json.load(open(sys.argv[1]))["chosen"])' \
      "$heads/online-steps-val.json")}
    "$detgn" calibrate --model "$heads" "${data[@]}" "${fit[@]}" --protocol all --blocks calibration "${layout[@]}" \
      --online-step "$step"
  fi
fi
if [[ $stage == eval || $stage == all ]]; then
  out=${OUT:-docs/results/$name}
  if [[ $dataset == h36m ]]; then
    SAMPLES=0 FRAMES=${FRAMES:-10} bash "$here/eval_h36m.sh" "$heads" 25 "$out"
    "$detgn" eval --model "$heads" "${data[@]}" "${val[@]}" --protocol mao256 --uncertainty --online --volume \
      --input-frames "${FRAMES:-10}" --json "$out/ensemble-mao256-online.json"
  else
    mkdir -p "$out"
    for baseline in zero-velocity constant-velocity; do
      "$detgn" eval --model "$baseline" "${data[@]}" "${val[@]}" --protocol all --json "$out/$baseline-all.json" > /dev/null
    done
    "$detgn" eval --model "$heads" "${data[@]}" "${val[@]}" --protocol all --uncertainty --online \
      --json "$out/ensemble-all.json"
    "$detgn" eval --model "$heads" "${data[@]}" "${val[@]}" --protocol srnn8 --json "$out/ensemble-srnn8.json"
  fi
fi
if [[ $stage == ship || $stage == all ]]; then
  .venv/bin/python "$here/ship_model.py" "$heads" "$name"
fi
