//! The learner's Prometheus metrics.

use opg_ipc::metrics::{counter_by_label, register};
use prometheus::{
    Gauge, Histogram, HistogramOpts, IntCounter, IntCounterVec, IntGauge, Opts, Registry,
};

/// Every learner metric, registered in one registry.
#[derive(Debug, Clone)]
pub struct LearnerMetrics {
    /// The registry to serve.
    pub registry: Registry,
    /// Updates done.
    pub updates: IntCounter,
    /// Actions by all actors.
    pub global_iteration: IntGauge,
    /// Latest weights version broadcast.
    pub weights_version: IntGauge,
    /// Q-network loss of the last update.
    pub loss: Gauge,
    /// Coordinator loss of the last update with grasps.
    pub coordinator_loss: Gauge,
    /// T_g.
    pub t_g: Gauge,
    /// Mean reward of the last batch.
    pub batch_reward: Gauge,
    /// Seconds per update (decode, forward, backward, step).
    pub update_seconds: Histogram,
    /// Sample requests replay answered without items, by reason.
    pub not_ready: IntCounterVec,
    /// Items left out of a batch (undecodable or not fitting the network).
    pub rejected_items: IntCounter,
    /// Action reports that did not decode.
    pub bad_reports: IntCounter,
    /// Batches from replay that did not decode (skipped).
    pub bad_batches: IntCounter,
    /// Priority updates replay did not take in time (hung); dropped.
    pub dropped_priority_updates: IntCounter,
    /// Periodic checkpoints that failed (training went on).
    pub checkpoint_failures: IntCounter,
    /// Checkpoints written.
    pub checkpoints: IntCounter,
    /// Batch rows whose action a teacher chose (demonstrations, `actor.teacher`), by teacher.
    pub demonstrations: IntCounterVec,
    /// Batch rows that are counterfactual grasp labels (`actor.counterfactual_grasps`).
    pub counterfactual_rows: IntCounter,
    /// Demonstrations ranked above the student's own choice (`learner.teacher_margin_weight`).
    pub margin_rows: IntCounter,
    /// Summed large-margin loss of the last update that had such rows.
    pub margin_loss: Gauge,
}

impl LearnerMetrics {
    /// Creates and registers every metric.
    pub fn new() -> Self {
        let registry = Registry::new();
        let counter = |name: &str, help: &str| register(&registry, IntCounter::new(name, help));
        LearnerMetrics {
            updates: counter("opg_learner_updates_total", "Updates done"),
            global_iteration: register(
                &registry,
                IntGauge::new(
                    "opg_learner_global_iteration",
                    "Actions taken by all actors",
                ),
            ),
            weights_version: register(
                &registry,
                IntGauge::new(
                    "opg_learner_weights_version",
                    "Latest weights version broadcast",
                ),
            ),
            loss: register(
                &registry,
                Gauge::new("opg_learner_loss", "Q-network Huber loss, last update"),
            ),
            coordinator_loss: register(
                &registry,
                Gauge::new(
                    "opg_learner_coordinator_loss",
                    "Coordinator cross-entropy, last update with grasps",
                ),
            ),
            t_g: register(
                &registry,
                Gauge::new("opg_learner_t_g", "Adaptive push threshold T_g"),
            ),
            batch_reward: register(
                &registry,
                Gauge::new("opg_learner_batch_reward", "Mean reward, last batch"),
            ),
            update_seconds: register(
                &registry,
                Histogram::with_opts(
                    HistogramOpts::new("opg_learner_update_seconds", "Seconds per update").buckets(
                        vec![
                            0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0,
                        ],
                    ),
                ),
            ),
            not_ready: register(
                &registry,
                IntCounterVec::new(
                    Opts::new(
                        "opg_learner_batches_not_ready_total",
                        "Sample requests answered without items",
                    ),
                    &["reason"],
                ),
            ),
            rejected_items: counter("opg_learner_rejected_items_total", "Batch items left out"),
            bad_reports: counter(
                "opg_learner_bad_action_reports_total",
                "Action reports that did not decode",
            ),
            checkpoint_failures: counter(
                "opg_learner_checkpoint_failures_total",
                "Periodic checkpoints that failed to write (training went on)",
            ),
            bad_batches: counter(
                "opg_learner_bad_batches_total",
                "Batches from replay that did not decode (skipped)",
            ),
            dropped_priority_updates: counter(
                "opg_learner_dropped_priority_updates_total",
                "Priority updates replay did not take in time (dropped)",
            ),
            checkpoints: counter("opg_learner_checkpoints_total", "Checkpoints written"),
            demonstrations: counter_by_label(
                &registry,
                (
                    "opg_learner_demonstrations_total",
                    "Batch rows whose action a teacher chose, by teacher",
                ),
                "teacher",
                &["planner", "heuristic"],
            ),
            counterfactual_rows: counter(
                "opg_learner_counterfactual_rows_total",
                "Batch rows that are grasps tried on clones of a scene",
            ),
            margin_rows: counter(
                "opg_learner_margin_rows_total",
                "Rewarded demonstrations ranked above the student's own argmax (DQfD margin)",
            ),
            margin_loss: register(
                &registry,
                Gauge::new(
                    "opg_learner_margin_loss",
                    "Large-margin loss of the last update with demonstrations to rank",
                ),
            ),
            registry,
        }
    }
}

impl Default for LearnerMetrics {
    fn default() -> Self {
        Self::new()
    }
}
