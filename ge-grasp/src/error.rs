//! The crate's error type.

use opg_policy::PolicyError;
use opg_sim::SimError;

/// Why generation, training or loading failed.
#[derive(Debug, thiserror::Error)]
pub enum GeError {
    /// Options or configuration that cannot work (bad input).
    #[error("{0}")]
    Settings(String),
    /// A dataset or checkpoint file that is not what it claims (bad input).
    #[error("{path}: {detail}")]
    Format {
        /// The file.
        path: String,
        /// What is wrong, where.
        detail: String,
    },
    /// A file could not be read or written.
    #[error("{path}: {source}")]
    Io {
        /// The path.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The simulator failed.
    #[error(transparent)]
    Sim(#[from] SimError),
    /// A network failed or its parameters do not fit.
    #[error(transparent)]
    Policy(#[from] PolicyError),
}

impl GeError {
    /// An I/O error on `path`.
    pub fn io(path: &std::path::Path, source: std::io::Error) -> Self {
        GeError::Io {
            path: path.display().to_string(),
            source,
        }
    }

    /// A malformed file.
    pub fn format(path: &std::path::Path, detail: impl Into<String>) -> Self {
        GeError::Format {
            path: path.display().to_string(),
            detail: detail.into(),
        }
    }

    /// Whether the user's input is at fault (exit 2).
    pub fn is_bad_input(&self) -> bool {
        match self {
            GeError::Settings(_) | GeError::Format { .. } => true,
            GeError::Policy(e) => e.is_bad_input(),
            GeError::Sim(e) => e.is_bad_input(),
            GeError::Io { .. } => false,
        }
    }
}
