#!/usr/bin/env bash
# One timed run with a cold cache (a fresh, empty cache folder), the shared body of
# benchmarks/paper_run.sh and benchmarks/demo_run.sh (not an entry point: they source it from
# the repository root):
#   source benchmarks/lib/cold_run.sh LOG OUT TITLE -- COMMAND...
# runs COMMAND under /usr/bin/time -v with SB_MITSUBA_CACHE set to the fresh folder, writes its
# output (progress bars reduced to their final state) to LOG, then OUT/run.json's seconds and
# peak RSS per phase. $cache stays set for the caller's later steps until it removes it.
set -euo pipefail
log=$1 out=$2 title=$3
shift 3
[ "$1" = "--" ] && shift
export DRJIT_LIBLLVM_PATH="${DRJIT_LIBLLVM_PATH:-$(bash .ci/find_llvm.sh)}"
cache=$(mktemp -d)
{
  echo "# $title, cold cache ($cache, empty), $(date -u +%FT%TZ)"
  echo "# commit $(git rev-parse --short HEAD)$(git diff --quiet HEAD -- sb_mitsuba scenes pyproject.toml || echo +dirty); $(nproc) CPUs; load before: $(cut -d' ' -f1-3 /proc/loadavg)"
  echo "# CPU: $(lscpu | awk -F': *' '/^Model name/ {n=$2} /^CPU family/ {f=$2} /^Model:/ {m=$2} END {print n ", family " f " model " m}'); ISA caps: ATEN_CPU_CAPABILITY=${ATEN_CPU_CAPABILITY:-none} ONEDNN_MAX_CPU_ISA=${ONEDNN_MAX_CPU_ISA:-none}"
  echo "# progress bars reduced to their final state"
} > "$log"
SB_MITSUBA_CACHE="$cache" /usr/bin/time -v "$@" 2>&1 | tr '\r' '\n' \
  | awk '/it\/s|s\/it/ {last[$1" "$2]=$0; next} {print} END {for (k in last) print last[k]}' >> "$log"
.venv/bin/python - "$out/run.json" >> "$log" <<'PY'
import json, sys
d = json.load(open(sys.argv[1]))
print("seconds per phase:", json.dumps(d["seconds"]))
print("peak RSS MiB per phase:", json.dumps(d["peak_rss_mib"]))
PY
echo "# load after: $(cut -d' ' -f1-3 /proc/loadavg)" >> "$log"
