#!/usr/bin/env bash
# Does the `paper` preset run end to end on one GPU within the goal? (docs/PERFORMANCE.md's GPU
# figures; prints to stdout, writes $OUT/gpu_tiny, $OUT/gpu_paper.) Run time: a few minutes.
# The one prepared GPU check (issue 13 item 6): the `paper` preset end to end on one CUDA GPU
# with cuda_ad_rgb, cold caches; prints per-phase seconds and peak memory from run.json.
# Goal: <= 4 minutes on one H100-class GPU (the paper: ~8 min on an RTX 4080).
#   bash benchmarks/gpu_paper.sh            # from a checkout, on the GPU machine
# Set-up: `make setup-cuda` (the same venv, with PyPI's CUDA build of torch 2.13.0) when
# .venv lacks a CUDA torch; a machine without internet needs that venv carried to it.
set -euo pipefail
cd "$(dirname "$0")/.."
export DRJIT_LIBLLVM_PATH="${DRJIT_LIBLLVM_PATH:-$(bash .ci/find_llvm.sh)}"
if ! .venv/bin/python -c "import torch, sys; sys.exit(not torch.cuda.is_available())" 2>/dev/null
then
  make setup-cuda
fi
.venv/bin/python - <<'PY'
import torch, mitsuba as mi
print("torch", torch.__version__, "cuda", torch.cuda.is_available(),
      torch.cuda.get_device_name(0) if torch.cuda.is_available() else "")
print("mitsuba variants:", [v for v in mi.variants() if "cuda" in v])
PY
out="${OUT:-out}"
export SB_MITSUBA_CACHE="$out/gpu_cache"   # cold: a fresh cache folder
rm -rf "$SB_MITSUBA_CACHE"
.venv/bin/python -m sb_mitsuba.cli --variant cuda_ad_rgb run scenes/spot/spot.xml \
  --style scenes/styles/starry_night.jpg --preset tiny --out "$out/gpu_tiny" --force
/usr/bin/time -v .venv/bin/python -m sb_mitsuba.cli --variant cuda_ad_rgb run \
  scenes/spot/spot.xml --style scenes/styles/starry_night.jpg --preset paper \
  --out "$out/gpu_paper" --force 2>&1 | grep -v "it/s" | tail -40
.venv/bin/python - "$out/gpu_paper/run.json" <<'PY'
import json, sys
d = json.load(open(sys.argv[1]))
print("seconds per phase:", json.dumps(d["seconds"], indent=1))
print("peak RSS MiB per phase:", json.dumps(d.get("peak_rss_mib"), indent=1))
print("peak GPU MiB:", d.get("peak_gpu_mib"))
PY
