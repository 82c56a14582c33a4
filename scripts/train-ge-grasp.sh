#!/usr/bin/env bash
# GE-Grasp's evaluators trained in the platform within one wall-clock budget (issue #21): label
# candidates on cloned simulators for GENERATE, then train both evaluators for TRAIN.
#   bash scripts/train-ge-grasp.sh OUT [GENERATE=20m] [TRAIN=70m] [--config FILE]
# Writes OUT/data (the dataset), OUT/checkpoint (for opg-eval --policy ge-grasp), OUT/*.json.
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:?usage: bash scripts/train-ge-grasp.sh OUT [GENERATE=20m] [TRAIN=70m] [--config FILE]}
generate=${2:-20m}
train=${3:-70m}
shift $(( $# < 3 ? $# : 3 ))
source scripts/env.sh
opg_env
cargo build --release --locked -p opg-ge-grasp --bins
bin="$CARGO_TARGET_DIR/release/opg-ge-grasp"
mkdir -p "$out"
"$bin" "$@" generate --out "$out/data" --max-duration "$generate" --seed 1 --workers 2 \
    | tee "$out/generate.json"
"$bin" "$@" train --data "$out/data" --out "$out/checkpoint" --max-duration "$train" --seed 1 \
    | tee "$out/train.json"
