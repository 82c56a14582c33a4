//! Teachers in training actors (`actor.teacher`, `actor.teacher_share`): for a drawn share of
//! episodes (target attempts) a teacher chooses every action instead of the policy, and its
//! transitions say so on the wire ([`Teacher`]), so the learner can treat demonstrations
//! apart. The teachers are the evaluation's privileged players: the planner (with the
//! heuristic's action among its candidates, as in `opg-eval`) and the scripted heuristic. Both
//! read what the policy's heightmaps do not — object ids, the exact amodal mask, and for the
//! planner lookahead on cloned simulators — which is why their actions are flagged.

use opg_common::config::{Config, TeacherChoice};
use opg_common::transition::Teacher;

use crate::evaluate::TrialPolicy;
use crate::heuristic::Heuristic;
use crate::planner::Planner;
use crate::target_mask::MaskSource;

/// The wire's name for a configured teacher; `None` for no teacher.
pub fn wire_teacher(choice: TeacherChoice) -> Option<Teacher> {
    match choice {
        TeacherChoice::None => None,
        TeacherChoice::Planner => Some(Teacher::Planner),
        TeacherChoice::Heuristic => Some(Teacher::Heuristic),
    }
}

/// A fresh teacher for one episode (both keep per-episode state: the planner its plan, the
/// heuristic what its last action changed); `oracle` is the exact mask source they perceive
/// the target through. `None` for no teacher.
pub fn for_episode<'a>(
    choice: TeacherChoice,
    config: &Config,
    oracle: &'a MaskSource,
) -> Option<Box<dyn TrialPolicy + 'a>> {
    match choice {
        TeacherChoice::None => None,
        TeacherChoice::Heuristic => Some(Box::new(Heuristic::new(oracle))),
        TeacherChoice::Planner => Some(Box::new(Planner::new(
            config,
            Some(Box::new(Heuristic::new(oracle))),
            None,
        ))),
    }
}
