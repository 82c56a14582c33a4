//! Diagnostic: how well can a grasp do on the learning curve's random-15 scenes at all? For
//! each trial's scene and target (as `evaluate::trial` picks them) a grasp at the centroid of
//! the target's visible heightmap mask, at each of 8 rotations (the other 8 are the same grasp
//! turned 180°), each on a fresh copy of the scene. Prints per trial the rotations that
//! retrieved the target, and the totals.
//! `cargo run --release -p opg-eval --example grasp_ceiling -- [TRIALS]`
use opg_common::config::Config;
use opg_eval::curve::protocol as curve_protocol;
use opg_play::evaluate::{trial_scene, Protocol};
use opg_sim::{Action, Perception, Primitive};

fn main() -> anyhow::Result<()> {
    let trials: u32 = std::env::args().nth(1).map_or(Ok(20), |s| s.parse())?;
    let config = Config::default();
    let protocol = Protocol {
        trials,
        ..curve_protocol(&config)
    };
    let perception = Perception::new(&config.sim);
    let side = config.sim.heightmap_side();
    let (mut any, mut total, mut hits) = (0, 0, 0);
    for i in 0..trials {
        let fresh = || trial_scene(&config, &perception, &protocol, i).map(|(s, _)| s);
        let (sim, pick) = trial_scene(&config, &perception, &protocol, i)?;
        let obs = perception.observe(&sim);
        let masks = perception.masks(&sim, &obs, pick.index)?;
        let cells: Vec<usize> = (0..side * side)
            .filter(|&c| masks.visible_heightmap.bits[c])
            .collect();
        if cells.is_empty() {
            println!("trial {i:2}: target not visible from above");
            continue;
        }
        let row = cells.iter().map(|c| c / side).sum::<usize>() / cells.len();
        let col = cells.iter().map(|c| c % side).sum::<usize>() / cells.len();
        let mut ok = Vec::new();
        for k in 0..8 {
            let mut s = fresh()?;
            let o = perception.observe(&s);
            let action = Action::at(Primitive::Grasp, row, col, k);
            if s.execute(action, &o.heightmap)?.grasped == Some(pick.index) {
                ok.push(k);
            }
        }
        total += 8;
        hits += ok.len();
        any += !ok.is_empty() as usize;
        println!(
            "trial {i:2}: occlusion {:.2} centroid ({row}, {col}) retrieved at rotations {ok:?}",
            pick.occlusion_ratio
        );
    }
    println!("{hits}/{total} grasps retrieved; {any}/{trials} trials have a retrieving rotation");
    Ok(())
}
