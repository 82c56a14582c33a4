//! The actor's Prometheus metrics.

use std::collections::VecDeque;
use std::sync::Mutex;

use opg_ipc::metrics::{counter_by_label, register};
use prometheus::{Counter, CounterVec, Gauge, IntCounter, IntCounterVec, IntGauge, Opts, Registry};

/// Attempts the success-rate gauge looks back over.
pub const SUCCESS_WINDOW: usize = 100;

/// Every actor metric, registered in one registry (labelled with the actor id).
#[derive(Debug)]
pub struct ActorMetrics {
    /// The registry to serve.
    pub registry: Registry,
    /// Actions taken.
    pub actions: IntCounter,
    /// Decisions a teacher made (`actor.teacher`).
    pub teacher_decisions: IntCounter,
    /// Seconds spent per phase: sim (physics, scenes), render (camera, heightmap, exact
    /// masks), amodal (the perceived mask: the amodal module under `learned`), inference,
    /// paced (waiting for the learner), counterfactual (grasps on clones), counterfactual_push
    /// (pushes on clones, their observations included: these overlap render, amodal and
    /// inference), push_check (the grasp that checks a push), teacher (its decisions,
    /// `actor.teacher`).
    pub phase_seconds: CounterVec,
    /// Target attempts by result.
    pub attempts: IntCounterVec,
    /// Grasps by what they did: target (grasped it), other_object (grasped another),
    /// inside_mask (missed, but inside the target's amodal mask), outside (missed elsewhere).
    pub grasps: IntCounterVec,
    /// Counterfactual grasps tried on clones (`actor.counterfactual_grasps`), by result:
    /// target (retrieved it on the clone) or miss.
    pub counterfactual_grasps: IntCounterVec,
    /// Counterfactual pushes tried on clones (`actor.counterfactual_pushes`).
    pub counterfactual_pushes: IntCounter,
    /// Grasps that checked what a push enabled (`method.push_reward_checked`: the policy's best
    /// grasp after an executed or counterfactual push, and under `push_reward_relative` before
    /// it, on a clone), by result: target or miss.
    pub push_checks: IntCounterVec,
    /// Success rate over the last [`SUCCESS_WINDOW`] attempts.
    pub success_rate: Gauge,
    /// Weights version in use.
    pub weights_version: IntGauge,
    /// Versions behind the newest the learner announced.
    pub policy_lag: IntGauge,
    /// Scenes dropped after the first.
    pub scenes: IntCounter,
    /// Broadcasts skipped (`opg_actor_rejected_broadcasts_total{message}`).
    pub rejected: IntCounterVec,
    recent: Mutex<VecDeque<bool>>,
}

impl ActorMetrics {
    /// Creates and registers every metric.
    pub fn new(actor_id: u32) -> Self {
        let mut labels = std::collections::HashMap::new();
        labels.insert("actor".to_string(), actor_id.to_string());
        let registry = Registry::new_custom(None, Some(labels)).expect("valid registry");
        let phase_seconds: CounterVec = register(
            &registry,
            CounterVec::new(
                Opts::new("opg_actor_phase_seconds_total", "Seconds per phase"),
                &["phase"],
            ),
        );
        let attempts = counter_by_label(
            &registry,
            ("opg_actor_attempts_total", "Target attempts by result"),
            "result",
            &["retrieved", "failed"],
        );
        for p in [
            "sim",
            "render",
            "amodal",
            "inference",
            "restrictions",
            "paced",
            "counterfactual",
            "counterfactual_push",
            "push_check",
            "teacher",
        ] {
            phase_seconds.with_label_values(&[p]);
        }
        let grasps: IntCounterVec = register(&registry, IntCounterVec::new(
            Opts::new(
                "opg_actor_grasps_total",
                "Grasps by what they did, and whether the argmax, exploration or a teacher placed them"
            ),
            &["result", "placed_by"]
        ));
        for r in ["target", "other_object", "inside_mask", "outside"] {
            for how in ["argmax", "explored", "teacher"] {
                grasps.with_label_values(&[r, how]);
            }
        }
        let counterfactual_grasps = counter_by_label(
            &registry,
            (
                "opg_actor_counterfactual_grasps_total",
                "Grasps tried on clones of the scene and sent as labels, by result",
            ),
            "result",
            &["target", "miss"],
        );
        let push_checks = counter_by_label(
            &registry,
            (
                "opg_actor_push_checks_total",
                "Grasps tried on a clone around a push to check what it enabled, by result",
            ),
            "result",
            &["target", "miss"],
        );
        ActorMetrics {
            push_checks,
            counterfactual_pushes: register(
                &registry,
                IntCounter::new(
                    "opg_actor_counterfactual_pushes_total",
                    "Pushes tried on clones of the scene and sent as labels",
                ),
            ),
            rejected: opg_ipc::broadcast::rejected_broadcasts(
                &registry,
                "opg_actor_rejected_broadcasts_total",
            ),
            counterfactual_grasps,
            actions: register(
                &registry,
                IntCounter::new("opg_actor_actions_total", "Actions taken"),
            ),
            teacher_decisions: register(
                &registry,
                IntCounter::new(
                    "opg_actor_teacher_decisions_total",
                    "Actions a teacher chose instead of the policy",
                ),
            ),
            phase_seconds,
            attempts,
            grasps,
            success_rate: register(
                &registry,
                Gauge::new(
                    "opg_actor_success_rate",
                    "Target retrieved, fraction of the last 100 attempts",
                ),
            ),
            weights_version: register(
                &registry,
                IntGauge::new("opg_actor_weights_version", "Weights version in use"),
            ),
            policy_lag: register(
                &registry,
                IntGauge::new(
                    "opg_actor_policy_lag_versions",
                    "Versions behind the newest the learner announced",
                ),
            ),
            scenes: register(
                &registry,
                IntCounter::new("opg_actor_scenes_total", "Scenes dropped"),
            ),
            recent: Mutex::new(VecDeque::with_capacity(SUCCESS_WINDOW)),
            registry,
        }
    }

    /// The seconds counter of one phase.
    pub fn seconds(&self, phase: &str) -> Counter {
        self.phase_seconds.with_label_values(&[phase])
    }

    /// Books one attempt.
    pub fn record_attempt(&self, retrieved: bool) {
        self.attempts
            .with_label_values(&[if retrieved { "retrieved" } else { "failed" }])
            .inc();
        let mut r = self.recent.lock().expect("not poisoned");
        if r.len() == SUCCESS_WINDOW {
            r.pop_front();
        }
        r.push_back(retrieved);
        let ok = r.iter().filter(|&&x| x).count();
        self.success_rate.set(ok as f64 / r.len() as f64);
    }
}
