//! Errors of the shared crate.

/// Why a configuration could not be loaded.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ConfigError {
    /// The file could not be read.
    #[error("cannot read config file {path}: {source}")]
    Read {
        /// The path as given.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// The TOML is malformed, has an unknown key, or a value of the wrong type.
    #[error("invalid config {origin}: {message}")]
    Parse {
        /// Where the document came from.
        origin: String,
        /// toml's message, which names the key, line and column.
        message: String,
    },
    /// A value breaks a rule of the schema.
    #[error("invalid config {origin}: field `{field}` {rule}")]
    Invalid {
        /// Where the document came from.
        origin: String,
        /// Dotted path of the field, e.g. `sim.camera.fx`.
        field: String,
        /// The rule it broke, e.g. "must be a finite number > 0".
        rule: String,
    },
}

impl ConfigError {
    pub(crate) fn with_origin(self, origin: &str) -> Self {
        match self {
            ConfigError::Invalid { field, rule, .. } => ConfigError::Invalid {
                origin: origin.to_string(),
                field,
                rule,
            },
            other => other,
        }
    }
}
