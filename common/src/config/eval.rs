//! The learning-curve evaluator and the fixed-seed trials' limits.

use serde::{Deserialize, Serialize};

use super::Validator;

/// Evaluation during training: the learning curve (ARCHITECTURE §7's random-15 protocol).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EvalConfig {
    /// A learning-curve point every this many global iterations; 0: no evaluator.
    pub every_iterations: u64,
    /// Trials per point. Default 20 (the paper's protocol runs 100; opg-eval does).
    pub trials: u32,
    /// Objects per scene.
    pub objects: usize,
    /// Actions per trial at most.
    pub max_actions: u32,
    /// A trial ends after this many failed actions in a row.
    pub max_consecutive_failures: u32,
    /// Seed of trial 0; trial i uses seed + i, the same at every point.
    pub seed: u64,
    /// Test-time learning, as the VPG lineage tests: after each action of a trial, one plain
    /// SGD step at this rate on that action's TD target (the training reward with the
    /// learner's T_g; grasp twins as `learner.grasp_twins`), on a copy of the weights that
    /// lives for that trial only, so trials stay independent and reproducible. Without it a
    /// greedy policy repeats a failed grasp on an unchanged scene until the trial ends. 0: the
    /// weights stay frozen.
    pub test_time_learning_rate: f64,
}

impl Default for EvalConfig {
    fn default() -> Self {
        Self {
            every_iterations: 500,
            trials: 20,
            objects: 15,
            max_actions: 5,
            max_consecutive_failures: 5,
            seed: 1000,
            test_time_learning_rate: 0.0,
        }
    }
}

impl EvalConfig {
    /// Checks this section's rules that serde cannot express, each broken one into `v`.
    pub(crate) fn validate(&self, v: &mut Validator) {
        let e = self;
        if e.trials == 0 {
            v.fail("eval.trials", "must be at least 1");
        }
        if e.objects == 0 || e.objects > 64 {
            v.fail("eval.objects", "must be in 1..=64");
        }
        if e.max_actions == 0 || e.max_consecutive_failures == 0 {
            v.fail(
                "eval.max_actions",
                "and eval.max_consecutive_failures must be at least 1",
            );
        }
        if !(e.test_time_learning_rate.is_finite()
            && (0.0..=1.0).contains(&e.test_time_learning_rate))
        {
            v.fail("eval.test_time_learning_rate", "must be a number in [0, 1]");
        }
    }
}
