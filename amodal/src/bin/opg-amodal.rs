//! `opg-amodal`: thin binary over [`opg_amodal::cli`].

use clap::Parser;

fn main() {
    opg_common::cli::init_tracing();
    let cli = opg_amodal::cli::Cli::parse();
    std::process::exit(opg_amodal::cli::main_with_args(cli));
}
