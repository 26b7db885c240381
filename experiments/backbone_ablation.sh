#!/bin/bash
# Backbones and input formulations at one equal budget on Human3.6M (docs/results/backbones.md):
#   experiments/backbone_ablation.sh ROW [ROW ...]   rows: cpu mlp mlp-vel mlp-w192 mlp-n50 cpu-vel mlp-cos mlp-b128
#   mlp-cos-short mlp-cos-blocks mlp-cos-mirror mlp-cos-blocks-mirror
# One member (seed 0) per row, 20 epochs of 19,200 windows (384 k windows, 12,000 steps of 32; EPOCHS=N
# for a longer run of a row, in runs/abl/ROW-eN-m0), the
# shipped means' recipe (paper mode, dropout 0, horizon weighting 0.5, Adam 1e-3 x 0.96 per epoch), bf16
# where the CPU has it natively, one thread; the epoch of best S11 validation MPJPE is kept, then
# evaluated on S11 mao256 (32-joint average, MPJPE at the horizon frame). Rows resume where they stopped.
set -euo pipefail
detgn=${DETGN:-.venv/bin/detgn}
data=(--dataset h36m --root "${DETGN_DATA:-../shared/data}/h36m")
bf16=()
grep -qE 'amx_bf16|avx512_bf16' /proc/cpuinfo && bf16=(--bf16)
for row in "$@"; do
  case $row in
    cpu) arch=(--preset cpu) ;;
    mlp) arch=(--preset mlp) ;;
    mlp-vel) arch=(--preset mlp --velocity-input) ;;
    mlp-w192) arch=(--preset mlp --width 192) ;;
    mlp-n50) arch=(--preset mlp --input-frames 50) ;;
    cpu-vel) arch=(--preset cpu --velocity-input) ;;
    # the recipe rather than the trunk: the learning rate to zero over the run, and 4x larger steps at
    # the same windows (a quarter of the steps, twice the rate)
    mlp-cos) arch=(--preset mlp --schedule cosine) ;;
    mlp-b128) arch=(--preset mlp --schedule cosine --batch-size 128 --lr 0.002) ;;
    # a separate short-term branch (the last 3 observed frames linearly to the future) on mlp-cos
    mlp-cos-short) arch=(--preset mlp --schedule cosine --short-branch 3) ;;
    # the shipped means' data: the train blocks only (the heads and calibration blocks held out)
    mlp-cos-blocks) arch=(--preset mlp --schedule cosine --blocks train) ;;
    # left and right swapped in half the windows
    mlp-cos-mirror) arch=(--preset mlp --schedule cosine --augment mirror) ;;
    mlp-cos-blocks-mirror) arch=(--preset mlp --schedule cosine --blocks train --augment mirror) ;;
    *) echo "backbone_ablation.sh: unknown row '$row'" >&2; exit 2 ;;
  esac
  out=runs/abl/$row${EPOCHS:+-e$EPOCHS}-m0
  n=10
  [[ $row == *-n50 ]] && n=50
  resume=()
  [[ -f $out/last.safetensors ]] && resume=(--resume)
  "$detgn" train "${data[@]}" "${arch[@]}" --member 0 --epochs "${EPOCHS:-20}" --patience 1000 --samples-per-epoch 19200 \
    --uncertainty paper --dropout 0 "${bf16[@]}" --threads 1 --out "$out" "${resume[@]}"
  "$detgn" eval --model "$out" "${data[@]}" --subjects S11 --protocol mao256 --input-frames "$n" \
    --output-frames 25 --json "$out/eval-S11-mao256.json" > /dev/null
done
