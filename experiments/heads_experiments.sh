#!/bin/bash
# Covariance heads against the paper's DE-TGN (docs/results/covariance-heads.md) at one equal training
# budget: the paper's uncertainty (spread of members and MC dropout) against members that also predict
# their error's covariance, on Human3.6M (S11 validation) and on the handover set (giver forecast,
# receiver as context). Two chains run side by side, one thread each:
#   experiments/heads_experiments.sh [CHAIN]      (default: all)
# Run from the repository root; JSON goes to runs/results/ (docs/results/heads/ holds the copies).
# DETGN names the detgn executable (default: the repository's .venv).
set -euo pipefail
detgn=${DETGN:-.venv/bin/detgn}
mkdir -p runs/results
h36m=(--dataset h36m --root "${DETGN_DATA:-data}/h36m")
# chains: paper, heads (training); eval-paper, eval-heads; ship-cmu, ship-h36m; all (everything in order);
# student (Student-t heads against Gaussian heads, fitted onto the paper-mode runs; not part of all);
# dof (the same t heads with the degrees of freedom at their own learning rate; not part of all);
# heads-lr (as dof, the heads at 10x the learning rate; not part of all); scaled (as dof, the heads
# starting at the means' errors, now the default); heldout, ship-student (below)
handover=(--dataset handover --root "${DETGN_DATA:-data}/handover" --target giver --context receiver)

# the short-run budget: 10 epochs of 4800 windows per member (1500 steps of 32), cpu preset, bf16
h36m_run() {  # NAME TRAIN-ARGS...
  local name=$1
  shift
  "$detgn" train "${h36m[@]}" --horizon-decay 0 "$@" --preset cpu --members 3 --epochs 10 --samples-per-epoch 4800 --bf16 \
    --threads 1 --out "runs/$name"
}
# the handover experiments' budget (experiments/hrc_experiments.sh): 8 epochs of 1920 windows per member
handover_run() {  # NAME TRAIN-ARGS...
  local name=$1
  shift
  "$detgn" train "${handover[@]}" --horizon-decay 0 "$@" --input-frames 10 --output-frames 25 --preset cpu --members 3 \
    --bf16 --threads 1 --samples-per-epoch 1920 --epochs 8 --val-stride 10 --out "runs/$name"
}

# uncertainty evaluations: S11 cross-fitted over its two sub-sequences; handover: recalibration fitted
# on the val part (stored), scored on the test part
h36m_eval() {  # NAME SAMPLES [EXTRA-ARGS...]
  local name=$1 samples=$2
  shift 2
  "$detgn" eval --model "runs/$name" "${h36m[@]}" --subjects S11 --protocol mao256 --samples "$samples" \
    --uncertainty "$@" --json "runs/results/$name-S11-S$samples.json"
}
handover_eval() {  # NAME SAMPLES (slow in paper mode: calibration draws MC-dropout samples for each of
  # the 6,084 val windows)
  local name=$1 samples=$2
  "$detgn" calibrate --model "runs/$name" --dataset handover --root "${DETGN_DATA:-data}/handover" --subjects val \
    --protocol all --samples "$samples"
  local part
  for part in val test; do
    "$detgn" eval --model "runs/$name" "${handover[@]}" --subjects "$part" --protocol all --stride 10 \
      --input-frames 10 --output-frames 25 --samples "$samples" --uncertainty \
      --json "runs/results/$name-$part-S$samples.json"
  done
}

# the shipped models with heads: fitted onto the shipped paper-mode ensembles (means unchanged)
ship_h36m() {
  "$detgn" train "${h36m[@]}" --heads-from h36m-10-25 --input-frames 10 --output-frames 25 --bf16 \
    --threads "${THREADS:-1}" --epochs 3 --samples-per-epoch 4800 --out runs/h36m-10-25-heads
  "$detgn" calibrate --model runs/h36m-10-25-heads "${h36m[@]}" --subjects S11 --protocol mao256
}
ship_cmu() {
  [[ -d runs/cmu-split ]] || .venv/bin/python experiments/cmu_split.py "${DETGN_DATA:-data}/cmu" runs/cmu-split
  "$detgn" train --dataset cmu --root runs/cmu-split --train-subjects train --val-subjects val \
    --val-protocol all --heads-from cmu-demo-10-25 --input-frames 10 --output-frames 25 --bf16 \
    --threads "${THREADS:-1}" --epochs 6 --samples-per-epoch 4800 --out runs/cmu-demo-10-25-heads
  "$detgn" calibrate --model runs/cmu-demo-10-25-heads --dataset cmu --root runs/cmu-split --subjects val \
    --protocol srnn8 --actions basketball basketball_signal directing_traffic jumping running soccer
}

# Student-t heads (--tails student) fitted onto the paper-mode runs above (heads only, means unchanged),
# and Gaussian heads fitted the same way, for the Gaussian-vs-t comparison at one heads budget
heads_fit_h36m() {  # NAME TRAIN-ARGS...
  local name=$1
  shift
  "$detgn" train "${h36m[@]}" --heads-from runs/h36m-cpu-paper "$@" --epochs 3 --samples-per-epoch 4800 \
    --bf16 --threads 1 --out "runs/$name"
}
heads_fit_handover() {  # NAME TRAIN-ARGS...
  local name=$1
  shift
  "$detgn" train "${handover[@]}" --heads-from runs/handover-giver-receiver-paper "$@" --input-frames 10 \
    --output-frames 25 --bf16 --threads 1 --samples-per-epoch 1920 --epochs 8 --val-stride 10 --out "runs/$name"
}

# Heads fitted on windows the mean did not train on (chain heldout): member k's mean trains on the training
# subjects but one (S9, S8, S7 for k = 0, 1, 2: bagging by subject), its heads are then fitted on that
# subject alone, so they learn the size of errors on motion the mean has not seen. Same per-member budget
# as h36m_run (10 epochs of 4800 windows) and as heads_fit_h36m (3 epochs). A killed step resumes.
# shellcheck source=experiments/steps.sh
source "$(dirname "$0")/steps.sh"
h36m_step() {  # OUT TRAIN-ARGS...: train_step on Human3.6M
  local out=$1
  shift
  train_step "$out" "${h36m[@]}" "$@"
}
heldout() {  # TAILS (gaussian or student) [NAME, default TAILS: the heads runs' name]
  local tails=$1 name=${2:-$1} held=(S9 S8 S7) k subjects means=() heads=()
  for k in 0 1 2; do
    subjects=(S1 S6 S7 S8 S9)
    subjects=("${subjects[@]/${held[$k]}/}")
    h36m_step "runs/h36m-heldout-paper-m$k" --horizon-decay 0 --uncertainty paper --preset cpu --members 3 \
      --member "$k" --train-subjects ${subjects[*]} --epochs 10 --samples-per-epoch 4800
    means+=("runs/h36m-heldout-paper-m$k")
  done
  [[ -f runs/h36m-heldout-paper/best.safetensors ]] || "$detgn" assemble --runs "${means[@]}" --out runs/h36m-heldout-paper
  for k in 0 1 2; do
    h36m_step "runs/h36m-heldout-$name-m$k" --heads-from runs/h36m-heldout-paper --member "$k" \
      --tails "$tails" --train-subjects "${held[$k]}" --epochs 3 --samples-per-epoch 4800 ${HEADS_ARGS:-}
    heads+=("runs/h36m-heldout-$name-m$k")
  done
  [[ -f runs/h36m-heldout-$name/best.safetensors ]] || "$detgn" assemble --runs "${heads[@]}" --out "runs/h36m-heldout-$name"
  h36m_eval "h36m-heldout-$name" 0
}

# The shipped models with Student-t heads (chain ship-student): the t heads fitted onto the shipped
# paper-mode ensembles as they were before any heads (runs/shipped-paper/NAME.safetensors, taken from the
# git history: git show 92128ae:src/detgn/assets/models/h36m-10-25.safetensors, c4bba15 for
# cmu-demo-10-25), means unchanged; SHIP_ARGS: the heads' learning rates (default: chain dof's)
ship_student() {
  local args=(--tails student ${SHIP_ARGS:---dof-lr-scale 30})
  h36m_step runs/h36m-10-25-student --heads-from runs/shipped-paper/h36m-10-25.safetensors "${args[@]}" \
    --input-frames 10 --output-frames 25 --epochs 3 --samples-per-epoch 4800
  [[ -f runs/h36m-10-25-student/calibration.json ]] ||
    "$detgn" calibrate --model runs/h36m-10-25-student "${h36m[@]}" --subjects S11 --protocol mao256
  [[ -d runs/cmu-split ]] || .venv/bin/python experiments/cmu_split.py "${DETGN_DATA:-data}/cmu" runs/cmu-split
  local cmu=(--dataset cmu --root runs/cmu-split)
  [[ -f runs/cmu-demo-10-25-student/.done ]] || {
    "$detgn" train "${cmu[@]}" --train-subjects train --val-subjects val --val-protocol all \
      --heads-from runs/shipped-paper/cmu-demo-10-25.safetensors "${args[@]}" --input-frames 10 \
      --output-frames 25 --bf16 --threads 1 --epochs 6 --samples-per-epoch 4800 \
      --out runs/cmu-demo-10-25-student && touch runs/cmu-demo-10-25-student/.done
  }
  [[ -f runs/cmu-demo-10-25-student/calibration.json ]] ||
    "$detgn" calibrate --model runs/cmu-demo-10-25-student "${cmu[@]}" --subjects val --protocol srnn8 \
      --actions basketball basketball_signal directing_traffic jumping running soccer
}

chain=${1:-all}
if [[ $chain == heldout ]]; then
  heldout "${TAILS:-student}" ${NAME:-}
fi
if [[ $chain == ship-student ]]; then
  ship_student
fi
if [[ $chain == dof ]]; then  # the t heads fitted in-sample as in chain student, nu at --dof-lr-scale 30
  heads_fit_h36m h36m-cpu-student-dof30 --tails student --dof-lr-scale 30
  h36m_eval h36m-cpu-student-dof30 0
  heads_fit_handover handover-giver-receiver-student-dof30 --tails student --dof-lr-scale 30
  handover_eval handover-giver-receiver-student-dof30 0
fi
if [[ $chain == scaled ]]; then  # as chain dof, the heads starting at the means' training errors per frame
  heads_fit_handover handover-giver-receiver-student-scaled --tails student --dof-lr-scale 30
  handover_eval handover-giver-receiver-student-scaled 0
  heads_fit_h36m h36m-cpu-student-scaled --tails student --dof-lr-scale 30
  h36m_eval h36m-cpu-student-scaled 0
fi
if [[ $chain == heads-lr ]]; then  # as chain dof, the heads at 10x the learning rate (nu kept at 30x 1e-3)
  heads_fit_h36m h36m-cpu-student-hlr10 --tails student --lr 1e-2 --dof-lr-scale 3
  h36m_eval h36m-cpu-student-hlr10 0
fi
if [[ $chain == student ]]; then
  heads_fit_h36m h36m-cpu-student --tails student
  h36m_eval h36m-cpu-student 0
  heads_fit_handover handover-giver-receiver-student --tails student
  handover_eval handover-giver-receiver-student 0
  heads_fit_h36m h36m-cpu-gaussian-fit --tails gaussian
  h36m_eval h36m-cpu-gaussian-fit 0
fi
if [[ $chain == paper || $chain == all ]]; then
  h36m_run h36m-cpu-paper --uncertainty paper
  handover_run handover-giver-receiver-paper --uncertainty paper
fi
if [[ $chain == heads || $chain == all ]]; then
  h36m_run h36m-cpu-heads --uncertainty heads
  handover_run handover-giver-receiver-heads --uncertainty heads
fi
if [[ $chain == ship-cmu || $chain == all ]]; then
  ship_cmu
fi
if [[ $chain == ship-h36m || $chain == all ]]; then
  ship_h36m
fi
if [[ $chain == eval-paper || $chain == all ]]; then
  h36m_eval h36m-cpu-paper 32
  handover_eval handover-giver-receiver-paper 8
fi
if [[ $chain == eval-heads || $chain == all ]]; then
  h36m_eval h36m-cpu-heads 0
  h36m_eval h36m-cpu-heads 8 --draws 2  # MC dropout on top of the heads: 3 x 8 x 2 = 48 samples
  handover_eval handover-giver-receiver-heads 0
fi
