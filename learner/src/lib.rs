//! # opg-learner — owns the parameters
//!
//! The learner samples batches from replay, computes the paper's rewards (it owns `T_g`), TD
//! targets and losses, trains the push/grasp DQNs and the coordinator, sends priorities back,
//! broadcasts weights and a control record (global iteration, stage, ε, curriculum level, T_g),
//! and checkpoints everything it needs to continue.
//!
//! Depends on `opg-common`, `opg-policy` (the networks), `opg-replay` (its client) and `tch`;
//! must not depend on the simulator.
//!
//! # Layout (the data path of one update)
//! - [`progress`]: action reports → global iteration and T_g.
//! - `opg_common::rewards`: rewards from outcome facts, the adaptive threshold T_g, the TD
//!   target (shared with the evaluator's test-time learning).
//! - [`trainer`]: batch → rewards → TD targets → Huber loss → step → priorities; coordinator.
//! - [`optimizer`]: SGD and Adam with checkpointable state.
//! - [`checkpoint`]: atomic checkpoints and strict resume.
//! - [`run`]: the process loop (replay, broadcasts, cadence, shutdown).
//! - [`metrics`]: Prometheus metrics.
//! - [`bench`]: `opg-learner bench`.
//! - [`device`]: re-exported from `opg-policy`.

pub mod bench;
pub mod checkpoint;
pub mod metrics;
pub mod optimizer;
pub mod progress;
pub mod run;
pub mod trainer;

pub use opg_policy::device;
