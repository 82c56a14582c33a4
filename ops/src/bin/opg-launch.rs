//! `opg-launch`: thin binary over [`opg_ops::launch`].

use clap::Parser;

fn main() {
    opg_common::cli::init_tracing();
    let args = opg_ops::launch::LaunchArgs::parse();
    std::process::exit(opg_ops::launch::run(&args));
}
