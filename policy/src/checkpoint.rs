//! The checkpoint format, and reading one: what a run leaves on disk for evaluation, for
//! resuming and for reading back its weights. Writing and restoring the optimiser belong to the
//! learner (`opg_learner::checkpoint`); reading the weights back is here, beside the networks,
//! so evaluation loads a checkpoint without linking the learner.
//!
//! ```text
//! <run>/checkpoints/ckpt-0000000500/policy.safetensors     DQN + coordinator (strict load)
//!                                  /optimizer.safetensors  momentum / Adam moments
//!                                  /target.safetensors     target network (when configured)
//!                                  /state.json             counters, T_g, cursors, sizes + CRCs
//! <run>/checkpoints/latest                                 name of the newest complete one
//! ```
//!
//! Every file's size and CRC-32 are checked against `state.json` before it is parsed, so
//! truncation is named as such.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};

use opg_common::config::OptimizerKind;
use opg_common::files::{read_bounded, BoundedReadError};
use serde::{Deserialize, Serialize};

use crate::policy::Architecture;

/// Where one actor's action reports stand, as the learner counted them.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct ActorCursor {
    /// Its current process start.
    pub incarnation: u64,
    /// The last sequence number counted.
    pub sequence: u64,
}

/// Layout version of `state.json`.
pub const CHECKPOINT_FORMAT: u32 = 1;
pub const POLICY_FILE: &str = "policy.safetensors";
pub const OPTIMIZER_FILE: &str = "optimizer.safetensors";
pub const TARGET_FILE: &str = "target.safetensors";
pub const STATE_FILE: &str = "state.json";
pub const LATEST_FILE: &str = "latest";
/// Largest `state.json` read.
pub const MAX_STATE_BYTES: u64 = 16 << 20;

/// Why a checkpoint could not be written or read.
#[derive(Debug, thiserror::Error)]
#[error("checkpoint {path}: {detail}")]
pub struct CheckpointError {
    /// The file or folder concerned.
    pub path: String,
    /// What went wrong.
    pub detail: String,
}

/// A [`CheckpointError`] about `path`.
pub fn err(path: &Path, detail: impl Into<String>) -> CheckpointError {
    CheckpointError {
        path: path.display().to_string(),
        detail: detail.into(),
    }
}

/// Size and checksum of one file.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct FileRecord {
    /// Bytes.
    pub bytes: u64,
    /// CRC-32.
    pub crc32: u32,
}

/// `state.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CheckpointState {
    /// [`CHECKPOINT_FORMAT`].
    pub format: u32,
    /// Updates done.
    pub updates: u64,
    /// Actions by all actors.
    pub global_iteration: u64,
    /// Last weights version broadcast.
    pub weights_version: u64,
    /// Successful grasps the coordinator has trained on.
    #[serde(default)]
    pub coordinator_positives: u64,
    /// Grasps the coordinator has trained on.
    #[serde(default)]
    pub coordinator_examples: u64,
    /// T_g.
    pub t_g: f32,
    /// Per-actor report cursors.
    pub actors: BTreeMap<u32, ActorCursor>,
    /// Optimiser of the Q-networks.
    pub optimizer: OptimizerKind,
    /// Steps of the Q-network optimiser.
    pub dqn_optimizer_steps: u64,
    /// Steps of the coordinator optimiser.
    pub coordinator_optimizer_steps: u64,
    /// The run seed. libtorch's generator draws only at initialisation, which the saved
    /// weights replace; on resume it is reseeded from this and `updates`.
    pub seed: u64,
    /// The networks the files are for.
    pub architecture: Architecture,
    /// The files beside this one.
    pub files: BTreeMap<String, FileRecord>,
}

/// Writes `bytes` to `path` and syncs it; returns its size and CRC-32.
pub fn write_synced(path: &Path, bytes: &[u8]) -> Result<FileRecord, CheckpointError> {
    // Fault injection (learner/tests/crash_matrix.rs): an error or a crash before the file
    // is created, and between its write and its sync.
    fail::fail_point!("checkpoint::create_file", |_| Err(injected(path)));
    let mut f = std::fs::File::create(path).map_err(|e| err(path, e.to_string()))?;
    f.write_all(bytes).map_err(|e| err(path, e.to_string()))?;
    fail::fail_point!("checkpoint::sync_file", |_| Err(injected(path)));
    f.sync_all().map_err(|e| err(path, e.to_string()))?;
    Ok(FileRecord {
        bytes: bytes.len() as u64,
        crc32: crc32fast::hash(bytes),
    })
}

/// The error an injected fault returns (`fail` points; only test builds have them).
pub fn injected(path: &Path) -> CheckpointError {
    err(path, "injected fault".to_string())
}

/// Syncs a folder (so a rename into it is durable); best effort.
pub fn sync_dir(dir: &Path) {
    if let Ok(d) = std::fs::File::open(dir) {
        let _ = d.sync_all();
    }
}

/// Where a run's checkpoints live.
pub fn checkpoints_dir(run_dir: &Path) -> PathBuf {
    run_dir.join("checkpoints")
}
/// The checkpoint folder `path` designates: a run directory, its `checkpoints/`, or one
/// `ckpt-*` folder.
pub fn resolve(path: &Path) -> Result<PathBuf, CheckpointError> {
    if path.join(STATE_FILE).is_file() {
        return Ok(path.to_path_buf());
    }
    for root in [checkpoints_dir(path), path.to_path_buf()] {
        let latest = root.join(LATEST_FILE);
        if latest.is_file() {
            let name = std::fs::read_to_string(&latest).map_err(|e| err(&latest, e.to_string()))?;
            let name = name.trim();
            if name.is_empty() || name.contains('/') || name.len() > 64 {
                return Err(err(
                    &latest,
                    format!("does not name a checkpoint: {name:?}"),
                ));
            }
            return Ok(root.join(name));
        }
    }
    Err(err(path, NO_CHECKPOINT))
}

/// The newest checkpoint under `path` that reads back whole, for resuming: `path` itself when
/// it is one `ckpt-*` folder (checked, no fallback: it was asked for by name); otherwise the
/// one `latest` names, and when that is missing, dangling or damaged, the newest other
/// `ckpt-*` folder whose state and files all check. Each one passed over comes back with why,
/// for the caller to report; an error when none is whole.
pub fn newest_valid(path: &Path) -> Result<(PathBuf, Vec<CheckpointError>), CheckpointError> {
    if path.join(STATE_FILE).is_file() {
        verify(path)?;
        return Ok((path.to_path_buf(), Vec::new()));
    }
    let root = [checkpoints_dir(path), path.to_path_buf()]
        .into_iter()
        .find(|r| r.join(LATEST_FILE).is_file() || has_checkpoints(r))
        .ok_or_else(|| err(path, NO_CHECKPOINT))?;
    let mut candidates: Vec<PathBuf> = Vec::new();
    let mut passed_over = Vec::new();
    match resolve(&root) {
        Ok(named) => candidates.push(named),
        Err(e) => passed_over.push(e),
    }
    let mut others: Vec<PathBuf> = checkpoint_folders(&root);
    // Newest first: names sort by update count (zero-padded), re-saves after their first.
    others.sort();
    others.reverse();
    others.retain(|o| !candidates.contains(o));
    candidates.extend(others);
    for dir in candidates {
        match verify(&dir) {
            Ok(()) => return Ok((dir, passed_over)),
            Err(e) => passed_over.push(e),
        }
    }
    let why: Vec<String> = passed_over.iter().map(ToString::to_string).collect();
    Err(err(
        &root,
        format!("no checkpoint reads back whole: {}", why.join("; ")),
    ))
}

const NO_CHECKPOINT: &str =
    "no checkpoint here (expected a run directory, its checkpoints/ folder or a ckpt-* folder)";

/// The `ckpt-*` folders in `root` (not the temporary ones, which start with a dot).
fn checkpoint_folders(root: &Path) -> Vec<PathBuf> {
    let Ok(entries) = std::fs::read_dir(root) else {
        return Vec::new();
    };
    entries
        .filter_map(Result::ok)
        .filter(|e| {
            e.file_name()
                .to_str()
                .is_some_and(|n| n.starts_with("ckpt-"))
        })
        .map(|e| e.path())
        .filter(|p| p.is_dir())
        .collect()
}

fn has_checkpoints(root: &Path) -> bool {
    !checkpoint_folders(root).is_empty()
}

/// Checks a checkpoint folder: its state reads and every file it lists has its size and CRC.
pub fn verify(dir: &Path) -> Result<(), CheckpointError> {
    let state = read_state(dir)?;
    for (name, record) in &state.files {
        if name.contains('/') || name.starts_with('.') {
            return Err(err(
                &dir.join(STATE_FILE),
                format!("lists {name:?}, not a file of the folder"),
            ));
        }
        read_checked(dir, name, record)?;
    }
    Ok(())
}

/// Reads `name` in `dir`, checked against the size and CRC-32 recorded for it.
pub fn read_checked(
    dir: &Path,
    name: &str,
    record: &FileRecord,
) -> Result<Vec<u8>, CheckpointError> {
    let path = dir.join(name);
    let wrong_size = |len: u64| {
        err(
            &path,
            format!(
                "{len} bytes, state.json records {} (truncated or replaced)",
                record.bytes
            ),
        )
    };
    // Bounded by the recorded size: a file replaced by a larger one is refused before it is read.
    let bytes = match read_bounded(&path, record.bytes) {
        Ok(bytes) => bytes,
        Err(BoundedReadError::TooLarge { len, .. }) => return Err(wrong_size(len)),
        Err(BoundedReadError::Io(e)) => return Err(err(&path, e.to_string())),
    };
    if bytes.len() as u64 != record.bytes {
        return Err(wrong_size(bytes.len() as u64));
    }
    if crc32fast::hash(&bytes) != record.crc32 {
        return Err(err(&path, "checksum does not match state.json (corrupted)"));
    }
    Ok(bytes)
}

/// The policy weights (`policy.safetensors`) of the checkpoint in `dir` whose state is
/// `state`, checked against the size and CRC-32 it records: what evaluation loads.
pub fn read_policy(dir: &Path, state: &CheckpointState) -> Result<Vec<u8>, CheckpointError> {
    let record = state
        .files
        .get(POLICY_FILE)
        .ok_or_else(|| err(&dir.join(STATE_FILE), format!("lists no {POLICY_FILE}")))?;
    read_checked(dir, POLICY_FILE, record)
}

/// Reads `state.json` of a checkpoint folder.
pub fn read_state(dir: &Path) -> Result<CheckpointState, CheckpointError> {
    let path = dir.join(STATE_FILE);
    let text = read_bounded(&path, MAX_STATE_BYTES).map_err(|e| err(&path, e.to_string()))?;
    parse_state(&text).map_err(|detail| err(&path, detail))
}

/// Parses the bytes of a `state.json` and checks its format. The error says what is wrong
/// (the caller names the file).
pub fn parse_state(bytes: &[u8]) -> Result<CheckpointState, String> {
    let state: CheckpointState =
        serde_json::from_slice(bytes).map_err(|e| format!("unreadable: {e}"))?;
    if state.format != CHECKPOINT_FORMAT {
        return Err(format!(
            "format {}, this build reads {CHECKPOINT_FORMAT}",
            state.format
        ));
    }
    // JSON has no infinity: 1e39 reads as an f32 infinity, which a later save would write as
    // null, and a T_g or a depth scale that is not finite is no state to resume from.
    for (name, value) in [
        ("t_g", state.t_g),
        (
            "architecture.depth_scale_m",
            state.architecture.depth_scale_m,
        ),
    ] {
        if !value.is_finite() {
            return Err(format!("{name} {value} is not finite"));
        }
    }
    Ok(state)
}

#[cfg(test)]
mod tests {
    use super::*;

    const STATE: &str = r#"{"format":1,"updates":5,"global_iteration":40,"weights_version":2,
        "t_g":0.5,"actors":{"0":{"incarnation":7,"sequence":40}},"optimizer":"sgd",
        "dqn_optimizer_steps":5,"coordinator_optimizer_steps":1,"seed":3,
        "architecture":{"trunk":"light","light_channels":[8,16,32,64],"head_channels":64,
        "coordinator_hidden":64,"rotations":16,"side":224,"depth_scale_m":0.1},
        "files":{"policy.safetensors":{"bytes":10,"crc32":1}}}"#;

    #[test]
    fn a_listed_file_is_read_no_further_than_its_recorded_size() {
        let dir = tempfile::tempdir().unwrap();
        let record = write_synced(&dir.path().join("a.bin"), &[7u8; 100]).unwrap();
        assert_eq!(
            read_checked(dir.path(), "a.bin", &record).unwrap().len(),
            100
        );
        std::fs::write(dir.path().join("a.bin"), vec![7u8; 5000]).unwrap();
        let e = read_checked(dir.path(), "a.bin", &record).unwrap_err();
        assert!(
            e.detail.contains("5000 bytes, state.json records 100"),
            "{e}"
        );
        std::fs::write(dir.path().join("a.bin"), [7u8; 99]).unwrap();
        let e = read_checked(dir.path(), "a.bin", &record).unwrap_err();
        assert!(e.detail.contains("99 bytes, state.json records 100"), "{e}");
        std::fs::write(dir.path().join("a.bin"), [8u8; 100]).unwrap();
        let e = read_checked(dir.path(), "a.bin", &record).unwrap_err();
        assert!(e.detail.contains("checksum"), "{e}");
    }

    #[test]
    fn a_state_with_an_infinite_t_g_is_refused() {
        // Found by fuzzing (opg-fuzz checkpoint-state): 1e39 read as an f32 infinity.
        assert_eq!(parse_state(STATE.as_bytes()).unwrap().t_g, 0.5);
        let e = parse_state(STATE.replace("0.5", "1e39").as_bytes()).unwrap_err();
        assert!(e.contains("t_g inf is not finite"), "{e}");
        let e = parse_state(STATE.replace("0.1}", "-1e39}").as_bytes()).unwrap_err();
        assert!(
            e.contains("architecture.depth_scale_m -inf is not finite"),
            "{e}"
        );
        let e = parse_state(STATE.replace("\"format\":1", "\"format\":2").as_bytes()).unwrap_err();
        assert!(e.contains("format 2"), "{e}");
    }
}
