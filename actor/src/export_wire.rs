//! `opg-actor export-wire`: real simulator transitions in the wire format, length-prefixed, for
//! replay benchmarks and tests that must not link the simulator.

use anyhow::{Context, Result};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use opg_common::transition::OutcomeFacts;
use opg_common::Config;
use opg_ipc::wire::{encode_transition, fixtures};
use opg_sim::primitives::rotation_angle;
use opg_sim::{Action, Palette, Perception, Primitive, Simulator};

/// `opg-actor export-wire` flags.
#[derive(Debug, clap::Args)]
pub struct ExportArgs {
    /// Transitions to write.
    #[arg(long, default_value_t = 32)]
    pub count: usize,
    /// Objects per scene.
    #[arg(long, default_value_t = 30)]
    pub objects: u16,
    /// Seed of the scenes and actions.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Output file.
    #[arg(long)]
    pub out: std::path::PathBuf,
}

/// Real transitions: a random scene, a random visible target, a primitive aimed at it, and
/// the observation before and after; the Q values and ids are placeholders (no policy yet).
pub fn export_wire(config: &Config, args: &ExportArgs) -> Result<usize> {
    let perception = Perception::new(&config.sim);
    let mut rng = ChaCha8Rng::seed_from_u64(args.seed);
    let mut out = Vec::new();
    let mut written = 0;
    let mut scene_seed = args.seed;
    let mut sim = Simulator::random(&config.sim, args.objects as usize, Palette::Vpg, scene_seed)?;
    while written < args.count {
        let obs = perception.observe(&sim);
        let visible: Vec<usize> = sim
            .in_scene()
            .filter(|&i| obs.heightmap.ids.contains(&(i as u16)))
            .collect();
        if visible.len() * 2 < args.objects as usize || visible.is_empty() {
            scene_seed += 1;
            sim = Simulator::random(&config.sim, args.objects as usize, Palette::Vpg, scene_seed)?;
            continue;
        }
        let target = visible[rng.random_range(0..visible.len())];
        let before = perception.masks(&sim, &obs, target)?;
        let p = sim.pose(target)?.position;
        let grasp = rng.random_bool(0.5);
        let rotations = config.sim.rotations;
        let rotation = rng.random_range(0..rotations);
        let th = rotation_angle(rotation, rotations);
        let (x, y) = if grasp {
            (p.x, p.y)
        } else {
            (p.x - 0.05 * th.cos(), p.y - 0.05 * th.sin())
        };
        let ws = &config.sim.workspace;
        let (row, col) = perception
            .projector
            .cell_of(
                x.clamp(ws.x[0] + 1e-4, ws.x[1] - 1e-4),
                y.clamp(ws.y[0] + 1e-4, ws.y[1] - 1e-4),
            )
            .expect("clamped into the workspace");
        let primitive = if grasp {
            Primitive::Grasp
        } else {
            Primitive::Push
        };
        let action = Action::at(primitive, row, col, rotation);
        let outcome = sim.execute(action, &obs.heightmap)?;
        let after = perception.observe(&sim);
        let target_grasped = outcome.grasped == Some(target);
        let after_masks = perception.masks(&sim, &after, target).ok();
        let mut t = fixtures::transition(obs.heightmap.size as u16, written as u64, target_grasped);
        t.meta.action = action;
        // Drawn at random: by neither a policy nor a teacher, and executed.
        t.meta.explored = true;
        t.meta.teacher = None;
        t.meta.student_best = None;
        t.meta.counterfactual = false;
        t.meta.relabelled = false;
        t.meta.outcome = OutcomeFacts::of(
            primitive,
            opg_play::facts::measured(
                config,
                action,
                target_grasped,
                (&before, obs.heightmap.height.as_slice()),
                after_masks
                    .as_ref()
                    .map(|m| (m, after.heightmap.height.as_slice())),
            ),
        );
        t.state = obs.wire_heightmaps(Some(&before));
        t.next_state = (!target_grasped).then(|| after.wire_heightmaps(after_masks.as_ref()));
        let bytes = encode_transition(&t).map_err(anyhow::Error::msg)?;
        out.extend_from_slice(&(bytes.len() as u32).to_le_bytes());
        out.extend_from_slice(&bytes);
        written += 1;
        if sim.in_scene().count() * 2 < args.objects as usize {
            scene_seed += 1;
            sim = Simulator::random(&config.sim, args.objects as usize, Palette::Vpg, scene_seed)?;
        }
    }
    std::fs::write(&args.out, out).with_context(|| format!("writing {}", args.out.display()))?;
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every message written decodes: it passes the checks replay applies to what actors send.
    #[test]
    fn every_exported_transition_is_one_replay_accepts() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("t.wire");
        let args = ExportArgs {
            count: 6,
            objects: 8,
            seed: 3,
            out: out.clone(),
        };
        assert_eq!(export_wire(&Config::default(), &args).unwrap(), 6);
        let bytes = std::fs::read(&out).unwrap();
        let mut at = 0;
        let mut decoded = 0;
        while at < bytes.len() {
            let n = u32::from_le_bytes(bytes[at..at + 4].try_into().unwrap()) as usize;
            let t = opg_ipc::wire::decode_transition(&bytes[at + 4..at + 4 + n])
                .unwrap_or_else(|e| panic!("message {decoded}: {e}"));
            assert!(t.meta.teacher.is_none() && t.meta.explored);
            at += 4 + n;
            decoded += 1;
        }
        assert_eq!(decoded, 6);
    }
}
