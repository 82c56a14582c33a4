#!/usr/bin/env bash
# The chaos run (issue #19): `opg-launch` on the smoke profile (periodic replay snapshots every
# 10 s) for 10 minutes while `opg-chaos` SIGKILLs an actor, replay, the learner, the evaluator
# or the launcher (then `--resume`) every 30–60 s, checking after each kill that training went
# on and its counters did not go back, and at the end that every checkpoint and the snapshot
# read back whole. Prints the JSON report (also saved beside the run); exits 1 on a failed check.
# With `--across-hosts` after the arguments, a learner host and an actor host on loopback, and
# the victims add both bridges and the whole actor host (then started again).
# Usage: bash scripts/chaos.sh [minutes] [seed] [run-dir] [--across-hosts]
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/env.sh
opg_env
minutes="${1:-10}"
seed="${2:-0}"
run_dir="${3:-runs/chaos-$(date +%Y%m%d-%H%M%S)}"
cargo build --release --locked --workspace --bins
./target/release/opg-chaos --config configs/smoke.toml --run-dir "$run_dir" \
    --minutes "$minutes" --seed "$seed" "${@:4}" | tee "$run_dir.report.json"
