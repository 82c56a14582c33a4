//! `opg-chaos`: thin binary over [`opg_ops::chaos`].

use clap::Parser;

fn main() {
    opg_common::cli::init_tracing();
    let args = opg_ops::chaos::ChaosArgs::parse();
    std::process::exit(opg_ops::chaos::run(&args));
}
