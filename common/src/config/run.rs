//! Run identity and reproducibility: the run's name and master seed.

use serde::{Deserialize, Serialize};

use super::Validator;

/// Run identity and reproducibility.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RunConfig {
    /// Name of the run, used for the run directory and in logs.
    pub name: String,
    /// Master seed; every random stream of the run derives from it.
    pub seed: u64,
}

impl Default for RunConfig {
    fn default() -> Self {
        Self {
            name: "opg".into(),
            seed: 0,
        }
    }
}

impl RunConfig {
    /// Checks this section's rules that serde cannot express, each broken one into `v`.
    pub(crate) fn validate(&self, v: &mut Validator) {
        if self.name.trim().is_empty() {
            v.fail("run.name", "must not be empty");
        }
    }
}
