#!/bin/bash
# Stylebrush at f4b1320 (the code of issue 11's day), seed 0, preview, on spot and bob ×
# The Great Wave / The Starry Night, each run then evaluated by today's `stylebrush eval`
# (the suite's 16 held-out views). Tables: python benchmarks/then_and_now.py --old OUT.
# Usage: bash benchmarks/then_and_now.sh [OUT (default out/then)]   (~10 min a run here, idle)
set -euo pipefail
root=$(cd "$(dirname "$0")/.." && pwd)
out=$(realpath -m "${1:-out/then}")
mkdir -p "$out"
old=$out/worktree
[ -d "$old" ] || git -C "$root" worktree add --detach "$old" f4b1320
export DRJIT_LIBLLVM_PATH=${DRJIT_LIBLLVM_PATH:-$(bash "$root/.ci/find_llvm.sh")}
py=$root/.venv/bin/python
for scene in spot bob; do for style in great_wave starry_night; do
  d=$out/$scene-$style
  [ -f "$d/texture.png" ] || (cd "$old" && PYTHONPATH="$old" "$py" -m sb_mitsuba.cli run \
      "scenes/$scene/$scene.xml" --style "scenes/styles/$style.jpg" --preset preview \
      --method stylebrush --seed 0 --out "$d" --force --no-previews --cache "$out/cache" \
      > "$d.run.log" 2>&1)
  e=$out/eval-$scene-$style
  if ! grep -q '"metrics"' "$e/run.json" 2>/dev/null; then
    rm -rf "$e"; cp -r "$d" "$e"
    (cd "$root" && "$py" -m sb_mitsuba.cli eval "$e" --views 16 --train-views 0 > "$e.log" 2>&1)
  fi
  echo "$scene-$style: $e"
done; done
