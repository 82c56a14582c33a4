//! Diagnostic: is the coordinator right? On each of the learning curve's trial scenes, the
//! first state's coordinator probability and features beside what the argmax grasp actually
//! does when executed there, then the grasp success rate by probability band.
//! `cargo run --release -p opg-eval --example coordinator_calibration -- POLICY T_G [TRIALS]`;
//! `OPG_CONFIG=F` evaluates under that configuration instead of the embedded default.
use opg_common::action::Primitive;
use opg_common::coordinator::coordinator_features;
use opg_eval::diagnostics::{FirstState, FirstStates};
use opg_play::decide::best_qs;
use opg_policy::net::best_action;
use opg_policy::restrict::Restrictions;
use tch::Device;

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let usage = "usage: coordinator_calibration POLICY T_G [TRIALS]";
    let path = args.get(1).expect(usage);
    let t_g: f32 = args.get(2).expect(usage).parse()?;
    let trials: u32 = args.get(3).map_or(Ok(20), |s| s.parse())?;
    let scenes = FirstStates::open(path, trials)?;
    let (side, m, policy) = (
        scenes.config.sim.heightmap_side(),
        &scenes.config.method,
        &scenes.policy,
    );
    let bands = [0.0, 0.2, 0.4, 0.5, 0.6, 0.8, 1.01];
    let mut tally = vec![(0u32, 0u32, 0u32); bands.len() - 1]; // (grasps, successes, above T_g)
    println!("trial occlusion a_b a_n q_p q_g p_coordinator grasp_retrieves");
    for i in 0..trials {
        let FirstState {
            mut sim,
            target,
            obs,
            masks,
            input,
        } = scenes.state(i)?;
        let q = policy.dqn().restricted_maps(
            &input,
            &Restrictions {
                grasp_inside_mask: m.grasp_inside_mask,
                ..Restrictions::none()
            },
        );
        let (best_push, best_grasp) = best_qs(&q);
        let f = coordinator_features(
            &masks.amodal_heightmap.bits,
            &obs.heightmap.height,
            side,
            masks.occlusion_ratio,
            best_push,
            best_grasp,
            0,
            m.boundary_strip_px,
            m.occupied_height_m,
        );
        let p = policy.coordinator().grasp_probability(&f, Device::Cpu);
        let grasp = best_action(&q, Primitive::Grasp);
        let outcome = sim.execute(grasp.action, &obs.heightmap)?;
        let retrieved = outcome.grasped == Some(target.index);
        println!(
            "{i:3} {:.2} {:.2} {:.2} {:.3} {:.3} {p:.3} {retrieved}",
            masks.occlusion_ratio, f.boundary_occupancy, f.boundary_to_mask, best_push, best_grasp
        );
        let b = bands
            .windows(2)
            .position(|w| p >= w[0] && p < w[1])
            .unwrap_or(0);
        tally[b].0 += 1;
        tally[b].1 += retrieved as u32;
        tally[b].2 += (best_grasp > t_g) as u32;
    }
    println!("p band: first-state argmax grasps, of which retrieved, of which q_g > T_g");
    for (w, (n, s, above)) in bands.windows(2).zip(&tally) {
        println!(
            "[{:.1}, {:.1}): {n} grasps, {s} retrieved, {above} with q_g > T_g",
            w[0],
            w[1].min(1.0)
        );
    }
    Ok(())
}
