//! The AFL++ entry point (cargo-afl): one target, named by `OPG_FUZZ_TARGET`, driven by
//! coverage-guided AFL++ under the same allocation bound as the mutation runner. An
//! over-allocation aborts, which AFL++ counts as a crash.
//!
//! ```text
//! cargo afl build --release -p opg-fuzz --no-default-features --features afl
//! OPG_FUZZ_TARGET=batch cargo afl fuzz -i SEEDS -o OUT target/release/opg-fuzz-afl
//! ```
//! (`scripts/fuzz.sh --afl` does both, with seeds written by `opg-fuzz seeds`.)

fn main() {
    let name = std::env::var("OPG_FUZZ_TARGET").unwrap_or_default();
    let Some(target) = opg_fuzz::targets::find(&name) else {
        let names: Vec<&str> = opg_fuzz::targets::all().iter().map(|t| t.name).collect();
        eprintln!(
            "OPG_FUZZ_TARGET={name:?} is not one of {}",
            names.join(", ")
        );
        std::process::exit(2);
    };
    afl::fuzz!(|data: &[u8]| {
        let bound = (target.bound)(data);
        // AFL++ sees a panic as a crash: no catch_unwind here.
        opg_fuzz::alloc::limited(bound, || (target.run)(data));
    });
}
