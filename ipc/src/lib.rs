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
//! - [`metrics`]: the `/metrics` endpoint.
//! - [`shutdown`]: SIGINT, SIGTERM or a vanished supervisor → one flag.

pub mod broadcast;
pub mod learner_protocol;
pub mod metrics;
pub mod replay_protocol;
pub mod services;
pub mod shutdown;
pub mod wire;
