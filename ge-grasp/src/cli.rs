//! The `opg-ge-grasp` command line.
//!
//! ```text
//! opg-ge-grasp generate --out DIR [--states N] [--max-duration 40m] [--seed S] [--workers 2]
//! opg-ge-grasp train    --data DIR --out DIR [--max-duration 50m] [--max-updates N]
//!                       [--validate-every N] [--seed S]
//! ```
//!
//! Both read `[method.ge_grasp]` (and the simulator's and networks' sections) from `--config`;
//! `train` writes the configuration it used into the checkpoint, which is what evaluation
//! builds the evaluators from.

use std::path::PathBuf;
use std::time::Duration;

use clap::Subcommand;

use opg_common::cli::{exit_code, parse_duration, EXIT_BAD_INPUT};

use crate::dataset::Dataset;
use crate::error::GeError;
use crate::generate::{generate, GenerateOptions};
use crate::train::{train, TrainOptions};

/// `opg-ge-grasp`: GE-Grasp's evaluators' data and training.
pub type Cli = opg_common::cli::Tool<Command>;

/// What `--help` says the binary does.
pub const ABOUT: &str = "GE-Grasp's evaluators in the OPG platform: label candidates on cloned \
                         simulators, train the evaluators offline";

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Play random clutter scenes, labelling GE-Grasp's candidates on clones (a new dataset).
    Generate(GenerateArgs),
    /// Train both evaluators on a dataset; keeps the checkpoint with the best held-out loss.
    Train(TrainArgs),
}

#[derive(Debug, clap::Args)]
pub struct GenerateArgs {
    /// Dataset folder to create (refused if it holds a dataset).
    #[arg(long)]
    out: PathBuf,
    /// Stop after this many labelled states ...
    #[arg(long, default_value_t = 1_000_000)]
    states: usize,
    /// ... or after this long (e.g. 40m).
    #[arg(long, value_parser = parse_duration)]
    max_duration: Option<Duration>,
    /// Master seed of the scenes.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Worker threads.
    #[arg(long, default_value_t = 2)]
    workers: usize,
}

#[derive(Debug, clap::Args)]
pub struct TrainArgs {
    /// Dataset folder (from `generate`).
    #[arg(long)]
    data: PathBuf,
    /// Checkpoint folder to write.
    #[arg(long)]
    out: PathBuf,
    /// Stop after this long ...
    #[arg(long, value_parser = parse_duration, default_value = "50m")]
    max_duration: Duration,
    /// ... or after this many updates.
    #[arg(long, default_value_t = u64::MAX)]
    max_updates: u64,
    /// Updates between held-out measurements.
    #[arg(long, default_value_t = 1000)]
    validate_every: u64,
    /// Seed of the initialisation, the split and the batches.
    #[arg(long, default_value_t = 1)]
    seed: u64,
}

/// Runs the parsed command line; the process's exit code.
pub fn main_with_args(cli: Cli) -> i32 {
    let config = cli.config.load_or_exit("opg-ge-grasp");
    let Some(command) = cli.command else {
        eprintln!("opg-ge-grasp: name a subcommand: generate or train (see --help)");
        return EXIT_BAD_INPUT;
    };
    let result = match command {
        Command::Generate(args) => run_generate(&config, &args),
        Command::Train(args) => run_train(&config, &args),
    };
    exit_code("opg-ge-grasp", result, |e| {
        e.chain().any(|c| {
            c.downcast_ref::<GeError>()
                .is_some_and(GeError::is_bad_input)
        })
    })
}

fn run_generate(config: &opg_common::Config, args: &GenerateArgs) -> anyhow::Result<()> {
    let options = GenerateOptions {
        states: args.states,
        max_duration: args.max_duration,
        seed: args.seed,
        workers: args.workers,
    };
    let mut last_report = std::time::Instant::now();
    let summary = generate(config, &options, &args.out, |states| {
        if last_report.elapsed().as_secs() >= 30 {
            tracing::info!("{states} states labelled");
            last_report = std::time::Instant::now();
        }
    })?;
    println!(
        "{}",
        serde_json::to_string(&summary).expect("a summary serialises")
    );
    Ok(())
}

fn run_train(config: &opg_common::Config, args: &TrainArgs) -> anyhow::Result<()> {
    let data = Dataset::read(&args.data)?;
    if data.cut_off_tail > 0 {
        tracing::warn!(
            "{}: the last {} bytes are a state cut off by an interrupted generation; training on the {} complete states",
            args.data.display(),
            data.cut_off_tail,
            data.states.len()
        );
    }
    let options = TrainOptions {
        max_duration: args.max_duration,
        max_updates: args.max_updates,
        validate_every: args.validate_every,
        seed: args.seed,
    };
    let record = train(config, &data, &options, &args.out, |v| {
        tracing::info!(
            "update {} · {:.0} s · held-out L1 push {:.3} grasp {:.3} · grasp precision {:.2}",
            v.updates,
            v.seconds,
            v.push_l1,
            v.grasp_l1,
            v.grasp_precision
        );
    })?;
    println!(
        "{}",
        serde_json::to_string(&record).expect("a record serialises")
    );
    Ok(())
}
