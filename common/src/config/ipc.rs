//! Local inter-process communication (iceoryx2): the namespace and root of a run.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::Validator;

/// The namespace of processes started by hand with none configured (`opg-actor`,
/// `opg-replay serve`, `opg-learner train` outside a launch).
pub const STANDALONE_NAMESPACE: &str = "opg";

/// Longest namespace (iceoryx2 file names hold it, prefix and service names included).
const NAMESPACE_MAX: usize = 32;

/// Local inter-process communication.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IpcConfig {
    /// Namespace of this run's iceoryx2 services and files; processes of one run share it and
    /// runs side by side must differ. Letters, digits, `_` and `-`, at most 32. Unset (the
    /// default): `opg-launch` derives one from the run directory ([`namespace_for_run_dir`])
    /// and writes it into the run's `config.toml`, so each run on a machine has its own;
    /// a process started by hand uses [`STANDALONE_NAMESPACE`] (`opg-actor --namespace`
    /// names another).
    pub namespace: Option<String>,
    /// iceoryx2 root directory for its file-based parts; unset: iceoryx2's default.
    pub root: Option<String>,
}

impl IpcConfig {
    /// The namespace the processes use: the configured one, else [`STANDALONE_NAMESPACE`].
    pub fn namespace(&self) -> &str {
        self.namespace.as_deref().unwrap_or(STANDALONE_NAMESPACE)
    }

    /// Checks this section's rules that serde cannot express, each broken one into `v`.
    pub(crate) fn validate(&self, v: &mut Validator) {
        if self
            .namespace
            .as_deref()
            .is_some_and(|ns| !valid_namespace(ns))
        {
            v.fail(
                "ipc.namespace",
                "must be 1 to 32 letters, digits, `_` or `-`",
            );
        }
        if self
            .root
            .as_ref()
            .is_some_and(|r| r.is_empty() || r.len() > 40)
        {
            v.fail(
                "ipc.root",
                "must be a path of 1 to 40 bytes (iceoryx2 socket paths are short)",
            );
        }
    }
}

fn valid_namespace(ns: &str) -> bool {
    !ns.is_empty()
        && ns.len() <= NAMESPACE_MAX
        && ns
            .chars()
            .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
}

/// The namespace `opg-launch` gives a run in `run_dir` when none is configured: `opg-`, the
/// directory's name (its letters, digits, `_` and `-`, at most 18) and 8 hex digits of a hash
/// of its absolute path, e.g. `opg-r45-3f9a0c2e`. Two directories give two namespaces (up to
/// the hash: 1 in 4·10⁹), the same directory always the same one, so `--resume` finds its
/// own run; the name says whose files `/dev/shm` holds.
pub fn namespace_for_run_dir(run_dir: &Path) -> String {
    let absolute = std::path::absolute(run_dir).unwrap_or_else(|_| run_dir.to_path_buf());
    // FNV-1a, 64 bits: stable across Rust releases, unlike the standard library's hasher.
    let hash = absolute
        .as_os_str()
        .as_encoded_bytes()
        .iter()
        .fold(0xcbf2_9ce4_8422_2325_u64, |h, &b| {
            (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
        });
    let name: String = absolute
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default()
        .chars()
        .filter(|c| c.is_ascii_alphanumeric() || *c == '_' || *c == '-')
        .take(18)
        .collect();
    let ns = if name.is_empty() {
        format!("opg-{:08x}", hash as u32)
    } else {
        format!("opg-{name}-{:08x}", hash as u32)
    };
    debug_assert!(valid_namespace(&ns), "{ns}");
    ns
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn run_directories_get_namespaces_of_their_own() {
        let a = namespace_for_run_dir(Path::new("/srv/runs/exp-a"));
        let b = namespace_for_run_dir(Path::new("/srv/runs/exp-b"));
        let elsewhere = namespace_for_run_dir(Path::new("/home/u/runs/exp-a"));
        assert!(
            a.starts_with("opg-exp-a-") && b.starts_with("opg-exp-b-"),
            "{a} {b}"
        );
        assert_ne!(a, elsewhere, "the same name in another place");
        assert_eq!(a, namespace_for_run_dir(Path::new("/srv/runs/exp-a")));
        // Odd characters are dropped and long names cut, within the namespace rules.
        let odd = namespace_for_run_dir(Path::new("/r/run dir: über.long-name-of-an-experiment"));
        assert!(
            valid_namespace(&odd) && odd.starts_with("opg-rundirberlong-n"),
            "{odd}"
        );
        assert!(valid_namespace(&namespace_for_run_dir(Path::new("/"))));
        // A relative directory is taken from the working directory.
        let here = std::env::current_dir().unwrap().join("runs/x");
        assert_eq!(
            namespace_for_run_dir(Path::new("runs/x")),
            namespace_for_run_dir(&here)
        );
    }

    #[test]
    fn an_unset_namespace_is_the_standalone_one() {
        let mut ipc = IpcConfig::default();
        assert_eq!(ipc.namespace(), STANDALONE_NAMESPACE);
        ipc.namespace = Some("exp1".into());
        assert_eq!(ipc.namespace(), "exp1");
    }
}
