//! `opg-sim`: thin binary over [`opg_actor::sim_cli`].

use clap::Parser;

fn main() {
    opg_common::cli::init_tracing();
    let cli = opg_actor::sim_cli::Cli::parse();
    std::process::exit(opg_actor::sim_cli::main_with_args(cli));
}
