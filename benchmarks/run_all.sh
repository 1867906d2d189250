#!/usr/bin/env bash
# Re-run every benchmark (best on an idle machine). Results go to benchmarks/results/*.json,
# plots to docs/images/perf_*.png. Usage:
#   benchmarks/run_all.sh [--quick] [--official-root /tmp/official] [--extra-path DIR ...]
# --quick: small frame counts (minutes); default: the full sweeps of docs/performance.md (hours).
# The official comparison runs only when --official-root holds checkouts of naver/must3r (with
# dust3r + croco) and yyfz/Pi3; see benchmarks/official_compare.py (and naver/panst3r in
# <root>/panst3r: benchmarks/panst3r_official_compare.py). The GPU benchmark runs only
# when CUDA is available.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
QUICK=0
OFFICIAL_ROOT=""
EXTRA=()
while [[ $# -gt 0 ]]; do
  case "$1" in
    --quick) QUICK=1; shift ;;
    --official-root) OFFICIAL_ROOT="$2"; shift 2 ;;
    --extra-path) EXTRA+=("$2"); shift 2 ;;
    *) echo "unknown argument $1" >&2; exit 2 ;;
  esac
done
R=benchmarks/results
mkdir -p "$R" docs/images
if [[ $QUICK == 1 ]]; then
  FRAMES=(10 50); PRESETS=(small); STREAM_FRAMES=200; REPEATS=1
else
  FRAMES=(10 50 100 200 500 1000); PRESETS=(small base official); STREAM_FRAMES=1000; REPEATS=3
fi
$PY benchmarks/matmul_peak.py -o $R/matmul_peak.json
$PY benchmarks/backbone_speed.py --backbones online all_to_all --presets "${PRESETS[@]}" \
  --frames "${FRAMES[@]}" --size 224 --dtypes fp32 bf16 -o $R/backbone_speed.json
if [[ -n "$OFFICIAL_ROOT" ]]; then
  $PY benchmarks/official_compare.py --official-root "$OFFICIAL_ROOT" --extra-path "${EXTRA[@]}" \
    --models must3r pi3 --repeats $REPEATS -o $R/official_compare.json
  $PY benchmarks/roofline.py --compare $R/official_compare.json --peak $R/matmul_peak.json -o $R/roofline.json
  $PY benchmarks/block_compile.py --official-root "$OFFICIAL_ROOT" --extra-path "${EXTRA[@]}" \
    -o $R/block_compile.json
  if [[ -d "$OFFICIAL_ROOT/panst3r/src" ]]; then  # naver/panst3r; -o: panst3r_official_compare_<cpu kind>.json
    $PY benchmarks/panst3r_official_compare.py --panst3r-root "$OFFICIAL_ROOT/panst3r" \
      --official-root "$OFFICIAL_ROOT" --extra-path "${EXTRA[@]}" --threads 1 --repeats $REPEATS
  fi
fi
$PY benchmarks/online_official_timing.py -o $R/online_official_timing.json
$PY benchmarks/streaming_memory.py --preset small --frames $STREAM_FRAMES --size 160 \
  -o $R/streaming_memory.json --plot docs/images/perf_streaming_rss.png
$PY benchmarks/postprocess_speed.py -o $R/postprocess_speed.json
$PY benchmarks/synth_speed.py --scenes 2 --workers 2 --json $R/synth_speed.json
$PY benchmarks/train_step_speed.py --model small --stage geometry joint --size 160 --frames 8 --batch 2 \
  --steps 3 -o $R/train_step_speed.json
if $PY -c "import torch, sys; sys.exit(0 if torch.cuda.is_available() else 1)"; then
  $PY benchmarks/gpu_timing.py --models online all_to_all --frames 100 --dtype bf16 -o $R/gpu_timing.json
else
  echo "no CUDA device: benchmarks/gpu_timing.py skipped"
fi
