#!/usr/bin/env bash
# Ablation rows of docs/results.md: same start, same budget (the steps of $CONFIG), then the same
# held-out evaluation. Resumable: a finished row (<run>/model) is skipped, an interrupted one resumed.
#   bash training/ablations/run.sh [row ...]                     # recipe v1 (configs/ablations/base.yaml)
#   CONFIG=configs/ablations/v2_base.yaml SEEDS="0 1" RUNS=runs/ablations_v2 OUT=training/ablations/v2 \
#     HELDOUT=data/synth_final_heldout MODEL_BASE="freeze_encoder: false" \
#     HEAD_BASE="stem_channels: 32, dense_aux: true, image_backbone: efficientnet_lite0" \
#     bash training/ablations/run.sh                             # recipe v2, two seeds per row
# MODEL_BASE / HEAD_BASE: the config's own task.options.model_overrides (an override replaces the
# whole mapping, so each row restates them). With SEEDS set, run folders are <row>-seed<k>.
set -euo pipefail
cd "$(dirname "$0")/../.."
PANO3D=${PANO3D:-pano3d}
CONFIG=${CONFIG:-configs/ablations/base.yaml}
RUNS=${RUNS:-runs/ablations}
OUT=${OUT:-training/ablations}
HELDOUT=${HELDOUT:-data/synth_heldout}
EVAL_ARGS=${EVAL_ARGS:---shard 0/2}
MODEL_BASE=${MODEL_BASE:-}
HEAD_BASE=${HEAD_BASE:-}
ALL_ROWS=(joint frozen_geometry encoder_only decoder_only gamma_1)

model_overrides() {  # $1: extra model keys, $2: extra head keys -> one YAML flow mapping
  local model="$MODEL_BASE" head="$HEAD_BASE"
  [ -n "$1" ] && model="${model:+$model, }$1"
  [ -n "$2" ] && head="${head:+$head, }$2"
  [ -n "$head" ] && model="${model:+$model, }head: {$head}"
  echo "task.options.model_overrides={$model}"
}

row_overrides() {  # one override per line
  case "$1" in
    joint) [ -z "$MODEL_BASE$HEAD_BASE" ] || model_overrides "" "" ;;
    frozen_geometry)
      echo "task.options.stage=semantic"
      MODEL_BASE="" model_overrides "freeze_encoder: true, freeze_decoder: true" "" ;;
    encoder_only) model_overrides "" "feature_mode: E" ;;
    decoder_only) model_overrides "" "feature_mode: F" ;;
    gamma_1) model_overrides "" "grad_scale: 1.0" ;;
    *) echo "unknown ablation row: $1" >&2; exit 2 ;;
  esac
}

run_folder() {  # row, seed
  if [ -n "${SEEDS:-}" ]; then echo "$RUNS/$1-seed$2"; else echo "$RUNS/$1"; fi
}

ROWS=("$@")
[ ${#ROWS[@]} -gt 0 ] || ROWS=("${ALL_ROWS[@]}")
[ -d "$HELDOUT" ] || "$PANO3D" synth "$HELDOUT" --scenes 20 --frames 24 --size 160x160 --seed 2000029 --quiet
mkdir -p "$OUT"
for seed in ${SEEDS:-0}; do
  for row in "${ROWS[@]}"; do
    run=$(run_folder "$row" "$seed")
    mapfile -t overrides < <(row_overrides "$row")
    seeded=()
    # a replicate changes every random stream of the run, not only the init: frames, crops and jitter,
    # the scene order of the pool, and the per-step generator (two-phase views, loss points)
    [ -n "${SEEDS:-}" ] && seeded=("seed=$seed" "task.options.sampler.seed=$seed" "task.options.transform.seed=$seed"
      "task.options.data_seed_offset=$seed" "task.options.pool.order_seed=$seed")
    if [ ! -d "$run/model" ]; then
      resume=()
      [ -d "$run/checkpoints" ] && resume=(--resume)
      "$PANO3D" train "$CONFIG" "${resume[@]}" run_dir="$run" threads=1 "${seeded[@]}" "${overrides[@]}"
    fi
    report="$OUT/$(basename "$run").json"
    # shellcheck disable=SC2086  # EVAL_ARGS is a list of words
    [ -f "$report" ] && [ "$report" -nt "$run/model" ] ||
      "$PANO3D" eval --data "$HELDOUT" --model "$run/model" $EVAL_ARGS --quiet -o "$report"
  done
done
# every finished row, scored with the same validation losses
mapfile -t finished < <(for seed in ${SEEDS:-0}; do for r in "${ALL_ROWS[@]}"; do
  run=$(run_folder "$r" "$seed"); [ -d "$run/model" ] && echo "$run"; done; done)
"${PYTHON:-python}" training/ablations/val_losses.py --config "$CONFIG" "${finished[@]}" -o "$OUT/val_losses.json"
