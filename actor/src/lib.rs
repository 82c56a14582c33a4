//! # opg-actor — the actor processes
//!
//! The training actor (`opg-actor`): one simulator and one inference copy of the policy; it
//! observes, decides, acts and reports — one transition to replay and one action report to the
//! learner per action — and picks up new weights between actions (ARCHITECTURE §2). The
//! learning-curve evaluator (`opg-actor --evaluator`): fixed-seed trials on the newest
//! weights, `curve.csv` and `curve.png`. And `opg-actor export-wire`, real simulator
//! transitions in the wire format for replay benchmarks and tests.
//!
//! Depends on `opg-sim`, `opg-play` (the decision and the trial loop), `opg-policy`, `opg-ipc`
//! (wire, broadcasts, metrics), `opg-replay`'s client and `opg-eval`'s curve; must not depend
//! on the learner.
//!
//! # Layout
//! - [`episode`]: training scenes from the curriculum, targets, attempts.
//! - [`agent`]: the actor process loop.
//! - [`evaluator`]: the learning-curve worker.
//! - [`export_wire`]: `opg-actor export-wire`.
//! - [`metrics`]: the actor's Prometheus metrics.

pub mod agent;
pub mod counterfactual;
pub mod episode;
pub mod evaluator;
pub mod export_wire;
pub mod metrics;
