#!/usr/bin/env bash
# Ablation rows of docs/results.md: same start (training/synth_small_stage1), same budget (the steps of
# configs/ablations/base.yaml), then the same held-out evaluation (scenes of seed base 2_000_029).
# Resumable: a finished row (runs/ablations/<row>/model) is skipped, an interrupted one resumed.
#   bash training/ablations/run.sh [row ...]
set -euo pipefail
cd "$(dirname "$0")/../.."
PANO3D=${PANO3D:-pano3d}
RUNS=${RUNS:-runs/ablations}
OUT=${OUT:-training/ablations}
HELDOUT=${HELDOUT:-data/synth_heldout}

row_overrides() {  # one override per line
  case "$1" in
    joint) ;;
    frozen_geometry) printf '%s\n' "task.options.stage=semantic" "task.options.model_overrides={freeze_decoder: true}" ;;
    encoder_only) echo "task.options.model_overrides={head: {feature_mode: E}}" ;;
    decoder_only) echo "task.options.model_overrides={head: {feature_mode: F}}" ;;
    gamma_1) echo "task.options.model_overrides={head: {grad_scale: 1.0}}" ;;
    *) echo "unknown ablation row: $1" >&2; exit 2 ;;
  esac
}

ROWS=("$@")
[ ${#ROWS[@]} -gt 0 ] || ROWS=(joint frozen_geometry encoder_only decoder_only gamma_1)
[ -d "$HELDOUT" ] || "$PANO3D" synth "$HELDOUT" --scenes 20 --frames 24 --size 160x160 --seed 2000029 --quiet
mkdir -p "$OUT"
for row in "${ROWS[@]}"; do
  run="$RUNS/$row"
  mapfile -t overrides < <(row_overrides "$row")
  if [ ! -d "$run/model" ]; then
    resume=()
    [ -d "$run/checkpoints" ] && resume=(--resume)
    "$PANO3D" train configs/ablations/base.yaml "${resume[@]}" run_dir="$run" threads=1 "${overrides[@]}"
  fi
  "$PANO3D" eval --data "$HELDOUT" --model "$run/model" --shard 0/2 --quiet -o "$OUT/$row.json"
done
# every finished row, scored with the same validation losses
mapfile -t finished < <(for r in joint frozen_geometry encoder_only decoder_only gamma_1; do
  [ -d "$RUNS/$r/model" ] && echo "$RUNS/$r"; done)
"${PYTHON:-python}" training/ablations/val_losses.py "${finished[@]}" -o "$OUT/val_losses.json"
