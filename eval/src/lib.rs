//! # opg-eval — the evaluation harness
//!
//! Claims in this field are numbers from fixed protocols. This crate runs the paper's
//! protocols (ARCHITECTURE §7; paper §IV-A) for every method on the same scenes: trial i of a
//! suite is the same scene and target for OPG, its ablations, the scripted heuristic and the
//! planner, whatever the worker count, and its results are written with every trial's actions
//! so a reader can check them.
//!
//! Contract: [`suite`] turns a suite, a trial count and a seed into trial specs (pure
//! functions of those); [`method`] loads what a method needs (a checkpoint, the run's
//! configuration) and gives each worker its own copy; [`runner`] plays the specs on worker
//! threads through `opg_play::evaluate`; [`report`] writes `results.json`, `report.md` and the
//! plots, and compares runs, with [`paired`]'s trial-by-trial differences between methods and
//! [`compare_chart`]'s charts of every method side by side;
//! [`curve`] is the learning curve's protocol, CSV and plot. The players themselves (the trained policy, the heuristic, the planner) live in `opg-play`,
//! where training actors use the scripted ones as teachers. The diagnostics are this crate's
//! examples (`cargo run --release -p opg-eval --example NAME`).
//!
//! Depends on `opg-sim`, `opg-play` and `opg-policy` (networks, checkpoint reading); links
//! neither any IPC nor the learner.

pub mod cli;
pub mod compare_chart;
pub mod curve;
pub mod diagnostics;
pub mod method;
pub mod paired;
pub mod report;
pub mod runner;
pub mod suite;
