#!/usr/bin/env bash
# `make demo` (preview preset, scenes/spot + The Starry Night) with a cold cache (a fresh cache
# folder), timed by /usr/bin/time; then `stylebrush eval out/demo` (held-out views, not timed);
# writes the log to benchmarks/demo_log.txt and the run's run.json, with the evaluation, to
# benchmarks/demo_run.json (the figures the README quotes).
#   bash benchmarks/demo_run.sh
set -euo pipefail
cd "$(dirname "$0")/.."
export DRJIT_LIBLLVM_PATH="${DRJIT_LIBLLVM_PATH:-$(bash .ci/find_llvm.sh)}"
log=benchmarks/demo_log.txt
cache=$(mktemp -d)
{
  echo "# \`make demo\` log, cold cache ($cache, empty), $(date -u +%FT%TZ)"
  echo "# commit $(git rev-parse --short HEAD); $(nproc) CPUs; load before: $(cut -d' ' -f1-3 /proc/loadavg)"
  echo "# progress bars reduced to their final state"
} > "$log"
SB_MITSUBA_CACHE="$cache" /usr/bin/time -v make demo 2>&1 | tr '\r' '\n' \
  | awk '/it\/s|s\/it/ {last[$1" "$2]=$0; next} {print} END {for (k in last) print last[k]}' >> "$log"
SB_MITSUBA_CACHE="$cache" .venv/bin/python -m sb_mitsuba.cli eval out/demo > /dev/null
cp out/demo/run.json benchmarks/demo_run.json
.venv/bin/python - >> "$log" <<'PY'
import json
d = json.load(open("out/demo/run.json"))
print("seconds per phase:", json.dumps(d["seconds"]))
print("peak RSS MiB per phase:", json.dumps(d["peak_rss_mib"]))
PY
echo "# load after: $(cut -d' ' -f1-3 /proc/loadavg)" >> "$log"
rm -rf "$cache"
grep -E "Elapsed|done in|seconds per phase" "$log"
