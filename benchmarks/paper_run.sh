#!/usr/bin/env bash
# How long does a real `paper`-preset run take on this CPU, phase by phase? (docs/PERFORMANCE.md,
# "Paper preset"; prints the log's last lines.) Run time: 7–25 min idle on 2 cores.
# One real `paper`-preset run of scenes/spot with The Starry Night, cold caches (a fresh
# cache folder), timed by /usr/bin/time; writes the log to benchmarks/paper_run_log.txt; a NAME
# suffixes it (paper_run_log_NAME.txt), to keep one record per machine.
#   bash benchmarks/paper_run.sh [NAME]
set -euo pipefail
cd "$(dirname "$0")/.."
tag=${1:+_$1}
source benchmarks/lib/cold_run.sh "benchmarks/paper_run_log$tag.txt" out/paper \
  "paper preset, scenes/spot + starry_night" -- \
  .venv/bin/python -m sb_mitsuba.cli run scenes/spot/spot.xml \
  --style scenes/styles/starry_night.jpg --preset paper --out out/paper --force
rm -rf "$cache"
tail -12 "benchmarks/paper_run_log$tag.txt"
