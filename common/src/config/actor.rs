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
    /// (beyond `replay.error_buffer`): the ratio kept fairly from the actors' side.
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
    /// The share of training episodes (target attempts) the teacher plays, drawn per episode.
    pub teacher_share: f32,
    /// Counterfactual grasp labels: at each state this many more grasps are tried on clones of
    /// the scene — a quarter at the policy's best grasps, a quarter on cells just around the
    /// perceived target mask, the rest on the mask, rotations drawn — and each is sent as a
    /// transition flagged `counterfactual` (explored, never reported as an action: it feeds
    /// neither T_g, the iteration count nor the coordinator). With `method.grasp_gamma` = 0 a
    /// grasp's target is its own reward, so these are exact labels; otherwise each also
    /// renders its next state. 0: off (the paper's one executed grasp per state).
    pub counterfactual_grasps: usize,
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
            teacher: TeacherChoice::None,
            teacher_share: 0.0,
            counterfactual_grasps: 0,
            metrics_addr: "127.0.0.1:0".into(),
        }
    }
}

impl ActorConfig {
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
