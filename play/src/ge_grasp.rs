//! GE-Grasp (Liu et al. 2022, "GE-Grasp: efficient target-oriented grasping in dense
//! clutter") as a player: a generator of action candidates around the target, an evaluator
//! network per primitive that scores each candidate ([`CandidateEvaluators`]), and a fixed
//! decision rule. Constants in `[method.ge_grasp]`; taken from its public test code (its
//! training code is not public: `opg-ge-grasp` trains the evaluators here, on candidates
//! labelled by playing them on cloned simulators, [`label`]).
//!
//! 1. **Target**: the perceived mask's centroid cell and the height there. A target it does
//!    not perceive (empty mask) becomes the whole map, as GE-Grasp's target seeking does.
//! 2. **Grasp candidates**: every cell of the `window_m` square around the centre, along each
//!    of the distinct closing axes (R/2 of the R rotations: θ and θ + 180° close alike; GE-Grasp
//!    has 16 axes over 180°, our action space 8), valid when the lowest height across the grasp
//!    point (a strip a finger wide) exceeds the highest under either finger's footprint (from
//!    the open pad `finger_region_m` outwards, a finger wide) by more than `finger_clearance_m`.
//!    `grasp_samples` of them are drawn at random and scored.
//! 3. **Push candidates**: cells of the window where the target's centre height exceeds four
//!    probes (`push_start_probe_m` off on each axis) by `push_start_clearance_m` — free ground
//!    beside higher objects; up to `pushes_per_quadrant` drawn per quadrant around the centre,
//!    each heading for the centre turned by −, 0 or + `push_turn_deg` at random (the nearest of
//!    our rotations). With none valid, one push from `fallback_push_m` beside the target on the
//!    side of the nearer border (of columns, as GE-Grasp's x), towards it.
//! 4. **Decision**: grasp the best-scoring grasp candidate when its score is at least
//!    `grasp_threshold`, else the best push; after `push_after_grasps` grasps in a row, a push.
//!    A push whose target centre lies within `border_sweep_m` of a border becomes a sweep
//!    towards the middle: GE-Grasp's retrieval starts beyond the workspace edge; here pushes
//!    start on the map, so it starts just outside the target's mask on the border side.
//!    Without any grasp candidate it pushes (GE-Grasp's code skips the step).
//!
//! Its action masks (the evaluators' third plane): a grasp's gripper footprint
//! (`grasp_mask_m`, 1), a push's finger path over `sim.push.length` (0.5 on its first half,
//! 1 on the second, as GE-Grasp marks them).

use std::f32::consts::TAU;

use opg_common::config::{Config, GeGraspConfig};
use opg_common::gti::margin_occupancy;
use opg_policy::candidate_evaluator::{CandidateEvaluators, CandidatePlanes};
use opg_sim::heightmap::Heightmap;
use opg_sim::{rotation_angle, Action, Primitive, SimError};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::evaluate::{TrialPolicy, TrialState};
use crate::grid::{centroid, Grid};
use crate::target_mask::MaskSource;

/// What the generator reads of one state: the heights, the target's mask as GE-Grasp takes it
/// (the perceived one; the whole map when empty) and its centre.
#[derive(Debug, Clone)]
pub struct GeScene<'h> {
    heightmap: &'h Heightmap,
    rotations: usize,
    /// The target's mask the evaluators read.
    pub target: Vec<bool>,
    /// The mask's centroid cell (row, col).
    pub centre: (usize, usize),
    /// The height at the centre, m.
    pub centre_height: f32,
}

impl<'h> GeScene<'h> {
    /// The scene of `heightmap` with the perceived target mask `perceived`.
    pub fn new(heightmap: &'h Heightmap, rotations: usize, perceived: &[bool]) -> Self {
        let side = heightmap.size;
        assert_eq!(perceived.len(), side * side, "mask is not side × side");
        let target = target_plane(perceived);
        let cells: Vec<usize> = (0..target.len()).filter(|&k| target[k]).collect();
        let (r, c) = centroid(&cells, side);
        // GE-Grasp truncates the mean to an integer cell.
        let centre = (r as usize, c as usize);
        let centre_height = heightmap.height[centre.0 * side + centre.1];
        GeScene {
            heightmap,
            rotations,
            target,
            centre,
            centre_height,
        }
    }

    fn grid(&self) -> Grid<'h> {
        Grid::of(self.heightmap, self.rotations)
    }

    fn side(&self) -> usize {
        self.heightmap.size
    }

    fn cells(&self, metres: f32) -> f32 {
        metres / self.heightmap.resolution
    }

    /// The window's cells, row-major.
    fn window(&self, cfg: &GeGraspConfig) -> Vec<(usize, usize)> {
        let half = (self.cells(cfg.window_m) / 2.0) as i64;
        let side = self.side() as i64;
        let (r0, c0) = (self.centre.0 as i64, self.centre.1 as i64);
        let span = |x: i64| (x - half).max(0)..(x + half).min(side - 1);
        span(r0)
            .flat_map(|r| span(c0).map(move |c| (r as usize, c as usize)))
            .collect()
    }

    /// The height at (row + dr, col + dc), clamped to the map as GE-Grasp clamps its indices.
    fn height_at(&self, (r, c): (usize, usize), (dr, dc): (i32, i32)) -> f32 {
        let hi = self.side() as i64 - 1;
        let rr = (r as i64 + i64::from(dr)).clamp(0, hi) as usize;
        let cc = (c as i64 + i64::from(dc)).clamp(0, hi) as usize;
        self.heightmap.height[rr * self.side() + cc]
    }

    /// Whether the target's centre lies within `border_sweep_m` of a border.
    pub fn near_border(&self, cfg: &GeGraspConfig) -> bool {
        let margin = self.cells(cfg.border_sweep_m);
        let hi = self.side() as f32 - 1.0;
        let (r, c) = (self.centre.0 as f32, self.centre.1 as f32);
        r < margin || c < margin || hi - r < margin || hi - c < margin
    }
}

/// The target's mask as GE-Grasp reads it: the perceived one, or the whole map when it
/// perceives none of its target (its target seeking).
pub fn target_plane(perceived: &[bool]) -> Vec<bool> {
    if perceived.iter().any(|&m| m) {
        perceived.to_vec()
    } else {
        vec![true; perceived.len()]
    }
}

/// Integer cell offsets of the rectangle centred `at` cells along direction `dir` (rows, cols)
/// from the origin, `along` cells long along it and `across` wide.
fn rectangle_offsets(at: f32, dir: (f32, f32), along: f32, across: f32) -> Vec<(i32, i32)> {
    let centre = (at * dir.0, at * dir.1);
    let reach = (at.abs() + along.hypot(across) / 2.0).ceil() as i32 + 1;
    let mut cells = Vec::new();
    for dr in -reach..=reach {
        for dc in -reach..=reach {
            let (pr, pc) = (dr as f32 - centre.0, dc as f32 - centre.1);
            let a = pr * dir.0 + pc * dir.1;
            let b = -pr * dir.1 + pc * dir.0;
            if a.abs() <= along / 2.0 && b.abs() <= across / 2.0 {
                cells.push((dr, dc));
            }
        }
    }
    cells
}

/// The footprints a grasp along one closing axis is tested on.
struct GraspFootprint {
    rotation: usize,
    between: Vec<(i32, i32)>,
    fingers: [Vec<(i32, i32)>; 2],
}

fn grasp_footprints(config: &Config, scene: &GeScene<'_>) -> Vec<GraspFootprint> {
    let cfg = &config.method.ge_grasp;
    let g = &config.sim.grasp;
    let grid = scene.grid();
    let width = scene.cells(g.finger_width);
    let region = scene.cells(cfg.finger_region_m);
    let pad = scene.cells(g.opening / 2.0);
    (0..scene.rotations / 2)
        .map(|k| {
            let dir = grid.direction(k);
            let finger =
                |sign: f32| rectangle_offsets(sign * (pad + region / 2.0), dir, region, width);
            GraspFootprint {
                rotation: k,
                between: rectangle_offsets(0.0, dir, 1.0, width),
                fingers: [finger(-1.0), finger(1.0)],
            }
        })
        .collect()
}

/// Every valid grasp candidate of the window (module docs, step 2), row-major per axis.
pub fn valid_grasps(config: &Config, scene: &GeScene<'_>) -> Vec<Action> {
    let cfg = &config.method.ge_grasp;
    let window = scene.window(cfg);
    let mut grasps = Vec::new();
    for fp in grasp_footprints(config, scene) {
        for &cell in &window {
            let lowest_between = fp
                .between
                .iter()
                .map(|&o| scene.height_at(cell, o))
                .fold(f32::INFINITY, f32::min);
            let highest_under = fp
                .fingers
                .iter()
                .flatten()
                .map(|&o| scene.height_at(cell, o))
                .fold(f32::NEG_INFINITY, f32::max);
            if lowest_between - highest_under > cfg.finger_clearance_m {
                grasps.push(Action::at(Primitive::Grasp, cell.0, cell.1, fp.rotation));
            }
        }
    }
    grasps
}

/// The rotation of a push from `start` towards the target's centre, turned by `turn` steps of
/// `push_turn_deg`.
fn push_towards(
    scene: &GeScene<'_>,
    cfg: &GeGraspConfig,
    start: (usize, usize),
    turn: i32,
) -> usize {
    let (dr, dc) = (
        scene.centre.0 as f32 - start.0 as f32,
        scene.centre.1 as f32 - start.1 as f32,
    );
    let angle = dr.atan2(dc) + turn as f32 * cfg.push_turn_deg.to_radians();
    let step = TAU / scene.rotations as f32;
    ((angle.rem_euclid(TAU) / step).round() as usize) % scene.rotations
}

/// The push candidates (module docs, step 3): up to `pushes_per_quadrant` per quadrant, or the
/// one fallback push.
pub fn push_candidates(config: &Config, scene: &GeScene<'_>, rng: &mut impl Rng) -> Vec<Action> {
    let cfg = &config.method.ge_grasp;
    let probe = scene.cells(cfg.push_start_probe_m).round() as i32;
    let probes = [
        (-probe, -probe),
        (-probe, probe),
        (probe, -probe),
        (probe, probe),
    ];
    let (cr, cc) = scene.centre;
    let mut quadrants: [Vec<(usize, usize)>; 4] = Default::default();
    for cell in scene.window(cfg) {
        if cell == scene.centre {
            continue;
        }
        let highest = probes
            .iter()
            .map(|&o| scene.height_at(cell, o))
            .fold(f32::NEG_INFINITY, f32::max);
        if scene.centre_height - highest >= cfg.push_start_clearance_m {
            let q = usize::from(cell.1 > cc) + 2 * usize::from(cell.0 > cr);
            quadrants[q].push(cell);
        }
    }
    let mut pushes = Vec::new();
    for mut sector in quadrants {
        sector.shuffle(rng);
        sector.truncate(cfg.pushes_per_quadrant as usize);
        for start in sector {
            let turn = rng.random_range(-1..=1);
            let k = push_towards(scene, cfg, start, turn);
            pushes.push(Action::at(Primitive::Push, start.0, start.1, k));
        }
    }
    if pushes.is_empty() {
        let offset = scene.cells(cfg.fallback_push_m).round() as usize;
        let hi = scene.side() - 1;
        let col = if cc < scene.side() / 2 {
            cc.saturating_sub(offset)
        } else {
            (cc + offset).min(hi)
        };
        let start = (cr, col);
        let turn = rng.random_range(-1..=1);
        let k = push_towards(scene, cfg, start, turn);
        pushes.push(Action::at(Primitive::Push, start.0, start.1, k));
    }
    pushes
}

/// GE-Grasp's retrieval sweep for a target near a border (module docs, step 4): from just
/// outside its mask on the side of the nearest border (by the pushing tip's half width and
/// a margin), towards the middle.
pub fn border_sweep(config: &Config, scene: &GeScene<'_>) -> Action {
    let side = scene.side();
    let hi = side - 1;
    let (r, c) = scene.centre;
    // Nearest border: 0 low column, 1 high column, 2 low row, 3 high row (GE-Grasp's order).
    let distances = [c, hi - c, r, hi - r];
    let nearest = (0..4).min_by_key(|&i| distances[i]).expect("four borders");
    // The direction towards the border, (rows, cols), and the push's rotation (away from it).
    let (towards, quarter) = match nearest {
        0 => ((0i64, -1i64), 0),
        1 => ((0, 1), 2),
        2 => ((-1, 0), 1),
        _ => ((1, 0), 3),
    };
    let k = quarter * scene.rotations / 4;
    let clearance = scene.cells(config.sim.push.tip_width / 2.0 + 0.004).ceil() as i64;
    let (mut rr, mut cc) = (r as i64, c as i64);
    let inside = |rr: i64, cc: i64| rr >= 0 && cc >= 0 && rr <= hi as i64 && cc <= hi as i64;
    while inside(rr, cc) && scene.target[rr as usize * side + cc as usize] {
        rr += towards.0;
        cc += towards.1;
    }
    rr = (rr + towards.0 * clearance).clamp(0, hi as i64);
    cc = (cc + towards.1 * clearance).clamp(0, hi as i64);
    Action::at(Primitive::Push, rr as usize, cc as usize, k)
}

/// `action`'s action mask over the `sim`'s heightmap (module docs).
pub fn action_mask(config: &Config, action: Action) -> Vec<f32> {
    let side = config.sim.heightmap_side();
    let cells = |m: f32| m / config.sim.heightmap.resolution;
    let theta = rotation_angle(action.rotation_index(), config.sim.rotations);
    let dir = (theta.sin(), theta.cos());
    let (r, c) = action.cell();
    let mut mask = vec![0.0f32; side * side];
    let mut paint = |offsets: Vec<(i32, i32)>, value: f32| {
        for (dr, dc) in offsets {
            let (rr, cc) = (r as i64 + i64::from(dr), c as i64 + i64::from(dc));
            if rr >= 0 && cc >= 0 && rr < side as i64 && cc < side as i64 {
                let k = rr as usize * side + cc as usize;
                mask[k] = mask[k].max(value);
            }
        }
    };
    match action.primitive {
        Primitive::Grasp => {
            let [along, across] = config.method.ge_grasp.grasp_mask_m;
            paint(
                rectangle_offsets(0.0, dir, cells(along), cells(across)),
                1.0,
            );
        }
        Primitive::Push => {
            let length = cells(config.sim.push.length);
            let width = cells(config.sim.push.tip_width);
            paint(
                rectangle_offsets(length / 4.0, dir, length / 2.0, width),
                0.5,
            );
            paint(
                rectangle_offsets(3.0 * length / 4.0, dir, length / 2.0, width),
                1.0,
            );
        }
    }
    mask
}

/// The state a candidate is labelled in, or the state after it: the target's exact visible
/// mask (GE-Grasp segments what it sees) and the heights (m).
#[derive(Debug, Clone, Copy)]
pub struct LabelView<'a> {
    /// The target's visible cells.
    pub visible: &'a [bool],
    /// Heights above the table, m.
    pub heights: &'a [f32],
}

/// What playing a candidate did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Played {
    /// The target was grasped.
    pub target_grasped: bool,
    /// Some object was lifted (the target or another).
    pub lifted: bool,
}

/// A candidate's label: `label_target_grasped` for a grasp that retrieved the target;
/// `label_effective` for a target-oriented action (its cell on the target's visible mask) or
/// an effective one — the target's visible area grew by more than `effective_visible_gain`,
/// or its margin occupancy fell by more than `effective_margin_drop` — where a grasp counts
/// as effective only when it lifted something (GE-Grasp's `grasp_effective`); else 0.
/// `after` is `None` when the target left the scene: nothing effective.
pub fn label(
    config: &Config,
    action: Action,
    played: Played,
    before: LabelView<'_>,
    after: Option<LabelView<'_>>,
) -> f32 {
    let cfg = &config.method.ge_grasp;
    if action.primitive == Primitive::Grasp && played.target_grasped {
        return cfg.label_target_grasped;
    }
    let side = config.sim.heightmap_side();
    let on_target = before.visible[action.flat_cell(side)];
    let effective = after.is_some_and(|after| {
        let area = |v: &[bool]| v.iter().filter(|&&m| m).count() as f32;
        let (was, now) = (area(before.visible), area(after.visible));
        let uncovered = if was == 0.0 {
            now > 0.0
        } else {
            (now - was) / was > cfg.effective_visible_gain
        };
        let margin = |v: LabelView<'_>| {
            margin_occupancy(v.visible, v.heights, side, &config.method.gti).ratio
        };
        let freed = margin(before) - margin(after) > cfg.effective_margin_drop;
        (uncovered || freed) && (action.primitive == Primitive::Push || played.lifted)
    });
    if on_target || effective {
        cfg.label_effective
    } else {
        0.0
    }
}

/// The candidates of one decision.
#[derive(Debug, Clone)]
pub struct Candidates {
    /// Grasps to score (at most `grasp_samples`, drawn from the valid ones).
    pub grasps: Vec<Action>,
    /// Pushes to score.
    pub pushes: Vec<Action>,
}

/// The candidates of `scene` (module docs, steps 2 and 3).
pub fn candidates(config: &Config, scene: &GeScene<'_>, rng: &mut impl Rng) -> Candidates {
    let mut grasps = valid_grasps(config, scene);
    grasps.shuffle(rng);
    grasps.truncate(config.method.ge_grasp.grasp_samples as usize);
    let pushes = push_candidates(config, scene, rng);
    Candidates { grasps, pushes }
}

/// The decision rule (module docs, step 4) on the candidates' scores.
pub fn decide(
    config: &Config,
    scene: &GeScene<'_>,
    candidates: &Candidates,
    grasp_scores: &[f32],
    push_scores: &[f32],
    grasps_in_a_row: u32,
) -> Action {
    let cfg = &config.method.ge_grasp;
    let best = |actions: &[Action], scores: &[f32]| -> Option<(Action, f32)> {
        actions
            .iter()
            .zip(scores)
            .map(|(&a, &s)| (a, s))
            .reduce(|best, next| if next.1 > best.1 { next } else { best })
    };
    let grasp = best(&candidates.grasps, grasp_scores)
        .filter(|&(_, s)| s >= cfg.grasp_threshold && grasps_in_a_row < cfg.push_after_grasps);
    if let Some((action, _)) = grasp {
        return action;
    }
    if scene.near_border(cfg) {
        return border_sweep(config, scene);
    }
    best(&candidates.pushes, push_scores)
        .map(|(a, _)| a)
        .unwrap_or_else(|| border_sweep(config, scene))
}

/// A seed for one state's random draws: the same state at the same step draws the same
/// candidates, whichever worker plays it.
pub fn state_seed(heights: &[f32], step: u32) -> u64 {
    // FNV-1a over the heights' bits.
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for v in heights {
        for b in v.to_bits().to_le_bytes() {
            h ^= u64::from(b);
            h = h.wrapping_mul(0x0000_0100_0000_01b3);
        }
    }
    h ^ u64::from(step)
}

/// The evaluators' planes of `candidates` in `scene`, with their action masks.
pub fn planes_of<'a>(
    scene: &'a GeScene<'_>,
    heights: &'a [f32],
    masks: &'a [Vec<f32>],
) -> Vec<CandidatePlanes<'a>> {
    masks
        .iter()
        .map(|m| CandidatePlanes {
            heights,
            target: &scene.target,
            action: m,
        })
        .collect()
}

/// GE-Grasp playing a trial: its evaluators, the mask source it perceives the target through
/// (`visible` as published) and its count of grasps in a row.
#[derive(Debug)]
pub struct GeGraspPlayer<'a> {
    config: &'a Config,
    evaluators: &'a CandidateEvaluators,
    masks: &'a MaskSource,
    grasps_in_a_row: u32,
}

impl<'a> GeGraspPlayer<'a> {
    /// A fresh player for one trial.
    pub fn new(
        config: &'a Config,
        evaluators: &'a CandidateEvaluators,
        masks: &'a MaskSource,
    ) -> Self {
        GeGraspPlayer {
            config,
            evaluators,
            masks,
            grasps_in_a_row: 0,
        }
    }
}

/// Scores `actions` of one primitive in `scene` with `evaluators`.
pub fn score(
    config: &Config,
    evaluators: &CandidateEvaluators,
    scene: &GeScene<'_>,
    primitive: Primitive,
    actions: &[Action],
) -> Vec<f32> {
    if actions.is_empty() {
        return Vec::new();
    }
    let masks: Vec<Vec<f32>> = actions.iter().map(|&a| action_mask(config, a)).collect();
    let planes = planes_of(scene, &scene.heightmap.height, &masks);
    evaluators.score(primitive, &planes)
}

impl TrialPolicy for GeGraspPlayer<'_> {
    fn act(&mut self, s: &TrialState<'_>) -> Result<Action, SimError> {
        let view = self.masks.view(s.perception, s.obs, s.truth)?;
        let scene = GeScene::new(
            &s.obs.heightmap,
            self.config.sim.rotations,
            &view.amodal_heightmap,
        );
        let mut rng = ChaCha8Rng::seed_from_u64(state_seed(&s.obs.heightmap.height, s.step));
        let cands = candidates(self.config, &scene, &mut rng);
        let grasp_scores = score(
            self.config,
            self.evaluators,
            &scene,
            Primitive::Grasp,
            &cands.grasps,
        );
        let push_scores = score(
            self.config,
            self.evaluators,
            &scene,
            Primitive::Push,
            &cands.pushes,
        );
        let action = decide(
            self.config,
            &scene,
            &cands,
            &grasp_scores,
            &push_scores,
            self.grasps_in_a_row,
        );
        self.grasps_in_a_row = match action.primitive {
            Primitive::Grasp => self.grasps_in_a_row + 1,
            Primitive::Push => 0,
        };
        Ok(action)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const SIDE: usize = 224;

    /// A flat table with boxes of given heights: (rows, cols, height m).
    fn table(boxes: &[(std::ops::Range<usize>, std::ops::Range<usize>, f32)]) -> Heightmap {
        let mut height = vec![0.0f32; SIDE * SIDE];
        for (rows, cols, h) in boxes {
            for r in rows.clone() {
                for c in cols.clone() {
                    height[r * SIDE + c] = *h;
                }
            }
        }
        Heightmap {
            size: SIDE,
            resolution: 0.002,
            origin: [0.0, 0.0],
            height,
            color: vec![[0, 0, 0]; SIDE * SIDE],
            ids: vec![opg_sim::NO_OBJECT; SIDE * SIDE],
            filled: vec![true; SIDE * SIDE],
        }
    }

    fn mask(rows: std::ops::Range<usize>, cols: std::ops::Range<usize>) -> Vec<bool> {
        let mut m = vec![false; SIDE * SIDE];
        for r in rows {
            for c in cols.clone() {
                m[r * SIDE + c] = true;
            }
        }
        m
    }

    fn rng() -> ChaCha8Rng {
        ChaCha8Rng::seed_from_u64(7)
    }

    #[test]
    fn a_grasp_is_valid_only_where_both_fingers_clear_by_the_margin() {
        let config = Config::default();
        // A 5 cm block at the middle, and a wall as tall 13 cells right of it.
        let hm = table(&[(100..124, 102..122, 0.05), (80..144, 135..150, 0.05)]);
        let target = mask(100..124, 102..122);
        let scene = GeScene::new(&hm, config.sim.rotations, &target);
        assert_eq!(scene.centre, (111, 111));
        let grasps = valid_grasps(&config, &scene);
        let at_centre = |k: usize| grasps.contains(&Action::at(Primitive::Grasp, 111, 111, k));
        // Closing along the rows (θ = 90°): both fingers on the table.
        assert!(at_centre(config.sim.rotations / 4));
        // Closing along the columns: the right finger lands on the wall.
        assert!(!at_centre(0));
        // Only the R/2 distinct axes are generated.
        assert!(grasps
            .iter()
            .all(|a| a.rotation_index() < config.sim.rotations / 2));

        // A block 2 cm tall never clears the fingers by 2.5 cm.
        let low = table(&[(100..124, 102..122, 0.02)]);
        let scene = GeScene::new(&low, config.sim.rotations, &target);
        assert!(valid_grasps(&config, &scene).is_empty());
    }

    #[test]
    fn pushes_start_on_free_ground_and_head_for_the_target() {
        let config = Config::default();
        let cfg = &config.method.ge_grasp;
        let hm = table(&[(100..124, 100..124, 0.05)]);
        let target = mask(100..124, 100..124);
        let scene = GeScene::new(&hm, config.sim.rotations, &target);
        let pushes = push_candidates(&config, &scene, &mut rng());
        assert_eq!(pushes.len(), 4 * cfg.pushes_per_quadrant as usize);
        let step = 360.0 / config.sim.rotations as f32;
        for p in &pushes {
            let (r, c) = p.cell();
            // Off the block, beyond the probes.
            assert_eq!(hm.height[r * SIDE + c], 0.0, "{p:?}");
            let towards =
                (scene.centre.0 as f32 - r as f32).atan2(scene.centre.1 as f32 - c as f32);
            let heading = p.rotation_index() as f32 * step;
            let off = (heading - towards.to_degrees()).rem_euclid(360.0);
            let off = off.min(360.0 - off);
            assert!(
                off <= cfg.push_turn_deg + step / 2.0 + 1e-3,
                "{p:?} off by {off}°"
            );
        }
        // Every quadrant gets its share.
        let (cr, cc) = scene.centre;
        for q in 0..4 {
            let n = pushes
                .iter()
                .filter(|p| {
                    usize::from(p.col as usize > cc) + 2 * usize::from(p.row as usize > cr) == q
                })
                .count();
            assert_eq!(n, cfg.pushes_per_quadrant as usize, "quadrant {q}");
        }
    }

    #[test]
    fn a_flat_target_gets_the_one_fallback_push_from_the_nearer_border_side() {
        let config = Config::default();
        // 1 cm high: no start is 1.5 cm below it.
        let hm = table(&[(100..110, 60..70, 0.01)]);
        let scene = GeScene::new(&hm, config.sim.rotations, &mask(100..110, 60..70));
        let pushes = push_candidates(&config, &scene, &mut rng());
        assert_eq!(pushes.len(), 1);
        let p = pushes[0];
        // 25 cells left of the centre (it lies in the left half), pushing right (±1 step).
        assert_eq!(p.cell(), (104, 64 - 25));
        let k = p.rotation_index();
        assert!(k <= 1 || k == config.sim.rotations - 1, "{p:?}");
    }

    #[test]
    fn a_target_near_a_border_is_swept_towards_the_middle() {
        let config = Config::default();
        let hm = table(&[(100..124, 10..30, 0.05)]);
        let target = mask(100..124, 10..30);
        let scene = GeScene::new(&hm, config.sim.rotations, &target);
        assert!(scene.near_border(&config.method.ge_grasp));
        let sweep = border_sweep(&config, &scene);
        // From left of the mask's left edge, pushing towards +columns.
        assert_eq!(sweep.rotation_index(), 0);
        assert!(
            sweep.col < 10 && sweep.row as usize == scene.centre.0,
            "{sweep:?}"
        );

        // The decision turns its push into the sweep; a grasp above the threshold still wins.
        let cands = Candidates {
            grasps: vec![Action::at(Primitive::Grasp, 111, 19, 4)],
            pushes: vec![Action::at(Primitive::Push, 90, 40, 8)],
        };
        assert_eq!(decide(&config, &scene, &cands, &[0.4], &[1.5], 0), sweep);
        assert_eq!(
            decide(&config, &scene, &cands, &[1.2], &[1.5], 0),
            cands.grasps[0]
        );

        let middle = table(&[(100..124, 100..124, 0.05)]);
        let scene = GeScene::new(&middle, config.sim.rotations, &mask(100..124, 100..124));
        assert!(!scene.near_border(&config.method.ge_grasp));
    }

    #[test]
    fn it_grasps_above_the_threshold_and_pushes_after_two_grasps() {
        let config = Config::default();
        let hm = table(&[(100..124, 100..124, 0.05)]);
        let scene = GeScene::new(&hm, config.sim.rotations, &mask(100..124, 100..124));
        let cands = Candidates {
            grasps: vec![
                Action::at(Primitive::Grasp, 111, 111, 0),
                Action::at(Primitive::Grasp, 111, 111, 4),
            ],
            pushes: vec![
                Action::at(Primitive::Push, 80, 80, 2),
                Action::at(Primitive::Push, 140, 140, 10),
            ],
        };
        assert_eq!(
            decide(&config, &scene, &cands, &[0.5, 1.4], &[0.1, 0.2], 0),
            cands.grasps[1]
        );
        assert_eq!(
            decide(&config, &scene, &cands, &[0.5, 0.99], &[0.3, 0.2], 0),
            cands.pushes[0]
        );
        assert_eq!(
            decide(&config, &scene, &cands, &[2.0, 2.0], &[0.1, 0.2], 2),
            cands.pushes[1]
        );
        // No grasp candidate: a push.
        let none = Candidates {
            grasps: Vec::new(),
            pushes: cands.pushes.clone(),
        };
        assert_eq!(
            decide(&config, &scene, &none, &[], &[0.1, 0.2], 0),
            cands.pushes[1]
        );
    }

    #[test]
    fn action_masks_mark_the_gripper_and_the_push_path() {
        let config = Config::default();
        let grasp = action_mask(&config, Action::at(Primitive::Grasp, 112, 112, 0));
        let marked = grasp.iter().filter(|&&v| v == 1.0).count();
        // 63 × 17 cells.
        assert!((1000..=1150).contains(&marked), "{marked}");
        assert_eq!(grasp[112 * SIDE + 112 + 30], 1.0);
        assert_eq!(grasp[(112 + 12) * SIDE + 112], 0.0);

        let push = action_mask(&config, Action::at(Primitive::Push, 112, 60, 0));
        assert_eq!(push[112 * SIDE + 60 + 10], 0.5);
        assert_eq!(push[112 * SIDE + 60 + 40], 1.0);
        assert_eq!(push[112 * SIDE + 60 - 5], 0.0, "nothing behind the start");
        assert_eq!(
            push[112 * SIDE + 60 + 55],
            0.0,
            "nothing beyond the push's length"
        );
    }

    #[test]
    fn labels_follow_the_outcome() {
        let config = Config::default();
        let cfg = &config.method.ge_grasp;
        let heights_before =
            table(&[(100..124, 100..124, 0.05), (100..124, 124..140, 0.05)]).height;
        let heights_after = table(&[(100..124, 100..124, 0.05)]).height;
        let half = mask(100..112, 100..124);
        let whole = mask(100..124, 100..124);
        let before = LabelView {
            visible: &half,
            heights: &heights_before,
        };
        let after = LabelView {
            visible: &whole,
            heights: &heights_after,
        };
        let same = LabelView {
            visible: &half,
            heights: &heights_before,
        };
        let grasp_on = Action::at(Primitive::Grasp, 105, 110, 0);
        let grasp_off = Action::at(Primitive::Grasp, 150, 150, 0);
        let push_off = Action::at(Primitive::Push, 150, 150, 0);
        let lifted = |target_grasped| Played {
            target_grasped,
            lifted: true,
        };
        let missed = Played {
            target_grasped: false,
            lifted: false,
        };
        assert_eq!(
            label(&config, grasp_on, lifted(true), before, None),
            cfg.label_target_grasped
        );
        assert_eq!(
            label(&config, grasp_on, missed, before, Some(same)),
            cfg.label_effective
        );
        // A grasp off the target that lifted the neighbour and uncovered the target.
        assert_eq!(
            label(&config, grasp_off, lifted(false), before, Some(after)),
            cfg.label_effective
        );
        // The same change without lifting anything is not the grasp's doing.
        assert_eq!(label(&config, grasp_off, missed, before, Some(after)), 0.0);
        assert_eq!(
            label(&config, push_off, missed, before, Some(after)),
            cfg.label_effective
        );
        assert_eq!(label(&config, push_off, missed, before, Some(same)), 0.0);
        // The target pushed out of the scene: nothing effective.
        assert_eq!(label(&config, push_off, missed, before, None), 0.0);
    }

    #[test]
    fn a_target_it_does_not_see_is_the_whole_map() {
        let config = Config::default();
        let hm = table(&[(100..124, 100..124, 0.05)]);
        let scene = GeScene::new(&hm, config.sim.rotations, &vec![false; SIDE * SIDE]);
        assert!(scene.target.iter().all(|&t| t));
        assert_eq!(scene.centre, (111, 111));
    }

    #[test]
    fn the_same_state_draws_the_same_candidates() {
        let config = Config::default();
        let hm = table(&[(100..124, 100..124, 0.05)]);
        let scene = GeScene::new(&hm, config.sim.rotations, &mask(100..124, 100..124));
        let draw = |step| {
            let mut rng = ChaCha8Rng::seed_from_u64(state_seed(&hm.height, step));
            candidates(&config, &scene, &mut rng)
        };
        let (a, b) = (draw(3), draw(3));
        assert_eq!((a.grasps, a.pushes), (b.grasps.clone(), b.pushes.clone()));
        assert!(b.grasps.len() <= config.method.ge_grasp.grasp_samples as usize);
        assert_ne!(draw(4).pushes, b.pushes);
    }
}
