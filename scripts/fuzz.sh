#!/usr/bin/env bash
# Fuzzes OPG's decoders of outside bytes (crate fuzz/, issue #19).
#
#   bash scripts/fuzz.sh [--seconds S] [--execs N] [--target NAME]... [--seed S]
#       every target (or those whose name contains NAME) with the deterministic mutation
#       runner, S seconds or N executions each, whichever comes first; prints target,
#       executions, executions/s, accepted inputs, crashes. Crash inputs go to
#       fuzz/crashes/<target>/; exits 1 if there is any.
#   bash scripts/fuzz.sh --afl [--seconds S] [--target NAME]...
#       the same targets under AFL++ (cargo-afl, coverage-guided), S seconds each; only the
#       targets that link neither libtorch nor the simulator. Installs cargo-afl and builds
#       AFL++ once per machine (idempotent).
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/env.sh
opg_env

afl=0
seconds=10
args=()
targets=()
while [ $# -gt 0 ]; do
    case "$1" in
        --afl) afl=1; shift ;;
        --seconds) seconds="$2"; args+=("$1" "$2"); shift 2 ;;
        --target) targets+=("$2"); args+=("$1" "$2"); shift 2 ;;
        *) args+=("$1"); shift ;;
    esac
done

if [ "$afl" = 0 ]; then
    cargo build --release --locked -p opg-fuzz --bin opg-fuzz
    exec "$CARGO_TARGET_DIR/release/opg-fuzz" run "${args[@]}"
fi

# --- AFL++ -----------------------------------------------------------------------------------
if ! cargo afl --version >/dev/null 2>&1; then
    opg_log "installing cargo-afl (once per machine)"
    cargo install --locked cargo-afl
fi
# Builds AFL++ for this toolchain; a second run says it is already built, which is fine.
if ! out="$(cargo afl config --build 2>&1)"; then
    case "$out" in
        *"already built"*) ;;
        *) printf '%s\n' "$out" >&2; opg_log "building AFL++ failed"; exit 1 ;;
    esac
fi
# Instrumented builds go to their own folder: they must not replace the plain artifacts.
afl_target="$CARGO_TARGET_DIR/afl"
CARGO_TARGET_DIR="$afl_target" cargo afl build --release --locked -p opg-fuzz \
    --no-default-features --features afl
bin="$afl_target/release"
work="$CARGO_TARGET_DIR/afl-runs"
mkdir -p "$work"
# AFL++ refuses to start on machines that pipe core dumps elsewhere or scale CPU frequency;
# neither matters for finding crashes.
export AFL_SKIP_CPUFREQ=1 AFL_I_DONT_CARE_ABOUT_MISSING_CRASHES=1 AFL_NO_UI=1

printf '%-18s %12s %10s %10s %8s\n' target execs exec/s corpus crashes
failed=0
for name in $("$bin/opg-fuzz" list | awk '{print $1}'); do
    if [ ${#targets[@]} -gt 0 ]; then
        keep=0
        for t in "${targets[@]}"; do case "$name" in *"$t"*) keep=1 ;; esac; done
        [ "$keep" = 1 ] || continue
    fi
    rm -rf "$work/$name"
    "$bin/opg-fuzz" seeds --target "$name" --out "$work/$name/in"
    OPG_FUZZ_TARGET="$name" cargo afl fuzz -V "$seconds" -i "$work/$name/in" \
        -o "$work/$name/out" "$bin/opg-fuzz-afl" >"$work/$name/afl.log" 2>&1 || {
        tail -n 20 "$work/$name/afl.log" >&2
        opg_log "afl-fuzz failed for $name (log: $work/$name/afl.log)"
        failed=1
        continue
    }
    stats="$work/$name/out/default/fuzzer_stats"
    stat() { awk -F: -v k="$1" '$1 ~ "^"k" *$" {gsub(/ /, "", $2); print $2}' "$stats"; }
    execs="$(stat execs_done)"
    run_time="$(stat run_time)"
    rate="$(awk -v e="$execs" -v s="$run_time" 'BEGIN { printf "%.0f", (s > 0 ? e / s : 0) }')"
    crashes="$(stat saved_crashes)"
    printf '%-18s %12s %10s %10s %8s\n' "$name" "$execs" "$rate" "$(stat corpus_count)" "$crashes"
    if [ "${crashes:-0}" != 0 ]; then
        echo "crash $name: inputs in $work/$name/out/default/crashes/"
        failed=1
    fi
done
exit "$failed"
