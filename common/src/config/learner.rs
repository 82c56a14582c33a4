//! The learner process: optimiser, batches, targets, extra loss rows, cadence, device.

use serde::{Deserialize, Serialize};

use super::Validator;

/// Longest a sample request may ask replay to hold it, ms (replay refuses longer ones, so a
/// forged request cannot pin a queue slot for days).
pub const MAX_SAMPLE_HOLD_MS: u64 = 60_000;

/// The learner's optimiser.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum OptimizerKind {
    /// SGD with momentum and L2 weight decay, PyTorch's update rule (the VPG lineage).
    Sgd,
    /// Adam with L2 weight decay, PyTorch's update rule.
    Adam,
}

/// Where the TD target's max Q(s′) comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum NextQSource {
    /// The actor's Q maps at s′ (it computes them anyway to choose its next action), recorded
    /// in the transition: no extra forward passes, at most `broadcast_every` updates stale.
    Recorded,
    /// The learner's current network at s′, all rotations and both heads: fresh, but it costs
    /// `rotations` forward passes per item.
    Recompute,
}

/// The learner process: optimisation, cadence, persistence.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LearnerConfig {
    /// "auto" (CUDA when present, else CPU), "cpu", "cuda" or "cuda:N".
    pub device: String,
    /// Transitions per update. Default 8 (the paper leaves it open; VPG used 1).
    pub batch_size: usize,
    /// Optimiser of the Q-networks. Default "adam": the light trunk trains from scratch, and
    /// SGD at the VPG lineage's 1e-4 (made for a pretrained DenseNet; configs/paper.toml)
    /// barely moved it in a 15-minute run.
    pub optimizer: OptimizerKind,
    /// Learning rate of the Q-networks. Default 3e-4 (the VPG lineage: SGD at 1e-4).
    pub learning_rate: f64,
    /// SGD momentum (Adam: β1).
    pub momentum: f64,
    /// L2 weight decay.
    pub weight_decay: f64,
    /// Huber loss threshold δ. Default 1.0 (PyTorch's smooth L1, as VPG).
    pub huber_delta: f64,
    /// Source of max Q(s′) in the TD target.
    pub next_q: NextQSource,
    /// Updates between copies of the Q-networks into a target network; 0: none (the paper's
    /// plain max). With one, s′ is valued by the target network — at the actor's argmax over
    /// both heads (double Q) with `next_q = "recorded"`, by its own max with "recompute".
    /// Default 100: the plain max over 16 × 224² cells sat on spikes ≈ 1 above the 99th
    /// percentile of its map, outside the target, and every TD target bootstrapped from them.
    pub target_network_every: u64,
    /// Adam learning rate of the coordinator.
    pub coordinator_learning_rate: f64,
    /// Successful grasps the coordinator must have trained on before the actors ask it (the
    /// coordinator stage compares Q values until then).
    pub coordinator_min_positives: u64,
    /// Weigh the coordinator's successful grasps by failures / successes so far, so that 0.5
    /// means "better than the average grasp state" rather than "succeeds more often than not"
    /// while grasps mostly fail. Default true; false: the paper's plain cross-entropy.
    pub coordinator_balanced: bool,
    /// Each grasp in a batch also trains its twin turned 180° (rotation k + R/2 at the same
    /// cell, same target): for a parallel-jaw gripper the same physical grasp, which the
    /// network sees as a different input. Not the paper's. Default true: at the centroid of a
    /// random-15 target only 1–3 of 8 distinct rotations retrieve it (measured over 20
    /// scenes: 44 of 160), so the rotation is most of what the grasp head must learn, and each
    /// grasp then teaches both of its rotations.
    pub grasp_twins: bool,
    /// With each grasp row, this many cells outside the target's amodal mask within 12 cells of
    /// the grasp are trained towards 0 at the same rotation — their value under the paper's
    /// reward (outside the mask, not the target, and a grasp's own reward with
    /// `method.grasp_gamma` = 0). Read from the maps the update computes anyway. Not the
    /// paper's. Default 4: with `method.grasp_inside_mask` no grasp outside the mask is ever
    /// executed, so nothing trained the map down there; it stayed high beside the target and 8
    /// of 20 best grasps of a trained policy sat on the mask's outermost ring of cells.
    pub grasp_outside_negatives: usize,
    /// The update computes each row's Q on a crop of its rotated input around the cells it
    /// trains (the executed cell, its outside-mask cells) instead of on the whole map: the same
    /// values and gradients (a test holds it) for a fraction of the work. Applies where a crop is
    /// exact — the light trunk with `network.normalisation = "affine"` — and elsewhere the
    /// learner warns at start and reads the whole map. Not the paper's (whose batch norm sees the whole
    /// map). Default true: a row reads about 144 × 144 of its 320 × 320 input; `opg-learner
    /// bench --iterations 50` (median of three, 2 cores) went from 3.8 to 11 updates/s with
    /// affine normalisation and this together.
    pub loss_crop: bool,
    /// The coordinator also learns from counterfactual grasps (`actor.counterfactual_grasps`)
    /// at the policy's own best grasp, tried on a clone where the policy pushed (or explored).
    /// It otherwise sees the argmax grasp's outcome only in the states where it chose to
    /// grasp: a coordinator that says "push" in a kind of state never learns that grasping
    /// there works. Not the paper's (which has no clones). Default true: the 90-minute run
    /// `models/recipe-90m-v1` trained with it (19,066 coordinator examples against 5,237 in
    /// the 45-minute run without it); no run without it at 90 minutes was made to isolate it.
    pub coordinator_counterfactuals: bool,
    /// Large-margin loss on demonstrations (DQfD, Hester et al. 2018), beside their TD loss: on
    /// a teacher's transition whose action earned a reward (a grasp that took the target, a
    /// push rewarded for enabling a grasp or revealing it), λ · max(0, Q(a_S) + margin −
    /// Q(a_E)) with a_E the teacher's action and a_S the policy's own argmax of that head at
    /// the state as the actor computed it. This is λ (`teacher_margin_weight`); 0: off.
    /// Only rewarded demonstrations are ranked so that the student is never pushed towards
    /// an action whose worth it could not see in the outcome; a teacher's failures train by TD
    /// alone, like the student's own.
    pub teacher_margin_weight: f32,
    /// The margin l(a_E, a) for a ≠ a_E, in Q units (Q_g is about a success probability).
    pub teacher_margin: f32,
    /// Updates between weight broadcasts (K).
    pub broadcast_every: u64,
    /// Updates between checkpoints; 0: only at shutdown.
    pub checkpoint_every: u64,
    /// Checkpoints kept in the run directory (oldest removed).
    pub keep_checkpoints: usize,
    /// How long replay may hold a sample request (rate limiter), ms; at most
    /// [`MAX_SAMPLE_HOLD_MS`].
    pub sample_hold_ms: u64,
    /// libtorch intra-op threads; 0: libtorch's default.
    pub threads: usize,
    /// Prometheus endpoint address. Default "127.0.0.1:0" (loopback, any free port).
    pub metrics_addr: String,
}

impl Default for LearnerConfig {
    fn default() -> Self {
        Self {
            device: "auto".into(),
            batch_size: 8,
            optimizer: OptimizerKind::Adam,
            learning_rate: 3e-4,
            momentum: 0.9,
            weight_decay: 2e-5,
            huber_delta: 1.0,
            next_q: NextQSource::Recorded,
            target_network_every: 100,
            coordinator_learning_rate: 1e-3,
            coordinator_min_positives: 20,
            coordinator_balanced: true,
            grasp_twins: true,
            loss_crop: true,
            grasp_outside_negatives: 4,
            coordinator_counterfactuals: true,
            teacher_margin_weight: 1.0,
            teacher_margin: 0.2,
            broadcast_every: 10,
            checkpoint_every: 500,
            keep_checkpoints: 3,
            sample_hold_ms: 1000,
            threads: 0,
            metrics_addr: "127.0.0.1:0".into(),
        }
    }
}

impl LearnerConfig {
    /// Checks this section's rules that serde cannot express, each broken one into `v`.
    pub(crate) fn validate(&self, v: &mut Validator) {
        if self.sample_hold_ms > MAX_SAMPLE_HOLD_MS {
            v.fail(
                "learner.sample_hold_ms",
                &format!("must be at most {MAX_SAMPLE_HOLD_MS}"),
            );
        }
        let l = self;
        v.device("learner.device", &l.device);
        if l.batch_size == 0 || l.batch_size > 4096 {
            v.fail("learner.batch_size", "must be in 1..=4096");
        }
        v.numbers("learner", l)
            .positive(&["learning_rate", "coordinator_learning_rate", "huber_delta"])
            .non_negative(&["weight_decay", "teacher_margin_weight", "teacher_margin"]);
        if !(l.momentum.is_finite() && (0.0..1.0).contains(&l.momentum)) {
            v.fail("learner.momentum", "must be in [0, 1)");
        }
        if l.broadcast_every == 0 {
            v.fail("learner.broadcast_every", "must be at least 1");
        }
        if l.keep_checkpoints == 0 {
            v.fail("learner.keep_checkpoints", "must be at least 1");
        }
        if l.threads > 1024 {
            v.fail("learner.threads", "must be in 0..=1024");
        }
        v.socket_address("learner.metrics_addr", &l.metrics_addr, "127.0.0.1:9101");
        if l.grasp_outside_negatives > 64 {
            v.fail("learner.grasp_outside_negatives", "must be at most 64");
        }
    }
}
