#!/usr/bin/env bash
# How long does `make demo` take from a cold cache, and what does its result score? (README's
# demo timing and its held-out figures; docs/PERFORMANCE.md's demo runs.) Run time: ~1.5 min idle.
# `make demo` (preview preset, scenes/spot + The Starry Night) with a cold cache (a fresh cache
# folder), timed by /usr/bin/time; then `stylebrush eval out/demo` (held-out views, not timed);
# writes the log to benchmarks/demo_log.txt and the run's run.json, with the evaluation, to
# benchmarks/demo_run.json (the figures the README quotes); a NAME suffixes both files
# (demo_log_NAME.txt, demo_run_NAME.json), to keep one record per machine.
#   bash benchmarks/demo_run.sh [NAME]
set -euo pipefail
cd "$(dirname "$0")/.."
tag=${1:+_$1}
source benchmarks/lib/cold_run.sh "benchmarks/demo_log$tag.txt" out/demo "\`make demo\`" -- make demo
SB_MITSUBA_CACHE="$cache" .venv/bin/python -m sb_mitsuba.cli eval out/demo > /dev/null
cp out/demo/run.json "benchmarks/demo_run$tag.json"
rm -rf "$cache"
grep -E "Elapsed|done in|seconds per phase" "benchmarks/demo_log$tag.txt"
