//! # opg-actor — the actor side of OPG
//!
//! Owns the clutter simulator (DESIGN §4): rapier3d physics of the VPG blocks on a table,
//! scenes from random drops and from test-case files, the fixed RGB-D camera with per-pixel
//! object ids, the point-cloud → heightmap projection, visible/amodal masks and occlusion, and
//! the push and grasp primitives executed physically; the paper's episodes over it, and the
//! actor process (`opg-actor`) that runs them with the learner's policy. `opg-eval` (crate
//! `eval`) plays its trials through [`evaluate::play`].
//!
//! Principal types: [`sim::Simulator`] (the physical scene, addressed by object index),
//! [`sim::Perception`] (camera + heightmap projector), [`sim::Observation`], [`sim::Action`] and
//! [`sim::Outcome`].
//!
//! Depends on `opg-common`, `opg-policy` (the networks: inference, and the one SGD step of
//! test-time learning in evaluation trials) and `opg-replay`'s
//! client (the only path from an actor to replay); must not depend on the learner.
//!
//! # Layout
//! - [`sim`]: scene → physics → camera → heightmap → masks → primitives.
//! - [`episode`]: scenes from the curriculum, targets, attempts.
//! - [`target_mask`]: the target mask the policy perceives (`method.amodal`: oracle, learned,
//!   visible), as the A plane and the coordinator's mask.
//! - [`decide`]: the action choice (ε-greedy on the type, or the coordinator; argmax pixel).
//! - [`agent`]: the actor process loop (policy, action choice, transitions, reports).
//! - [`evaluate`]: fixed-seed evaluation trials (DESIGN §7); [`test_time`]: their optional
//!   test-time learning.
//! - [`evaluator`]: the learning-curve worker; [`curve`]: `curve.csv` and `curve.png`.
//! - [`planner`]: the privileged search policy on cloned simulators (a method of `opg-eval`,
//!   a lower bound on what each suite allows, and a teacher).
//! - [`heuristic`]: the scripted baseline (no learning; reads object ids).
//! - [`teacher`]: the planner or the heuristic acting in a share of training episodes, flagged.
//! - [`metrics`]: the actor's Prometheus metrics.
//! - [`sim_cli`]: the `opg-sim` command line (render, step, bench), kept in the library so tests
//!   reach it.
//! - [`images`]: PNG writers for frames, masks and heightmaps.

pub mod agent;
pub mod curve;
pub mod decide;
pub mod episode;
pub mod evaluate;
pub mod evaluator;
mod grid;
pub mod heuristic;
pub mod images;
pub mod metrics;
pub mod planner;
pub mod sim;
pub mod sim_cli;
pub mod target_mask;
pub mod teacher;
pub mod test_time;
