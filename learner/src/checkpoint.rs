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
//! The format and its reading are `opg_policy::checkpoint` (evaluation reads checkpoints
//! without linking the learner); this module writes checkpoints and restores a trainer.
//!
//! A checkpoint is written into a temporary folder, every file synced, then renamed into place;
//! only then does `latest` (itself replaced by rename) point at it. No step removes what
//! `latest` names: a second checkpoint at the same update count (a final one right after a
//! periodic one) goes to `ckpt-N.1`, and pruning never touches the current one. A crash at any
//! step leaves the old or the new checkpoint, never neither; a failed write removes its
//! temporary files, and one a crash left is removed by the next save. Loading checks each
//! file's size and CRC against `state.json` before parsing, so truncation is named as such, and
//! then loads strictly; a resume falls back to the newest checkpoint that reads back whole
//! ([`newest_valid`]).

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};

pub use opg_policy::checkpoint::{
    checkpoints_dir, newest_valid, read_policy, read_state, resolve, verify, CheckpointError,
    CheckpointState,
};
use opg_policy::checkpoint::{
    err, read_checked, sync_dir, write_synced, CHECKPOINT_FORMAT, LATEST_FILE, OPTIMIZER_FILE,
    POLICY_FILE, STATE_FILE, TARGET_FILE,
};
use opg_policy::params::{from_safetensors, tensors_by_name, to_safetensors};

use crate::progress::Progress;
use crate::trainer::Trainer;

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
    remove_temporaries(&root);
    let name = free_name(&root, counters.updates);
    let tmp = root.join(format!(".{name}.tmp-{}", std::process::id()));
    let latest_tmp = root.join(format!(".{LATEST_FILE}.tmp-{}", std::process::id()));
    // The `fail` points mark each step for the crash matrix (learner/tests/crash_matrix.rs);
    // they are empty outside test builds.
    let written = write_into(&tmp, trainer, progress, counters, seed).and_then(|()| {
        let dest = root.join(&name);
        fail::fail_point!("checkpoint::rename_folder", |_| Err(
            opg_policy::checkpoint::injected(&dest)
        ));
        std::fs::rename(&tmp, &dest).map_err(|e| err(&dest, e.to_string()))?;
        write_synced(&latest_tmp, name.as_bytes())?;
        let latest = root.join(LATEST_FILE);
        fail::fail_point!("checkpoint::rename_latest", |_| Err(
            opg_policy::checkpoint::injected(&latest)
        ));
        std::fs::rename(&latest_tmp, &latest).map_err(|e| err(&latest, e.to_string()))?;
        fail::fail_point!("checkpoint::sync_root", |_| Err(
            opg_policy::checkpoint::injected(&root)
        ));
        sync_dir(&root);
        Ok(dest)
    });
    if written.is_err() {
        // A full disk or a failed write leaves nothing behind; `latest` still names the old.
        let _ = std::fs::remove_dir_all(&tmp);
        let _ = std::fs::remove_file(&latest_tmp);
    } else {
        fail::fail_point!("checkpoint::prune");
        prune(&root, keep, &name);
    }
    written
}

/// `ckpt-<updates>`, or `ckpt-<updates>.<k>` with the first free k when a checkpoint at that
/// update count exists (never replaced: `latest` may name it). Names sort by update count,
/// and re-saves after the first.
fn free_name(root: &Path, updates: u64) -> String {
    let base = format!("ckpt-{updates:010}");
    if !root.join(&base).exists() {
        return base;
    }
    (1..)
        .map(|k| format!("{base}.{k}"))
        .find(|n| !root.join(n).exists())
        .expect("a free name")
}

/// Removes temporary folders and files a crashed or failed save left in `root` (one learner
/// writes a run's checkpoints, so none is in use).
fn remove_temporaries(root: &Path) {
    let Ok(entries) = std::fs::read_dir(root) else {
        return;
    };
    for e in entries.filter_map(Result::ok) {
        let name = e.file_name();
        let Some(name) = name.to_str() else { continue };
        if name.starts_with('.') && name.contains(".tmp-") {
            let path = e.path();
            let removed = if path.is_dir() {
                std::fs::remove_dir_all(&path)
            } else {
                std::fs::remove_file(&path)
            };
            if removed.is_ok() {
                tracing::info!("removed {}, left by an earlier save", path.display());
            }
        }
    }
}

/// Writes every file of a checkpoint into the fresh folder `tmp`, each synced.
fn write_into(
    tmp: &Path,
    trainer: &Trainer,
    progress: &Progress,
    counters: Counters,
    seed: u64,
) -> Result<(), CheckpointError> {
    let _ = std::fs::remove_dir_all(tmp);
    std::fs::create_dir_all(tmp).map_err(|e| err(tmp, e.to_string()))?;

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
    sync_dir(tmp);
    Ok(())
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
