//! `opg-sim`: thin binary over [`opg_sim::cli`].

fn main() {
    opg_common::cli::init_tracing();
    let cli = opg_sim::cli::Cli::parse_for("opg-sim", opg_sim::cli::ABOUT);
    std::process::exit(opg_sim::cli::main_with_args(cli));
}
