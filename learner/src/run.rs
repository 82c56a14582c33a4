//! The learner process: sample → update → priorities, with the action reports advancing the
//! global iteration and T_g, weights broadcast every `broadcast_every` updates, the control
//! record whenever the schedule moves, and checkpoints every `checkpoint_every` updates and at
//! shutdown.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::Context;
use opg_common::config::Config;
use opg_common::schedule;
use opg_common::transition::Teacher;
use opg_ipc::broadcast::{ActionReportReceiver, Broadcaster};
use opg_ipc::learner_protocol::{ControlRecord, WeightsMessage};
use opg_ipc::replay_protocol::ReplayCounts;
use opg_ipc::replay_protocol::{Batch, BatchStatus};
use opg_replay::client::{ClientError, ReplaySampler, SampleResult};
use serde::Serialize;

use crate::checkpoint::{self, Counters};
use crate::metrics::LearnerMetrics;
use crate::progress::Progress;
use crate::trainer::{decode_batch, StepReport, Trainer, TrainingItem};

/// How the learner was asked to run.
#[derive(Debug, Clone, Default)]
pub struct RunOptions {
    /// The run directory (checkpoints, resolved config).
    pub run_dir: PathBuf,
    /// Continue from this checkpoint (run directory, checkpoints/ or a ckpt-* folder).
    pub resume: Option<PathBuf>,
    /// Stop after this many updates in total (counting resumed ones).
    pub max_updates: Option<u64>,
}

/// What a run did, printed as JSON at the end.
#[derive(Debug, Clone, Serialize)]
pub struct RunSummary {
    /// Updates in total.
    pub updates: u64,
    /// Updates this process did.
    pub updates_this_run: u64,
    /// Actions by all actors.
    pub global_iteration: u64,
    /// Last weights version.
    pub weights_version: u64,
    /// T_g at the end.
    pub t_g: f32,
    /// The final checkpoint.
    pub checkpoint: String,
}

/// What the learner says once it is up.
#[derive(Debug, Clone, Serialize)]
pub struct ReadyInfo {
    /// The Prometheus endpoint.
    pub metrics_addr: String,
    /// The resolved device.
    pub device: String,
    /// Updates restored from a checkpoint (0 for a fresh run).
    pub resumed_updates: u64,
}

/// Seed for libtorch after `updates` updates: a resumed run continues from a reproducible
/// generator state instead of replaying the initial one.
fn torch_seed(seed: u64, updates: u64) -> i64 {
    (seed ^ updates.wrapping_mul(opg_common::seeds::GOLDEN_GAMMA)) as i64 & i64::MAX
}

/// Runs until `shutdown`, `max_updates`, or an error.
pub fn run(
    config: &Config,
    options: &RunOptions,
    shutdown: Arc<AtomicBool>,
    on_ready: impl FnOnce(&ReadyInfo),
) -> anyhow::Result<RunSummary> {
    let l = &config.learner;
    let device = opg_policy::device::set_up("learner.device", &l.device, l.threads)
        .map_err(anyhow::Error::msg)?;
    // Bad input first: a resume path that holds no whole checkpoint fails before anything is
    // made. A damaged or dangling newest one falls back to the newest whole one, said so.
    let resume_dir = options
        .resume
        .as_deref()
        .map(|path| {
            let (dir, passed_over) = checkpoint::newest_valid(path)?;
            for why in passed_over {
                tracing::warn!("resuming from {} instead: {why}", dir.display());
            }
            anyhow::Ok(dir)
        })
        .transpose()?;
    write_resolved_config(config, &options.run_dir)?;

    let side = config.sim.heightmap_side() as i64;
    let (mut trainer, mut progress, mut counters) = start(config, resume_dir, device)?;
    let resumed_updates = counters.updates;

    let metrics = LearnerMetrics::new();
    let endpoint = opg_ipc::metrics::serve(&l.metrics_addr, metrics.registry.clone())
        .with_context(|| format!("serving metrics on {}", l.metrics_addr))?;
    let weights = trainer.policy().to_safetensors()?;
    let broadcaster = Broadcaster::connect(config, weights.len() + 256)?;
    let mut reports = ActionReportReceiver::connect(config)?;
    let mut sampler = ReplaySampler::connect(config, 0)?;

    let publish_weights = |trainer: &Trainer, counters: &mut Counters, global: u64| {
        let bytes = trainer.policy().to_safetensors()?;
        counters.weights_version += 1;
        broadcaster.publish_weights(&WeightsMessage {
            version: counters.weights_version,
            updates: counters.updates,
            global_iteration: global,
            safetensors: &bytes,
        })?;
        anyhow::Ok(())
    };
    publish_weights(&trainer, &mut counters, progress.global_iteration())?;
    metrics.weights_version.set(counters.weights_version as i64);
    metrics.updates.inc_by(counters.updates);
    let mut last_control = None;
    on_ready(&ReadyInfo {
        metrics_addr: endpoint.addr.to_string(),
        device: format!("{device:?}"),
        resumed_updates,
    });

    let hold = Duration::from_millis(l.sample_hold_ms);
    while !shutdown.load(Ordering::Relaxed) {
        if options.max_updates.is_some_and(|m| counters.updates >= m) {
            break;
        }
        apply_reports(&mut reports, &mut progress, &metrics)?;
        let control = control_record(config, &progress, &counters, sampler.replay_counts());
        if last_control != Some(control) {
            broadcaster.publish_control(&control)?;
            last_control = Some(control);
        }
        broadcaster.update_connections();
        metrics
            .global_iteration
            .set(progress.global_iteration() as i64);
        metrics.t_g.set(progress.t_g() as f64);

        let Some(batch) = sample_batch(&mut sampler, l.batch_size, hold, &metrics)? else {
            continue;
        };
        let started = Instant::now();
        let (items, rejected) = decode_batch(&batch, side, config.sim.rotations as i64);
        for (key, why) in &rejected {
            metrics.rejected_items.inc();
            tracing::warn!(key, "batch item left out: {why}");
        }
        if items.is_empty() {
            continue;
        }
        count_demonstrations(&items, &metrics);
        trainer.balance_coordinator(
            counters.coordinator_positives,
            counters.coordinator_examples,
        );
        let report = trainer.step(&items, progress.t_g());
        send_priorities(&mut sampler, &report.priorities, &metrics)?;
        counters.updates += 1;
        counters.coordinator_positives += report.coordinator_positives;
        counters.coordinator_examples += report.coordinator_examples;
        record_update(&metrics, &report, started);
        if counters.updates % l.broadcast_every == 0 {
            publish_weights(&trainer, &mut counters, progress.global_iteration())?;
            metrics.weights_version.set(counters.weights_version as i64);
        }
        if l.checkpoint_every > 0 && counters.updates % l.checkpoint_every == 0 {
            // A periodic checkpoint that fails (a full disk) costs only itself: training goes
            // on and the next one retries; the final one must succeed.
            if let Err(e) = save(config, options, &trainer, &progress, counters, &metrics) {
                metrics.checkpoint_failures.inc();
                tracing::error!(
                    "checkpoint at {} updates failed, training goes on: {e:#}",
                    counters.updates
                );
            }
        }
    }
    // Final weights and checkpoint: what the actors and a later --resume continue from.
    publish_weights(&trainer, &mut counters, progress.global_iteration())?;
    let dir = save(config, options, &trainer, &progress, counters, &metrics)?;
    Ok(RunSummary {
        updates: counters.updates,
        updates_this_run: counters.updates - resumed_updates,
        global_iteration: progress.global_iteration(),
        weights_version: counters.weights_version,
        t_g: progress.t_g(),
        checkpoint: dir.display().to_string(),
    })
}

fn save(
    config: &Config,
    options: &RunOptions,
    trainer: &Trainer,
    progress: &Progress,
    counters: Counters,
    metrics: &LearnerMetrics,
) -> anyhow::Result<PathBuf> {
    let started = Instant::now();
    let dir = checkpoint::save(
        &options.run_dir,
        trainer,
        progress,
        counters,
        config.run.seed,
        config.learner.keep_checkpoints,
    )?;
    metrics.checkpoints.inc();
    tracing::info!(
        checkpoint = %dir.display(),
        updates = counters.updates,
        seconds = started.elapsed().as_secs_f64(),
        "checkpoint written"
    );
    Ok(dir)
}

/// The control record at the current progress, with replay's latest limiter counts.
pub fn control_record(
    config: &Config,
    progress: &Progress,
    counters: &Counters,
    replay: ReplayCounts,
) -> ControlRecord {
    let at = schedule::at(progress.global_iteration(), &config.schedule);
    ControlRecord {
        global_iteration: progress.global_iteration(),
        updates: counters.updates,
        weights_version: counters.weights_version,
        stage: at.stage,
        epsilon: at.epsilon,
        target_candidates: at.target_candidates,
        obstacles: at.obstacles,
        target_selection: at.target_selection,
        t_g: progress.t_g(),
        coordinator_ready: counters.coordinator_positives
            >= config.learner.coordinator_min_positives,
        replay,
    }
}

/// The checkpoint folder a resume path resolves to (for the launcher's messages).
pub fn resolve_checkpoint(path: &Path) -> anyhow::Result<PathBuf> {
    Ok(checkpoint::resolve(path)?)
}

/// A fresh trainer (ImageNet trunk weights when configured), or the one `resume_dir` holds,
/// with libtorch seeded for either.
fn start(
    config: &Config,
    resume_dir: Option<std::path::PathBuf>,
    device: tch::Device,
) -> anyhow::Result<(Trainer, Progress, Counters)> {
    tch::manual_seed(torch_seed(config.run.seed, 0));
    let mut trainer = Trainer::new(config, device);
    let Some(dir) = resume_dir else {
        if let Some(report) = trainer.policy().load_pretrained()? {
            tracing::info!(
                loaded = report.loaded,
                not_loaded = report.not_loaded.len(),
                "ImageNet trunk weights loaded; input layers and heads start random"
            );
        }
        return Ok((trainer, Progress::new(&config.method), Counters::default()));
    };
    let (progress, counters, _) = checkpoint::load(&dir, &mut trainer, &config.method)?;
    tch::manual_seed(torch_seed(config.run.seed, counters.updates));
    tracing::info!(
        checkpoint = %dir.display(),
        updates = counters.updates,
        global_iteration = progress.global_iteration(),
        t_g = progress.t_g(),
        "resumed"
    );
    Ok((trainer, progress, counters))
}

/// Action reports since the last look into the global iteration and T_g; bad or implausible
/// ones counted and left out.
fn apply_reports(
    reports: &mut ActionReportReceiver,
    progress: &mut Progress,
    metrics: &LearnerMetrics,
) -> anyhow::Result<()> {
    for report in reports.drain()? {
        let applied = report
            .map_err(|e| format!("bad action report: {e}"))
            .and_then(|r| progress.apply(&r).map_err(|e| e.to_string()));
        if let Err(e) = applied {
            metrics.bad_reports.inc();
            tracing::warn!("{e}");
        }
    }
    Ok(())
}

/// The update's priorities to replay; a replay that takes none in time costs only them.
fn send_priorities(
    sampler: &mut ReplaySampler,
    priorities: &[(u64, f64)],
    metrics: &LearnerMetrics,
) -> anyhow::Result<()> {
    match sampler.update_priorities(priorities) {
        Err(ClientError::ReplayUnavailable(after)) => {
            metrics.dropped_priority_updates.inc();
            tracing::warn!("replay took no priorities within {after:?}; these are dropped");
            Ok(())
        }
        other => other.context("sending priorities"),
    }
}

/// One batch from replay, or `None` (counted) when replay has none ready or did not answer.
fn sample_batch(
    sampler: &mut ReplaySampler,
    batch_size: usize,
    hold: Duration,
    metrics: &LearnerMetrics,
) -> anyhow::Result<Option<Batch>> {
    let bad_before = sampler.bad_batches();
    let result = sampler.sample(batch_size as u32, None, hold);
    metrics
        .bad_batches
        .inc_by(sampler.bad_batches().saturating_sub(bad_before));
    match result {
        Ok(SampleResult::Batch(b)) => Ok(Some(b)),
        Ok(SampleResult::NotReady(status)) => {
            let reason = match status {
                BatchStatus::NotEnoughData => "not_enough_data",
                BatchStatus::RateLimited => "rate_limited",
                BatchStatus::Empty => "empty",
                BatchStatus::Ok => "ok",
            };
            metrics.not_ready.with_label_values(&[reason]).inc();
            Ok(None)
        }
        Err(ClientError::ReplayUnavailable(after)) => {
            tracing::warn!("replay did not answer within {after:?}; retrying");
            Ok(None)
        }
        Err(e) => Err(e).context("sampling from replay"),
    }
}

/// Demonstrations and counterfactual labels train as the policy's own actions; counted so a
/// run shows what share of its updates a teacher made and what share the clones labelled.
fn count_demonstrations(items: &[TrainingItem], metrics: &LearnerMetrics) {
    for item in items {
        if item.meta.counterfactual {
            metrics.counterfactual_rows.inc();
        }
        if let Some(teacher) = item.meta.teacher {
            let label = match teacher {
                Teacher::Planner => "planner",
                Teacher::Heuristic => "heuristic",
            };
            metrics.demonstrations.with_label_values(&[label]).inc();
        }
    }
}

/// The update's figures into the metrics.
fn record_update(metrics: &LearnerMetrics, report: &StepReport, started: Instant) {
    metrics.updates.inc();
    metrics.loss.set(report.loss);
    if let Some(c) = report.coordinator_loss {
        metrics.coordinator_loss.set(c);
    }
    metrics.margin_rows.inc_by(report.margin_rows as u64);
    if let Some(m) = report.margin_loss {
        metrics.margin_loss.set(m);
    }
    metrics
        .batch_reward
        .set(report.rewards.iter().sum::<f32>() as f64 / report.rewards.len() as f64);
    metrics
        .update_seconds
        .observe(started.elapsed().as_secs_f64());
}

/// The run directory, with the configuration the learner resolved (`learner-config.toml`).
fn write_resolved_config(config: &Config, run_dir: &Path) -> anyhow::Result<()> {
    std::fs::create_dir_all(run_dir).with_context(|| format!("creating {}", run_dir.display()))?;
    std::fs::write(run_dir.join("learner-config.toml"), config.to_toml_string())
        .context("writing the resolved config")
}
