//! `opg-actor`: one actor process — episodes in the simulator with the learner's policy,
//! transitions to replay. Prints a JSON line when ready and a JSON summary at the end.

use std::io::Write;

use clap::Parser;
use opg_common::cli::{init_tracing, shutdown_on_signals, ConfigArgs};

#[derive(Debug, Parser)]
#[command(
    name = "opg-actor",
    version,
    about = "OPG actor: simulates, acts, streams transitions"
)]
struct Cli {
    #[command(flatten)]
    config: ConfigArgs,
    /// This actor's id, distinct within a run.
    #[arg(long, default_value_t = 0)]
    actor_id: u32,
    /// Stop after this many actions.
    #[arg(long)]
    max_actions: Option<u64>,
}

fn main() {
    let cli = Cli::parse();
    init_tracing();
    let config = cli.config.load_or_exit("opg-actor");
    let shutdown = shutdown_on_signals();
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
