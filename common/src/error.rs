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
    /// The document is not TOML.
    #[error("invalid config{}: {message}", spaced(origin))]
    Parse {
        /// Where the document came from.
        origin: String,
        /// toml's message, which names the key, line and column.
        message: String,
    },
    /// Sections or values break the schema: every problem found in the document.
    #[error("invalid config{}: {}", spaced(origin), list(problems))]
    Invalid {
        /// Where the document came from.
        origin: String,
        /// Each problem, in the order of the sections.
        problems: Vec<Problem>,
    },
}

/// One problem of a configuration: the field (or section) and what is wrong with it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Problem {
    /// Dotted path of the field, e.g. `sim.camera.fx`, or the section a key or type error is in.
    pub field: String,
    /// The rule it broke, e.g. "must be a finite number > 0", or what could not be read.
    pub rule: String,
}

/// The origin after a space; nothing for a config checked in memory (no origin).
fn spaced(origin: &str) -> String {
    if origin.is_empty() {
        String::new()
    } else {
        format!(" {origin}")
    }
}

fn list(problems: &[Problem]) -> String {
    let each: Vec<String> = problems
        .iter()
        .map(|p| format!("field `{}` {}", p.field, p.rule))
        .collect();
    match each.len() {
        1 => each[0].clone(),
        n => format!("{n} problems: {}", each.join("; ")),
    }
}
