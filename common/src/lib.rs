//! # opg-common — the vocabulary every OPG process shares
//!
//! Owns the configuration schema (one TOML document, validated at the boundary, the default
//! profile embedded), the command-line flags every binary has, and the shared error types.
//! Later issues add the wire types and codec, the iceoryx2 service names and metrics here.
//!
//! Must not depend on the simulator (rapier), on libtorch (tch) or on any process crate: every
//! other crate depends on this one.
//!
//! # Layout
//! - [`config`]: the schema, defaults, parsing and validation.
//! - [`cli`]: `--config` / `--print-config`, exit codes, tracing set-up.
//! - [`error`]: the error type, [`ConfigError`].

pub mod cli;
pub mod config;
pub mod error;

pub use config::Config;
pub use error::ConfigError;
