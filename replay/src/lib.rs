//! # opg-replay — owns the experience
//!
//! The replay service (issue #3) takes transitions from many actor processes over an iceoryx2
//! pub-sub service, stores them compressed with byte and item capacities and FIFO eviction,
//! samples prioritised (sum-tree) or uniform batches per primitive for the learner, takes
//! priority updates back, rate-limits sampling against inserts, snapshots to the run directory
//! and restores on start.
//!
//! Depends on `opg-common` only; must link neither tch nor rapier.
//!
//! # Layout
//! Empty until issue #3 lands: this crate is laid now so the workspace has its final shape.
