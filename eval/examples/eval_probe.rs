//! Diagnostic: the learning curve's random-15 protocol on a policy file, with the decision
//! context given on the command line, printing each trial's grasps and pushes.
//! `cargo run --release -p opg-eval --example eval_probe -- POLICY T_G READY(0|1) [TRIALS]
//! [random|most-occluded]`;
//! `OPG_CONFIG=F` evaluates under that configuration instead of the embedded default (its
//! `method.amodal` included).
use opg_common::schedule::Stage;
use opg_eval::curve::protocol as curve_protocol;
use opg_play::evaluate::{self, Protocol, TrialTarget};
use opg_play::target_mask::MaskSource;
use tch::Device;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let usage = "usage: eval_probe POLICY T_G READY(0|1) [TRIALS] [random|most-occluded]";
    let path = args.get(1).expect(usage);
    let t_g: f32 = args.get(2).expect(usage).parse()?;
    let ready = args.get(3).expect(usage) == "1";
    let trials: u32 = args.get(4).map_or(Ok(20), |s| s.parse())?;
    let target = match args.get(5).map(String::as_str) {
        None | Some("random") => TrialTarget::Random,
        Some("most-occluded") => TrialTarget::MostOccluded,
        Some(other) => anyhow::bail!("unknown target {other:?}; {usage}"),
    };
    let config = opg_eval::diagnostics::config()?;
    let policy = opg_eval::diagnostics::policy(&config, path)?;
    let protocol = Protocol {
        trials,
        target,
        ..curve_protocol(&config)
    };
    let context = evaluate::greedy_context(&config, Stage::Coordinator, ready, t_g);
    let masks = MaskSource::from_config(&config.method, Device::Cpu)?;
    let summary = evaluate::run(&config, &policy, &masks, context, &protocol)?;
    for r in &summary.results {
        println!(
            "trial {:2}: success {} grasps {} pushes {} occlusion {:.2}",
            r.trial, r.success, r.grasps, r.pushes, r.initial_occlusion
        );
    }
    println!(
        "success {:.2} mean attempts {:.2}",
        summary.success_rate, summary.mean_attempts
    );
    Ok(())
}
