//! The evaluation suites (ARCHITECTURE §7; paper §IV-A): which scenes, which target, which limits.
//! Every trial is a pure function of the suite, the seed and its index, so trial i is the same
//! scene and target for every method and every worker count.
//!
//! - `random-15`, `random-30`: that many VPG-coloured blocks dropped at random, a random
//!   visible target; `random-30-hard`: the most occluded visible one. Trial i uses scene seed
//!   `seed + i`. At most 5 actions.
//! - `occlusion`: 30-block scenes, one group per band (0.2–0.4, 0.4–0.6, 0.6–0.8): scenes are
//!   drawn (seeds derived from seed, band, trial and attempt) until a visible object's occlusion
//!   falls in the band; the target is drawn among those. At most 10 actions.
//! - `challenging`: the eight GTI coordination presets (the target boxed in by blocks), made
//!   harder with [`EXTRA_OBSTACLES`] blocks dropped onto the target: each from
//!   [`DROP_ABOVE_M`] above the target's top at up to [`DROP_SPREAD_M`] from its centre, in a
//!   random orientation, let come to rest. A placement counts when the target stays in the
//!   workspace and partly visible and its occlusion rose by at least [`MIN_OCCLUSION_RISE`];
//!   up to [`PLACEMENT_TRIES`] seeded placements are tried, else the most occluding partly
//!   visible one is kept. One group per preset; at most 10 actions.
//! - `cases:DIR`: every `*.txt` case file of DIR (either shipped format), one group per file;
//!   trial 0 is the file as written, later trials move every object by up to
//!   [`CASE_JITTER_M`] and turn it by up to [`CASE_JITTER_DEG`] about the vertical (the
//!   simulator is deterministic: repeats of one exact scene would repeat one result). The
//!   target is the file's own (GTI) or, for a VPG file, a random visible object. A GTI target
//!   the camera cannot see (the exploration presets bury it under a pile) is a valid trial
//!   with initial occlusion 1; only a target outside the camera's view altogether (no amodal
//!   pixel) is refused. At most 10 actions.
//!
//! Every trial also ends after 5 consecutive failed actions or when the target leaves the
//! workspace.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use opg_common::Config;
use opg_play::evaluate::{TrialLimits, TrialScene};
use opg_sim::masks::{occlusion_stats, OcclusionStats};
use opg_sim::{parse_case, BlockDrop, CaseFile, Palette, Perception, SimError, Simulator};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rapier3d::glamx::Quat;
use serde::Serialize;

/// Extra blocks dropped onto a challenging preset's target.
pub const EXTRA_OBSTACLES: usize = 2;
/// Where the extra blocks start: above and beside the target (the simulator's placement).
pub use opg_sim::world::{DROP_ABOVE_M, DROP_SPREAD_M};
/// Occlusion rise that makes a placement count.
pub const MIN_OCCLUSION_RISE: f32 = 0.1;
/// Seeded placements tried per challenging trial.
pub const PLACEMENT_TRIES: u64 = 20;
/// Largest shift of an object of a `cases:` trial after the first, m.
pub const CASE_JITTER_M: f32 = 0.002;
/// Largest turn about the vertical of an object of a `cases:` trial after the first, degrees.
pub const CASE_JITTER_DEG: f32 = 2.0;
/// Scenes drawn at most to find a target in an occlusion band.
const BAND_DRAWS: u64 = 200;
/// The occlusion bands of the `occlusion` suite.
pub const BANDS: [(f32, f32); 3] = [(0.2, 0.4), (0.4, 0.6), (0.6, 0.8)];
/// Consecutive failed actions that end a trial (ARCHITECTURE §7).
const MAX_CONSECUTIVE_FAILURES: u32 = 5;

/// The GTI coordination presets (`data/gti/preset`, see its LICENSE), embedded so the suite
/// runs from any directory.
const PRESETS: [(&str, &str); 8] = [
    (
        "coordination-00",
        include_str!("../../data/gti/preset/coordination-00.txt"),
    ),
    (
        "coordination-01",
        include_str!("../../data/gti/preset/coordination-01.txt"),
    ),
    (
        "coordination-02",
        include_str!("../../data/gti/preset/coordination-02.txt"),
    ),
    (
        "coordination-03",
        include_str!("../../data/gti/preset/coordination-03.txt"),
    ),
    (
        "coordination-04",
        include_str!("../../data/gti/preset/coordination-04.txt"),
    ),
    (
        "coordination-05",
        include_str!("../../data/gti/preset/coordination-05.txt"),
    ),
    (
        "coordination-06",
        include_str!("../../data/gti/preset/coordination-06.txt"),
    ),
    (
        "coordination-07",
        include_str!("../../data/gti/preset/coordination-07.txt"),
    ),
];

/// A suite as named on the command line.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SuiteKind {
    /// 15 blocks, random target.
    Random15,
    /// 30 blocks, random target.
    Random30,
    /// 30 blocks, the most occluded target.
    Random30Hard,
    /// 30 blocks, targets by occlusion band.
    Occlusion,
    /// The GTI coordination presets with blocks dropped on the target.
    Challenging,
    /// Every case file of a directory.
    Cases(PathBuf),
}

/// Every suite `all` stands for.
pub const ALL: [SuiteKind; 5] = [
    SuiteKind::Random15,
    SuiteKind::Random30,
    SuiteKind::Random30Hard,
    SuiteKind::Occlusion,
    SuiteKind::Challenging,
];

impl SuiteKind {
    /// Parses one name: `random-15`, `random-30`, `random-30-hard`, `occlusion`,
    /// `challenging` or `cases:DIR`.
    pub fn parse(name: &str) -> Result<Self, String> {
        Ok(match name {
            "random-15" => SuiteKind::Random15,
            "random-30" => SuiteKind::Random30,
            "random-30-hard" => SuiteKind::Random30Hard,
            "occlusion" => SuiteKind::Occlusion,
            "challenging" => SuiteKind::Challenging,
            _ => match name.strip_prefix("cases:") {
                Some(dir) if !dir.is_empty() => SuiteKind::Cases(PathBuf::from(dir)),
                _ => {
                    return Err(format!(
                        "unknown suite {name:?}: expected random-15, random-30, random-30-hard, \
                         occlusion, challenging, cases:DIR or all"
                    ))
                }
            },
        })
    }

    /// A comma-separated list of names, `all` standing for every built-in suite.
    pub fn parse_list(list: &str) -> Result<Vec<Self>, String> {
        let mut out = Vec::new();
        for name in list.split(',').map(str::trim).filter(|n| !n.is_empty()) {
            if name == "all" {
                out.extend(ALL.iter().cloned());
            } else {
                out.push(Self::parse(name)?);
            }
        }
        if out.is_empty() {
            return Err("no suite named".into());
        }
        Ok(out)
    }

    /// The name results are filed under.
    pub fn name(&self) -> String {
        match self {
            SuiteKind::Random15 => "random-15".into(),
            SuiteKind::Random30 => "random-30".into(),
            SuiteKind::Random30Hard => "random-30-hard".into(),
            SuiteKind::Occlusion => "occlusion".into(),
            SuiteKind::Challenging => "challenging".into(),
            SuiteKind::Cases(dir) => format!("cases:{}", dir.display()),
        }
    }

    /// The protocol's limits.
    pub fn limits(&self) -> TrialLimits {
        let max_actions = match self {
            SuiteKind::Random15 | SuiteKind::Random30 | SuiteKind::Random30Hard => 5,
            _ => 10,
        };
        TrialLimits {
            max_actions,
            max_consecutive_failures: MAX_CONSECUTIVE_FAILURES,
        }
    }
}

/// How a trial's target is chosen in a random scene.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum TargetRule {
    /// A random visible object.
    Random,
    /// The most occluded visible object.
    MostOccluded,
    /// A random visible object with occlusion in [lo, hi).
    Band(f32, f32),
}

/// Where a trial's scene comes from.
#[derive(Debug, Clone)]
enum Source {
    Random { objects: usize, target: TargetRule },
    Challenging(Arc<CaseFile>),
    Case(Arc<CaseFile>),
}

/// One trial of a suite.
#[derive(Debug, Clone)]
pub struct TrialSpec {
    /// Group within the suite: the band, the preset or case file; `all` for random suites.
    pub group: String,
    /// Index within the group.
    pub index: u32,
    /// The trial's seed (random suites: the scene seed).
    pub seed: u64,
    /// The protocol's limits.
    pub limits: TrialLimits,
    source: Source,
}

/// A built trial scene with what it was built from.
#[derive(Debug)]
pub struct BuiltTrial {
    /// The scene and target.
    pub scene: TrialScene,
    /// The seed of the scene actually used (band draws and placements try several).
    pub scene_seed: u64,
}

/// SplitMix64 over a combination: independent seed streams per (seed, a, b).
fn mix(seed: u64, a: u64, b: u64) -> u64 {
    use opg_common::seeds::{finalize, GOLDEN_GAMMA};
    finalize(seed ^ a.wrapping_mul(GOLDEN_GAMMA) ^ b.wrapping_mul(0xd1b5_4a32_d192_ed03))
}

/// The case files of `dir` (`*.txt`, sorted by name), parsed; the first malformed one is the
/// error, naming its file and line.
pub fn load_case_dir(dir: &Path, config: &Config) -> Result<Vec<(String, CaseFile)>, SimError> {
    let io = |source| SimError::Io {
        path: dir.display().to_string(),
        source,
    };
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(io)?
        .collect::<Result<Vec<_>, _>>()
        .map_err(io)?
        .into_iter()
        .map(|e| e.path())
        .filter(|p| p.is_file() && p.extension().is_some_and(|x| x == "txt"))
        .collect();
    files.sort();
    if files.is_empty() {
        return Err(SimError::Case {
            path: dir.display().to_string(),
            line: 0,
            field: "directory".into(),
            message: "holds no *.txt case file".into(),
        });
    }
    files
        .iter()
        .map(|p| {
            let case = opg_sim::load_case(p, &config.sim.workspace)?;
            let name = p.file_stem().map_or_else(
                || p.display().to_string(),
                |s| s.to_string_lossy().into_owned(),
            );
            Ok((name, case))
        })
        .collect()
}

/// Every trial of `kind`: `trials` per group, seeds from `seed`.
pub fn trials(
    kind: &SuiteKind,
    trials: u32,
    seed: u64,
    config: &Config,
) -> Result<Vec<TrialSpec>, SimError> {
    let limits = kind.limits();
    let spec = |group: String, index: u32, seed: u64, source: Source| TrialSpec {
        group,
        index,
        seed,
        limits,
        source,
    };
    let random = |objects, target| -> Vec<TrialSpec> {
        (0..trials)
            .map(|i| {
                spec(
                    "all".into(),
                    i,
                    seed.wrapping_add(i as u64),
                    Source::Random { objects, target },
                )
            })
            .collect()
    };
    // `trials` per case; case k's seeds come from stream `first_stream + k`.
    let per_case =
        |cases: Vec<(String, CaseFile)>, first_stream: u64, source: fn(Arc<CaseFile>) -> Source| {
            let mut out = Vec::new();
            for (k, (name, case)) in cases.into_iter().enumerate() {
                let case = Arc::new(case);
                for i in 0..trials {
                    let stream = first_stream + k as u64;
                    out.push(spec(
                        name.clone(),
                        i,
                        mix(seed, stream, i as u64),
                        source(case.clone()),
                    ));
                }
            }
            out
        };
    Ok(match kind {
        SuiteKind::Random15 => random(15, TargetRule::Random),
        SuiteKind::Random30 => random(30, TargetRule::Random),
        SuiteKind::Random30Hard => random(30, TargetRule::MostOccluded),
        SuiteKind::Occlusion => BANDS
            .iter()
            .enumerate()
            .flat_map(|(b, &(lo, hi))| {
                (0..trials).map(move |i| {
                    spec(
                        format!("{lo:.1}-{hi:.1}"),
                        i,
                        mix(seed, b as u64 + 1, i as u64),
                        Source::Random {
                            objects: 30,
                            target: TargetRule::Band(lo, hi),
                        },
                    )
                })
            })
            .collect(),
        SuiteKind::Challenging => {
            let presets = PRESETS
                .iter()
                .map(|(name, text)| {
                    Ok((
                        name.to_string(),
                        parse_case(name, text, &config.sim.workspace)?,
                    ))
                })
                .collect::<Result<Vec<_>, SimError>>()?;
            per_case(presets, 100, Source::Challenging)
        }
        SuiteKind::Cases(dir) => per_case(load_case_dir(dir, config)?, 1000, Source::Case),
    })
}

/// Visible objects of the current scene with their occlusion.
fn visible_stats(sim: &Simulator, perception: &Perception) -> Vec<OcclusionStats> {
    let obs = perception.observe(sim);
    occlusion_stats(sim, &perception.camera, &obs.frame)
        .into_iter()
        .filter(|s| s.visible_pixels > 0)
        .collect()
}

fn scene(sim: Simulator, pick: &OcclusionStats) -> TrialScene {
    TrialScene {
        sim,
        target: pick.index,
        initial_occlusion: pick.occlusion_ratio,
    }
}

impl TrialSpec {
    /// Builds the trial's scene and target (deterministic for the spec).
    pub fn build(&self, config: &Config, perception: &Perception) -> Result<BuiltTrial, SimError> {
        match &self.source {
            Source::Random { objects, target } => {
                self.build_random(config, perception, *objects, *target)
            }
            Source::Challenging(case) => self.build_challenging(config, perception, case),
            Source::Case(case) => self.build_case(config, perception, case),
        }
    }

    fn build_random(
        &self,
        config: &Config,
        perception: &Perception,
        objects: usize,
        target: TargetRule,
    ) -> Result<BuiltTrial, SimError> {
        let draws = match target {
            TargetRule::Band(..) => BAND_DRAWS,
            _ => 1,
        };
        for draw in 0..draws {
            let scene_seed = match target {
                TargetRule::Band(..) => mix(self.seed, draw, 0),
                _ => self.seed,
            };
            let sim = Simulator::random(&config.sim, objects, Palette::Vpg, scene_seed)?;
            let stats = visible_stats(&sim, perception);
            let mut rng = ChaCha8Rng::seed_from_u64(scene_seed ^ 0x5eed);
            let candidates: Vec<&OcclusionStats> = match target {
                TargetRule::Band(lo, hi) => stats
                    .iter()
                    .filter(|s| s.occlusion_ratio >= lo && s.occlusion_ratio < hi)
                    .collect(),
                _ => stats.iter().collect(),
            };
            let pick = match target {
                _ if candidates.is_empty() => continue,
                TargetRule::MostOccluded => *candidates
                    .iter()
                    .max_by(|a, b| a.occlusion_ratio.total_cmp(&b.occlusion_ratio))
                    .expect("non-empty"),
                _ => candidates[rng.random_range(0..candidates.len())],
            };
            let pick = *pick;
            return Ok(BuiltTrial {
                scene: scene(sim, &pick),
                scene_seed,
            });
        }
        Err(SimError::Scene(format!(
            "trial {} ({}): no visible target {} in {draws} scenes",
            self.index,
            self.group,
            match target {
                TargetRule::Band(lo, hi) => format!("with occlusion in [{lo}, {hi})"),
                _ => String::new(),
            }
        )))
    }

    fn build_challenging(
        &self,
        config: &Config,
        perception: &Perception,
        case: &CaseFile,
    ) -> Result<BuiltTrial, SimError> {
        let target = case
            .target
            .ok_or_else(|| SimError::Scene(format!("preset {} names no target", self.group)))?;
        // The settled preset, rebuilt for each placement (deterministic, like every scene).
        let base = || -> Result<Simulator, SimError> {
            let mut sim = Simulator::from_case(&config.sim, case)?;
            sim.settle();
            Ok(sim)
        };
        let before = visible_stats(&base()?, perception)
            .into_iter()
            .find(|s| s.index == target)
            .map_or(1.0, |s| s.occlusion_ratio);
        let block_color = opg_sim::scene::palette::gti_label_color("block").unwrap_or([128; 3]);
        let mut best: Option<(f32, u64)> = None;
        for attempt in 0..PLACEMENT_TRIES {
            let placement_seed = mix(self.seed, attempt, 1);
            let sim = Self::drop_on_target(base()?, target, placement_seed, block_color)?;
            let Some(stats) = visible_stats(&sim, perception)
                .into_iter()
                .find(|s| s.index == target && sim.in_scene().any(|i| i == target))
            else {
                continue;
            };
            if stats.occlusion_ratio >= before + MIN_OCCLUSION_RISE {
                return Ok(BuiltTrial {
                    scene: scene(sim, &stats),
                    scene_seed: placement_seed,
                });
            }
            if best.is_none_or(|(o, _)| stats.occlusion_ratio > o) {
                best = Some((stats.occlusion_ratio, placement_seed));
            }
        }
        let (_, placement_seed) = best.ok_or_else(|| {
            SimError::Scene(format!(
                "preset {}: every placement hid the target or pushed it out",
                self.group
            ))
        })?;
        let sim = Self::drop_on_target(base()?, target, placement_seed, block_color)?;
        let stats = visible_stats(&sim, perception)
            .into_iter()
            .find(|s| s.index == target)
            .expect("the same placement again");
        Ok(BuiltTrial {
            scene: scene(sim, &stats),
            scene_seed: placement_seed,
        })
    }

    /// `sim` with [`EXTRA_OBSTACLES`] blocks dropped onto `target`.
    fn drop_on_target(
        mut sim: Simulator,
        target: usize,
        placement_seed: u64,
        color: [u8; 3],
    ) -> Result<Simulator, SimError> {
        let drop = BlockDrop::onto_target(EXTRA_OBSTACLES);
        sim.drop_blocks_onto(target, drop, placement_seed, color, Some("block"))?;
        Ok(sim)
    }

    fn build_case(
        &self,
        config: &Config,
        perception: &Perception,
        case: &CaseFile,
    ) -> Result<BuiltTrial, SimError> {
        let mut case = case.clone();
        if self.index > 0 {
            let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
            let turn = CASE_JITTER_DEG.to_radians();
            for o in &mut case.objects {
                o.pose.position.x += rng.random_range(-CASE_JITTER_M..=CASE_JITTER_M);
                o.pose.position.y += rng.random_range(-CASE_JITTER_M..=CASE_JITTER_M);
                let yaw = rng.random_range(-turn..=turn);
                o.pose.rotation = Quat::from_rotation_z(yaw) * o.pose.rotation;
            }
        }
        let mut sim = Simulator::from_case(&config.sim, &case)?;
        sim.settle();
        sim.remove_outside_workspace();
        let pick = match case.target {
            // Hidden or not: occlusion_stats gives a hidden target (amodal pixels, no visible
            // ones) occlusion 1.
            Some(t) => {
                let obs = perception.observe(&sim);
                occlusion_stats(&sim, &perception.camera, &obs.frame)
                    .into_iter()
                    .find(|s| s.index == t && s.amodal_pixels > 0)
                    .ok_or_else(|| {
                        SimError::Scene(format!(
                            "case {}: its target is out of the camera's view (or left the \
                             workspace while settling)",
                            self.group
                        ))
                    })?
            }
            None => {
                let stats = visible_stats(&sim, perception);
                if stats.is_empty() {
                    return Err(SimError::Scene(format!(
                        "case {}: no object is visible",
                        self.group
                    )));
                }
                let mut rng = ChaCha8Rng::seed_from_u64(self.seed ^ 0x7a67);
                stats[rng.random_range(0..stats.len())]
            }
        };
        Ok(BuiltTrial {
            scene: scene(sim, &pick),
            scene_seed: self.seed,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn suite_names_parse_and_round_trip() {
        for kind in ALL {
            assert_eq!(SuiteKind::parse(&kind.name()).unwrap(), kind);
        }
        assert_eq!(
            SuiteKind::parse("cases:data/vpg/test-cases").unwrap(),
            SuiteKind::Cases(PathBuf::from("data/vpg/test-cases"))
        );
        assert_eq!(SuiteKind::parse_list("all").unwrap().len(), 5);
        assert_eq!(
            SuiteKind::parse_list("random-15, occlusion").unwrap(),
            vec![SuiteKind::Random15, SuiteKind::Occlusion]
        );
        for bad in ["random-16", "cases:", "", " , "] {
            assert!(SuiteKind::parse_list(bad).is_err(), "{bad:?}");
        }
        assert_eq!(SuiteKind::Random30Hard.limits().max_actions, 5);
        assert_eq!(SuiteKind::Occlusion.limits().max_actions, 10);
    }

    #[test]
    fn band_trials_land_in_their_band_and_repeat_exactly() {
        let config = Config::default();
        let perception = Perception::new(&config.sim);
        let specs = trials(&SuiteKind::Occlusion, 1, 3, &config).unwrap();
        assert_eq!(specs.len(), 3);
        for (spec, (lo, hi)) in specs.iter().zip(BANDS) {
            let built = spec.build(&config, &perception).unwrap();
            let o = built.scene.initial_occlusion;
            assert!(o >= lo && o < hi, "{}: {o}", spec.group);
            let again = spec.build(&config, &perception).unwrap();
            assert_eq!(again.scene.target, built.scene.target);
            assert_eq!(again.scene.sim.pose_bits(), built.scene.sim.pose_bits());
        }
    }

    #[test]
    fn a_case_directory_with_one_malformed_file_is_refused_naming_file_and_line() {
        let config = Config::default();
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(
            dir.path().join("a-good.txt"),
            "red 4.obj -0.5 0.0 0.0255 0 0 0\n",
        )
        .unwrap();
        let kind = SuiteKind::Cases(dir.path().to_path_buf());
        assert_eq!(trials(&kind, 2, 0, &config).unwrap().len(), 2);
        std::fs::write(
            dir.path().join("b-bad.txt"),
            "red 4.obj -0.5 0.0 0.0255 0 0 0\nblock 4.obj -0.6 zero 0.0255 0 0 0\n",
        )
        .unwrap();
        // Refused when the specs are made, before any trial is built or played.
        let err = trials(&kind, 2, 0, &config).unwrap_err().to_string();
        assert!(err.contains("b-bad.txt:2"), "{err}");
        let empty = tempfile::tempdir().unwrap();
        let err = trials(&SuiteKind::Cases(empty.path().into()), 1, 0, &config).unwrap_err();
        assert!(err.to_string().contains("no *.txt"), "{err}");
    }

    #[test]
    fn every_gti_preset_is_a_valid_case_trial_hidden_targets_at_occlusion_one() {
        // Regression: exploration-00's target is hidden under a pile, and the suite used to
        // refuse the whole directory for it.
        let config = Config::default();
        let perception = Perception::new(&config.sim);
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/gti/preset");
        let specs = trials(&SuiteKind::Cases(dir), 1, 0, &config).unwrap();
        assert_eq!(specs.len(), 12);
        let mut hidden = 0;
        for spec in &specs {
            let built = spec.build(&config, &perception).unwrap();
            let obs = perception.observe(&built.scene.sim);
            let truth = perception
                .masks(&built.scene.sim, &obs, built.scene.target)
                .unwrap();
            assert_eq!(
                built.scene.initial_occlusion, truth.occlusion_ratio,
                "{}",
                spec.group
            );
            if truth.visible_camera.count() == 0 {
                assert_eq!(built.scene.initial_occlusion, 1.0, "{}", spec.group);
                hidden += 1;
            }
        }
        assert!(hidden >= 1, "exploration-00 hides its target");
    }

    #[test]
    fn challenging_presets_get_blocks_resting_on_their_target() {
        let config = Config::default();
        let perception = Perception::new(&config.sim);
        let specs = trials(&SuiteKind::Challenging, 1, 0, &config).unwrap();
        assert_eq!(specs.len(), PRESETS.len());
        let mut raised = 0;
        for spec in &specs {
            let built = spec.build(&config, &perception).unwrap();
            let case = parse_case(
                &spec.group,
                PRESETS.iter().find(|p| p.0 == spec.group).unwrap().1,
                &config.sim.workspace,
            )
            .unwrap();
            let mut plain = Simulator::from_case(&config.sim, &case).unwrap();
            plain.settle();
            let before = visible_stats(&plain, &perception)
                .into_iter()
                .find(|s| s.index == built.scene.target)
                .map_or(1.0, |s| s.occlusion_ratio);
            assert!(built.scene.sim.objects().len() == case.objects.len() + EXTRA_OBSTACLES);
            assert!(
                built.scene.initial_occlusion < 1.0,
                "{}: the target stays visible",
                spec.group
            );
            raised += (built.scene.initial_occlusion >= before + MIN_OCCLUSION_RISE) as usize;
        }
        assert!(
            raised >= PRESETS.len() - 1,
            "{raised} of {} presets made harder",
            PRESETS.len()
        );
    }
}
