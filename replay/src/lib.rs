//! # opg-replay — owns the experience
//!
//! The replay service takes transitions from many actor processes over an iceoryx2 pub-sub
//! service, stores them compressed with byte and item capacities and FIFO eviction, samples
//! prioritised (sum-tree) or uniform batches per primitive for the learner, takes priority
//! updates back, rate-limits sampling against inserts, snapshots to the run directory and
//! restores on start.
//!
//! Depends on `opg-common` (wire format, configuration) and iceoryx2; must link neither tch
//! nor rapier.
//!
//! # Layout
//! - [`sum_tree`]: the prefix-sum tree behind proportional sampling.
//! - [`store`]: the ring of compressed items, samplers, priority updates.
//! - [`rate_limiter`]: Reverb's sample-to-insert ratio.
//! - [`bench`]: `opg-replay bench` and its writer and sampler processes.
//! - [`client`]: the actor's adder and the learner's sampler.
//! - [`service`]: the service loop over iceoryx2.
//! - [`metrics`]: its Prometheus metrics.
//! - [`snapshot`]: crash-consistent snapshots and their restore.

/// `expr?` with an iceoryx2 error turned into an [`opg_ipc::services::IpcError`] naming what was
/// being done. Defined before the modules so all of them can use it.
macro_rules! ipc_try {
    ($e:expr, $what:expr) => {
        $e.map_err(|e| opg_ipc::services::IpcError {
            what: $what.to_string(),
            detail: format!("{e:?}"),
        })?
    };
}

pub mod bench;
pub mod client;
pub mod metrics;
pub mod rate_limiter;
pub mod service;
pub mod snapshot;
pub mod store;
pub mod sum_tree;
