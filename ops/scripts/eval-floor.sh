#!/usr/bin/env bash
# The scripted floor and the planner on every suite (issue #16's figures): the heuristic and
# the planner on `all` and on the plain GTI presets, for each seed given, then the planner's
# failed trials (at most 20 per suite) retried at 4× its budget and depth 3, for the first seed.
#
# Usage: bash ops/scripts/eval-floor.sh OUT_DIR [SEED ...]    (default seeds: 0 7000)
# Environment: WORKERS (default 2), PLANNER_TRIALS (trials per random/occlusion group for the
# planner; default 100), EVAL_BIN (default target/release/opg-eval).
# Long: on the 2-core machine about 25 minutes per seed. Not part of the test command.
set -euo pipefail
cd "$(dirname "$0")/../.."
out="${1:?usage: eval-floor.sh OUT_DIR [SEED ...]}"
shift
seeds=("$@")
if [ ${#seeds[@]} -eq 0 ]; then seeds=(0 7000); fi
workers="${WORKERS:-2}"
planner_trials="${PLANNER_TRIALS:-100}"
eval_bin="${EVAL_BIN:-target/release/opg-eval}"
mkdir -p "$out"
# The plain coordination presets (GTI built them to test its coordinator) and all twelve.
presets="$out/coordination-presets"
mkdir -p "$presets"
cp data/gti/preset/coordination-*.txt "$presets/"
bigger="$out/planner-4x-depth3.toml"
printf '[planner]\nbudget_scale = 4.0\ndepth = 3\n' >"$bigger"

for seed in "${seeds[@]}"; do
    s="$out/seed-$seed"
    mkdir -p "$s"
    run() { # NAME ARGS...: one opg-eval run, logged, skipped when it already finished
        local name="$1"
        shift
        if [ -f "$s/$name/results.json" ]; then return 0; fi
        rm -rf "${s:?}/$name"
        echo "== seed $seed: $name" >&2
        "$eval_bin" "$@" --seed "$seed" --workers "$workers" --out "$s/$name" 2>&1 |
            grep -v '^\s*$' | tee "$s/$name.log"
    }
    run heuristic --policy heuristic --suite all
    run heuristic-presets --policy heuristic --suite "cases:$presets"
    run heuristic-gti-all --policy heuristic --suite cases:data/gti/preset
    run planner --policy planner --suite random-15,random-30,random-30-hard,occlusion \
        --trials "$planner_trials"
    run planner-challenging --policy planner --suite challenging
    run planner-presets --policy planner --suite "cases:$presets"
    run planner-gti-all --policy planner --suite cases:data/gti/preset
    # The planner's failures (at most 20 per suite) retried at 4x budget, depth 3: first seed only.
    if [ "$seed" != "${seeds[0]}" ]; then continue; fi
    for r in planner planner-challenging planner-presets; do
        retry="$s/$r-retry"
        if [ -f "$retry/results.json" ]; then continue; fi
        suites=$(python3 -c 'import json,sys; print(",".join(x["suite"] for x in json.load(open(sys.argv[1]))["suites"]))' "$s/$r/results.json")
        echo "== seed $seed: $r retried at 4x, depth 3" >&2
        "$eval_bin" --config "$bigger" --policy planner --suite "$suites" \
            --retry-failed "$s/$r" --workers "$workers" --out "$retry" 2>&1 |
            grep -v '^\s*$' | tee "$retry.log"
    done
done
echo "done: $out" >&2
