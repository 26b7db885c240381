# Sourced by the experiment chains (experiments/*.sh): resumable steps. Needs $detgn (the detgn executable).
restore_carried() {  # OUT: a lost run folder back from its committed copy, experiments/carried/NAME
  local out=$1 carried=experiments/carried/${1##*/}
  if [[ ! -f $out/last.safetensors && ! -f $out/.done && -d $carried ]]; then
    mkdir -p "$out" && cp -r "$carried"/. "$out"/
  fi
}
train_step() {  # OUT TRAIN-ARGS... (skipped when OUT/.done exists, resumed when OUT/last.safetensors does)
  local out=$1
  shift
  restore_carried "$out"
  [[ -f $out/.done ]] && return 0
  local resume=()
  [[ -f $out/last.safetensors ]] && resume=(--resume)
  "$detgn" train "$@" --bf16 --threads 1 --out "$out" "${resume[@]}"
  touch "$out/.done"
}
