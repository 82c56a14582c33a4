//! The replay's Prometheus metrics.

use prometheus::{
    Histogram, HistogramOpts, IntCounter, IntCounterVec, IntGauge, IntGaugeVec, Opts, Registry,
};

use opg_ipc::metrics::register;
use opg_ipc::wire::RejectReason;

/// Every replay metric, registered in one registry.
#[derive(Debug, Clone)]
pub struct ReplayMetrics {
    /// The registry the endpoint serves.
    pub registry: Registry,
    /// Items stored.
    pub items: IntGauge,
    /// Items stored per primitive.
    pub items_by_primitive: IntGaugeVec,
    /// Stored (compressed) bytes.
    pub stored_bytes: IntGauge,
    /// Raw bytes the stored items stand for.
    pub raw_bytes: IntGauge,
    /// Transitions inserted.
    pub inserts: IntCounter,
    /// Items evicted.
    pub evictions: IntCounter,
    /// Items sampled.
    pub samples: IntCounter,
    /// Batches served.
    pub batches: IntCounter,
    /// Messages rejected, by reason.
    pub rejects: IntCounterVec,
    /// Priority updates applied / for items no longer stored.
    pub priority_updates: IntCounterVec,
    /// Publish → sampleable latency.
    pub insert_latency: Histogram,
    /// Request received → batch published.
    pub sample_latency: Histogram,
    /// Times an insert or a sample waited on the rate limiter.
    pub rate_limiter_waits: IntCounterVec,
    /// Snapshots written.
    pub snapshots: IntCounter,
    /// Periodic snapshots that failed (a full disk); the service went on.
    pub snapshot_failures: IntCounter,
    /// Seconds the last snapshot took to write.
    pub snapshot_seconds: prometheus::Gauge,
}

fn latency_buckets() -> Vec<f64> {
    vec![
        1e-4, 2.5e-4, 5e-4, 1e-3, 2.5e-3, 5e-3, 1e-2, 2.5e-2, 5e-2, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0,
    ]
}

impl ReplayMetrics {
    /// Counts one hold of the rate limiter on `side` ("insert" or "sample") the first time a
    /// wait begins: `waiting` is set, and a wait already counted is not counted again.
    pub fn count_wait(&self, side: &str, waiting: &mut bool) {
        if !*waiting {
            self.rate_limiter_waits.with_label_values(&[side]).inc();
            *waiting = true;
        }
    }
    /// Creates and registers every metric.
    pub fn new() -> Self {
        let registry = Registry::new();
        let g = |name: &str, help: &str| register(&registry, IntGauge::new(name, help));
        let c = |name: &str, help: &str| register(&registry, IntCounter::new(name, help));
        let cv = |name: &str, help: &str, label: &str| {
            register(
                &registry,
                IntCounterVec::new(Opts::new(name, help), &[label]),
            )
        };
        let h = |name: &str, help: &str| {
            let opts = HistogramOpts::new(name, help).buckets(latency_buckets());
            register(&registry, Histogram::with_opts(opts))
        };
        let items_by_primitive = register(
            &registry,
            IntGaugeVec::new(
                Opts::new(
                    "opg_replay_items_by_primitive",
                    "Items stored per primitive",
                ),
                &["primitive"],
            ),
        );
        let snapshot_seconds = register(
            &registry,
            prometheus::Gauge::new(
                "opg_replay_snapshot_seconds",
                "Seconds the last snapshot took",
            ),
        );
        let m = ReplayMetrics {
            items: g("opg_replay_items", "Transitions stored"),
            items_by_primitive,
            stored_bytes: g(
                "opg_replay_stored_bytes",
                "Bytes of stored (compressed) messages",
            ),
            raw_bytes: g(
                "opg_replay_raw_bytes",
                "Uncompressed heightmap bytes the stored items stand for",
            ),
            inserts: c("opg_replay_inserts_total", "Transitions inserted"),
            evictions: c("opg_replay_evictions_total", "Items evicted (FIFO)"),
            samples: c("opg_replay_samples_total", "Items sampled"),
            batches: c("opg_replay_batches_total", "Batches served"),
            rejects: cv(
                "opg_replay_rejects_total",
                "Messages rejected, by reason",
                "reason",
            ),
            priority_updates: cv(
                "opg_replay_priority_updates_total",
                "Priority updates by outcome",
                "outcome",
            ),
            insert_latency: h(
                "opg_replay_insert_latency_seconds",
                "Publish to sampleable latency",
            ),
            sample_latency: h(
                "opg_replay_sample_latency_seconds",
                "Sample request to batch published",
            ),
            rate_limiter_waits: cv(
                "opg_replay_rate_limiter_waits_total",
                "Rate limiter holds, by side",
                "side",
            ),
            snapshots: c("opg_replay_snapshots_total", "Snapshots written"),
            snapshot_failures: c(
                "opg_replay_snapshot_failures_total",
                "Periodic snapshots that failed to write (the service went on)",
            ),
            snapshot_seconds,
            registry,
        };
        // Pre-create labelled series so dashboards see zeros rather than gaps.
        for r in RejectReason::ALL {
            m.rejects.with_label_values(&[r.label()]);
        }
        m.rejects.with_label_values(&["protocol"]);
        m.rejects.with_label_values(&["queue_full"]);
        for o in ["applied", "stale"] {
            m.priority_updates.with_label_values(&[o]);
        }
        for s in ["insert", "sample"] {
            m.rate_limiter_waits.with_label_values(&[s]);
        }
        for p in ["push", "grasp"] {
            m.items_by_primitive.with_label_values(&[p]);
        }
        m
    }
}

impl Default for ReplayMetrics {
    fn default() -> Self {
        Self::new()
    }
}
