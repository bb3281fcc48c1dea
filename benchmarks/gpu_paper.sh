#!/usr/bin/env bash
# One prepared GPU check (issue #6, item 4): the `paper` preset on cuda_ad_rgb, per phase.
# Run on a machine with a CUDA GPU from a checkout: bash benchmarks/gpu_paper.sh [STEPS]
# It sets up .venv if needed (a CUDA torch build is needed there: set TORCH_SPEC, e.g.
# TORCH_SPEC="torch==2.13.0 --index-url <your CUDA wheel index>"), then prints the
# per-phase seconds (precomputation for real, STEPS optimization steps per scale,
# extrapolated to 1000) next to the paper's ~8 min on an RTX 4080, and a full `tiny` run.
set -euo pipefail
cd "$(dirname "$0")/.."
steps="${1:-30}"
if [ ! -x .venv/bin/python ]; then
  python3 -m venv .venv
  .venv/bin/pip install -q ${TORCH_SPEC:-torch==2.13.0}
  .venv/bin/pip install -q -e .
fi
.venv/bin/python - <<'PY'
import torch, mitsuba as mi
print("torch", torch.__version__, "cuda", torch.cuda.is_available(),
      torch.cuda.get_device_name(0) if torch.cuda.is_available() else "")
print("mitsuba variants:", [v for v in mi.variants() if "cuda" in v])
PY
.venv/bin/python -m sb_mitsuba.cli --variant cuda_ad_rgb run scenes/spot/spot.xml \
  --style scenes/styles/starry_night.jpg --preset tiny --out "${OUT:-out}/gpu_tiny" --force
.venv/bin/python benchmarks/bench_presets.py --presets paper --steps "$steps"
