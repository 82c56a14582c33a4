//! # opg-common — the vocabulary every OPG crate shares
//!
//! Owns the configuration (one TOML document, validated at the boundary, the default profile
//! embedded), where the default profile departs from the paper, the command-line flags every
//! binary has, the training schedule, the rewards and TD target, the coordinator's features,
//! and the records that cross every boundary: the action vocabulary and the transition.
//!
//! Must not depend on the simulator (rapier), on libtorch (tch), on any IPC (iceoryx2, tokio,
//! prometheus) or on any other OPG crate: every other crate depends on this one, and the
//! simulator and the evaluation harness must stay light.
//!
//! # Layout
//! - [`config`]: the schema, defaults, parsing and validation.
//! - [`departures`]: where the default profile departs from the paper, one key each.
//! - [`action`]: push or grasp, where and at which rotation.
//! - [`transition`]: one transition's record (action, outcome facts, ids, Q values, heightmaps).
//! - [`coordinator`]: the coordinator's features, shared by actors and learner.
//! - [`rewards`]: rewards, the adaptive threshold T_g and the TD target.
//! - [`schedule`]: stage, ε, curriculum and target selection at a global iteration.
//! - [`cli`]: `--config` / `--print-config`, exit codes, tracing set-up.
//! - [`seeds`]: SplitMix64 seed streams; [`memory`]: peak resident memory for benchmarks.
//! - [`error`]: the error type, [`ConfigError`].

pub mod action;
pub mod cli;
pub mod config;
pub mod coordinator;
pub mod departures;
pub mod error;
pub mod files;
pub mod gti;
pub mod memory;
pub mod rewards;
pub mod schedule;
pub mod seeds;
pub mod transition;

pub use config::Config;
pub use error::ConfigError;
