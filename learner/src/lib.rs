//! # opg-learner — owns the parameters
//!
//! The learner samples batches from replay, computes the paper's rewards, TD targets and losses,
//! trains the push/grasp DQNs, the adaptive threshold `T_g` and the coordinator, checkpoints, and
//! broadcasts weights (issue #4). Built so far: the libtorch runtime it stands on (the `tch`
//! pin, 0.24 = libtorch 2.11.0, and device selection) and the method's reward and TD logic.
//!
//! Depends on `opg-common` and `tch`; must not depend on the simulator.
//!
//! # Layout
//! - [`device`]: `device = "auto" | "cpu" | "cuda"` resolution and a runtime report.
//! - [`rewards`]: rewards from outcome facts, the adaptive threshold T_g, the TD target.

pub use opg_policy::device;
pub mod rewards;
