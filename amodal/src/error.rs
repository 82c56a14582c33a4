//! The crate's error type.

use std::path::PathBuf;

use opg_sim::SimError;

/// What can go wrong in dataset generation, reading, training and evaluation.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum AmodalError {
    /// Reading or writing a file failed.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file or directory.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// A dataset file is malformed or disagrees with its manifest.
    #[error("{}: {reason}", path.display())]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// Bad generation settings (named).
    #[error("{field}: {reason}")]
    Settings {
        /// The option.
        field: &'static str,
        /// The rule it broke.
        reason: String,
    },
    /// The simulator could not build a scene.
    #[error("scene {scene}: {source}")]
    Sim {
        /// Scene index.
        scene: usize,
        /// The cause.
        source: SimError,
    },
    /// libtorch failed.
    #[error("libtorch: {0}")]
    Torch(String),
    /// Encoding a record failed.
    #[error("encoding: {0}")]
    Encode(String),
}
