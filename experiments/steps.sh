# Sourced by the experiment chains (experiments/*.sh): resumable steps. Needs $detgn (the detgn executable).
train_step() {  # OUT TRAIN-ARGS... (skipped when OUT/.done exists, resumed when OUT/last.safetensors does)
  local out=$1
  shift
  [[ -f $out/.done ]] && return 0
  local resume=()
  [[ -f $out/last.safetensors ]] && resume=(--resume)
  "$detgn" train "$@" --bf16 --threads 1 --out "$out" "${resume[@]}"
  touch "$out/.done"
}
