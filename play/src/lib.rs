//! # opg-play — the playing loop
//!
//! What every player of a scene shares, training actor or evaluation trial: the target mask a
//! policy perceives, one decision from the Q maps, the trial loop with its bookkeeping, and the
//! players themselves — the trained policy, the scripted heuristic and the privileged planner
//! that searches on cloned simulators. Training actors (`opg-actor`), the learning-curve
//! evaluator, `opg-eval` and the diagnostics all play through here, so a trial means the same
//! thing everywhere.
//!
//! Depends on `opg-common`, `opg-sim` (the scene) and `opg-policy` (the networks); must link no
//! IPC and not the learner: playing a scene needs neither.
//!
//! # Layout (the data path of one action)
//! - [`target_mask`]: the target mask the policy perceives (`method.amodal`: oracle, learned,
//!   visible), as the A plane and the coordinator's mask.
//! - [`decide`]: the action choice (ε-greedy on the type, or the coordinator and the T_g rule;
//!   the head's best cell and rotation).
//! - [`repeat_guard`]: an action that changed nothing is not chosen again on the same scene.
//! - [`evaluate`]: fixed-seed trials (ARCHITECTURE §7) and the trained-policy player;
//!   [`test_time`]: their optional test-time learning.
//! - [`heuristic`]: the scripted floor (no learning; reads object ids).
//! - [`planner`]: the privileged search on cloned simulators (a lower bound on what a suite
//!   allows, and a teacher); `grid`: the heightmap geometry both scripted players use.
//! - [`teacher`]: the planner or the heuristic acting in a share of training episodes.
//! - [`ge_grasp`]: GE-Grasp's candidate generator, labels and decision rule around its
//!   evaluators (a baseline of the paper's Table I).

pub mod decide;
pub mod evaluate;
pub mod explorer;
pub mod facts;
pub mod ge_grasp;
mod grid;
pub mod heuristic;
pub mod planner;
pub mod repeat_guard;
pub mod target_mask;
pub mod teacher;
pub mod test_time;
