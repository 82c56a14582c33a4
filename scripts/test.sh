#!/usr/bin/env bash
# The test command: sets up what the build needs (idempotent), builds every binary, runs every
# test. Usage: bash scripts/test.sh [extra cargo test args]
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/env.sh
opg_env
opg_ensure_prometheus
# The multi-process tests run the binaries, so build them first, in the same (release) profile:
# physics in a debug build is ~30× slower, and one profile keeps the libtorch build single.
cargo build --release --locked --workspace --bins
cargo test --release --locked --workspace "$@"
