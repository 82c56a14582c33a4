//! Errors of the simulator.

/// Why a simulator operation could not be carried out. Outcomes of primitives (a failed
/// grasp, a push that moved nothing) are values, not errors.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SimError {
    /// An embedded or user mesh is malformed.
    #[error("mesh {mesh}, line {line}: {message}")]
    Mesh {
        /// Mesh file name.
        mesh: String,
        /// 1-based line (0 when the problem is the whole file).
        line: usize,
        /// What is wrong.
        message: String,
    },
    /// A test-case file is malformed.
    #[error("{path}:{line}: field `{field}`: {message}")]
    Case {
        /// The file as given.
        path: String,
        /// 1-based line number.
        line: usize,
        /// The field of the line format (`mesh`, `x`, `label`, ...).
        field: String,
        /// What is wrong with it.
        message: String,
    },
    /// A file could not be read.
    #[error("cannot read {path}: {source}")]
    Io {
        /// The path as given.
        path: String,
        /// The I/O error.
        source: std::io::Error,
    },
    /// An action names a pixel outside the heightmap.
    #[error("pixel ({row}, {col}) is outside the {size}×{size} heightmap")]
    PixelOutOfRange {
        /// Row asked for.
        row: usize,
        /// Column asked for.
        col: usize,
        /// Heightmap side.
        size: usize,
    },
    /// An action names a rotation index outside 0..count.
    #[error("rotation index {index} is outside 0..{count}")]
    RotationOutOfRange {
        /// Index asked for.
        index: usize,
        /// Number of rotations.
        count: usize,
    },
    /// An object index that is not (or no longer) in the scene.
    #[error("object {index} is not in the scene ({reason})")]
    NoSuchObject {
        /// Index asked for.
        index: usize,
        /// Why not: out of range, grasped, left the workspace.
        reason: String,
    },
    /// A scene request that cannot be met (no objects, too many objects, ...).
    #[error("invalid scene: {0}")]
    Scene(String),
    /// The amodal module failed on a frame (libtorch refused the inference).
    #[error("amodal module: {0}")]
    Amodal(String),
}

impl SimError {
    /// Whether the error is the user's input (a case file, a pixel, a rotation, an object
    /// index): the binaries exit 2 for it.
    pub fn is_bad_input(&self) -> bool {
        matches!(
            self,
            SimError::Case { .. }
                | SimError::Io { .. }
                | SimError::PixelOutOfRange { .. }
                | SimError::RotationOutOfRange { .. }
                | SimError::NoSuchObject { .. }
        )
    }
}
