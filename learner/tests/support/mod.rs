//! Helpers the learner's test files share.

use opg_learner::checkpoint::Counters;

/// Counters at `updates` updates (and as many weight versions), nothing else counted.
pub fn at(updates: u64) -> Counters {
    Counters {
        updates,
        weights_version: updates,
        coordinator_positives: 0,
        coordinator_examples: 0,
    }
}
