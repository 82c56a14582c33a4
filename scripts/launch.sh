#!/usr/bin/env bash
# The main job: sets up what the build needs (idempotent), builds, and runs opg-launch on the
# embedded default config. Usage: bash scripts/launch.sh --actors 2 [opg-launch flags]
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/env.sh
opg_env
cargo build --release --locked --workspace --bins
exec "$CARGO_TARGET_DIR/release/opg-launch" "$@"
