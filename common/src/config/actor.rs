//! The actor processes: episodes, exploration, teachers, pacing, device.

use serde::{Deserialize, Serialize};

use super::Validator;

/// The actor processes: episodes and their process settings (ARCHITECTURE §2, §5).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ActorConfig {
    /// "cpu", "auto", "cuda" or "cuda:N" for inference. Default "cpu" (the learner gets the GPU).
    pub device: String,
    /// libtorch intra-op threads per actor; 0: libtorch's default. Default 1 (several actors
    /// and a learner share the cores).
    pub threads: usize,
    /// A target attempt fails after this many actions without grasping it.
    pub attempt_max_actions: u32,
    /// A scene is replaced after this many failed attempts (or once every candidate is
    /// retrieved or lost).
    pub scene_max_failed_attempts: u32,
    /// How long an actor waits for the learner's first weights before it gives up, s.
    pub wait_for_learner_s: u64,
    /// How long a transition may wait for replay before the actor gives up, s.
    pub replay_timeout_s: u64,
    /// Wait while the run's actions are ahead of the learner at `replay.samples_per_insert`
    /// (beyond `replay.error_buffer`): the ratio kept fairly from the actors' side, on the
    /// counts replay's own limiter holds (forwarded by the learner in its control record).
    pub pace_to_learner: bool,
    /// Training only: the probability that a grasp goes to a uniformly drawn cell of the
    /// target's amodal mask at a uniformly drawn rotation instead of the grasp head's argmax.
    /// The paper explores only the action type; argmax grasps alone rarely touch a target
    /// that covers 1–2 % of the workspace, so the grasp head would never see the reward it
    /// must learn.
    pub grasp_exploration: f32,
    /// Who may act instead of the policy in a share of training episodes (`teacher_share`):
    /// `none`, `planner` (the privileged search on cloned simulators, `[planner]`) or
    /// `heuristic` (the scripted baseline). Their transitions carry the teacher on the wire
    /// (a demonstration) so the learner can treat them apart.
    pub teacher: TeacherChoice,
    /// The share of training episodes (target attempts) the teacher plays, drawn per episode:
    /// this share at global iteration 0, falling linearly to 0 at `teacher_until`. Default 0.5
    /// (the planner, decaying to 0 at 4000); the paper has no teacher (0).
    pub teacher_share: f32,
    /// Global iteration at which the teacher's share has decayed to 0; 0: `teacher_share`
    /// throughout. The evaluated policy (the learning curve, `opg-eval`) never calls a teacher.
    pub teacher_until: u64,
    /// Counterfactual grasp labels: at each state this many more grasps are tried on clones of
    /// the scene — a quarter at the policy's best grasps, a quarter on cells just around the
    /// perceived target mask, the rest on the mask, rotations drawn — and each is sent as a
    /// transition flagged `counterfactual` (explored, never reported as an action: it feeds
    /// neither T_g, the iteration count nor the coordinator). With `method.grasp_gamma` = 0 a
    /// grasp's target is its own reward, so these are exact labels; otherwise each also
    /// renders its next state. 0: off (the paper's one executed grasp per state); default 8.
    pub counterfactual_grasps: usize,
    /// Counterfactual push labels: at each state this many pushes are also tried on clones
    /// of the scene — half the policy's best pushes, the rest drawn from the pushes its
    /// restrictions allow — each with its next state observed (a push's target has a future
    /// term) and, under `method.push_reward_checked`, the policy's best grasp there tried on a
    /// clone of that. Sent flagged `counterfactual` like the grasps. A push costs an
    /// observation (the Q maps at its next state), so these are dearer than grasp labels.
    /// 0: off (the paper's one executed action per state); default 0.
    pub counterfactual_pushes: usize,
    /// GTI's augmented replay: an executed grasp that lifted another object instead of the
    /// target is also sent relabelled as a successful grasp of that object (its perceived
    /// mask in the state's planes, reward and terminal as a target grasp), flagged so that
    /// replay's ratio, T_g and the coordinator never count it. Default false (OPG has none;
    /// `configs/gti.toml` turns it on).
    pub relabel_other_grasps: bool,
    /// Prometheus endpoint address. Default "127.0.0.1:0" (loopback, any free port).
    pub metrics_addr: String,
}

/// A training actor's teacher (`actor.teacher`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum TeacherChoice {
    /// No teacher: the policy plays every episode.
    #[default]
    None,
    /// The privileged planner.
    Planner,
    /// The scripted heuristic.
    Heuristic,
}

impl Default for ActorConfig {
    fn default() -> Self {
        Self {
            device: "cpu".into(),
            threads: 1,
            attempt_max_actions: 10,
            scene_max_failed_attempts: 2,
            wait_for_learner_s: 300,
            replay_timeout_s: 60,
            pace_to_learner: true,
            grasp_exploration: 0.3,
            teacher: TeacherChoice::Planner,
            teacher_share: 0.5,
            teacher_until: 4000,
            counterfactual_grasps: 8,
            counterfactual_pushes: 0,
            relabel_other_grasps: false,
            metrics_addr: "127.0.0.1:0".into(),
        }
    }
}

impl ActorConfig {
    /// The share of episodes the teacher plays at `global_iteration` (`teacher_share` decaying
    /// linearly to 0 at `teacher_until`).
    pub fn teacher_share_at(&self, global_iteration: u64) -> f32 {
        if self.teacher == TeacherChoice::None {
            return 0.0;
        }
        if self.teacher_until == 0 {
            return self.teacher_share;
        }
        let left = 1.0 - global_iteration as f64 / self.teacher_until as f64;
        (self.teacher_share as f64 * left.max(0.0)) as f32
    }

    /// Checks this section's rules that serde cannot express, each broken one into `v`.
    pub(crate) fn validate(&self, v: &mut Validator) {
        let a = self;
        v.device("actor.device", &a.device);
        if a.threads > 1024 {
            v.fail("actor.threads", "must be in 0..=1024");
        }
        if a.counterfactual_grasps > 64 {
            v.fail("actor.counterfactual_grasps", "must be at most 64");
        }
        if a.counterfactual_pushes > 16 {
            v.fail("actor.counterfactual_pushes", "must be at most 16");
        }
        if a.attempt_max_actions == 0 {
            v.fail("actor.attempt_max_actions", "must be at least 1");
        }
        if a.scene_max_failed_attempts == 0 {
            v.fail("actor.scene_max_failed_attempts", "must be at least 1");
        }
        if !(0.0..=1.0).contains(&a.grasp_exploration) {
            v.fail("actor.grasp_exploration", "must be a probability in [0, 1]");
        }
        if !(a.teacher_share.is_finite() && (0.0..=1.0).contains(&a.teacher_share)) {
            v.fail("actor.teacher_share", "must be a number in [0, 1]");
        } else if a.teacher_share > 0.0 && a.teacher == TeacherChoice::None {
            v.fail(
                "actor.teacher_share",
                "is above 0 but actor.teacher is \"none\": name the teacher (planner or heuristic)",
            );
        }
        v.socket_address("actor.metrics_addr", &a.metrics_addr, "127.0.0.1:9102");
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_teachers_share_decays_linearly_to_zero_at_teacher_until() {
        let mut a = ActorConfig {
            teacher: TeacherChoice::Planner,
            teacher_share: 0.5,
            teacher_until: 4000,
            ..ActorConfig::default()
        };
        assert_eq!(a.teacher_share_at(0), 0.5);
        assert!((a.teacher_share_at(1000) - 0.375).abs() < 1e-6);
        assert!((a.teacher_share_at(3000) - 0.125).abs() < 1e-6);
        assert_eq!(a.teacher_share_at(4000), 0.0);
        assert_eq!(a.teacher_share_at(9000), 0.0);
        a.teacher_until = 0;
        assert_eq!(a.teacher_share_at(9000), 0.5, "0: a constant share");
        a.teacher = TeacherChoice::None;
        assert_eq!(a.teacher_share_at(0), 0.0, "no teacher, no share");
    }
}
