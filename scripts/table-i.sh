#!/usr/bin/env bash
# The paper's Table I in our simulator (issue #21): `opg-eval compare` over every row's seed-0
# results — the random suites, the occlusion bands and the challenging presets, the same
# trials for every row — with the heuristic first, so that every row is also paired trial by
# trial with the scripted floor; and the two comparison charts.
#
# Usage: bash scripts/table-i.sh [CHARTS_DIR]    (default docs/table-i)
# Environment: EVAL_BIN (default target/release/opg-eval). Reads only committed files: a
# fresh clone prints the same table. A row not measured yet is named and left out.
set -euo pipefail
cd "$(dirname "$0")/.."
charts="${1:-docs/table-i}"
eval_bin="${EVAL_BIN:-target/release/opg-eval}"
rows=(
    results/heuristic-s0                               # the scripted floor (exact masks)
    results/planner-s0                                 # the privileged planner: what each suite allows
    models/recipe-90m-v1/eval/table-i-s0               # OPG with #18's recipe (the shipped policy)
    models/opg-paper-90m-v1/eval/table-i-s0            # OPG as the paper trains it: no teacher, no counterfactual grasps
    models/opg-no-coordinator-90m-v1/eval/table-i-s0   # OPG trained with the higher Q deciding
    models/opg-visible-90m-v1/eval/table-i-s0          # OPG on the visible mask
    models/gti-90m-v2/eval/eval-s0                     # GTI
    models/gti-amodal-90m-v1/eval/eval-s0              # GTI trained on the exact amodal mask, played on the learned one
    models/ge-grasp-90m-v1/eval/eval-s0                # GE-Grasp
)
present=()
missing=()
for row in "${rows[@]}"; do
    if [ -f "$row/results.json" ] || [ -f "$row/results.json.zst" ]; then
        present+=("$row")
    else
        missing+=("$row")
    fi
done
for row in "${missing[@]}"; do
    echo "table-i: not measured yet, left out: $row" >&2
done
mkdir -p "$charts"
"$eval_bin" compare "${present[@]}" --charts "$charts"
if [ ${#missing[@]} -gt 0 ]; then
    echo "table-i: ${#missing[@]} of ${#rows[@]} rows not measured yet (named above)" >&2
fi
