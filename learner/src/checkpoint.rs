//! Checkpoints: everything the learner needs to continue — weights (safetensors), optimiser
//! state (safetensors), counters, T_g, per-actor cursors and the seed — written atomically.
//!
//! ```text
//! <run>/checkpoints/ckpt-0000000500/policy.safetensors     DQN + coordinator (strict load)
//!                                  /optimizer.safetensors  momentum / Adam moments
//!                                  /target.safetensors     target network (when configured)
//!                                  /state.json             counters, T_g, cursors, sizes + CRCs
//! <run>/checkpoints/latest                                 name of the newest complete one
//! ```
//!
//! A checkpoint is written into a temporary folder, every file synced, then renamed into place;
//! only then does `latest` (itself replaced by rename) point at it. A crash leaves either the old
//! or the new checkpoint, never a half one. Loading checks each file's size and CRC against
//! `state.json` before parsing, so truncation is named as such, and then loads strictly.

use std::collections::{BTreeMap, HashMap};
use std::io::Write;
use std::path::{Path, PathBuf};

use opg_common::config::OptimizerKind;
use opg_policy::params::{from_safetensors, tensors_by_name, to_safetensors};
use opg_policy::policy::Architecture;
use serde::{Deserialize, Serialize};

use crate::progress::{ActorCursor, Progress};
use crate::trainer::Trainer;

/// Layout version of `state.json`.
pub const CHECKPOINT_FORMAT: u32 = 1;
const POLICY_FILE: &str = "policy.safetensors";
const OPTIMIZER_FILE: &str = "optimizer.safetensors";
const TARGET_FILE: &str = "target.safetensors";
const STATE_FILE: &str = "state.json";
const LATEST_FILE: &str = "latest";
/// Largest `state.json` read.
const MAX_STATE_BYTES: u64 = 16 << 20;

/// Why a checkpoint could not be written or read.
#[derive(Debug, thiserror::Error)]
#[error("checkpoint {path}: {detail}")]
pub struct CheckpointError {
    /// The file or folder concerned.
    pub path: String,
    /// What went wrong.
    pub detail: String,
}

fn err(path: &Path, detail: impl Into<String>) -> CheckpointError {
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

/// The learner's counters, saved and restored together.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Counters {
    /// Updates done.
    pub updates: u64,
    /// Last weights version broadcast.
    pub weights_version: u64,
    /// Successful grasps the coordinator has trained on (counted per sampled item).
    pub coordinator_positives: u64,
    /// Grasps the coordinator has trained on (counted per sampled item).
    pub coordinator_examples: u64,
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

fn write_synced(path: &Path, bytes: &[u8]) -> Result<FileRecord, CheckpointError> {
    let mut f = std::fs::File::create(path).map_err(|e| err(path, e.to_string()))?;
    f.write_all(bytes).map_err(|e| err(path, e.to_string()))?;
    f.sync_all().map_err(|e| err(path, e.to_string()))?;
    Ok(FileRecord {
        bytes: bytes.len() as u64,
        crc32: crc32fast::hash(bytes),
    })
}

fn sync_dir(dir: &Path) {
    if let Ok(d) = std::fs::File::open(dir) {
        let _ = d.sync_all();
    }
}

/// Where a run's checkpoints live.
pub fn checkpoints_dir(run_dir: &Path) -> PathBuf {
    run_dir.join("checkpoints")
}

/// Writes a checkpoint under `run_dir` and points `latest` at it; keeps the newest `keep`.
pub fn save(
    run_dir: &Path,
    trainer: &Trainer,
    progress: &Progress,
    counters: Counters,
    seed: u64,
    keep: usize,
) -> Result<PathBuf, CheckpointError> {
    let root = checkpoints_dir(run_dir);
    std::fs::create_dir_all(&root).map_err(|e| err(&root, e.to_string()))?;
    let name = format!("ckpt-{:010}", counters.updates);
    let tmp = root.join(format!(".{name}.tmp-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&tmp);
    std::fs::create_dir_all(&tmp).map_err(|e| err(&tmp, e.to_string()))?;

    let policy_bytes = trainer
        .policy()
        .to_safetensors()
        .map_err(|e| err(&tmp.join(POLICY_FILE), e.to_string()))?;
    let (dqn_state, dqn_steps) = trainer.dqn_optimizer().state();
    let (coord_state, coord_steps) = trainer.coordinator_optimizer().state();
    let optimizer_tensors: Vec<(String, tch::Tensor)> = dqn_state
        .into_iter()
        .map(|(n, t)| (format!("dqn.{n}"), t))
        .chain(
            coord_state
                .into_iter()
                .map(|(n, t)| (format!("coordinator.{n}"), t)),
        )
        .collect();
    let optimizer_bytes = to_safetensors(&optimizer_tensors, BTreeMap::new())
        .map_err(|e| err(&tmp.join(OPTIMIZER_FILE), e.to_string()))?;

    let mut files = BTreeMap::new();
    if let Some(target) = trainer.target() {
        let bytes = target
            .to_safetensors()
            .map_err(|e| err(&tmp.join(TARGET_FILE), e.to_string()))?;
        files.insert(
            TARGET_FILE.to_string(),
            write_synced(&tmp.join(TARGET_FILE), &bytes)?,
        );
    }
    files.insert(
        POLICY_FILE.to_string(),
        write_synced(&tmp.join(POLICY_FILE), &policy_bytes)?,
    );
    files.insert(
        OPTIMIZER_FILE.to_string(),
        write_synced(&tmp.join(OPTIMIZER_FILE), &optimizer_bytes)?,
    );
    let state = CheckpointState {
        format: CHECKPOINT_FORMAT,
        updates: counters.updates,
        global_iteration: progress.global_iteration(),
        weights_version: counters.weights_version,
        coordinator_positives: counters.coordinator_positives,
        coordinator_examples: counters.coordinator_examples,
        t_g: progress.t_g(),
        actors: progress.actors().clone(),
        optimizer: trainer.dqn_optimizer().settings().kind,
        dqn_optimizer_steps: dqn_steps,
        coordinator_optimizer_steps: coord_steps,
        seed,
        architecture: trainer.policy().architecture().clone(),
        files,
    };
    let json = serde_json::to_vec_pretty(&state).expect("state serialises");
    write_synced(&tmp.join(STATE_FILE), &json)?;
    sync_dir(&tmp);

    let dest = root.join(&name);
    if dest.exists() {
        // Same update count written twice (a final checkpoint right after a periodic one).
        std::fs::remove_dir_all(&dest).map_err(|e| err(&dest, e.to_string()))?;
    }
    std::fs::rename(&tmp, &dest).map_err(|e| err(&dest, e.to_string()))?;
    let latest_tmp = root.join(format!(".{LATEST_FILE}.tmp-{}", std::process::id()));
    write_synced(&latest_tmp, name.as_bytes())?;
    std::fs::rename(&latest_tmp, root.join(LATEST_FILE))
        .map_err(|e| err(&root.join(LATEST_FILE), e.to_string()))?;
    sync_dir(&root);
    prune(&root, keep, &name);
    Ok(dest)
}

/// Removes all but the newest `keep` checkpoints (never `current`).
fn prune(root: &Path, keep: usize, current: &str) {
    let Ok(entries) = std::fs::read_dir(root) else {
        return;
    };
    let mut names: Vec<String> = entries
        .filter_map(Result::ok)
        .filter_map(|e| e.file_name().into_string().ok())
        .filter(|n| n.starts_with("ckpt-"))
        .collect();
    names.sort();
    let excess = names.len().saturating_sub(keep);
    for n in names.into_iter().take(excess) {
        if n != current {
            let _ = std::fs::remove_dir_all(root.join(n));
        }
    }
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
    Err(err(
        path,
        "no checkpoint here (expected a run directory, its checkpoints/ folder or a ckpt-* folder)",
    ))
}

fn read_checked(dir: &Path, name: &str, record: &FileRecord) -> Result<Vec<u8>, CheckpointError> {
    let path = dir.join(name);
    let bytes = std::fs::read(&path).map_err(|e| err(&path, e.to_string()))?;
    if bytes.len() as u64 != record.bytes {
        return Err(err(
            &path,
            format!(
                "{} bytes, state.json records {} (truncated or replaced)",
                bytes.len(),
                record.bytes
            ),
        ));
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
    let len = std::fs::metadata(&path)
        .map_err(|e| err(&path, e.to_string()))?
        .len();
    if len > MAX_STATE_BYTES {
        return Err(err(
            &path,
            format!("{len} bytes is more than {MAX_STATE_BYTES}"),
        ));
    }
    let text = std::fs::read(&path).map_err(|e| err(&path, e.to_string()))?;
    let state: CheckpointState =
        serde_json::from_slice(&text).map_err(|e| err(&path, format!("unreadable: {e}")))?;
    if state.format != CHECKPOINT_FORMAT {
        return Err(err(
            &path,
            format!(
                "format {}, this build reads {CHECKPOINT_FORMAT}",
                state.format
            ),
        ));
    }
    Ok(state)
}

/// Loads the checkpoint in `dir` into `trainer` (strictly) and returns the progress and
/// counters to continue from. Nothing is changed when an error is returned before the weights
/// are copied; a failure after (optimiser state) leaves the caller to abort.
pub fn load(
    dir: &Path,
    trainer: &mut Trainer,
    method: &opg_common::config::MethodConfig,
) -> Result<(Progress, Counters, CheckpointState), CheckpointError> {
    let state = read_state(dir)?;
    if &state.architecture != trainer.policy().architecture() {
        return Err(err(
            &dir.join(STATE_FILE),
            format!(
                "written for {:?}, the configured network is {:?}",
                state.architecture,
                trainer.policy().architecture()
            ),
        ));
    }
    let configured = trainer.dqn_optimizer().settings().kind;
    if state.optimizer != configured {
        return Err(err(
            &dir.join(STATE_FILE),
            format!(
                "optimizer {:?} in the checkpoint, {configured:?} configured",
                state.optimizer
            ),
        ));
    }
    let record = |name: &str| {
        state
            .files
            .get(name)
            .copied()
            .ok_or_else(|| err(&dir.join(STATE_FILE), format!("lists no {name}")))
    };
    let policy_bytes = read_checked(dir, POLICY_FILE, &record(POLICY_FILE)?)?;
    let target_bytes = match trainer.target() {
        Some(_) => Some(read_checked(dir, TARGET_FILE, &record(TARGET_FILE)?)?),
        None => None,
    };
    let optimizer_bytes = read_checked(dir, OPTIMIZER_FILE, &record(OPTIMIZER_FILE)?)?;
    let optimizer_origin = dir.join(OPTIMIZER_FILE).display().to_string();
    let optimizer_file = from_safetensors(&optimizer_bytes, &optimizer_origin)
        .map_err(|e| err(&dir.join(OPTIMIZER_FILE), e.to_string()))?;
    let all = tensors_by_name(&optimizer_file, &optimizer_origin)
        .map_err(|e| err(&dir.join(OPTIMIZER_FILE), e.to_string()))?;
    let split = |prefix: &str| -> HashMap<String, tch::Tensor> {
        all.iter()
            .filter_map(|(n, t)| {
                n.strip_prefix(prefix)
                    .map(|n| (n.to_string(), t.shallow_clone()))
            })
            .collect()
    };
    let (dqn_state, coord_state) = (split("dqn."), split("coordinator."));
    if dqn_state.len() + coord_state.len() != all.len() {
        return Err(err(
            &dir.join(OPTIMIZER_FILE),
            "holds tensors of neither the DQN nor the coordinator",
        ));
    }
    trainer
        .policy()
        .load_safetensors(&policy_bytes, &dir.join(POLICY_FILE).display().to_string())
        .map_err(|e| err(&dir.join(POLICY_FILE), e.to_string()))?;
    if let (Some(target), Some(bytes)) = (trainer.target(), &target_bytes) {
        target
            .load_safetensors(bytes, &dir.join(TARGET_FILE).display().to_string())
            .map_err(|e| err(&dir.join(TARGET_FILE), e.to_string()))?;
    }
    let (dqn_opt, coord_opt) = trainer.optimizers_mut();
    dqn_opt
        .restore(&dqn_state, state.dqn_optimizer_steps, &optimizer_origin)
        .map_err(|e| err(&dir.join(OPTIMIZER_FILE), e))?;
    coord_opt
        .restore(
            &coord_state,
            state.coordinator_optimizer_steps,
            &optimizer_origin,
        )
        .map_err(|e| err(&dir.join(OPTIMIZER_FILE), e))?;
    let progress = Progress::restore(
        method,
        state.global_iteration,
        state.actors.clone(),
        state.t_g,
    );
    let counters = Counters {
        updates: state.updates,
        weights_version: state.weights_version,
        coordinator_positives: state.coordinator_positives,
        coordinator_examples: state.coordinator_examples,
    };
    Ok((progress, counters, state))
}
