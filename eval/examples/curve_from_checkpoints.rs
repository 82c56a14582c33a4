//! Diagnostic: the learning curve's random-15 protocol again on every checkpoint a run kept,
//! each under the decision context its learner had (stage from the schedule at its global
//! iteration, coordinator readiness from its counters, its T_g), printed as `curve.csv` rows.
//! Re-evaluates a finished run under another evaluation setting (for example
//! `eval.test_time_learning_rate`) without training again.
//! `cargo run --release -p opg-eval --example curve_from_checkpoints -- RUN_DIR [TRIALS
//! [I/N]]` (with I/N: only every N-th checkpoint from the I-th, to share them over processes);
//! `OPG_CONFIG=F` evaluates under that configuration instead of the embedded default.
use std::path::Path;
use std::time::Instant;

use anyhow::Context;
use opg_eval::curve::protocol as curve_protocol;
use opg_play::evaluate::{self, Protocol};
use opg_play::target_mask::MaskSource;
use opg_policy::Policy;
use tch::Device;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let usage = "usage: curve_from_checkpoints RUN_DIR [TRIALS [I/N]]";
    let run_dir = Path::new(args.get(1).expect(usage));
    let config = opg_eval::diagnostics::config()?;
    let protocol = Protocol {
        trials: args.get(2).map_or(Ok(config.eval.trials), |s| s.parse())?,
        ..curve_protocol(&config)
    };
    let folder = run_dir.join("learner").join("checkpoints");
    let mut checkpoints: Vec<_> = std::fs::read_dir(&folder)
        .with_context(|| format!("reading {}", folder.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with("ckpt-"))
        })
        .collect();
    checkpoints.sort();
    if let Some(part) = args.get(3) {
        let (i, n) = part.split_once('/').context(usage)?;
        let (i, n): (usize, usize) = (i.parse()?, n.parse()?);
        anyhow::ensure!(n > 0 && i < n, "{usage}: I/N needs I < N");
        checkpoints = checkpoints.into_iter().skip(i).step_by(n).collect();
    }
    let masks = MaskSource::from_config(&config.method, Device::Cpu)?;
    let policy = Policy::new(&config.network, config.sim.action_space(), Device::Cpu);
    println!("global_iteration,updates,trials,success_rate,mean_attempts,eval_seconds");
    for ckpt in checkpoints {
        let state_file = ckpt.join("state.json");
        let state: serde_json::Value = serde_json::from_slice(
            &std::fs::read(&state_file)
                .with_context(|| format!("reading {}", state_file.display()))?,
        )
        .with_context(|| format!("parsing {}", state_file.display()))?;
        let field = |name: &str| {
            state[name]
                .as_f64()
                .with_context(|| format!("{}: no number `{name}`", state_file.display()))
        };
        let iteration = field("global_iteration")? as u64;
        let ready =
            field("coordinator_positives")? as u64 >= config.learner.coordinator_min_positives;
        let t_g = field("t_g")? as f32;
        policy.load_file(&ckpt.join("policy.safetensors"))?;
        let stage = opg_common::schedule::at(iteration, &config.schedule).stage;
        let started = Instant::now();
        let summary = evaluate::run(
            &config,
            &policy,
            &masks,
            evaluate::greedy_context(&config, stage, ready, t_g),
            &protocol,
        )?;
        println!(
            "{iteration},{},{},{:.4},{:.3},{:.1}",
            field("updates")?,
            summary.trials,
            summary.success_rate,
            summary.mean_attempts,
            started.elapsed().as_secs_f64()
        );
    }
    Ok(())
}
