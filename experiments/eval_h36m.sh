#!/bin/bash
# The evaluations behind docs/results/h36m.md for one trained Human3.6M ensemble, on S11 (validation):
#   bash experiments/eval_h36m.sh runs/h36m-10-25 25 docs/results/h36m-10-25
# srnn8 and all: deterministic ensemble mean and members; mao256: also 8 MC-dropout samples per
# member (APD, uncertainty metrics, cross-fitted recalibration; SAMPLES=0: a heads model's own covariance);
# both baselines on the same windows. FRAMES: observed frames (default 10).
set -euo pipefail
run=$1; frames=$2; out=$3
detgn=${DETGN:-.venv/bin/detgn}
mkdir -p "$out"
common=(--dataset h36m --root "${DETGN_DATA:-data}/h36m" --subjects S11 --input-frames "${FRAMES:-10}" --output-frames "$frames")
for protocol in srnn8 mao256 all; do
  for baseline in zero-velocity constant-velocity; do
    "$detgn" eval --model "$baseline" "${common[@]}" --protocol "$protocol" --json "$out/$baseline-$protocol.json" > /dev/null
  done
done
"$detgn" eval --model "$run" "${common[@]}" --protocol srnn8 --json "$out/ensemble-srnn8.json"
"$detgn" eval --model "$run" "${common[@]}" --protocol mao256 --samples "${SAMPLES:-8}" --uncertainty --json "$out/ensemble-mao256.json"
"$detgn" eval --model "$run" "${common[@]}" --protocol all --json "$out/ensemble-all.json"
