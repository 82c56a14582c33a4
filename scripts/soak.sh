#!/usr/bin/env bash
# The replay soak (issue #19): a million inserts from two writer processes through an
# `opg-replay` process held at capacity (5,000 items: evictions from the first few seconds on)
# while a sampler draws batches and sends priorities, the service's items, stored bytes and
# resident memory traced every 30 s. Prints the bench report; its "bounded" object compares
# the memory when the store first filled with the most it took afterwards.
# Usage: bash scripts/soak.sh [inserts] [report.json]   (about 20 minutes on 2 cores)
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/env.sh
opg_env
inserts="${1:-1000000}"
report="${2:-runs/soak/report.json}"
mkdir -p "$(dirname "$report")"
cargo build --release --locked -p opg-replay --bins
config="$(mktemp --suffix .toml)"
trap 'rm -f "$config"' EXIT
printf '[replay]\ncapacity_items = 5000\n' > "$config"
./target/release/opg-replay --config "$config" bench --items "$inserts" --insert-rate 0 \
    --seconds 86400 --trace-every 30 | tee "$report"
