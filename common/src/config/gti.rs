//! GTI's constants (Yang et al., RA-L 2020, "A deep learning approach to grasping the
//! invisible"), as its public code fixes them; read when `method.family = "gti"` (rewards,
//! the coordinator's inputs) and by the Bayesian explorer (`method.hidden_target =
//! "explore"`). `configs/gti.toml` is the method's profile; the keys live in `[method.gti]`.

use serde::{Deserialize, Serialize};

use super::Validator;

/// GTI's reward values, its target-oriented and effective-push tests, its "scene changed"
/// test and its explorer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GtiConfig {
    /// Grasp reward when the target was grasped. GTI: 1.
    pub reward_grasp_target: f32,
    /// Grasp reward when the grasp point lies in the convex hull of the target's mask. GTI: 0.5.
    pub reward_grasp_on_target: f32,
    /// Push reward when the target's margin occupancy fell by more than `margin_drop`. GTI: 0.5.
    pub reward_push_margin: f32,
    /// Push reward when more than `line_cells_on_target` cells of the push line lie in the
    /// convex hull of the target's mask. GTI: 0.25.
    pub reward_push_on_target: f32,
    /// Fall of the margin occupancy ratio that makes a push effective. GTI: 0.1.
    pub margin_drop: f32,
    /// Cells of the push line inside the hull beyond which a push is target-oriented. GTI: 5.
    pub line_cells_on_target: u32,
    /// Width of the margin around the target's mask: the cells within this L1 distance of it
    /// (GTI dilates the mask 10 times with the 4-neighbour cross). GTI: 10.
    pub margin_px: u32,
    /// A margin cell is occupied when its height lies in [low, high] m. GTI: [0.02, 0.3].
    pub occupied_band_m: [f32; 2],
    /// A cell changed when its height moved by an amount in [low, high] m. GTI: [0.02, 0.3].
    pub change_band_m: [f32; 2],
    /// The scene changed when more than this many cells did; a transition whose scene did not
    /// change has no future term. GTI: 300.
    pub change_cells: u32,
    /// The explorer's Gaussian around each remembered push end point, std in cells. GTI: 25.
    pub explorer_std_px: f32,
    /// How much the explorer's kernel lowers the posterior at its centre (GTI's 1 −
    /// `prob_scaled`). GTI: 0.25.
    pub explorer_dip: f32,
    /// Push end points the explorer remembers. GTI: 3.
    pub explorer_memory: u32,
    /// The explorer's push prior: a push at a cell is promising when the height this many
    /// cells ahead along its direction is `explorer_step_m` higher. GTI: 25.
    pub explorer_step_px: u32,
    /// See `explorer_step_px`, m. GTI: 0.02.
    pub explorer_step_m: f32,
    /// Side of the box the prior's promising cells are summed over, cells. GTI: 25.
    pub explorer_blur_px: u32,
}

impl Default for GtiConfig {
    fn default() -> Self {
        Self {
            reward_grasp_target: 1.0,
            reward_grasp_on_target: 0.5,
            reward_push_margin: 0.5,
            reward_push_on_target: 0.25,
            margin_drop: 0.1,
            line_cells_on_target: 5,
            margin_px: 10,
            occupied_band_m: [0.02, 0.3],
            change_band_m: [0.02, 0.3],
            change_cells: 300,
            explorer_std_px: 25.0,
            explorer_dip: 0.25,
            explorer_memory: 3,
            explorer_step_px: 25,
            explorer_step_m: 0.02,
            explorer_blur_px: 25,
        }
    }
}

impl GtiConfig {
    /// Checks this section's rules that serde cannot express, each broken one into `v`.
    pub(crate) fn validate(&self, v: &mut Validator) {
        let g = self;
        for (name, value) in [
            ("method.gti.reward_grasp_target", g.reward_grasp_target),
            (
                "method.gti.reward_grasp_on_target",
                g.reward_grasp_on_target,
            ),
            ("method.gti.reward_push_margin", g.reward_push_margin),
            ("method.gti.reward_push_on_target", g.reward_push_on_target),
            ("method.gti.margin_drop", g.margin_drop),
            ("method.gti.explorer_step_m", g.explorer_step_m),
        ] {
            v.non_negative(name, value);
        }
        for (name, [low, high]) in [
            ("method.gti.occupied_band_m", g.occupied_band_m),
            ("method.gti.change_band_m", g.change_band_m),
        ] {
            if !(low.is_finite() && high.is_finite() && 0.0 <= low && low <= high) {
                v.fail(name, "must be [low, high] with 0 ≤ low ≤ high, m");
            }
        }
        if g.margin_px == 0 || g.margin_px > 64 {
            v.fail("method.gti.margin_px", "must be in 1..=64");
        }
        if !(g.explorer_std_px.is_finite() && g.explorer_std_px > 0.0) {
            v.fail("method.gti.explorer_std_px", "must be positive");
        }
        if !(0.0..1.0).contains(&g.explorer_dip) {
            v.fail("method.gti.explorer_dip", "must be in [0, 1)");
        }
        if g.explorer_memory == 0 || g.explorer_memory > 16 {
            v.fail("method.gti.explorer_memory", "must be in 1..=16");
        }
        if g.explorer_step_px == 0 || g.explorer_step_px > 112 {
            v.fail("method.gti.explorer_step_px", "must be in 1..=112");
        }
        if g.explorer_blur_px == 0 || g.explorer_blur_px > 112 {
            v.fail("method.gti.explorer_blur_px", "must be in 1..=112");
        }
    }

    /// The largest reward of GTI's scheme.
    pub fn largest_reward(&self) -> f32 {
        [
            self.reward_grasp_target,
            self.reward_grasp_on_target,
            self.reward_push_margin,
            self.reward_push_on_target,
        ]
        .into_iter()
        .fold(0.0f32, f32::max)
    }
}
