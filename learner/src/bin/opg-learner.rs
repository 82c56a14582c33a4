//! `opg-learner`: the training process (issue #4). Today: `info` reports the libtorch runtime.

use clap::{Parser, Subcommand};
use opg_common::cli::{init_tracing, ConfigArgs};

#[derive(Debug, Parser)]
#[command(
    name = "opg-learner",
    version,
    about = "OPG learner: trains the push/grasp DQNs and the coordinator"
)]
struct Cli {
    #[command(flatten)]
    config: ConfigArgs,
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Print the linked libtorch runtime (devices, threads) as JSON after one real computation.
    Info,
}

fn main() {
    let cli = Cli::parse();
    init_tracing();
    let _config = cli.config.load_or_exit("opg-learner");
    match cli.command {
        Some(Command::Info) => {
            let report = opg_learner::device::runtime_report();
            println!(
                "{}",
                serde_json::to_string_pretty(&report).expect("report serialises")
            );
        }
        None => {
            eprintln!(
                "opg-learner: training is not built yet (issue #4); `opg-learner info` reports the libtorch runtime"
            );
            std::process::exit(3);
        }
    }
}
