//! Labelled candidates from the simulator (`opg-ge-grasp generate`).
//!
//! Scene i (its seed, object count and target derive from the master seed and i) is played
//! for up to `data_actions_per_scene` actions. In each state GE-Grasp's generator proposes
//! its candidates (`opg_play::ge_grasp`, on the target's exact visible mask, as GE-Grasp
//! perceives it); `data_grasps_per_state` grasps (`data_on_target_share` of them on the
//! target's mask) and `data_pushes_per_state` pushes drawn from them (and the border sweep,
//! when the target lies near a border) are each played on a
//! clone of the scene and labelled from what the clone shows. The scene then goes on from the
//! clone of one of them: a random one with probability `data_random_action`, else the one
//! GE-Grasp's decision rule picks with the labels as scores, so the states visited are those
//! a good evaluator would reach. A scene ends when the target is retrieved or lost.
//!
//! Scenes run on worker threads and are written in scene order, so the same seed and the same
//! number of scenes give the same file whatever the worker count.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use opg_common::config::Config;
use opg_common::seeds::mix;
use opg_play::ge_grasp::{self, border_sweep, GeScene, LabelView, Played};
use opg_sim::masks::occlusion_stats;
use opg_sim::{Action, Palette, Perception, Primitive, SimError, Simulator};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::dataset::{CandidateRecord, DatasetWriter, Header, StateRecord, FORMAT};
use crate::error::GeError;

/// When to stop and how to split the work.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GenerateOptions {
    /// Stop after this many labelled states (whole scenes: the last may add a few).
    pub states: usize,
    /// ... or after this long, whichever comes first.
    pub max_duration: Option<Duration>,
    /// Master seed.
    pub seed: u64,
    /// Worker threads.
    pub workers: usize,
}

/// What a generation produced.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct GenerateSummary {
    /// Scenes played.
    pub scenes: u64,
    /// States labelled.
    pub states: usize,
    /// Grasp candidates labelled.
    pub grasps: usize,
    /// Push candidates labelled.
    pub pushes: usize,
    /// Scenes cut short by a simulator error (their earlier states are kept).
    pub scene_errors: u64,
    /// Wall-clock seconds.
    pub seconds: f64,
}

/// One played scene: its states, or the error that cut it short after them.
struct SceneResult {
    index: u64,
    states: Vec<StateRecord>,
    error: Option<SimError>,
}

/// Generates into `dir` (a new dataset), calling `progress(states so far)` after each scene.
pub fn generate(
    config: &Config,
    options: &GenerateOptions,
    dir: &Path,
    mut progress: impl FnMut(usize),
) -> Result<GenerateSummary, GeError> {
    if options.workers == 0 || options.states == 0 {
        return Err(GeError::Settings(
            "--workers and --states must be at least 1".into(),
        ));
    }
    let g = &config.method.ge_grasp;
    let header = Header {
        format: FORMAT,
        side: config.sim.heightmap_side() as u32,
        resolution: config.sim.heightmap.resolution,
        rotations: config.sim.rotations as u32,
        seed: options.seed,
        objects: g.data_objects,
    };
    let mut writer = DatasetWriter::create(dir, header)?;
    let started = Instant::now();
    let next_scene = AtomicU64::new(0);
    let stop = AtomicBool::new(false);
    let mut summary = GenerateSummary {
        scenes: 0,
        states: 0,
        grasps: 0,
        pushes: 0,
        scene_errors: 0,
        seconds: 0.0,
    };
    std::thread::scope(|scope| -> Result<(), GeError> {
        let (tx, rx) = mpsc::channel::<SceneResult>();
        for _ in 0..options.workers {
            let tx = tx.clone();
            let (next_scene, stop) = (&next_scene, &stop);
            scope.spawn(move || {
                let perception = Perception::new(&config.sim);
                while !stop.load(Ordering::Relaxed) {
                    let index = next_scene.fetch_add(1, Ordering::Relaxed);
                    let result = play_scene(config, &perception, options.seed, index);
                    if tx.send(result).is_err() {
                        break;
                    }
                }
            });
        }
        drop(tx);
        // Written in scene order: results that arrive early wait here.
        let mut pending = BTreeMap::new();
        let mut next_to_write = 0u64;
        let mut failure = None;
        for result in rx {
            pending.insert(result.index, result);
            while let Some(r) = pending.remove(&next_to_write) {
                next_to_write += 1;
                if stop.load(Ordering::Relaxed) {
                    continue;
                }
                if let Some(e) = &r.error {
                    tracing::warn!(
                        scene = r.index,
                        "scene cut short after {} states: {e}",
                        r.states.len()
                    );
                    summary.scene_errors += 1;
                }
                for s in &r.states {
                    if let Err(e) = writer.append(s) {
                        failure = Some(e);
                        stop.store(true, Ordering::Relaxed);
                        break;
                    }
                    summary.grasps += s.of(Primitive::Grasp).count();
                    summary.pushes += s.of(Primitive::Push).count();
                }
                summary.scenes += 1;
                summary.states = writer.states();
                progress(summary.states);
                let out_of_time = options.max_duration.is_some_and(|d| started.elapsed() >= d);
                if summary.states >= options.states || out_of_time {
                    stop.store(true, Ordering::Relaxed);
                }
            }
        }
        failure.map_or(Ok(()), Err)
    })?;
    summary.seconds = started.elapsed().as_secs_f64();
    Ok(summary)
}

/// Plays scene `index` of the generation seeded `seed` (module docs).
fn play_scene(config: &Config, perception: &Perception, seed: u64, index: u64) -> SceneResult {
    let mut states = Vec::new();
    let error = play_scene_into(config, perception, seed, index, &mut states).err();
    SceneResult {
        index,
        states,
        error,
    }
}

fn play_scene_into(
    config: &Config,
    perception: &Perception,
    seed: u64,
    index: u64,
    states: &mut Vec<StateRecord>,
) -> Result<(), SimError> {
    let g = &config.method.ge_grasp;
    let scene_seed = mix(seed, index);
    let mut rng = ChaCha8Rng::seed_from_u64(scene_seed ^ 0x9e);
    let objects = rng.random_range(g.data_objects[0]..=g.data_objects[1]) as usize;
    let mut sim = Simulator::random(&config.sim, objects, Palette::Vpg, scene_seed)?;
    let obs = perception.observe(&sim);
    let visible: Vec<usize> = occlusion_stats(&sim, &perception.camera, &obs.frame)
        .into_iter()
        .filter(|s| s.visible_pixels > 0)
        .map(|s| s.index)
        .collect();
    let Some(&target) = visible.get(rng.random_range(0..visible.len().max(1))) else {
        return Ok(());
    };
    let mut grasps_in_a_row = 0;
    for step in 0..g.data_actions_per_scene {
        let (record, outcomes, chosen) =
            label_state(config, perception, &sim, target, grasps_in_a_row, &mut rng)?;
        if outcomes.is_empty() {
            break;
        }
        let mut step_record = record;
        step_record.scene = index;
        step_record.step = step;
        let action = step_record.candidates[chosen].action;
        states.push(step_record);
        let outcome = outcomes
            .into_iter()
            .nth(chosen)
            .expect("one outcome per candidate");
        grasps_in_a_row = match action.primitive {
            Primitive::Grasp => grasps_in_a_row + 1,
            Primitive::Push => 0,
        };
        if outcome.ended {
            break;
        }
        sim = outcome.sim;
    }
    Ok(())
}

/// A candidate played on a clone.
struct CloneOutcome {
    sim: Simulator,
    /// The target was retrieved or left the scene.
    ended: bool,
}

/// The state's record with its labelled candidates, the clones they left, and the index of the
/// candidate the scene goes on with (module docs).
fn label_state(
    config: &Config,
    perception: &Perception,
    sim: &Simulator,
    target: usize,
    grasps_in_a_row: u32,
    rng: &mut ChaCha8Rng,
) -> Result<(StateRecord, Vec<CloneOutcome>, usize), SimError> {
    let g = &config.method.ge_grasp;
    let obs = perception.observe(sim);
    let truth = perception.masks(sim, &obs, target)?;
    let visible = truth.visible_heightmap.bits.clone();
    let scene = GeScene::new(&obs.heightmap, config.sim.rotations, &visible);
    let mut cands = ge_grasp::candidates(config, &scene, rng);
    cands.grasps = stratified_grasps(&cands.grasps, &visible, config, rng);
    cands.pushes.shuffle(rng);
    cands.pushes.truncate(g.data_pushes_per_state as usize);
    if scene.near_border(g) {
        cands.pushes.push(border_sweep(config, &scene));
    }
    let before = LabelView {
        visible: &visible,
        heights: &obs.heightmap.height,
    };
    let mut candidates = Vec::new();
    let mut outcomes = Vec::new();
    let actions: Vec<Action> = cands.grasps.iter().chain(&cands.pushes).copied().collect();
    for action in actions {
        let mut clone = sim.clone();
        let outcome = clone.execute(action, &obs.heightmap)?;
        let played = Played {
            target_grasped: outcome.grasped == Some(target),
            lifted: outcome.grasped.is_some(),
        };
        let in_scene = clone.in_scene().any(|i| i == target);
        let after = if in_scene {
            let next = perception.observe(&clone);
            let masks = perception.masks(&clone, &next, target)?;
            Some((
                masks.visible_heightmap.bits.clone(),
                next.heightmap.height.clone(),
            ))
        } else {
            None
        };
        let label = ge_grasp::label(
            config,
            action,
            played,
            before,
            after.as_ref().map(|(v, h)| LabelView {
                visible: v,
                heights: h,
            }),
        );
        candidates.push(CandidateRecord { action, label });
        outcomes.push(CloneOutcome {
            sim: clone,
            ended: !in_scene,
        });
    }
    let chosen = if outcomes.is_empty() {
        0
    } else if rng.random::<f32>() < g.data_random_action {
        rng.random_range(0..outcomes.len())
    } else {
        // GE-Grasp's rule with the labels as scores (`cands` holds the labelled candidates).
        let labels = |p: Primitive| -> Vec<f32> {
            candidates
                .iter()
                .filter(|c| c.action.primitive == p)
                .map(|c| c.label)
                .collect()
        };
        let (grasp_labels, push_labels) = (labels(Primitive::Grasp), labels(Primitive::Push));
        let pick = ge_grasp::decide(
            config,
            &scene,
            &cands,
            &grasp_labels,
            &push_labels,
            grasps_in_a_row,
        );
        candidates
            .iter()
            .position(|c| c.action == pick)
            .unwrap_or(0)
    };
    let record = StateRecord {
        scene: 0,
        step: 0,
        heights: StateRecord::encode_heights(&obs.heightmap.height),
        visible: StateRecord::pack(&visible),
        candidates,
    };
    Ok((record, outcomes, chosen))
}

/// `data_grasps_per_state` of `grasps`, `data_on_target_share` of them (rounded up) on the
/// target's visible mask where there are enough, the rest off it, topped up from either.
fn stratified_grasps(
    grasps: &[Action],
    visible: &[bool],
    config: &Config,
    rng: &mut ChaCha8Rng,
) -> Vec<Action> {
    let g = &config.method.ge_grasp;
    let side = config.sim.heightmap_side();
    let wanted = g.data_grasps_per_state as usize;
    let (mut on, mut off): (Vec<Action>, Vec<Action>) = grasps
        .iter()
        .copied()
        .partition(|a| visible[a.flat_cell(side)]);
    on.shuffle(rng);
    off.shuffle(rng);
    let from_on = ((wanted as f32 * g.data_on_target_share).ceil() as usize).min(on.len());
    let from_off = (wanted - from_on).min(off.len());
    let mut picked: Vec<Action> = on.drain(..from_on).chain(off.drain(..from_off)).collect();
    let short = wanted - picked.len();
    picked.extend(on.into_iter().chain(off).take(short));
    picked
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::{Dataset, DATA_FILE};

    fn small() -> Config {
        let mut c = Config::default();
        c.method.ge_grasp.data_objects = [4, 6];
        c.method.ge_grasp.data_actions_per_scene = 2;
        c
    }

    #[test]
    fn the_same_seed_gives_the_same_file_whatever_the_worker_count() {
        let config = small();
        let dirs = [tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap()];
        for (dir, workers) in dirs.iter().zip([1, 2]) {
            let options = GenerateOptions {
                states: 3,
                max_duration: None,
                seed: 5,
                workers,
            };
            let s = generate(&config, &options, dir.path(), |_| {}).unwrap();
            assert!(s.states >= 3 && s.grasps + s.pushes > 0, "{s:?}");
        }
        let [a, b] = [0, 1].map(|i| std::fs::read(dirs[i].path().join(DATA_FILE)).unwrap());
        assert_eq!(a, b, "the worker count changed the dataset");

        let data = Dataset::read(dirs[0].path()).unwrap_or_else(|e| panic!("{e}"));
        let g = &config.method.ge_grasp;
        for s in &data.states {
            assert!(s.of(Primitive::Grasp).count() <= g.data_grasps_per_state as usize);
            // Every label is one of the three.
            for c in &s.candidates {
                assert!(
                    [0.0, g.label_effective, g.label_target_grasped].contains(&c.label),
                    "{c:?}"
                );
            }
        }
    }

    #[test]
    fn grasps_are_drawn_half_on_the_target() {
        let config = Config::default();
        let side = config.sim.heightmap_side();
        let mut visible = vec![false; side * side];
        let on: Vec<Action> = (0..10)
            .map(|c| Action::at(Primitive::Grasp, 5, c, 0))
            .collect();
        let off: Vec<Action> = (0..10)
            .map(|c| Action::at(Primitive::Grasp, 50, c, 0))
            .collect();
        for a in &on {
            visible[a.flat_cell(side)] = true;
        }
        let all: Vec<Action> = off.iter().chain(&on).copied().collect();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let picked = stratified_grasps(&all, &visible, &config, &mut rng);
        assert_eq!(picked.len(), 4);
        assert_eq!(picked.iter().filter(|a| on.contains(a)).count(), 2);
        // Too few on the target: the rest comes from the others.
        let picked = stratified_grasps(&off, &visible, &config, &mut rng);
        assert_eq!(picked.len(), 4);
    }
}
