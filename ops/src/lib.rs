//! # opg-ops — running OPG
//!
//! Owns `opg-launch`, which starts replay, learner and N actors as child processes, supervises
//! them, shows live progress and stops them cleanly, and the deployment files (Prometheus,
//! Grafana, multi-node manifests).
//!
//! Depends on `opg-common`; talks to the other processes only through their command lines,
//! iceoryx2 services and metrics endpoints, never by linking them.
//!
//! # Layout
//! - [`launch`]: the `opg-launch` command line and its checks.
//! - [`supervisor`]: child processes, restarts, progress, orderly stop.

pub mod launch;
pub mod supervisor;
