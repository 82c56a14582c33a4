//! `opg-ge-grasp`: thin binary over [`opg_ge_grasp::cli`].

fn main() {
    opg_common::cli::init_tracing();
    let cli = opg_ge_grasp::cli::Cli::parse_for("opg-ge-grasp", opg_ge_grasp::cli::ABOUT);
    std::process::exit(opg_ge_grasp::cli::main_with_args(cli));
}
