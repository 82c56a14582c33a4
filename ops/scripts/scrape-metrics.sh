#!/usr/bin/env bash
# Appends every process's Prometheus metrics of a running launch to RUN_DIR/metrics/<process>.prom
# every INTERVAL seconds (default 60), each scrape headed by "# scraped <unix seconds>", until the
# launch's targets stop answering. The counters of a finished run are then in its last scrape:
# labels per second of actor CPU, teacher decisions, batch shares, peak memory.
# Usage: bash ops/scripts/scrape-metrics.sh RUN_DIR [INTERVAL]
set -euo pipefail
run_dir=${1:?usage: scrape-metrics.sh RUN_DIR [INTERVAL]}
interval=${2:-60}
targets="$run_dir/prometheus-targets.json"
for _ in $(seq 1 120); do [[ -s "$targets" ]] && break; sleep 1; done
[[ -s "$targets" ]] || { echo "scrape-metrics: no $targets after 120 s" >&2; exit 1; }
mkdir -p "$run_dir/metrics"
while true; do
  answered=0
  # One "process address" pair per line.
  while read -r process address; do
    if body=$(curl -sf --max-time 5 "http://$address/metrics"); then
      { echo "# scraped $(date +%s)"; echo "$body"; } >> "$run_dir/metrics/$process.prom"
      answered=1
    fi
  done < <(python3 -c '
import json, sys
for t in json.load(open(sys.argv[1])):
    for a in t["targets"]:
        print(t["labels"]["process"], a)' "$targets")
  [[ $answered == 1 ]] || break
  sleep "$interval"
done
