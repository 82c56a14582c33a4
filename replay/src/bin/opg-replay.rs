//! `opg-replay`: the replay service, and its benchmark.

use std::path::PathBuf;

use anyhow::Context;
use clap::Subcommand;
use opg_common::cli::init_tracing;
use opg_ipc::shutdown::shutdown_on_signals;

type Cli = opg_common::cli::Tool<Command>;

/// What `--help` says the binary does.
const ABOUT: &str = "OPG replay service: stores transitions, serves prioritised batches";

#[derive(Debug, Subcommand)]
enum Command {
    /// Run the service (the default): prints a "ready" JSON line, then a summary at exit.
    Serve {
        /// Run directory: snapshots go here.
        #[arg(long, default_value = "runs/replay")]
        run_dir: PathBuf,
    },
    /// Two writer processes and one sampler against a replay process; prints one JSON object.
    Bench {
        /// How long the writers and the sampler run, seconds.
        #[arg(long, default_value_t = 10.0)]
        seconds: f64,
        /// Stop the writers after this many transitions in all (e.g. 50000 for the memory figure).
        #[arg(long, default_value_t = u64::MAX)]
        items: u64,
        /// Total insert rate of the two writers, per second; 0 publishes as fast as they can.
        #[arg(long, default_value_t = 1000.0)]
        insert_rate: f64,
        /// Publish these real transitions (`opg-actor export-wire --out FILE`) instead of synthetic.
        #[arg(long)]
        messages: Option<PathBuf>,
        /// Record the service's items, bytes and memory every this many seconds (the soak,
        /// scripts/soak.sh).
        #[arg(long)]
        trace_every: Option<f64>,
    },
    /// Read back the run's snapshot whole (lengths, CRC, every message) and print its counts
    /// as JSON; exit 1 if it is unreadable. Changes nothing.
    Check {
        /// Run directory holding replay.snapshot.
        #[arg(long, default_value = "runs/replay")]
        run_dir: PathBuf,
    },
    #[command(hide = true)]
    BenchWriter {
        #[arg(long)]
        id: u32,
        #[arg(long)]
        seconds: f64,
        #[arg(long)]
        items: u64,
        #[arg(long)]
        rate: f64,
        #[arg(long)]
        messages: Option<PathBuf>,
    },
    #[command(hide = true)]
    BenchSampler {
        #[arg(long)]
        seconds: f64,
    },
}

fn main() {
    let cli = Cli::parse_for("opg-replay", ABOUT);
    init_tracing();
    let config = cli.config.load_or_exit("opg-replay");
    let result = match cli.command.unwrap_or(Command::Serve {
        run_dir: PathBuf::from("runs/replay"),
    }) {
        Command::Serve { run_dir } => serve(&config, run_dir),
        Command::Bench {
            seconds,
            items,
            insert_rate,
            messages,
            trace_every,
        } => bench(
            &config,
            opg_replay::bench::BenchPlan {
                seconds,
                items,
                insert_rate,
                messages,
                trace_every,
            },
        ),
        Command::BenchWriter {
            id,
            seconds,
            items,
            rate,
            messages,
        } => opg_replay::bench::writer(&config, id, seconds, items, rate, messages.as_deref())
            .map(|v| println!("{v}")),
        Command::Check { run_dir } => check(&config, &run_dir),
        Command::BenchSampler { seconds } => {
            opg_replay::bench::sampler(&config, seconds, 16).map(|v| println!("{v}"))
        }
    };
    if let Err(e) = result {
        eprintln!("opg-replay: {e:#}");
        std::process::exit(1);
    }
}

fn serve(config: &opg_common::Config, run_dir: PathBuf) -> anyhow::Result<()> {
    let shutdown = shutdown_on_signals();
    use std::io::Write;
    let summary = opg_replay::service::run(config, &run_dir, shutdown, |info| {
        let line = serde_json::json!({"ready": true, "metrics_addr": info.metrics_addr.to_string(),
                                      "restored": info.restored, "cleaned_nodes": info.cleaned_nodes});
        // Whoever started us may have gone; the service runs on regardless.
        let _ = writeln!(std::io::stdout(), "{line}");
        let _ = std::io::stdout().flush();
    })?;
    let _ = writeln!(std::io::stdout(), "{}", serde_json::to_string(&summary)?);
    Ok(())
}

fn check(config: &opg_common::Config, run_dir: &std::path::Path) -> anyhow::Result<()> {
    let max = opg_replay::service::max_snapshot_bytes(&config.replay);
    let counts = opg_replay::snapshot::inspect(run_dir, max)?;
    let line = match counts {
        Some(c) => serde_json::json!({"snapshot": true, "items": c.items, "inserts": c.inserts,
                                      "samples": c.samples}),
        None => serde_json::json!({"snapshot": false}),
    };
    println!("{line}");
    Ok(())
}

fn bench(config: &opg_common::Config, plan: opg_replay::bench::BenchPlan) -> anyhow::Result<()> {
    let dir = tempfile::tempdir().context("temporary directory")?;
    let mut c = config.clone();
    // Own namespace; no periodic snapshots; throughput without the sample-to-insert ratio
    // (which would pace the writers to the sampler — a policy, not a capacity).
    c.ipc.namespace = Some(format!("bench{}", std::process::id()));
    c.replay.snapshot_interval_s = 0;
    c.replay.samples_per_insert = 0.0;
    c.replay.min_size_to_sample = 16;
    let path = dir.path().join("bench.toml");
    std::fs::write(&path, c.to_toml_string())?;
    if let Some(m) = &plan.messages {
        opg_replay::bench::load_messages(m)?; // a bad file fails here, before any process starts
    }
    let report = opg_replay::bench::run(&path, &dir.path().join("run"), &plan);
    opg_ipc::services::remove_namespace_files(&c.ipc);
    let report = report?;
    println!("{}", serde_json::to_string_pretty(&report)?);
    Ok(())
}
