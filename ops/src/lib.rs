//! # opg-ops — running OPG
//!
//! Owns `opg-launch`, which starts replay, learner and N actors as child processes, supervises
//! them, shows live progress and stops them cleanly; `opg-chaos`, which runs a launch while
//! killing its processes and checks that it recovers; and the deployment files (Prometheus,
//! Grafana, multi-node manifests).
//!
//! Depends on `opg-common`; talks to the other processes only through their command lines,
//! iceoryx2 services and metrics endpoints, never by linking them.
//!
//! # Layout
//! - [`launch`]: the `opg-launch` command line and its checks.
//! - [`supervisor`]: child processes, restarts, progress, orderly stop.
//! - [`chaos`]: `opg-chaos`, a launch under SIGKILLs and the checks after each.

pub mod chaos;
pub mod launch;
pub mod supervisor;
