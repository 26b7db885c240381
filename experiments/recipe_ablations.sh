#!/bin/bash
# The recipe ablations behind docs/results/recipe-ablations.md: one change to the training recipe at a
# time against the current recipe, every row at the short-run budget of the covariance-heads comparison
# (experiments/heads_experiments.sh: cpu preset, 3 members, 10 epochs of 4800 windows per member = 1500
# steps of 32, bf16, one thread), covariance heads on (they read detached features, so the mean trains as
# without them; Gaussian tails and nu at the base learning rate, as in the baseline). The baseline row is
# that comparison's runs/h36m-cpu-heads.
# Each row is validated on S11 `mao256` every epoch (model selection) and evaluated there per horizon.
# Two chains run side by side, one thread each: `recipe_ablations.sh a`, `recipe_ablations.sh b`; a
# killed chain resumes its row from the last epoch when run again, finished rows are skipped.
# Run from the repository root; JSON goes to runs/results/ (docs/results/recipe/ holds the copies).
set -euo pipefail
detgn=${DETGN:-.venv/bin/detgn}
mkdir -p runs/results
h36m=(--dataset h36m --root "${DETGN_DATA:-data}/h36m")

row() {  # NAME TRAIN-ARGS...
  local name=$1
  shift
  local out="runs/recipe-$name" json="runs/results/recipe-$name-S11.json"
  [[ -f $json ]] && return 0
  local resume=()
  [[ -f $out/last.safetensors ]] && resume=(--resume)
  "$detgn" train "${h36m[@]}" --horizon-decay 0 --tails gaussian --dof-lr-scale 1 "$@" --preset cpu --members 3 --epochs 10 --samples-per-epoch 4800 --bf16 \
    --threads 1 --out "$out" "${resume[@]}"
  "$detgn" eval --model "$out" "${h36m[@]}" --subjects S11 --protocol mao256 --json "$json"
}

case ${1:-} in
  a)
    row velocity --velocity-weight 1
    row cosine --schedule cosine --warmup-steps 100
    row mirror --augment mirror
    row reverse --augment reverse
    row stride10 --stride 10
    ;;
  b)
    row horizon --horizon-decay 0.5
    row batch64 --batch-size 64 --lr 2e-3
    row rotate --augment rotate
    row dropout0 --dropout 0
    ;;
  combined)  # the changes that helped, together (set after rows a and b)
    row combined ${COMBINED:?set COMBINED to the train flags of the kept changes}
    ;;
  *)
    echo "usage: $0 a|b|combined" >&2
    exit 2
    ;;
esac
