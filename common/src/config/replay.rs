//! The replay service (ARCHITECTURE §2): capacity, sampling, rate limiting, limits.

use serde::{Deserialize, Serialize};

use super::Validator;

/// Which sampler serves batches.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum SamplerKind {
    /// Proportional prioritised replay (sum-tree, α, β).
    Prioritized,
    /// Uniform over stored items.
    Uniform,
}

/// The replay service: storage, sampling, rate limiting, persistence, transport.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ReplayConfig {
    /// Most transitions kept; the oldest are evicted first.
    pub capacity_items: usize,
    /// Most bytes of stored (compressed) messages kept.
    pub capacity_bytes: u64,
    /// Sampler.
    pub sampler: SamplerKind,
    /// Priority exponent α: P(i) ∝ p_i^α.
    pub alpha: f64,
    /// Importance-sampling exponent β: w_i = (N·P(i))^−β, normalised by the batch maximum.
    pub beta: f64,
    /// Added to |δ| so no item's priority reaches zero.
    pub priority_epsilon: f64,
    /// Sampling waits until this many items are stored.
    pub min_size_to_sample: u64,
    /// Target samples per insert (Reverb's SampleToInsertRatio); 0 turns the ratio off.
    pub samples_per_insert: f64,
    /// Allowed deviation from the ratio, in samples, before one side waits.
    pub error_buffer: f64,
    /// Whether the ratio may also hold the actors back (Reverb's two-sided limiter). Default
    /// false: only the learner waits. Held inserts back-pressure the actors through iceoryx2,
    /// which serves publishers in connection order, so under a steady hold the first actor's
    /// transitions always go in and the others' time out (measured: the second of two actors
    /// starved within minutes).
    pub block_inserts: bool,
    /// Seconds between snapshots into the run directory; 0 turns periodic snapshots off.
    pub snapshot_interval_s: u64,
    /// Most actor processes a run may have: the transitions stream's `max_publishers`, and what
    /// every service's node, notifier and listener limits follow (`opg_ipc::services`);
    /// `opg-launch` refuses more actors.
    pub max_publishers: usize,
    /// Most learner processes sampling.
    pub max_samplers: usize,
    /// Largest transition message accepted, bytes (iceoryx2 slice limit).
    pub max_message_bytes: usize,
    /// Prometheus endpoint address. Default "127.0.0.1:0" (loopback, any free port).
    pub metrics_addr: String,
    /// Seed of the sampler's random stream (mixed with the run seed).
    pub seed: u64,
}

impl Default for ReplayConfig {
    fn default() -> Self {
        Self {
            capacity_items: 50_000,
            capacity_bytes: 3 << 30,
            sampler: SamplerKind::Prioritized,
            alpha: 0.6,
            beta: 0.4,
            priority_epsilon: 1e-3,
            min_size_to_sample: 64,
            samples_per_insert: 16.0,
            error_buffer: 1024.0,
            block_inserts: false,
            snapshot_interval_s: 60,
            max_publishers: 64,
            max_samplers: 2,
            max_message_bytes: 4 << 20,
            metrics_addr: "127.0.0.1:0".into(),
            seed: 0,
        }
    }
}

impl ReplayConfig {
    /// Checks this section's rules that serde cannot express, each broken one into `v`.
    pub(crate) fn validate(&self, v: &mut Validator) {
        let r = self;
        if r.capacity_items == 0 || r.capacity_items > 1 << 26 {
            v.fail("replay.capacity_items", "must be in 1..=67108864");
        }
        if (r.capacity_items as u64) < r.min_size_to_sample {
            v.fail(
                "replay.min_size_to_sample",
                "must not exceed replay.capacity_items",
            );
        }
        if r.capacity_bytes < 1 << 20 {
            v.fail("replay.capacity_bytes", "must be at least 1 MiB");
        }
        if !(r.alpha.is_finite() && (0.0..=1.0).contains(&r.alpha)) {
            v.fail("replay.alpha", "must be in [0, 1]");
        }
        if !(r.beta.is_finite() && (0.0..=1.0).contains(&r.beta)) {
            v.fail("replay.beta", "must be in [0, 1]");
        }
        if !(r.priority_epsilon.is_finite() && r.priority_epsilon > 0.0) {
            v.fail("replay.priority_epsilon", "must be a finite number > 0");
        }
        if !(r.samples_per_insert.is_finite() && r.samples_per_insert >= 0.0) {
            v.fail("replay.samples_per_insert", "must be a finite number >= 0");
        }
        if !(r.error_buffer.is_finite() && r.error_buffer >= 1.0) {
            v.fail("replay.error_buffer", "must be a finite number >= 1");
        }
        if r.max_publishers == 0 || r.max_publishers > 1024 {
            v.fail("replay.max_publishers", "must be in 1..=1024");
        }
        if r.max_samplers == 0 || r.max_samplers > 64 {
            v.fail("replay.max_samplers", "must be in 1..=64");
        }
        if r.max_message_bytes < 4096 || r.max_message_bytes > 64 << 20 {
            v.fail("replay.max_message_bytes", "must be in 4096..=67108864");
        }
        v.socket_address("replay.metrics_addr", &r.metrics_addr, "127.0.0.1:9100");
    }
}
