//! # opg-ge-grasp — GE-Grasp's evaluators, trained here
//!
//! GE-Grasp (Liu et al. 2022) scores action candidates with two evaluator networks; its
//! authors released test code only. This crate trains them in the platform: it plays random
//! clutter scenes, labels candidates by playing each on a clone of the scene
//! (`opg_play::ge_grasp::label`: 2 target retrieved, 1 effective or target-oriented, 0), and
//! fits the evaluators (`opg_policy::candidate_evaluator`) to those labels offline, keeping the
//! checkpoint with the best held-out loss. `opg-eval --policy ge-grasp` plays its checkpoints.
//!
//! Depends on `opg-sim` (scenes and clones), `opg-play` (GE-Grasp's generator, labels and
//! decision rule, shared with evaluation) and `opg-policy` (the networks); starts no IPC.
//!
//! # Layout (the data path)
//! - [`generate`]: scenes → states → candidates labelled on clones, on worker threads.
//! - [`dataset`]: the append-only on-disk format, every record length- and CRC-checked.
//! - [`train`]: the held-out split, the L1 regression, the best checkpoint.
//! - [`checkpoint`]: a checkpoint folder (both evaluators, the configuration, the record of
//!   its training) and its loading.
//! - [`error`]: [`GeError`]. [`cli`]: `opg-ge-grasp generate | train`.

pub mod checkpoint;
pub mod cli;
pub mod dataset;
pub mod error;
pub mod generate;
pub mod train;

pub use error::GeError;
