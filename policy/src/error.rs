//! Errors of the policy crate.

/// Why a network or a parameter file failed.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PolicyError {
    /// libtorch refused an operation.
    #[error("{context}: {source}")]
    Torch {
        /// What was being done.
        context: String,
        /// libtorch's error.
        source: tch::TchError,
    },
    /// A parameter file or message does not fit the network.
    #[error("{origin}: {detail}")]
    Params {
        /// The file or message.
        origin: String,
        /// What does not match.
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
}

impl PolicyError {
    /// A parameter mismatch.
    pub fn params(origin: impl Into<String>, detail: impl Into<String>) -> Self {
        PolicyError::Params {
            origin: origin.into(),
            detail: detail.into(),
        }
    }
}

impl PolicyError {
    /// Whether the error is the user's input (a parameter file that does not read or does not
    /// fit the network): the binaries exit 2 for it.
    pub fn is_bad_input(&self) -> bool {
        matches!(self, PolicyError::Params { .. } | PolicyError::Io { .. })
    }
}

/// Attaches context to a libtorch result.
pub(crate) trait TorchContext<T> {
    fn ctx(self, context: impl FnOnce() -> String) -> Result<T, PolicyError>;
}

impl<T> TorchContext<T> for Result<T, tch::TchError> {
    fn ctx(self, context: impl FnOnce() -> String) -> Result<T, PolicyError> {
        self.map_err(|source| PolicyError::Torch {
            context: context(),
            source,
        })
    }
}
