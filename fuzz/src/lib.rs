//! # opg-fuzz — every decoder of outside bytes, fuzzed
//!
//! The contract this crate checks: each decoder that reads bytes from outside its process
//! (transition wire records, replay's batches, sample requests and priority updates, the
//! learner's weights and control broadcasts, action reports, replay snapshots, checkpoint
//! `state.json`, amodal manifests and scene files, case files, configs) answers any input with
//! a value or an error — **never a panic, and never more heap than the input's declared
//! limits allow**. Each target states its bound beside it ([`targets`]); a global capping
//! allocator ([`alloc`]) refuses an allocation past it, which aborts the process loudly.
//!
//! Two drivers run the same targets:
//! - [`runner`]: a deterministic in-process mutation runner (seeded; input `i` of a run is a
//!   pure function of the seed and `i`, so a crash that kills the process is found again by
//!   replaying the last stretch). `opg-fuzz run` drives it, `scripts/fuzz.sh` wraps that, and
//!   the crate's test runs every target briefly in CI.
//! - AFL++ through cargo-afl (`src/bin/opg-fuzz-afl.rs`, feature `afl`), coverage-guided, for
//!   the targets that link neither libtorch nor the simulator.
//!
//! Depends on the crates whose decoders it fuzzes; nothing depends on it.
//!
//! # Layout
//! - [`alloc`]: the capping global allocator and the per-execution limit.
//! - [`targets`]: one function per decoder, its allocation bound and its seeds.
//! - [`seeds`]: seed inputs made by the project's own encoders and from shipped files.
//! - [`mutate`]: byte, field and text mutations.
//! - [`runner`]: executions, crash capture, the supervisor that survives aborts.

pub mod alloc;
pub mod mutate;
pub mod runner;
pub mod seeds;
pub mod targets;

pub use targets::Target;
