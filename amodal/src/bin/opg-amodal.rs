//! `opg-amodal`: thin binary over [`opg_amodal::cli`].

fn main() {
    opg_common::cli::init_tracing();
    let cli = opg_amodal::cli::Cli::parse_for("opg-amodal", opg_amodal::cli::ABOUT);
    std::process::exit(opg_amodal::cli::main_with_args(cli));
}
