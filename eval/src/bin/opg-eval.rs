//! `opg-eval`: thin binary over [`opg_eval::cli`].

use clap::Parser;

fn main() {
    opg_common::cli::init_tracing();
    let cli = opg_eval::cli::Cli::parse();
    std::process::exit(opg_eval::cli::main_with_args(cli));
}
