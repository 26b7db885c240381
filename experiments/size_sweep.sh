#!/bin/bash
# The compute-optimal size (docs/results/compute-optimal-size.md): one long run per preset, member MEMBER
# (default 0) alone (members are independent jobs: the winner's run is a member of the next shipped
# model), at the recipe the ablations kept (docs/results/recipe-ablations.md: horizon weighting, the
# default, and dropout 0; the paper mode's mean, heads fitted onto it afterwards), one thread, 19,200
# windows per epoch, no early stop. Exponential per-epoch decay does not depend on the run's length, so the run after t minutes is
# the run with budget t. Each call trains until the run's training time reaches MINUTES (--max-minutes,
# summed over calls) and resumes where the last call stopped (a killed run loses at most one epoch):
#   experiments/size_sweep.sh PRESET MINUTES [MEMBER]      e.g. realtime 30, cpu 180, paper 180
# then: python experiments/size_plot.py docs/compute_optimal.png realtime=runs/size-realtime-m0 cpu=...
# RECIPE: other train flags (default: --uncertainty paper --dropout 0). A run folder does not survive a
# new machine: an unfinished run's last.safetensors (and .sha256) is committed under experiments/carried/
# (removed once the run ships), and a call without the run folder restores it from there (docs/TRAINING.md).
# DATA: the dataset flags (default: Human3.6M, S11 validation); PREFIX: the run's name, runs/PREFIX-PRESET-mK
# (default: size). The CMU members of experiments/ship_retrained.sh are PREFIX=cmu with the CMU split's flags.
set -euo pipefail
detgn=${DETGN:-.venv/bin/detgn}
preset=${1:?preset}
minutes=${2:?minutes}
member=${3:-0}
prefix=${PREFIX:-size}
out=runs/$prefix-$preset-m$member
# shellcheck source=experiments/steps.sh
source "$(dirname "$0")/steps.sh"
restore_carried "$out"  # a committed checkpoint of an unfinished run (lost machines)
resume=()
[[ -f $out/last.safetensors ]] && resume=(--resume)
# shellcheck disable=SC2086  # DATA and RECIPE are word lists
"$detgn" train ${DATA:---dataset h36m --root ${DETGN_DATA:-data}/h36m} --preset "$preset" --member "$member" \
  --epochs 1000 --patience 1000 --samples-per-epoch 19200 --max-minutes "$minutes" --bf16 --threads 1 \
  ${RECIPE:---uncertainty paper --dropout 0} --out "$out" "${resume[@]}"
