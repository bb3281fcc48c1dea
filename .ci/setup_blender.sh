#!/usr/bin/env bash
# Idempotent: Blender as a Python module (bpy 5.0.1, which needs Python 3.11) in .venv-blender/,
# apart from the project's .venv: it is Blender's interpreter (for the add-on's tests), not the
# project's. The add-on drives the project's CLI (.venv) in a subprocess.
set -euo pipefail
cd "$(dirname "$0")/.."
BPY_VERSION=5.0.1
STAMP=.venv-blender/.bpy-$BPY_VERSION
[ -f "$STAMP" ] && exit 0
PY=""
for c in python3.11 python3; do
  if command -v "$c" >/dev/null && [ "$("$c" -c 'import sys; print(sys.version_info[:2] == (3, 11))')" = True ]; then
    PY=$c; break
  fi
done
if [ -z "$PY" ]; then
  echo "setup_blender: bpy==$BPY_VERSION needs Python 3.11; none found (python3 is $(python3 -V 2>&1))" >&2
  exit 1
fi
t0=$(date +%s)
[ -x .venv-blender/bin/python ] || "$PY" -m venv .venv-blender
.venv-blender/bin/pip install -q --disable-pip-version-check "bpy==$BPY_VERSION" "pytest>=8"
touch "$STAMP"
echo "setup_blender: ok (bpy $BPY_VERSION in .venv-blender, $(( $(date +%s) - t0 )) s)"
