//! GE-Grasp's constants (Liu et al. 2022, "GE-Grasp: efficient target-oriented grasping in
//! dense clutter"), as its public test code fixes them, in metres where it counts cells of its
//! 2 mm heightmap; read by its candidate generator, its decision rule and the offline trainer
//! of its evaluators (`opg-ge-grasp`). The keys live in `[method.ge_grasp]`.

use serde::{Deserialize, Serialize};

use super::Validator;

/// GE-Grasp's generator, decision rule, labels and evaluator training.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GeGraspConfig {
    /// Side of the square around the target's centre where candidates are generated, m.
    /// GE-Grasp: 100 cells (0.2 m).
    pub window_m: f32,
    /// A grasp is a candidate when the lowest of the heights sampled between the fingers
    /// exceeds the highest under either finger by more than this, m. GE-Grasp: 0.025.
    pub finger_clearance_m: f32,
    /// Each finger's footprint reaches this far out along the closing axis beyond the open
    /// pad, m. GE-Grasp: 10 cells (0.02 m).
    pub finger_region_m: f32,
    /// Grasp candidates scored per decision, drawn at random from the valid ones. GE-Grasp: 100.
    pub grasp_samples: u32,
    /// A push may start at a cell when the target's centre is at least this much higher than
    /// every probe around the start, m. GE-Grasp: 0.015.
    pub push_start_clearance_m: f32,
    /// The probes around a push start sit this far from it on each axis, m. GE-Grasp: 6 cells
    /// (0.012 m).
    pub push_start_probe_m: f32,
    /// Push starts sampled per quadrant around the target. GE-Grasp: 10.
    pub pushes_per_quadrant: u32,
    /// A push heads for the target's centre, turned by one of −this, 0 or +this, chosen at
    /// random per start; degrees. GE-Grasp: 22.5.
    pub push_turn_deg: f32,
    /// Without a valid start, the one push starts this far beside the target, on the side of
    /// the nearer border, m. GE-Grasp: 25 cells (0.05 m).
    pub fallback_push_m: f32,
    /// It grasps when the best grasp candidate scores at least this. GE-Grasp: 1.0.
    pub grasp_threshold: f32,
    /// After this many grasps without retrieving the target, it pushes. GE-Grasp: 2.
    pub push_after_grasps: u32,
    /// A push whose target's centre lies this close to a border of the workspace becomes a
    /// retrieval sweep towards the middle, m. GE-Grasp: 45 cells (0.09 m).
    pub border_sweep_m: f32,
    /// The grasp's action mask: the gripper's footprint, [along the closing axis, across], m.
    /// GE-Grasp: 63 × 17 cells.
    pub grasp_mask_m: [f32; 2],
    /// Label of an effective or target-oriented action. GE-Grasp: 1.
    pub label_effective: f32,
    /// Label of a grasp that retrieved the target. GE-Grasp: 2.
    pub label_target_grasped: f32,
    /// An action is effective when the target's visible area grew by more than this share.
    /// GE-Grasp: 0.25.
    pub effective_visible_gain: f32,
    /// ... or when the target's margin occupancy (`[method.gti]`'s margin) fell by more than
    /// this. GE-Grasp: 0.1.
    pub effective_margin_drop: f32,
    /// The evaluator reads its planes pooled by this factor (the light trunk on a CPU; GE-Grasp
    /// upsamples its 224-cell maps by 2 for DenseNet-121).
    pub evaluator_pool: u32,
    /// Data generation: grasp candidates labelled on clones per state.
    pub data_grasps_per_state: u32,
    /// Data generation: push candidates labelled on clones per state.
    pub data_pushes_per_state: u32,
    /// Data generation: the share of the labelled grasps drawn from candidates on the target's
    /// visible mask (the rest from the others): most valid grasps of a window lie on other
    /// objects, and an L1 regression on a rare label learns the common one.
    pub data_on_target_share: f32,
    /// Data generation: the labelled candidate played next is a random one with this
    /// probability, else the best labelled one (the rest play GE-Grasp's decision on labels).
    pub data_random_action: f32,
    /// Data generation: a scene holds a number of objects drawn from this range.
    pub data_objects: [u32; 2],
    /// Data generation: actions per scene at most.
    pub data_actions_per_scene: u32,
    /// Evaluator training: Adam's learning rate.
    pub train_learning_rate: f64,
    /// Evaluator training: weight decay.
    pub train_weight_decay: f64,
    /// Evaluator training: candidates per update.
    pub train_batch: u32,
    /// Evaluator training: share of the states held out to validate on.
    pub train_validation_share: f32,
}

impl Default for GeGraspConfig {
    fn default() -> Self {
        Self {
            window_m: 0.2,
            finger_clearance_m: 0.025,
            finger_region_m: 0.02,
            grasp_samples: 100,
            push_start_clearance_m: 0.015,
            push_start_probe_m: 0.012,
            pushes_per_quadrant: 10,
            push_turn_deg: 22.5,
            fallback_push_m: 0.05,
            grasp_threshold: 1.0,
            push_after_grasps: 2,
            border_sweep_m: 0.09,
            grasp_mask_m: [0.126, 0.034],
            label_effective: 1.0,
            label_target_grasped: 2.0,
            effective_visible_gain: 0.25,
            effective_margin_drop: 0.1,
            evaluator_pool: 2,
            data_grasps_per_state: 4,
            data_pushes_per_state: 4,
            data_on_target_share: 0.5,
            data_random_action: 0.3,
            data_objects: [10, 30],
            data_actions_per_scene: 15,
            train_learning_rate: 1e-3,
            train_weight_decay: 2e-5,
            train_batch: 32,
            train_validation_share: 0.1,
        }
    }
}

impl GeGraspConfig {
    /// Checks this section's rules that serde cannot express, each broken one into `v`.
    pub(crate) fn validate(&self, v: &mut Validator) {
        let g = self;
        for (name, value) in [
            ("method.ge_grasp.window_m", g.window_m),
            ("method.ge_grasp.finger_region_m", g.finger_region_m),
            ("method.ge_grasp.push_start_probe_m", g.push_start_probe_m),
            ("method.ge_grasp.grasp_mask_m", g.grasp_mask_m[0]),
            ("method.ge_grasp.grasp_mask_m", g.grasp_mask_m[1]),
            (
                "method.ge_grasp.label_target_grasped",
                g.label_target_grasped,
            ),
        ] {
            v.positive(name, value);
        }
        for (name, value) in [
            ("method.ge_grasp.finger_clearance_m", g.finger_clearance_m),
            (
                "method.ge_grasp.push_start_clearance_m",
                g.push_start_clearance_m,
            ),
            ("method.ge_grasp.push_turn_deg", g.push_turn_deg),
            ("method.ge_grasp.fallback_push_m", g.fallback_push_m),
            ("method.ge_grasp.border_sweep_m", g.border_sweep_m),
            ("method.ge_grasp.label_effective", g.label_effective),
            (
                "method.ge_grasp.effective_visible_gain",
                g.effective_visible_gain,
            ),
            (
                "method.ge_grasp.effective_margin_drop",
                g.effective_margin_drop,
            ),
        ] {
            v.non_negative(name, value);
        }
        if !g.grasp_threshold.is_finite() {
            v.fail("method.ge_grasp.grasp_threshold", "must be a finite number");
        }
        if g.grasp_samples == 0 {
            v.fail("method.ge_grasp.grasp_samples", "must be at least 1");
        }
        if g.pushes_per_quadrant == 0 {
            v.fail("method.ge_grasp.pushes_per_quadrant", "must be at least 1");
        }
        if !matches!(g.evaluator_pool, 1 | 2 | 4) {
            v.fail("method.ge_grasp.evaluator_pool", "must be 1, 2 or 4");
        }
        if g.data_grasps_per_state + g.data_pushes_per_state == 0 {
            v.fail(
                "method.ge_grasp.data_grasps_per_state",
                "with data_pushes_per_state, must label at least one candidate per state",
            );
        }
        if !(0.0..=1.0).contains(&g.data_on_target_share) {
            v.fail("method.ge_grasp.data_on_target_share", "must be in [0, 1]");
        }
        if !(0.0..=1.0).contains(&g.data_random_action) {
            v.fail("method.ge_grasp.data_random_action", "must be in [0, 1]");
        }
        let [low, high] = g.data_objects;
        if low == 0 || low > high {
            v.fail(
                "method.ge_grasp.data_objects",
                "must be [low, high] with 1 ≤ low ≤ high",
            );
        }
        if g.data_actions_per_scene == 0 {
            v.fail(
                "method.ge_grasp.data_actions_per_scene",
                "must be at least 1",
            );
        }
        if !(g.train_learning_rate.is_finite() && g.train_learning_rate > 0.0) {
            v.fail("method.ge_grasp.train_learning_rate", "must be positive");
        }
        if !(g.train_weight_decay.is_finite() && g.train_weight_decay >= 0.0) {
            v.fail("method.ge_grasp.train_weight_decay", "must be non-negative");
        }
        if g.train_batch == 0 {
            v.fail("method.ge_grasp.train_batch", "must be at least 1");
        }
        if !(0.0..0.5).contains(&g.train_validation_share) {
            v.fail(
                "method.ge_grasp.train_validation_share",
                "must be in [0, 0.5)",
            );
        }
    }
}
