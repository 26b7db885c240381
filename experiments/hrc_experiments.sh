#!/bin/bash
# The human-robot collaboration experiments behind docs/results/human-robot-data.md: handover (receiver
# or giver forecast, with and without the partner as context) and ICL assembly arms, 10 -> 10/25/50
# frames; trainings, their val/test evals and the zero- and constant-velocity baselines on the same windows:
#   experiments/hrc_experiments.sh
# Run from the repository root; JSON goes to runs/results/ (docs/results/hrc/ holds the copies).
# DETGN names the detgn executable (default: the repository's .venv).
set -euo pipefail
detgn=${DETGN:-.venv/bin/detgn}
mkdir -p runs/results
handover=(--dataset handover --root "${DETGN_DATA:-data}/handover")
icl=(--dataset icl --root "${DETGN_DATA:-data}/icl_assembly")

# experiment NAME FRAMES SAMPLES-PER-EPOCH EVAL-STRIDE MC-SAMPLES DATASET-AND-GROUP-ARGS...:
# train runs/NAME (10 -> FRAMES), then evaluate it on the val and the test part
experiment() {
  local name=$1 frames=$2 per_epoch=$3 stride=$4 samples=$5
  shift 5
  "$detgn" train --horizon-decay 0 "$@" --input-frames 10 --output-frames "$frames" --members 3 --preset cpu --bf16 --threads 1 \
    --samples-per-epoch "$per_epoch" --epochs 8 --val-stride "$stride" --out "runs/$name"
  local part
  for part in val test; do
    "$detgn" eval --model "runs/$name" "${@:1:4}" --subjects "$part" --protocol all --stride "$stride" \
      --input-frames 10 --output-frames "$frames" --samples "$samples" --uncertainty \
      --json "runs/results/$name-$part.json"
  done
}
experiment handover-receiver-10-25 25 1920 10 8 "${handover[@]}" --target receiver
experiment handover-receiver-giver-10-25 25 1920 10 8 "${handover[@]}" --target receiver --context giver
experiment handover-receiver-10-50 50 1280 10 8 "${handover[@]}" --target receiver
experiment handover-receiver-giver-10-50 50 1280 10 8 "${handover[@]}" --target receiver --context giver
experiment handover-giver-receiver-10-25 25 1920 10 8 "${handover[@]}" --target giver --context receiver
experiment icl-10-10 10 3200 5 16 "${icl[@]}"
experiment icl-10-25 25 3200 5 16 "${icl[@]}"
experiment icl-10-50 50 3200 5 16 "${icl[@]}"

# the baselines on the same windows
for baseline in zero-velocity constant-velocity; do
  for part in val test; do
    for spec in "handover-receiver 25 10 --target receiver" "handover-receiver 50 10 --target receiver" \
        "handover-giver 25 10 --target giver" "icl 10 5" "icl 25 5" "icl 50 5"; do
      read -r task frames stride target <<< "$spec"
      # $target unquoted on purpose: "--target receiver" is two words (empty for icl)
      if [[ $task == icl ]]; then data=("${icl[@]}"); else data=("${handover[@]}" $target); fi
      "$detgn" eval --model "$baseline" "${data[@]}" --subjects "$part" --protocol all --stride "$stride" \
        --input-frames 10 --output-frames "$frames" \
        --json "runs/results/baseline-$baseline-$task-10-$frames-$part.json" > /dev/null
    done
  done
done
