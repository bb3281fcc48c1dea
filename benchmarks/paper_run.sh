#!/usr/bin/env bash
# One real `paper`-preset run of scenes/spot with The Starry Night, cold caches (a fresh
# cache folder), timed by /usr/bin/time; writes the log to benchmarks/paper_run_log.txt.
#   bash benchmarks/paper_run.sh
set -euo pipefail
cd "$(dirname "$0")/.."
export DRJIT_LIBLLVM_PATH="${DRJIT_LIBLLVM_PATH:-$(bash .ci/find_llvm.sh)}"
log=benchmarks/paper_run_log.txt
cache=$(mktemp -d)
{
  echo "# paper preset, scenes/spot + starry_night, cold cache ($cache), $(date -u +%FT%TZ)"
  echo "# commit $(git rev-parse --short HEAD); $(nproc) CPUs; load before: $(cut -d' ' -f1-3 /proc/loadavg)"
  echo "# progress bars reduced to their final state"
} > "$log"
SB_MITSUBA_CACHE="$cache" /usr/bin/time -v .venv/bin/python -m sb_mitsuba.cli run \
  scenes/spot/spot.xml --style scenes/styles/starry_night.jpg --preset paper \
  --out out/paper --force 2>&1 | tr '\r' '\n' | awk '/it\/s|s\/it/ {last[$1" "$2]=$0; next} {print}
  END {for (k in last) print last[k]}' >> "$log"
.venv/bin/python - >> "$log" <<'PY'
import json
d = json.load(open("out/paper/run.json"))
print("seconds per phase:", json.dumps(d["seconds"]))
print("peak RSS MiB per phase:", json.dumps(d["peak_rss_mib"]))
PY
echo "# load after: $(cut -d' ' -f1-3 /proc/loadavg)" >> "$log"
rm -rf "$cache"
tail -12 "$log"
