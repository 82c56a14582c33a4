//! `opg-sim`: thin binary over [`opg_sim::cli`].

use clap::Parser;

fn main() {
    opg_common::cli::init_tracing();
    let cli = opg_sim::cli::Cli::parse();
    std::process::exit(opg_sim::cli::main_with_args(cli));
}
