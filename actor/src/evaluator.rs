//! The learning-curve worker: every `eval.every_iterations` global iterations it takes the
//! newest broadcast weights, runs the random-15 protocol (ARCHITECTURE §7) for `eval.trials` fixed-seed
//! trials, appends the point to `<run>/curve.csv` and redraws `<run>/curve.png`. It evaluates
//! iteration 0 first (the untrained rate) and, restarted, continues after the last row.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::Context;
use opg_common::config::Config;
use opg_ipc::broadcast::{PolicyListener, ReceivedWeights};
use opg_ipc::learner_protocol::ControlRecord;
use opg_ipc::metrics::register;
use opg_policy::Policy;
use prometheus::{Gauge, IntCounter, IntGauge, Registry};

use opg_eval::curve::{self, CurvePoint};
use opg_play::evaluate;
use opg_play::target_mask::MaskSource;

/// Runs until `shutdown`. `on_ready` gets the metrics address.
pub fn run(
    config: &Config,
    run_dir: &Path,
    shutdown: Arc<AtomicBool>,
    on_ready: impl FnOnce(&str),
) -> anyhow::Result<()> {
    let every = config.eval.every_iterations;
    anyhow::ensure!(
        every > 0,
        "eval.every_iterations is 0: no learning curve is configured"
    );
    let a = &config.actor;
    let device = opg_policy::device::set_up("actor.device", &a.device, a.threads)
        .map_err(anyhow::Error::msg)?;
    let policy = Policy::new(&config.network, config.sim.action_space(), device);
    let masks = MaskSource::from_config(&config.method, device)?;
    let registry = Registry::new();
    let success = register(
        &registry,
        Gauge::new(
            "opg_eval_success_rate",
            "Random-15 success rate, last point",
        ),
    );
    let attempts = register(
        &registry,
        Gauge::new(
            "opg_eval_mean_attempts",
            "Random-15 attempts per trial, last point",
        ),
    );
    let at = register(
        &registry,
        IntGauge::new(
            "opg_eval_global_iteration",
            "Global iteration of the last point",
        ),
    );
    let points = register(
        &registry,
        IntCounter::new("opg_eval_points_total", "Evaluation points"),
    );
    let rejected =
        opg_ipc::broadcast::rejected_broadcasts(&registry, "opg_eval_rejected_broadcasts_total");
    let endpoint = opg_ipc::metrics::serve(&a.metrics_addr, registry)
        .with_context(|| format!("serving metrics on {}", a.metrics_addr))?;
    let mut listener = PolicyListener::connect(config, "opg-evaluator", rejected)?;
    std::fs::create_dir_all(run_dir)?;
    let csv: PathBuf = run_dir.join("curve.csv");
    let png = run_dir.join("curve.png");
    let mut next = if csv.exists() {
        let rows = curve::read(&csv).map_err(anyhow::Error::msg)?;
        rows.last()
            .map_or(0, |p| (p.global_iteration / every + 1) * every)
    } else {
        0
    };
    on_ready(&endpoint.addr.to_string());

    let protocol = curve::protocol(config);
    let mut weights: Option<ReceivedWeights> = None;
    let mut control: Option<ControlRecord> = None;
    while !shutdown.load(Ordering::Relaxed) {
        if let Some(w) = listener.latest_weights()? {
            weights = Some(w);
        }
        if let Some(c) = listener.latest_control()? {
            control = Some(c);
        }
        let (Some(w), Some(c)) = (&weights, &control) else {
            std::thread::sleep(Duration::from_millis(100));
            continue;
        };
        if c.global_iteration < next {
            std::thread::sleep(Duration::from_millis(100));
            continue;
        }
        if let Err(e) = policy.load_safetensors(&w.safetensors, &format!("weights v{}", w.version))
        {
            // Skipped; the point waits for weights that load.
            listener.skip_unloadable(w.version, &e);
            weights = None;
            continue;
        }
        let started = Instant::now();
        let context = evaluate::greedy_context(config, c.stage, c.coordinator_ready, c.t_g);
        let summary = evaluate::run(config, &policy, &masks, context, &protocol)?;
        let point = CurvePoint {
            global_iteration: c.global_iteration,
            weights_version: w.version,
            updates: w.updates,
            trials: summary.trials,
            success_rate: summary.success_rate,
            mean_attempts: summary.mean_attempts,
            mean_attempts_successful: summary.mean_attempts_successful,
            seconds: started.elapsed().as_secs_f64(),
        };
        curve::append(&csv, &point).with_context(|| format!("writing {}", csv.display()))?;
        let rows = curve::read(&csv).map_err(anyhow::Error::msg)?;
        if let Err(e) = curve::draw(
            &rows,
            &png,
            &format!("{} random-{}", config.run.name, protocol.objects),
        ) {
            tracing::warn!("curve.png not drawn: {e}");
        }
        success.set(point.success_rate);
        attempts.set(point.mean_attempts);
        at.set(point.global_iteration as i64);
        points.inc();
        tracing::info!(
            iteration = point.global_iteration,
            version = point.weights_version,
            success_rate = point.success_rate,
            mean_attempts = point.mean_attempts,
            seconds = point.seconds,
            "learning-curve point"
        );
        next = (c.global_iteration / every + 1) * every;
    }
    Ok(())
}
