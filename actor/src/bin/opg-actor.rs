//! `opg-actor`: one actor process — episodes in the simulator with the learner's policy,
//! transitions to replay. Prints a JSON line when ready and a JSON summary at the end.
//! `opg-actor export-wire` writes real transitions in the wire format instead.

use std::io::Write;

use clap::Parser;
use opg_common::cli::{init_tracing, ConfigArgs, EXIT_BAD_INPUT};
use opg_common::config::Config;
use opg_ipc::shutdown::shutdown_on_signals;

#[derive(Debug, Parser)]
#[command(
    name = "opg-actor",
    version,
    about = "OPG actor: simulates, acts, streams transitions"
)]
#[command(args_conflicts_with_subcommands = true)]
struct Cli {
    #[command(flatten)]
    config: ConfigArgs,
    #[command(subcommand)]
    command: Option<Command>,
    /// This actor's id, distinct within a run.
    #[arg(long, default_value_t = 0)]
    actor_id: u32,
    /// Stop after this many actions.
    #[arg(long)]
    max_actions: Option<u64>,
    /// Run the learning-curve evaluator instead of an actor (needs --run-dir).
    #[arg(long, requires = "run_dir")]
    evaluator: bool,
    /// Where the evaluator writes curve.csv and curve.png.
    #[arg(long)]
    run_dir: Option<std::path::PathBuf>,
    /// The iceoryx2 namespace of the run to join, in place of `ipc.namespace` (`opg-launch`
    /// prints its run's namespace, and the run's config.toml holds it).
    #[arg(long)]
    namespace: Option<String>,
}

#[derive(Debug, clap::Subcommand)]
enum Command {
    /// Write real-simulator transitions in the wire format (length-prefixed), for replay
    /// benchmarks and tests that must not link the simulator.
    ExportWire(opg_actor::export_wire::ExportArgs),
}

/// The configuration, `--namespace` applied; bad input exits 2 with what is wrong.
fn load_config(cli: &Cli) -> Config {
    let bad = |e: &dyn std::fmt::Display| -> ! {
        eprintln!("opg-actor: {e}");
        std::process::exit(EXIT_BAD_INPUT);
    };
    let mut config = cli.config.load().unwrap_or_else(|e| bad(&e));
    if let Some(ns) = &cli.namespace {
        config.ipc.namespace = Some(ns.clone());
        config
            .validate()
            .unwrap_or_else(|e| bad(&format!("--namespace: {e}")));
    }
    if cli.config.print_config {
        print!("{}", config.to_toml_string());
        std::process::exit(0);
    }
    config
}

fn main() {
    let cli = Cli::parse();
    init_tracing();
    let config = load_config(&cli);
    if let Some(Command::ExportWire(args)) = &cli.command {
        match opg_actor::export_wire::export_wire(&config, args) {
            Ok(n) => println!("{n} transitions written to {}", args.out.display()),
            Err(e) => {
                eprintln!("opg-actor export-wire: {e:#}");
                std::process::exit(1);
            }
        }
        return;
    }
    let shutdown = shutdown_on_signals();
    if cli.evaluator {
        let run_dir = cli.run_dir.expect("clap requires it");
        let result = opg_actor::evaluator::run(&config, &run_dir, shutdown, |addr| {
            let _ = writeln!(
                std::io::stdout(),
                "{}",
                serde_json::json!({"ready": true, "metrics_addr": addr})
            );
            let _ = std::io::stdout().flush();
        });
        if let Err(e) = result {
            eprintln!("opg-actor --evaluator: {e:#}");
            std::process::exit(1);
        }
        return;
    }
    let options = opg_actor::agent::ActorOptions {
        actor_id: cli.actor_id,
        max_actions: cli.max_actions,
    };
    let result = opg_actor::agent::run(&config, &options, shutdown, |ready| {
        let line = serde_json::json!({"ready": true, "metrics_addr": ready.metrics_addr,
                                      "weights_version": ready.weights_version});
        let _ = writeln!(std::io::stdout(), "{line}");
        let _ = std::io::stdout().flush();
    });
    match result {
        Ok(summary) => {
            let _ = writeln!(
                std::io::stdout(),
                "{}",
                serde_json::to_string(&summary).expect("summary serialises")
            );
        }
        Err(e) => {
            eprintln!("opg-actor: {e:#}");
            std::process::exit(1);
        }
    }
}
