//! The privileged planner's budget, in simulated primitives.

use serde::{Deserialize, Serialize};

use super::Validator;

/// The planner: a search policy that reads the simulator's exact state and tries candidate
/// actions on clones of it. Its budget is counted in simulated primitives, never in time, so a
/// decision is the same on any machine and any worker count. At depth 1 it tries `grasps`
/// grasps and `pushes` pushes; depth 2 tries `grasps_after_push` grasps on each pushed clone;
/// depth 3 also `pushes_after_push` pushes on each, each followed by `grasps_after_push`
/// grasps. `budget_scale` multiplies the first level's counts, so every depth's total (e.g.
/// `pushes × grasps_after_push` at depth 2) grows by that factor.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlannerConfig {
    /// Lookahead in primitives, 1..=3: 1 tries grasps now; 2 also a push then grasps; 3 two
    /// pushes then grasps.
    pub depth: u32,
    /// Grasps tried on the current state (most promising first).
    pub grasps: u32,
    /// Pushes tried on the current state.
    pub pushes: u32,
    /// Grasps tried on each pushed clone.
    pub grasps_after_push: u32,
    /// Pushes tried on each pushed clone at depth 3.
    pub pushes_after_push: u32,
    /// Multiplies each depth's primitive total (4 for the reruns that tell budget-limited
    /// failures from unsolvable ones).
    pub budget_scale: f32,
    /// Spacing of the grasp candidate cells over the target's mask, cells.
    pub grasp_stride_cells: u32,
    /// Grasp candidates also lie this far outside the target's mask, cells.
    pub grasp_ring_cells: u32,
}

impl Default for PlannerConfig {
    fn default() -> Self {
        Self {
            depth: 2,
            grasps: 24,
            pushes: 12,
            grasps_after_push: 6,
            pushes_after_push: 4,
            budget_scale: 1.0,
            grasp_stride_cells: 3,
            grasp_ring_cells: 4,
        }
    }
}

impl PlannerConfig {
    /// `count` scaled by `budget_scale` (at least 1 where `count` is).
    pub fn scaled(&self, count: u32) -> usize {
        if count == 0 {
            return 0;
        }
        ((count as f32 * self.budget_scale).round() as usize).max(1)
    }
}

impl PlannerConfig {
    /// Checks this section's rules that serde cannot express, each broken one into `v`.
    pub(crate) fn validate(&self, v: &mut Validator) {
        let pl = self;
        if !(1..=3).contains(&pl.depth) {
            v.fail("planner.depth", "must be 1, 2 or 3");
        }
        if pl.grasps == 0 {
            v.fail("planner.grasps", "must be at least 1");
        }
        if pl.depth >= 2 && (pl.pushes == 0 || pl.grasps_after_push == 0) {
            v.fail(
                "planner.pushes",
                "and planner.grasps_after_push must be at least 1 at depth 2 or more",
            );
        }
        if pl.depth == 3 && pl.pushes_after_push == 0 {
            v.fail("planner.pushes_after_push", "must be at least 1 at depth 3");
        }
        if !(pl.budget_scale.is_finite() && (0.01..=100.0).contains(&pl.budget_scale)) {
            v.fail("planner.budget_scale", "must be a number in [0.01, 100]");
        }
        if pl.grasp_stride_cells == 0 || pl.grasp_stride_cells > 32 {
            v.fail("planner.grasp_stride_cells", "must be in 1..=32");
        }
        if pl.grasp_ring_cells > 32 {
            v.fail("planner.grasp_ring_cells", "must be at most 32");
        }
    }
}
