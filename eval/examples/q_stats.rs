//! Diagnostic: Q-map statistics of a policy file on fixed random scenes — where the grasp
//! head's maximum lies (inside the target's amodal mask or not), and how far the maxima sit
//! above the typical value. `cargo run --release -p opg-eval --example q_stats -- POLICY [SCENES]`
use opg_common::action::Primitive;
use opg_common::config::Config;
use opg_policy::input::states_tensor;
use opg_policy::net::best_action;
use opg_sim::{Palette, Perception, Simulator};
use tch::{Device, Kind};

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let path = args.get(1).expect("usage: q_stats POLICY [SCENES]");
    let scenes: u64 = args.get(2).map_or(Ok(8), |s| s.parse())?;
    let config = Config::default();
    let side = config.sim.heightmap_side();
    let policy = opg_eval::diagnostics::policy(&config, path)?;
    let perception = Perception::new(&config.sim);
    for seed in 0..scenes {
        let sim = Simulator::random(&config.sim, 15, Palette::Vpg, 1000 + seed)?;
        let obs = perception.observe(&sim);
        let target = sim.in_scene().next().expect("objects");
        let masks = perception.masks(&sim, &obs, target)?;
        let state = obs.wire_heightmaps(Some(&masks));
        let x = states_tensor(&[&state], config.network.depth_scale_m, Device::Cpu);
        let q = if std::env::var_os("TRAIN_MODE_BN").is_some() {
            // Batch statistics over the 16 rotated copies instead of the running averages.
            let ks: Vec<i64> = (0..16).collect();
            tch::no_grad(|| {
                policy
                    .dqn()
                    .q_maps(&x.expand([16, -1, -1, -1], false), &ks, true)
            })
        } else {
            policy.dqn().infer(&x)
        };
        let mask: Vec<f32> = masks
            .amodal_heightmap
            .bits
            .iter()
            .map(|&b| b as u8 as f32)
            .collect();
        let m = tch::Tensor::from_slice(&mask).view([1, side as i64, side as i64]);
        for (name, kind) in [("push", Primitive::Push), ("grasp", Primitive::Grasp)] {
            let head = q.select(1, opg_policy::net::head_index(kind)); // [R, S, S]
            let b = best_action(&q, kind);
            let (r, (row, col), best) = (b.action.rotation, b.action.cell(), b.q);
            let inside = masks.amodal_heightmap.bits[b.action.flat_cell(side)];
            let in_mask = (&head * &m).sum(Kind::Float).double_value(&[])
                / (m.sum(Kind::Float).double_value(&[]) * head.size()[0] as f64).max(1.0);
            let outside: tch::Tensor = (1.0 - &m) * -1e9;
            let masked_max = (&head * &m + outside).max().double_value(&[]);
            let bits = &masks.amodal_heightmap.bits;
            let (mut n, mut sr, mut sc) = (0.0f64, 0.0f64, 0.0f64);
            for (i, &b) in bits.iter().enumerate() {
                if b {
                    n += 1.0;
                    sr += (i / side) as f64;
                    sc += (i % side) as f64;
                }
            }
            let height = obs.heightmap.height[b.action.flat_cell(side)];
            println!(
                "scene {seed} {name:5}: max {best:.3} at r{r} ({row},{col}) h {height:.3} inside {inside} · mask centroid ({:.0},{:.0}) of {n} · mean {:.3} · p99 {:.3} · mask mean {in_mask:.3} max {masked_max:.3}",
                sr / n.max(1.0),
                sc / n.max(1.0),
                head.mean(Kind::Float).double_value(&[]),
                head.flatten(0, -1).quantile_scalar(0.99, None, false, "linear").double_value(&[]),
            );
        }
    }
    Ok(())
}
