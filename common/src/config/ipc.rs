//! Local inter-process communication (iceoryx2): the namespace and root of a run.

use serde::{Deserialize, Serialize};

use super::Validator;

/// Local inter-process communication.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct IpcConfig {
    /// Namespace of this run's iceoryx2 services and files; processes of one run share it and
    /// runs side by side must differ. Letters, digits, `_` and `-`, at most 32.
    pub namespace: String,
    /// iceoryx2 root directory for its file-based parts; unset: iceoryx2's default.
    pub root: Option<String>,
}

impl Default for IpcConfig {
    fn default() -> Self {
        Self {
            namespace: "opg".into(),
            root: None,
        }
    }
}

impl IpcConfig {
    /// Checks this section's rules that serde cannot express, each broken one into `v`.
    pub(crate) fn validate(&self, v: &mut Validator) {
        let ns = &self.namespace;
        if ns.is_empty()
            || ns.len() > 32
            || !ns
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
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
