//! # opg-learner — owns the parameters
//!
//! The learner samples batches from replay, computes the paper's rewards, TD targets and losses,
//! trains the push/grasp DQNs, the adaptive threshold `T_g` and the coordinator, checkpoints, and
//! broadcasts weights (issue #4). This issue lays the libtorch runtime it stands on: the `tch`
//! pin (0.24 = libtorch 2.11.0) and device selection.
//!
//! Depends on `opg-common` and `tch`; must not depend on the simulator.
//!
//! # Layout
//! - [`device`]: `device = "auto" | "cpu" | "cuda"` resolution and a runtime report.

pub mod device;
