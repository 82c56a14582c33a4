//! # opg-ipc — how OPG processes talk
//!
//! Owns every byte that crosses a process boundary and every iceoryx2 service: the transition
//! wire format and its bounded codec, the learner ↔ replay protocol (sample requests, batches,
//! priorities), the learner's broadcasts (weights, control) and the actors' action reports, the
//! service names, namespaces and QoS, the Prometheus `/metrics` endpoint every process serves,
//! and the shutdown flag every process loop polls.
//!
//! Depends on `opg-common` (the records it encodes, the configuration), iceoryx2, tokio,
//! prometheus, bincode and zstd; must link neither the simulator nor libtorch. The simulator,
//! the networks, the evaluation harness and the amodal module must not depend on this crate.
//!
//! # Layout (the data path of one transition, then of one broadcast)
//! - [`wire`]: a transition ↔ its bytes (header, bincode metadata, one zstd frame, CRC).
//! - [`replay_protocol`]: sample requests, sampled batches, priority updates.
//! - [`learner_protocol`]: weights and control messages, action reports.
//! - [`services`]: iceoryx2 service names, QoS, namespaces, stale-resource cleanup.
//! - [`broadcast`]: weights and control out to the actors, action reports back.
//! - [`bridge_protocol`]: what travels between hosts (data batches, credit, joins, weights
//!   announcements, host metrics); `opg-bridge` carries it over Zenoh.
//! - [`metrics`]: the `/metrics` endpoint.
//! - [`shutdown`]: SIGINT, SIGTERM or a vanished supervisor → one flag.

/// `Debug` for types that hold iceoryx2 ports: the type's name only (the ports' state is large
/// and says nothing a reader of a log needs).
#[macro_export]
macro_rules! debug_by_name {
    ($($t:ty),+ $(,)?) => {
        $(impl std::fmt::Debug for $t {
            fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.debug_struct(stringify!($t)).finish_non_exhaustive()
            }
        })+
    };
}

/// Runs `task` to completion on a single-threaded tokio runtime on a thread of its own named
/// `name`: the async corners of OPG (signals, the metrics endpoint) stay off the sync loops.
pub(crate) fn spawn_on_own_runtime<F>(
    name: &str,
    task: impl FnOnce() -> F + Send + 'static,
) -> std::io::Result<std::thread::JoinHandle<()>>
where
    F: std::future::Future<Output = ()>,
{
    std::thread::Builder::new()
        .name(name.into())
        .spawn(move || {
            tokio::runtime::Builder::new_current_thread()
                .enable_all()
                .build()
                .expect("tokio runtime")
                .block_on(task())
        })
}

pub mod bridge_protocol;
pub mod broadcast;
pub mod learner_protocol;
pub mod metrics;
pub mod replay_protocol;
pub mod services;
pub mod shutdown;
pub mod wire;
