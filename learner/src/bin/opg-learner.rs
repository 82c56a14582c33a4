//! `opg-learner`: the training process, its benchmark and a runtime report.

use std::io::Write;
use std::path::PathBuf;

use clap::Subcommand;
use opg_common::cli::init_tracing;
use opg_ipc::shutdown::shutdown_on_signals;

type Cli = opg_common::cli::Tool<Command>;

/// What `--help` says the binary does.
const ABOUT: &str = "OPG learner: trains the push/grasp DQNs and the coordinator";

#[derive(Debug, Subcommand)]
enum Command {
    /// Train from replay until Ctrl-C (or --max-updates): prints a JSON line when ready and a
    /// JSON summary at the end; writes checkpoints under the run directory.
    Train {
        /// Run directory (checkpoints, resolved config).
        #[arg(long, default_value = "runs/learner")]
        run_dir: PathBuf,
        /// Continue from a checkpoint: a run directory, its checkpoints/ or a ckpt-* folder.
        #[arg(long)]
        resume: Option<PathBuf>,
        /// Stop after this many updates in total (counting resumed ones).
        #[arg(long)]
        max_updates: Option<u64>,
    },
    /// Time inference (all rotations, both heads) and one update of the configured trunk;
    /// prints one JSON object.
    Bench {
        /// Timed repetitions per figure.
        #[arg(long, default_value_t = 20, value_parser = clap::value_parser!(u64).range(1..=10000))]
        iterations: u64,
        /// Untimed repetitions first.
        #[arg(long, default_value_t = 3)]
        warmup: u64,
    },
    /// Print the linked libtorch runtime (devices, threads) as JSON after one real computation.
    Info,
    /// Read back every checkpoint of a run (sizes, CRCs, state) and what `latest` names; print
    /// one JSON object; exit 1 if any is unreadable. Changes nothing.
    Check {
        /// Run directory (or its checkpoints/).
        #[arg(long, default_value = "runs/learner")]
        run_dir: PathBuf,
    },
}

fn main() {
    let cli = Cli::parse_for("opg-learner", ABOUT);
    init_tracing();
    // `--print-config` needs no subcommand: it prints and exits here.
    let config = cli.config.load_or_exit("opg-learner");
    let Some(command) = cli.command else {
        eprintln!("opg-learner: give a subcommand: train, bench or info (see --help)");
        std::process::exit(2);
    };
    let result = match command {
        Command::Info => {
            let report = opg_learner::device::runtime_report();
            println!(
                "{}",
                serde_json::to_string_pretty(&report).expect("report serialises")
            );
            Ok(())
        }
        Command::Bench { iterations, warmup } => {
            opg_learner::bench::run(&config, iterations as usize, warmup as usize)
                .map(|r| println!("{}", serde_json::to_string(&r).expect("report serialises")))
        }
        Command::Train {
            run_dir,
            resume,
            max_updates,
        } => train(&config, run_dir, resume, max_updates),
        Command::Check { run_dir } => check(&run_dir),
    };
    if let Err(e) = result {
        eprintln!("opg-learner: {e:#}");
        std::process::exit(exit_code(&e));
    }
}

fn train(
    config: &opg_common::Config,
    run_dir: PathBuf,
    resume: Option<PathBuf>,
    max_updates: Option<u64>,
) -> anyhow::Result<()> {
    let shutdown = shutdown_on_signals();
    let options = opg_learner::run::RunOptions {
        run_dir,
        resume,
        max_updates,
    };
    let summary = opg_learner::run::run(config, &options, shutdown, |info| {
        let line = serde_json::json!({"ready": true, "metrics_addr": info.metrics_addr,
                                      "device": info.device, "resumed_updates": info.resumed_updates});
        let _ = writeln!(std::io::stdout(), "{line}");
        let _ = std::io::stdout().flush();
    })?;
    let _ = writeln!(std::io::stdout(), "{}", serde_json::to_string(&summary)?);
    Ok(())
}

/// `opg-learner check`: every `ckpt-*` folder verified, and `latest`.
fn check(run_dir: &std::path::Path) -> anyhow::Result<()> {
    use opg_learner::checkpoint::{checkpoints_dir, read_state, resolve, verify};
    let root = [checkpoints_dir(run_dir), run_dir.to_path_buf()]
        .into_iter()
        .find(|r| r.join("latest").is_file())
        .ok_or_else(|| anyhow::anyhow!("{}: no checkpoints (no latest)", run_dir.display()))?;
    let mut names: Vec<String> = std::fs::read_dir(&root)?
        .filter_map(|e| e.ok()?.file_name().into_string().ok())
        .filter(|n| n.starts_with("ckpt-"))
        .collect();
    names.sort();
    let mut bad = Vec::new();
    let mut checkpoints = Vec::new();
    for name in &names {
        let dir = root.join(name);
        match verify(&dir).and_then(|()| read_state(&dir)) {
            Ok(state) => checkpoints.push(serde_json::json!({"name": name,
                "updates": state.updates, "global_iteration": state.global_iteration})),
            Err(e) => bad.push(e.to_string()),
        }
    }
    let latest = resolve(&root).and_then(|dir| verify(&dir).map(|()| dir));
    if let Err(e) = &latest {
        bad.push(format!("latest: {e}"));
    }
    let latest = latest
        .ok()
        .and_then(|d| Some(d.file_name()?.to_str()?.to_string()));
    println!(
        "{}",
        serde_json::json!({"checkpoints": checkpoints, "latest": latest, "unreadable": bad})
    );
    if bad.is_empty() {
        Ok(())
    } else {
        anyhow::bail!("{} unreadable: {}", bad.len(), bad.join("; "))
    }
}

/// 2 for bad input (a checkpoint or parameter file that does not fit), 1 otherwise.
fn exit_code(e: &anyhow::Error) -> i32 {
    use opg_policy::PolicyError;
    let bad_input = e.chain().any(|c| {
        c.is::<opg_learner::checkpoint::CheckpointError>()
            || matches!(
                c.downcast_ref::<PolicyError>(),
                Some(PolicyError::Params { .. })
            )
    });
    if bad_input {
        2
    } else {
        1
    }
}
