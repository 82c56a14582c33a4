//! The `opg-amodal` command line.
//!
//! ```text
//! opg-amodal generate --scenes N --out DIR [--seed S] [--objects 15-30] [--max-occlusion 0.9]
//! opg-amodal train    --data DIR --out CKPT [--epochs N] [--batch-size B] [--learning-rate LR]
//!                     [--input-side S] [--window-px W] [--channels C] [--seed S] [--device D]
//! opg-amodal eval     --data DIR --checkpoint CKPT [--out DIR] [--device D]
//! ```

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Context;
use clap::Subcommand;
use indicatif::{ProgressBar, ProgressStyle};

use opg_common::cli::{exit_code, EXIT_BAD_INPUT};

use opg_play::target_mask::MaskSource;

use crate::dataset::Dataset;
use crate::error::AmodalError;
use crate::generate::GenerateOptions;
use crate::train::TrainOptions;
use opg_policy::amodal::NetShape;

/// `opg-amodal`: the amodal segmentation module's data, training and evaluation.
pub type Cli = opg_common::cli::Tool<Command>;

/// What `--help` says the binary does.
pub const ABOUT: &str =
    "OPG amodal segmentation: generate datasets, train the completion network, evaluate it";

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Random clutter scenes with every candidate target's visible and exact amodal mask.
    Generate(GenerateArgs),
    /// Train the completion network on a dataset; keeps the checkpoint with the best held-out loss.
    Train(TrainArgs),
    /// Amodal and invisible-part IoU of a checkpoint by occlusion band, beside the visible mask.
    Eval(EvalArgs),
    /// `opg-sim render`, plus the heightmap mask a policy perceives under `method.amodal`
    /// (`hm_perceived.png`, and `perceived` in scene.json with its IoU against the exact mask).
    Render(RenderArgs),
    /// Time the perceived mask under `method.amodal` (the learned module's prediction carried
    /// to the heightmap, or the visible mask) on random scenes; print one JSON object.
    Bench(BenchArgs),
}

#[derive(Debug, clap::Args)]
pub struct BenchArgs {
    /// Objects per scene.
    #[arg(long, default_value_t = 30)]
    objects: usize,
    /// Targets timed (one scene each).
    #[arg(long, default_value_t = 40)]
    steps: usize,
    /// Seed of the scenes.
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

#[derive(Debug, clap::Args)]
pub struct RenderArgs {
    #[command(flatten)]
    scene: opg_sim::cli::SceneArgs,
    /// Output directory.
    #[arg(long)]
    out: PathBuf,
}

#[derive(Debug, clap::Args)]
pub struct TrainArgs {
    /// Dataset directory (from `generate`).
    #[arg(long)]
    data: PathBuf,
    /// Checkpoint file to write (safetensors).
    #[arg(long)]
    out: PathBuf,
    /// Passes over the training samples.
    #[arg(long, default_value_t = TrainOptions::default().epochs)]
    epochs: usize,
    /// Samples per step.
    #[arg(long, default_value_t = TrainOptions::default().batch_size)]
    batch_size: usize,
    /// Adam learning rate.
    #[arg(long, default_value_t = TrainOptions::default().learning_rate)]
    learning_rate: f64,
    /// Share of the scenes held out for the per-epoch measurement.
    #[arg(long, default_value_t = TrainOptions::default().held_out_fraction)]
    held_out_fraction: f64,
    /// Network input side (a multiple of 8).
    #[arg(long, default_value_t = NetShape::default().input_side)]
    input_side: usize,
    /// Frame pixels the window around the visible part spans.
    #[arg(long, default_value_t = NetShape::default().window_px)]
    window_px: usize,
    /// Channels of the first stage.
    #[arg(long, default_value_t = NetShape::default().channels)]
    channels: i64,
    /// Seed of initialisation, shuffling and augmentation.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// auto, cpu, cuda or cuda:N.
    #[arg(long, default_value = "auto")]
    device: String,
}

#[derive(Debug, clap::Args)]
pub struct EvalArgs {
    /// Dataset directory (from `generate`; a set the checkpoint did not train on).
    #[arg(long)]
    data: PathBuf,
    /// Checkpoint from `train`.
    #[arg(long)]
    checkpoint: PathBuf,
    /// Where eval.json and examples.png go (default: the checkpoint's directory).
    #[arg(long)]
    out: Option<PathBuf>,
    /// auto, cpu, cuda or cuda:N.
    #[arg(long, default_value = "auto")]
    device: String,
}

#[derive(Debug, clap::Args)]
pub struct GenerateArgs {
    /// Scenes to generate.
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..=1_000_000))]
    scenes: u32,
    /// Output directory (created; refused if it already holds a dataset).
    #[arg(long)]
    out: PathBuf,
    /// Master seed: the same seed gives the same files.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Objects per scene, an inclusive range `MIN-MAX`.
    #[arg(long, default_value = "15-30", value_parser = parse_range)]
    objects: [u32; 2],
    /// Keep targets with at most this occlusion ratio.
    #[arg(long, default_value_t = 0.9)]
    max_occlusion: f32,
}

fn parse_range(s: &str) -> Result<[u32; 2], String> {
    let (lo, hi) = s
        .split_once('-')
        .ok_or_else(|| format!("`{s}` is not MIN-MAX"))?;
    let n = |t: &str| {
        t.trim()
            .parse::<u32>()
            .map_err(|e| format!("`{t}` in `{s}`: {e}"))
    };
    Ok([n(lo)?, n(hi)?])
}

/// Runs the command; the process exit code (2 for bad input).
pub fn main_with_args(cli: Cli) -> i32 {
    let config = cli.config.load_or_exit("opg-amodal");
    let Some(command) = cli.command else {
        eprintln!(
            "opg-amodal: name a subcommand: generate, train, eval, render or bench (see --help)"
        );
        return EXIT_BAD_INPUT;
    };
    let result = match command {
        Command::Generate(args) => generate(&config, args),
        Command::Train(args) => train(args),
        Command::Eval(args) => eval(args),
        Command::Render(args) => render(&config, &args),
        Command::Bench(args) => bench(&config, &args),
    };
    exit_code("opg-amodal", result, |e| {
        e.chain().any(|c| {
            matches!(
                c.downcast_ref::<AmodalError>(),
                Some(AmodalError::Settings { .. } | AmodalError::Format { .. })
            ) || c
                // An unreadable or mismatched `method.amodal_checkpoint`.
                .downcast_ref::<opg_policy::PolicyError>()
                .is_some_and(opg_policy::PolicyError::is_bad_input)
                || c.downcast_ref::<opg_sim::SimError>()
                    .is_some_and(opg_sim::SimError::is_bad_input)
        })
    })
}

fn generate(config: &opg_common::Config, args: GenerateArgs) -> anyhow::Result<()> {
    let options = GenerateOptions {
        scenes: args.scenes as usize,
        seed: args.seed,
        objects: args.objects,
        max_occlusion: args.max_occlusion,
    };
    let bar = ProgressBar::new(options.scenes as u64).with_style(
        ProgressStyle::with_template("{elapsed_precise} [{bar:40}] {pos}/{len} scenes · ETA {eta}")
            .expect("valid template")
            .progress_chars("=> "),
    );
    let started = Instant::now();
    let manifest = crate::generate(&config.sim, &options, &args.out, |done| {
        bar.set_position(done as u64)
    })
    .with_context(|| format!("generating into {}", args.out.display()))?;
    bar.finish();
    let samples: usize = manifest.scenes.iter().map(|s| s.targets.len()).sum();
    let bytes: u64 = manifest.scenes.iter().map(|s| s.bytes).sum();
    println!(
        "{} scenes, {samples} targets, {:.1} MB in {}, {:.1} s",
        manifest.scenes.len(),
        bytes as f64 / 1e6,
        args.out.display(),
        started.elapsed().as_secs_f64()
    );
    Ok(())
}

fn bar(len: usize, unit: &str) -> ProgressBar {
    ProgressBar::new(len as u64).with_style(
        ProgressStyle::with_template(&format!(
            "{{elapsed_precise}} [{{bar:40}}] {{pos}}/{{len}} {unit} · ETA {{eta}} {{msg}}"
        ))
        .expect("valid template")
        .progress_chars("=> "),
    )
}

fn device(request: &str) -> anyhow::Result<tch::Device> {
    opg_policy::device::set_up("--device", request, 0).map_err(|e| {
        anyhow::Error::new(AmodalError::Settings {
            field: "device",
            reason: e,
        })
    })
}

fn train(args: TrainArgs) -> anyhow::Result<()> {
    let options = TrainOptions {
        shape: NetShape {
            input_side: args.input_side,
            window_px: args.window_px,
            channels: args.channels,
        },
        epochs: args.epochs,
        batch_size: args.batch_size,
        learning_rate: args.learning_rate,
        held_out_fraction: args.held_out_fraction,
        seed: args.seed,
    };
    let device = device(&args.device)?;
    let dataset = Dataset::open(&args.data)?;
    let (train_ids, held) = crate::train::split(&dataset, options.held_out_fraction);
    println!(
        "{} training and {} held-out samples from {} on {device:?}",
        train_ids.len(),
        held.len(),
        args.data.display()
    );
    let progress = bar(1, "steps");
    let started = Instant::now();
    let reports = crate::train::train(
        &dataset,
        &options,
        &args.out,
        device,
        |r| {
            // suspend, not println: a hidden bar (output not a terminal) prints nothing.
            progress.suspend(|| {
                println!(
                "epoch {:2}: train loss {:.4} · held-out loss {:.4} · held-out window IoU {:.3} · {:.0} s",
                r.epoch, r.train_loss, r.held_out_loss, r.held_out_iou, r.seconds
            )
            });
        },
        |done, total| {
            progress.set_length(total as u64);
            progress.set_position(done as u64);
        },
    )
    .with_context(|| format!("training on {}", args.data.display()))?;
    progress.finish_and_clear();
    let best = reports
        .iter()
        .min_by(|a, b| a.held_out_loss.total_cmp(&b.held_out_loss))
        .expect("at least one epoch");
    println!(
        "best epoch {} (held-out loss {:.4}, window IoU {:.3}) written to {} · {:.0} s in all",
        best.epoch,
        best.held_out_loss,
        best.held_out_iou,
        args.out.display(),
        started.elapsed().as_secs_f64()
    );
    Ok(())
}

fn eval(args: EvalArgs) -> anyhow::Result<()> {
    let device = device(&args.device)?;
    let net = crate::train::load(&args.checkpoint, device)?;
    let dataset = Dataset::open(&args.data)?;
    let out = args.out.clone().unwrap_or_else(|| {
        args.checkpoint
            .parent()
            .map(|p| p.to_path_buf())
            .unwrap_or_default()
    });
    let progress = bar(dataset.manifest.scenes.len(), "scenes");
    let report = crate::eval::evaluate(&net, &dataset, &out, |done, _| {
        progress.set_position(done as u64)
    })
    .with_context(|| format!("evaluating on {}", args.data.display()))?;
    progress.finish_and_clear();
    println!(
        "{:<10} {:>8} {:>12} {:>14} {:>12} {:>14}",
        "occlusion", "samples", "amodal IoU", "invisible IoU", "visible: IoU", "visible: inv."
    );
    let rows = std::iter::once((
        "all".to_string(),
        &report.model.overall,
        &report.visible_baseline.overall,
    ))
    .chain(
        report
            .model
            .bands
            .iter()
            .zip(&report.visible_baseline.bands)
            .map(|(m, v)| (m.band.clone(), &m.summary, &v.summary)),
    );
    for (band, m, v) in rows {
        println!(
            "{band:<10} {:>8} {:>12.3} {:>14.3} {:>12.3} {:>14.3}",
            m.samples, m.amodal_iou, m.invisible_iou, v.amodal_iou, v.invisible_iou
        );
    }
    println!(
        "wrote {} and {}",
        out.join("eval.json").display(),
        out.join("examples.png").display()
    );
    Ok(())
}

/// Renders the scene as `opg-sim render` does, then adds what a policy perceives of the target
/// under `method.amodal`.
fn render(config: &opg_common::Config, args: &RenderArgs) -> anyhow::Result<()> {
    use opg_sim::cli::{build_scene, choose_target, write_json, write_scene};
    let masks = MaskSource::from_config(&config.method, tch::Device::Cpu)?;
    let built = build_scene(&args.scene, config)?;
    let perception = opg_sim::Perception::new(&config.sim);
    let obs = perception.observe(&built.sim);
    let target = choose_target(&built, &args.scene, &perception, &obs)?;
    let mut scene = write_scene(&args.out, &built, &perception, &obs, target)?;
    let exact = perception.masks(&built.sim, &obs, target)?;
    let view = masks.view(&perception, &obs, &exact)?;
    let cells = &view.amodal_heightmap;
    let n = obs.heightmap.size;
    opg_sim::images::write_mask(&args.out.join("hm_perceived.png"), n, n, cells)?;
    let truth = &exact.amodal_heightmap.bits;
    let both = cells.iter().zip(truth).filter(|(&a, &b)| a && b).count();
    let either = cells.iter().zip(truth).filter(|(&a, &b)| a || b).count();
    scene["perceived"] = serde_json::json!({
        "mode": masks.mode(),
        "amodal_pixels": view.amodal_pixels,
        "occlusion_ratio": view.occlusion_ratio,
        "heightmap_amodal_cells": cells.iter().filter(|&&c| c).count(),
        "heightmap_iou_with_exact": both as f64 / either.max(1) as f64,
    });
    write_json(&args.out.join("scene.json"), &scene)?;
    println!("{}", args.out.join("scene.json").display());
    Ok(())
}

/// Times the perceived mask on `steps` random scenes (a random visible target each).
fn bench(config: &opg_common::Config, args: &BenchArgs) -> anyhow::Result<()> {
    use rand::{Rng, SeedableRng};
    let masks = MaskSource::from_config(&config.method, tch::Device::Cpu)?;
    let perception = opg_sim::Perception::new(&config.sim);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(args.seed);
    let mut ms = Vec::with_capacity(args.steps);
    for step in 0..args.steps as u64 {
        let palette = opg_sim::Palette::Vpg;
        let sim = opg_sim::Simulator::random(&config.sim, args.objects, palette, args.seed + step)?;
        let obs = perception.observe(&sim);
        let visible: Vec<usize> = sim
            .in_scene()
            .filter(|&i| obs.heightmap.ids.contains(&(i as u16)))
            .collect();
        let Some(&target) = visible.get(rng.random_range(0..visible.len().max(1))) else {
            continue;
        };
        let exact = perception.masks(&sim, &obs, target)?;
        let started = Instant::now();
        masks.view(&perception, &obs, &exact)?;
        ms.push(started.elapsed().as_secs_f64() * 1e3);
    }
    ms.sort_by(f64::total_cmp);
    let at = |q: f64| {
        ms.get(((ms.len().max(1) - 1) as f64 * q).round() as usize)
            .copied()
    };
    println!(
        "{}",
        serde_json::to_string_pretty(&serde_json::json!({
            "amodal_mode": masks.mode(),
            "objects": args.objects,
            "targets": ms.len(),
            "perceived_mask_ms": {
                "mean": ms.iter().sum::<f64>() / ms.len().max(1) as f64,
                "p50": at(0.5),
                "p90": at(0.9),
            },
            "threads": tch::get_num_threads(),
        }))?
    );
    Ok(())
}
