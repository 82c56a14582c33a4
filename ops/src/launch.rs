//! The `opg-launch` command line. Its flags are final; the supervision behind them arrives with
//! issue #5 together with the actors. The replay service (#3) and the learner (#4) are built.

use std::path::PathBuf;

use opg_common::cli::ConfigArgs;

/// Exit code when the requested job cannot run in this build.
pub const EXIT_NOT_AVAILABLE: i32 = 3;

/// `opg-launch`: train OPG-Policy with N local actors.
#[derive(Debug, clap::Parser)]
#[command(
    name = "opg-launch",
    version,
    about = "Start replay, learner and N actors, supervise them, show progress"
)]
pub struct LaunchArgs {
    /// Configuration flags shared by every binary.
    #[command(flatten)]
    pub config: ConfigArgs,
    /// Number of actor processes.
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u32).range(1..=256))]
    pub actors: u32,
    /// Run directory (logs, checkpoints, snapshots, curves). Default: runs/<run name>.
    #[arg(long)]
    pub run_dir: Option<PathBuf>,
    /// Continue the run in --run-dir from its last checkpoint and snapshot.
    #[arg(long)]
    pub resume: bool,
    /// Stop after this many global iterations.
    #[arg(long)]
    pub max_iterations: Option<u64>,
}

/// Validates the request and reports what this build can do; returns the exit code.
pub fn run(args: &LaunchArgs) -> i32 {
    let config = args.config.load_or_exit("opg-launch");
    let run_dir = args
        .run_dir
        .clone()
        .unwrap_or_else(|| PathBuf::from("runs").join(&config.run.name));
    eprintln!(
        "opg-launch: would start 1 replay, 1 learner and {} actor(s) for run `{}` (seed {}) in {}{}{}",
        args.actors,
        config.run.name,
        config.run.seed,
        run_dir.display(),
        if args.resume { ", resuming" } else { "" },
        args.max_iterations.map(|k| format!(", for {k} iterations")).unwrap_or_default(),
    );
    eprintln!(
        "opg-launch: training is not available in this build: the actors and their supervision \
         (issue #5) are not built yet. The simulator, the replay service and the learner are: \
         try `opg-sim render --objects 30 --seed 11 --target most-occluded --out sim-demo`, \
         `opg-replay serve`, `opg-learner train` or `opg-learner bench`."
    );
    EXIT_NOT_AVAILABLE
}
