//! # opg-eval — the evaluation harness
//!
//! Claims in this field are numbers from fixed protocols. This crate runs the paper's
//! protocols (DESIGN §7; paper §IV-A) for every method on the same scenes: trial i of a suite
//! is the same scene and target for OPG, its ablations and the scripted baseline, whatever the
//! worker count, and its results are written with every trial's actions so a reader can check
//! them.
//!
//! Contract: [`suite`] turns a suite, a trial count and a seed into trial specs (pure
//! functions of those); [`method`] loads what a method needs (a learner checkpoint, the run's
//! configuration) and gives each worker its own copy; [`runner`] plays the specs on worker
//! threads with `opg_actor::evaluate::play`'s bookkeeping; [`report`] writes `results.json`,
//! `report.md` and the plots, and compares runs. [`heuristic`] is the scripted baseline and
//! `opg_actor::planner` the privileged search; both live in `opg-actor`, where training actors
//! use them as teachers.
//!
//! Depends on `opg-actor` (simulator, trial bookkeeping, the DQN player), `opg-policy`
//! (networks) and `opg-learner` (checkpoint reading only).

pub mod cli;
/// The scripted baseline lives beside the simulator, where training actors can use it as a
/// teacher (`actor.teacher`); re-exported here as the evaluation's method.
pub use opg_actor::heuristic;
pub mod method;
pub mod report;
pub mod runner;
pub mod suite;
