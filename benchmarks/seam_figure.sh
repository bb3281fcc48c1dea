#!/usr/bin/env bash
# The UV seams of a run's GLB up close in Blender Cycles, before and after a change: for each of
# two camera azimuths, a row of four 3x close-ups (blender/render_example.py --zoom 3): the
# seams painted red (benchmarks/seams.py --overlay), the BEFORE run, the AFTER run, and a
# uniform grey texture (what is shading or shadow, not texture). Crops of the neck/back region,
# enlarged 2x. Needs .venv (make setup) and .venv-blender (make setup-blender).
#   bash benchmarks/seam_figure.sh BEFORE_RUN AFTER_RUN OUT.png
set -euo pipefail
cd "$(dirname "$0")/.."
before=$1 after=$2 out=$3
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
.venv/bin/python benchmarks/seams.py "$after" --overlay "$tmp/overlay.png" > /dev/null
for az in 35 80; do
  args=(--size 300 --samples 16 --zoom 3 --turn 270 --azimuth "$az")
  .venv-blender/bin/python blender/render_example.py "$after" "$tmp/red_$az.png" "${args[@]}" \
    --texture "$tmp/overlay.png" > /dev/null
  .venv-blender/bin/python blender/render_example.py "$before" "$tmp/before_$az.png" "${args[@]}" > /dev/null
  .venv-blender/bin/python blender/render_example.py "$after" "$tmp/after_$az.png" "${args[@]}" > /dev/null
  .venv-blender/bin/python blender/render_example.py "$after" "$tmp/grey_$az.png" "${args[@]}" \
    --texture grey > /dev/null
done
.venv/bin/python - "$tmp" "$out" <<'EOF'
import sys
from PIL import Image, ImageDraw
tmp, out = sys.argv[1], sys.argv[2]
cols = ["red", "before", "after", "grey"]
labels = ["seams (red)", "before", "after", "grey texture"]
w, h, gap, top = 480, 480, 8, 22
sheet = Image.new("RGB", (4 * w + 3 * gap, 2 * (h + top) + gap), "white")
draw = ImageDraw.Draw(sheet)
for r, az in enumerate((35, 80)):
    y = r * (h + top + gap)
    for c, (name, label) in enumerate(zip(cols, labels)):
        im = Image.open(f"{tmp}/{name}_{az}.png").convert("RGB").crop((280, 20, 520, 260))
        x = c * (w + gap)
        sheet.paste(im.resize((w, h), Image.LANCZOS), (x, y + top))
        draw.text((x + 4, y + 4), f"{label}, azimuth {az}", fill=(0, 0, 0))
sheet.save(out)
print(f"wrote {out}")
EOF
