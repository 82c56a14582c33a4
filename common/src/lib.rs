//! # opg-common — the vocabulary every OPG process shares
//!
//! Owns the configuration schema (one TOML document, validated at the boundary, the default
//! profile embedded), the command-line flags every binary has, and the shared error types.
//! It also owns the wire formats and their codecs (transitions, replay and learner protocols),
//! the iceoryx2 service names and QoS, the training schedule and the metrics endpoint.
//!
//! Must not depend on the simulator (rapier), on libtorch (tch) or on any process crate: every
//! other crate depends on this one.
//!
//! # Layout
//! - [`config`]: the schema, defaults, parsing and validation.
//! - [`departures`]: where the default profile departs from the paper, one key each.
//! - [`coordinator`]: the coordinator's features, shared by actors and learner.
//! - [`cli`]: `--config` / `--print-config`, exit codes, tracing set-up.
//! - [`error`]: the error type, [`ConfigError`].
//! - [`ipc`]: iceoryx2 service names, QoS, namespaces, stale-resource cleanup.
//! - [`replay_protocol`]: sample requests, batches, priority updates.
//! - [`learner_protocol`]: weights and control broadcasts, actors' action reports.
//! - [`rewards`]: rewards, the adaptive threshold T_g and the TD target.
//! - [`schedule`]: stage, ε, curriculum and target selection at a global iteration.
//! - [`metrics`]: the Prometheus `/metrics` endpoint every process serves.
//! - [`wire`]: the transition wire format and its bounded codec.

pub mod cli;
pub mod config;
pub mod coordinator;
pub mod departures;
pub mod error;
pub mod ipc;
pub mod learner_protocol;
pub mod metrics;
pub mod replay_protocol;
pub mod rewards;
pub mod schedule;
pub mod wire;

pub use config::Config;
pub use error::ConfigError;
