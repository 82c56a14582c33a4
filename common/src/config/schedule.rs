//! The training schedule in global iterations: stage, ε, curriculum, target selection.

use serde::{Deserialize, Serialize};

use super::Validator;

/// One stage of the obstacle curriculum: from the previous stage's end until `until` global
/// iterations, the obstacle count goes linearly from `obstacles[0]` to `obstacles[1]`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CurriculumStage {
    /// End of the stage, global iterations (exclusive).
    pub until: u64,
    /// Obstacle count at the stage's start and end.
    pub obstacles: [u32; 2],
}

/// The training schedule in global iterations (actions by all actors; ARCHITECTURE §5). The learner
/// owns the count and publishes where the schedule stands in its control record.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ScheduleConfig {
    /// ε-greedy on the action type for this many iterations, then the coordinator. Paper: 1000.
    pub epsilon_greedy_iterations: u64,
    /// ε at the start and at the end of the ε-greedy stage, linear in between (the paper
    /// leaves the values open).
    pub epsilon: [f32; 2],
    /// Training only: in the coordinator stage, the probability that the action type is an
    /// exploring draw (`method.explore_action`) instead of asked of the coordinator. The coordinator learns only from the
    /// grasps it is shown; one that has come to say "push" everywhere would otherwise never
    /// see another (measured: 39 grasps in 631 coordinator-stage actions, the training success
    /// rate falling from 48 % to 11 %). Default 0.1 (the ε-greedy stage's final ε); 0: the
    /// paper's coordinator alone.
    pub coordinator_epsilon: f32,
    /// Target candidates per scene. Paper: 7.
    pub target_candidates: u32,
    /// Obstacle curriculum. Paper: 3 until 1000, 3 → 8 until 3000, 13 until 5000. Default: the
    /// last stage grows 13 → 23, so that training reaches the suites' 30-object scenes
    /// (obstacles plus the target candidates).
    pub curriculum: Vec<CurriculumStage>,
    /// Obstacles after the last stage. Paper: 18; default 23 (the suites' 30 objects).
    pub obstacles_after: u32,
    /// Targets are chosen at random until this iteration, then the most occluded. Paper: 3000.
    pub random_target_until: u64,
    /// Scenes whose first target gets blocks dropped onto it, as the challenging suite does.
    pub bury: BuryConfig,
}

/// Buried targets in training scenes (`schedule.bury`): from global iteration `from`, a share
/// of new scenes gets `blocks` blocks dropped onto its first target from 5 cm above its top,
/// within 1.5 cm of its centre (the challenging suite's placement), kept when the target stays
/// in the workspace and partly visible. Not the paper's, whose training scenes are random drops
/// only; the suites test targets under blocks (occlusion bands to 0.8, the challenging
/// presets), which random drops of 25 objects rarely make.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BuryConfig {
    /// Share of new scenes; 0: none (the paper). Default 0.25.
    pub share: f32,
    /// Global iteration from which scenes are buried.
    pub from: u64,
    /// Blocks dropped onto the target.
    pub blocks: usize,
}

impl Default for BuryConfig {
    fn default() -> Self {
        Self {
            share: 0.25,
            from: 3000,
            blocks: 2,
        }
    }
}

impl BuryConfig {
    /// Whether scenes started at `global_iteration` may be buried.
    pub fn active_at(&self, global_iteration: u64) -> bool {
        self.share > 0.0 && self.blocks > 0 && global_iteration >= self.from
    }
}

impl Default for ScheduleConfig {
    fn default() -> Self {
        Self {
            epsilon_greedy_iterations: 1000,
            epsilon: [0.5, 0.1],
            coordinator_epsilon: 0.1,
            target_candidates: 7,
            curriculum: vec![
                CurriculumStage {
                    until: 1000,
                    obstacles: [3, 3],
                },
                CurriculumStage {
                    until: 3000,
                    obstacles: [3, 8],
                },
                CurriculumStage {
                    until: 5000,
                    obstacles: [13, 23],
                },
            ],
            obstacles_after: 23,
            random_target_until: 3000,
            bury: BuryConfig::default(),
        }
    }
}

impl ScheduleConfig {
    /// Checks this section's rules that serde cannot express, each broken one into `v`.
    pub(crate) fn validate(&self, v: &mut Validator) {
        let sc = self;
        if sc
            .epsilon
            .iter()
            .any(|e| !(e.is_finite() && (0.0..=1.0).contains(e)))
        {
            v.fail("schedule.epsilon", "both values must be in [0, 1]");
        }
        if !(0.0..=1.0).contains(&sc.coordinator_epsilon) {
            v.fail("schedule.coordinator_epsilon", "must be in [0, 1]");
        }
        if !(sc.bury.share.is_finite() && (0.0..=1.0).contains(&sc.bury.share)) {
            v.fail("schedule.bury.share", "must be in [0, 1]");
        }
        if sc.bury.blocks > 8 {
            v.fail("schedule.bury.blocks", "must be at most 8");
        }
        if sc.target_candidates == 0 {
            v.fail("schedule.target_candidates", "must be at least 1");
        }
        if sc.curriculum.windows(2).any(|w| w[0].until >= w[1].until)
            || sc.curriculum.first().is_some_and(|s| s.until == 0)
        {
            v.fail(
                "schedule.curriculum",
                "stages must end at increasing, positive `until` iterations",
            );
        }
    }
}
