//! The cross-host link (`opg-bridge`, ARCHITECTURE §8): how an actor host batches what its
//! actors produce for the learner host, and how far it may run ahead of the learner host's
//! acknowledgements.

use serde::{Deserialize, Serialize};

use super::Validator;

/// Largest batch a bridge sends, bytes (the receiver refuses larger ones).
pub const MAX_BRIDGE_BATCH_BYTES: u64 = 16 << 20;

/// The cross-host link.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BridgeConfig {
    /// An actor host sends a batch once it holds this many bytes of transitions and reports
    /// (Zenoh fragments larger messages itself; about 1–4 MB keeps per-message costs small).
    pub batch_bytes: u64,
    /// ... or once its oldest item has waited this long, ms.
    pub linger_ms: u64,
    /// Batches an actor host may have sent and not yet had acknowledged: the learner host
    /// grants this much credit beyond what it has handed to replay, so a slow replay holds
    /// the senders (and through them the actors) instead of anything being dropped.
    pub credit_batches: u32,
    /// An unacknowledged batch is sent again (same sequence number; the receiver drops
    /// repeats) after this long, ms: a link that broke and came back loses nothing.
    pub resend_after_ms: u64,
    /// How long an actor host waits for the learner host's answer to a join or a weights
    /// fetch before it asks again, ms.
    pub query_timeout_ms: u64,
    /// How often an actor host sends its processes' metrics to the learner host, ms.
    pub metrics_every_ms: u64,
    /// The bridge's Prometheus endpoint (loopback by default; the learner host's also serves
    /// the actor hosts' metrics at `/hosts/metrics`).
    pub metrics_addr: String,
}

impl Default for BridgeConfig {
    fn default() -> Self {
        Self {
            batch_bytes: 2 << 20,
            linger_ms: 50,
            credit_batches: 8,
            resend_after_ms: 5000,
            query_timeout_ms: 10_000,
            metrics_every_ms: 5000,
            metrics_addr: "127.0.0.1:0".into(),
        }
    }
}

impl BridgeConfig {
    /// Checks this section's rules that serde cannot express, each broken one into `v`.
    pub(crate) fn validate(&self, v: &mut Validator) {
        let b = self;
        if b.batch_bytes < 4096 || b.batch_bytes > MAX_BRIDGE_BATCH_BYTES {
            v.fail(
                "bridge.batch_bytes",
                &format!("must be in 4096..={MAX_BRIDGE_BATCH_BYTES}"),
            );
        }
        if b.linger_ms == 0 || b.linger_ms > 10_000 {
            v.fail("bridge.linger_ms", "must be in 1..=10000");
        }
        if b.credit_batches == 0 || b.credit_batches > 1024 {
            v.fail("bridge.credit_batches", "must be in 1..=1024");
        }
        if b.resend_after_ms < 100 || b.resend_after_ms > 600_000 {
            v.fail("bridge.resend_after_ms", "must be in 100..=600000");
        }
        if b.query_timeout_ms < 100 || b.query_timeout_ms > 600_000 {
            v.fail("bridge.query_timeout_ms", "must be in 100..=600000");
        }
        if b.metrics_every_ms < 100 || b.metrics_every_ms > 600_000 {
            v.fail("bridge.metrics_every_ms", "must be in 100..=600000");
        }
        v.socket_address("bridge.metrics_addr", &b.metrics_addr, "127.0.0.1:9105");
    }
}
