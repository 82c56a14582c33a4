//! Diagnostic: where inside the target's amodal mask does a policy's best grasp lie? On the
//! learning curve's random-15 scenes, the distance (cells) from the grasp argmax to the nearest
//! cell outside the mask, beside the mean over all mask cells; a policy whose maxima hug the
//! mask's edge grasps the rim of the target.
//! `cargo run --release -p opg-eval --example argmax_edges -- POLICY [TRIALS]`
//! (`OPG_CONFIG=F` for another configuration).
use opg_common::action::Primitive;
use opg_eval::diagnostics::{FirstState, FirstStates};
use opg_policy::net::best_action;
use opg_policy::restrict::Restrictions;

/// Chebyshev distance of every cell to the nearest cell outside the mask (0 outside).
fn edge_distance(mask: &[bool], side: usize) -> Vec<usize> {
    (0..side * side)
        .map(|c| {
            if !mask[c] {
                return 0;
            }
            let (r, k) = ((c / side) as i64, (c % side) as i64);
            (1..side as i64)
                .find(|&d| {
                    (-d..=d).any(|dr| {
                        (-d..=d).any(|dc| {
                            let (rr, cc) = (r + dr, k + dc);
                            rr < 0
                                || cc < 0
                                || rr >= side as i64
                                || cc >= side as i64
                                || !mask[rr as usize * side + cc as usize]
                        })
                    })
                })
                .unwrap_or(side as i64) as usize
        })
        .collect()
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let path = args.get(1).expect("usage: argmax_edges POLICY [TRIALS]");
    let trials: u32 = args.get(2).map_or(Ok(20), |s| s.parse())?;
    let scenes = FirstStates::open(path, trials)?;
    let side = scenes.config.sim.heightmap_side();
    let (mut at_argmax, mut mean_cell) = (0.0, 0.0);
    for i in 0..trials {
        let FirstState {
            target,
            masks,
            input,
            ..
        } = scenes.state(i)?;
        let q = scenes.policy.dqn().restricted_maps(
            &input,
            &Restrictions {
                grasp_inside_mask: true,
                ..Restrictions::none()
            },
        );
        let best = best_action(&q, Primitive::Grasp);
        let (k, value) = (best.action.rotation, best.q);
        let mask = &masks.amodal_heightmap.bits;
        let d = edge_distance(mask, side);
        let inside: Vec<usize> = (0..side * side)
            .filter(|&c| mask[c])
            .map(|c| d[c])
            .collect();
        let mean = inside.iter().sum::<usize>() as f64 / inside.len().max(1) as f64;
        let here = d[best.action.flat_cell(side)];
        at_argmax += here as f64;
        mean_cell += mean;
        println!(
            "trial {i:2}: occlusion {:.2} argmax rotation {k:2} Q {value:.3} edge distance {here:2} (mask mean {mean:.1}, max {})",
            target.occlusion_ratio,
            inside.iter().max().unwrap_or(&0)
        );
    }
    println!(
        "mean edge distance at the argmax {:.2}, over mask cells {:.2}",
        at_argmax / trials as f64,
        mean_cell / trials as f64
    );
    Ok(())
}
