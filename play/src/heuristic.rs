//! The scripted baseline: no learning, the floor every learned policy must beat.
//!
//! On each state, from the heightmap and the target's perceived amodal mask (the same
//! [`MaskSource`] the learned policies use):
//! 1. The grasp point is the cell of the mask nearest its centroid; the target's top is the
//!    median height of its visible cells.
//! 2. For each of the 8 closing axes (a grasp at θ and θ + 180° is the same), the two finger
//!    footprints are laid beside the point, `grasp.opening / 2` out along the axis; the axis's
//!    clearance is how far the fingertips, lowered to the grasp depth, stay above the highest
//!    cell in either footprint.
//! 3. It grasps along the axis with most clearance when that clearance is at least
//!    [`MIN_CLEARANCE_M`] below zero (the fingers stop on what they meet; a few millimetres is
//!    still a grasp), less than [`MAX_COVERED`] of the mask is covered by other objects, and the
//!    previous action was not a failed grasp; and, whatever the clearance, on the last
//!    `method.grasp_when_actions_left` actions of the trial's budget.
//! 4. Otherwise it pushes, always from free ground beside the block it moves. The candidates
//!    are the neighbours that cover most of the mask, then the ones that block the best axis's
//!    finger footprints, then the target itself; when two candidates lie on opposite sides of
//!    the target (it sits in a gap between blocks) the target comes first, to be pushed out of
//!    the gap. Each candidate's push is searched ([`plan_push`]) over the 16 rotations and,
//!    per rotation, five parallel lines across the block (through its centroid and off it, to
//!    reach past a neighbour pressed against the block's middle): the fingertip walks back
//!    along the line, against the push, until its footprint (the tip's square plus
//!    [`TIP_MARGIN_M`] on each side, about 2.8 cm) lies on free ground — every cell at table
//!    height ([`TABLE_M`]) or at least [`MIN_BITE_M`] below the block's top (its visible
//!    cells' median height) — so the tip descends beside the block and meets its side instead
//!    of landing on it, or on a neighbour as tall, and sliding over (a block lying on the
//!    target may still be pushed off it from the target's top). A line whose path to the
//!    block crosses anything else is dropped. A neighbour's pushes are weighted by how much
//!    farther from the target they would take it ([`NOMINAL_SHIFT_M`] along the push; at
//!    least [`MIN_GAIN_M`]), so a push straight away counts most and one along the target's
//!    side still counts; a push that would carry the target out of the workspace were it
//!    dragged along (a pile) counts for a quarter. The target's pushes must not head into a
//!    candidate neighbour and must keep it [`EDGE_MARGIN_M`] inside the workspace. Every push
//!    prefers open ground ahead of the block, the central line and a start wholly on the
//!    table. The first candidate with a free push is taken. A target boxed in on every side
//!    is pushed through the one neighbour behind it, so that its row slides out from between
//!    the others (the one case where the path may cross an object, up to [`PUSH_SEARCH_M`]).
//! 5. When the scene did not change since its last action (a push that moved nothing), it
//!    takes the next candidate; after two such actions it grasps if any axis is clear,
//!    whatever covers the mask. Only when no push has a free start does it push along the
//!    line from the target through the first neighbour, from the lowest point beyond its edge.
//! 6. A target it does not perceive at all (a hidden target under `learned` or `visible`: an
//!    empty mask) is explored for: it pushes through a pile, since what lies under a pile is
//!    what the camera cannot see. The visible objects are ranked by their highest cell, those
//!    at least [`STACKED_M`] tall within [`FOCUS_RADIUS_M`] of the last explored object first
//!    (it digs on in one pile rather than shuffle every pile's top); the push runs through the
//!    object and what lies below its top, from table-height ground, keeping the object
//!    [`EDGE_MARGIN_M`] inside the workspace. After a push that moved nothing it takes the next
//!    object of the ranking, so it never repeats a push that did nothing.
//!
//! It reads the heightmap's object ids to tell neighbours apart: a perfect instance
//! segmentation, which the learned policies do not get.

use crate::evaluate::{TrialPolicy, TrialState};
use crate::grid::{centroid, Grid};
use crate::target_mask::MaskSource;
use opg_sim::{Action, Primitive, SimError, NO_OBJECT};

/// Fingertips this far below the highest footprint cell still count as clear, m.
pub const MIN_CLEARANCE_M: f32 = 0.004;
/// Above this share of the mask covered by other objects, it pushes first.
pub const MAX_COVERED: f32 = 0.4;
/// The push's free ground may lie this far beyond the block's edge at most, m: reached only
/// where the path may cross a neighbour (a boxed-in target's row, an explored pile).
pub const PUSH_SEARCH_M: f32 = 0.06;
/// A cell at most this high is the table, m.
pub const TABLE_M: f32 = 0.004;
/// Off the table, a start cell must lie at least this far below the pushed block's top, m.
pub const MIN_BITE_M: f32 = 0.02;
/// A start not wholly at table height has its score multiplied by this.
const OFF_TABLE_FACTOR: f32 = 0.75;
/// Free ground is checked this far around the fingertip's square on each side, m.
pub const TIP_MARGIN_M: f32 = 0.004;
/// A neighbour's push is scored by the distance it would gain from the target when moved
/// this far along the push, m ...
pub const NOMINAL_SHIFT_M: f32 = 0.05;
/// ... and must gain at least this much, m.
pub const MIN_GAIN_M: f32 = 0.01;
/// A pushed target (or an explored pile) must end this far inside the workspace, m.
pub const EDGE_MARGIN_M: f32 = 0.03;
/// A neighbour's push that would carry the target out of the workspace, were the target
/// dragged along, has its score multiplied by this.
const EDGE_FACTOR: f32 = 0.25;
/// Exploring, an object at least this tall ...
pub const STACKED_M: f32 = 0.04;
/// ... within this distance of the last explored object is pushed next, m.
pub const FOCUS_RADIUS_M: f32 = 0.08;
/// A target push may head at most this much (cosine) into a neighbour.
const MAX_INTO: f32 = 0.3;
/// The push lines tried per direction, as shares of the block's half-width across it from
/// its centroid: off-centre lines reach past a neighbour pressed against the block's middle
/// (and turn the block as they move it).
const LATERAL_SHARES: [f32; 5] = [0.0, -0.35, 0.35, -0.7, 0.7];
/// An off-centre line's score falls by this share per unit of `LATERAL_SHARES`.
const LATERAL_PENALTY: f32 = 0.3;

/// The scripted policy.
#[derive(Debug)]
pub struct Heuristic<'a> {
    masks: &'a MaskSource,
    last_grasps: u32,
    /// The heights of the last state it acted on, to see whether its action changed anything.
    last_heights: Vec<f32>,
    /// Actions in a row after which the scene was unchanged.
    stuck: usize,
    /// Where its last exploring push went (the pushed object's centroid, cells).
    focus: Option<(f32, f32)>,
}

impl<'a> Heuristic<'a> {
    /// A fresh policy for one trial, perceiving the target through `masks`.
    pub fn new(masks: &'a MaskSource) -> Self {
        Heuristic {
            masks,
            last_grasps: 0,
            last_heights: Vec::new(),
            stuck: 0,
            focus: None,
        }
    }
}

fn unit((r, c): (f32, f32)) -> Option<(f32, f32)> {
    let len = (r * r + c * c).sqrt();
    (len > 1e-3).then(|| (r / len, c / len))
}

fn dot(a: (f32, f32), b: (f32, f32)) -> f32 {
    a.0 * b.0 + a.1 * b.1
}

/// The push primitive's geometry in cells, from the configuration.
#[derive(Debug, Clone, Copy)]
struct PushGeometry {
    /// Side of the checked footprint: the tip's square plus the margin on each side.
    tip: f32,
    /// Push length.
    length: f32,
    /// How far beyond the block's edge free ground is searched.
    search: f32,
}

impl PushGeometry {
    fn new(config: &opg_common::Config, resolution: f32) -> Self {
        let p = &config.sim.push;
        PushGeometry {
            tip: (p.tip_width + 2.0 * TIP_MARGIN_M) / resolution,
            length: p.length / resolution,
            search: PUSH_SEARCH_M / resolution,
        }
    }
}

/// One direction a block can be pushed in, as the search found it.
#[derive(Debug, Clone, Copy)]
struct Candidate {
    /// Unit direction (rows, cols).
    dir: (f32, f32),
    /// The block's centroid.
    centroid: (f32, f32),
    /// How far the block is expected to travel, cells.
    travel: f32,
    /// Objects the tip's path crosses before it meets the block (only where `passable`
    /// lets it).
    crossed: usize,
    /// Share of the ground ahead of the block (as wide as the block, as long as its travel)
    /// that other objects occupy.
    occupied_ahead: f32,
}

/// A candidate neighbour of the target.
#[derive(Debug, Clone)]
struct Neighbour {
    id: u16,
    /// Its heightmap cells.
    cells: Vec<usize>,
    /// Unit direction from the target's centroid to its centroid (None where they coincide).
    towards: Option<(f32, f32)>,
}

/// A push chosen for one block.
#[derive(Debug, Clone, Copy)]
struct PushPlan {
    start: (f32, f32),
    rotation: usize,
    score: f32,
}

impl PushPlan {
    fn action(&self, side: usize) -> Action {
        push_from(self.start, self.rotation, side)
    }
}

/// The best push of the block whose cells are `cells` (every cell of which `own` holds) over
/// the 16 rotations and [`LATERAL_SHARES`] of the block's half-width either side of its
/// centroid (module docs, step 4): for each direction and line the tip walks back along the
/// line, against the push, in one-cell steps; the first footprint whose every cell is `free`
/// is the start, and a footprint with a cell neither `free`, `own` nor `passable` ends the
/// line. `weight` scores a direction (`None` drops it); off-centre lines and starts off the
/// table count for less; the highest score wins, ties to the lower rotation and the central
/// line.
fn plan_push(
    grid: &Grid<'_>,
    geometry: PushGeometry,
    cells: &[usize],
    own: &dyn Fn(usize) -> bool,
    free: &dyn Fn(usize) -> bool,
    passable: &dyn Fn(usize) -> bool,
    weight: &dyn Fn(&Candidate) -> Option<f32>,
) -> Option<PushPlan> {
    if cells.is_empty() {
        return None;
    }
    let side = grid.side;
    let centre = centroid(cells, side);
    let offset = |k: usize| ((k / side) as f32 - centre.0, (k % side) as f32 - centre.1);
    let mut best: Option<PushPlan> = None;
    for rotation in 0..grid.rotations {
        let dir = grid.direction(rotation);
        let across_dir = (-dir.1, dir.0);
        let along = |k: usize| dot(offset(k), dir);
        let across = |k: usize| dot(offset(k), across_dir);
        // The block's extent ahead of its centroid along the push, and across it.
        let front = cells.iter().map(|&k| along(k)).fold(0.0, f32::max) + 0.5;
        let half_width = cells.iter().map(|&k| across(k).abs()).fold(0.0, f32::max) + 0.5;
        for share in LATERAL_SHARES {
            let lateral = share * half_width;
            // The block's extent behind the line's origin, over the cells the tip sweeps.
            let back = cells
                .iter()
                .filter(|&&k| (across(k) - lateral).abs() <= geometry.tip / 2.0)
                .map(|&k| -along(k))
                .fold(f32::NEG_INFINITY, f32::max)
                + 0.5;
            if !back.is_finite() {
                continue;
            }
            let origin = (
                centre.0 + across_dir.0 * lateral,
                centre.1 + across_dir.1 * lateral,
            );
            let mut start = None;
            let mut crossed: Vec<u16> = Vec::new();
            let mut s = 0.0f32;
            while s <= back + geometry.tip / 2.0 + geometry.search {
                let at = (origin.0 - dir.0 * s, origin.1 - dir.1 * s);
                if !grid.inside(at, geometry.tip / 2.0) {
                    break;
                }
                let footprint = grid.rectangle(at, dir, geometry.tip, geometry.tip);
                if footprint.iter().all(|&k| free(k)) {
                    start = Some((at, footprint));
                    break;
                }
                if footprint
                    .iter()
                    .any(|&k| !free(k) && !own(k) && !passable(k))
                {
                    break;
                }
                for &k in &footprint {
                    if !free(k) && !own(k) && !crossed.contains(&grid.ids[k]) {
                        crossed.push(grid.ids[k]);
                    }
                }
                s += 1.0;
            }
            let Some((start, footprint)) = start else {
                continue;
            };
            // The start is the first free footprint, one step past the last one that touched
            // the block (or what the path crosses, pressed against it): the block moves about
            // the push length less that step.
            let travel = geometry.length - 1.0;
            let ahead = grid.rectangle(
                (
                    centre.0 + dir.0 * (front + travel / 2.0),
                    centre.1 + dir.1 * (front + travel / 2.0),
                ),
                dir,
                travel,
                (2.0 * half_width).max(geometry.tip),
            );
            let occupied = ahead
                .iter()
                .filter(|&&k| !own(k) && grid.height[k] > TABLE_M)
                .count();
            let candidate = Candidate {
                dir,
                centroid: centre,
                travel,
                crossed: crossed.len(),
                occupied_ahead: occupied as f32 / ahead.len().max(1) as f32,
            };
            let Some(mut score) = weight(&candidate) else {
                continue;
            };
            score *= 1.0 - LATERAL_PENALTY * share.abs();
            if footprint.iter().any(|&k| grid.height[k] > TABLE_M) {
                score *= OFF_TABLE_FACTOR;
            }
            if best.is_none_or(|b| score > b.score) {
                best = Some(PushPlan {
                    start,
                    rotation,
                    score,
                });
            }
        }
    }
    best
}

/// Open ground ahead counts for more than a push into a wall of blocks.
fn ahead_factor(c: &Candidate) -> f32 {
    1.0 - 0.5 * c.occupied_ahead
}

/// Whether a block at `centroid` pushed along `c` stays `EDGE_MARGIN_M` inside the grid.
fn stays_inside(grid: &Grid<'_>, c: &Candidate) -> bool {
    let end = (
        c.centroid.0 + c.dir.0 * c.travel,
        c.centroid.1 + c.dir.1 * c.travel,
    );
    grid.inside(end, EDGE_MARGIN_M / grid.resolution)
}

impl TrialPolicy for Heuristic<'_> {
    fn act(&mut self, s: &TrialState<'_>) -> Result<Action, SimError> {
        // Whether the previous action was a grasp that failed (the trial goes on after it).
        let last_grasp_failed = s.grasp_failures > self.last_grasps;
        self.last_grasps = s.grasp_failures;
        let view = self.masks.view(s.perception, s.obs, s.truth)?;
        let hm = &s.obs.heightmap;
        self.stuck = if hm.height == self.last_heights {
            self.stuck + 1
        } else {
            0
        };
        self.last_heights.clone_from(&hm.height);
        let grid = Grid::of(hm, s.config.sim.rotations);
        let side = grid.side;
        let geometry = PushGeometry::new(s.config, grid.resolution);
        let target = s.target as u16;
        let mask: Vec<usize> = (0..side * side)
            .filter(|&k| view.amodal_heightmap[k])
            .collect();
        if mask.is_empty() {
            // Nothing of the target is perceived: explore (step 6).
            return Ok(self.explore(&grid, geometry));
        }
        let axis = GraspAxis::best(&grid, s.config, &mask, target);
        let over_mask = covering(&grid, target, &mask);
        let covered = over_mask.iter().map(|c| c.1).sum::<usize>() as f32 / mask.len() as f32;
        let clear = axis.clearance >= -MIN_CLEARANCE_M;
        let uncovered = covered < MAX_COVERED || self.stuck >= 2;
        // The budget's last actions grasp (`method.grasp_when_actions_left`), as the learned
        // policies' do: a push there cannot be followed by the grasp it enables.
        let last_actions = s.actions_left <= s.config.method.grasp_when_actions_left;
        if (clear && uncovered && !last_grasp_failed) || last_actions {
            return Ok(Action::at(
                Primitive::Grasp,
                axis.point / side,
                axis.point % side,
                axis.rotation,
            ));
        }
        Ok(self.push(&grid, geometry, target, &axis, &over_mask))
    }
}

/// The best push of neighbour `id` (cells `theirs`) away from the target whose centroid is
/// `target` (module docs, step 4): weighted by how much farther from the target's centroid
/// its centroid would be after a [`NOMINAL_SHIFT_M`] shift along the push.
fn push_away(
    grid: &Grid<'_>,
    geometry: PushGeometry,
    id: u16,
    theirs: &[usize],
    target: (f32, f32),
) -> Option<PushPlan> {
    let level = grid.median_height(theirs) - MIN_BITE_M;
    let own = |k: usize| grid.ids[k] == id;
    let free = |k: usize| !own(k) && (grid.height[k] <= TABLE_M || grid.height[k] <= level);
    let shift = NOMINAL_SHIFT_M / grid.resolution;
    let weight = |c: &Candidate| {
        let d = (c.centroid.0 - target.0, c.centroid.1 - target.1);
        let moved = (d.0 + c.dir.0 * shift, d.1 + c.dir.1 * shift);
        let gain = moved.0.hypot(moved.1) - d.0.hypot(d.1);
        // A neighbour in a pile drags the target along: keep the target in the workspace.
        let dragged = Candidate {
            centroid: target,
            ..*c
        };
        let edge = if stays_inside(grid, &dragged) {
            1.0
        } else {
            EDGE_FACTOR
        };
        (gain * grid.resolution >= MIN_GAIN_M).then(|| gain * ahead_factor(c) * edge)
    };
    plan_push(grid, geometry, theirs, &own, &free, &|_| false, &weight)
}

impl Heuristic<'_> {
    /// Push: the most covering (or most blocking) neighbour away from the target, or the
    /// target out of its gap (step 4); `stuck` rounds cycle through the plans.
    fn push(
        &self,
        grid: &Grid<'_>,
        geometry: PushGeometry,
        target: u16,
        axis: &GraspAxis,
        over_mask: &[(u16, usize)],
    ) -> Action {
        let side = grid.side;
        let blocking: Vec<usize> = axis
            .footprint
            .iter()
            .copied()
            .filter(|&k| grid.height[k] > axis.tips)
            .collect();
        let mut neighbours: Vec<u16> = over_mask.iter().map(|c| c.0).collect();
        for (id, _) in covering(grid, target, &blocking) {
            if !neighbours.contains(&id) {
                neighbours.push(id);
            }
        }
        let target_centre = axis.centre;
        let target_cells = grid.cells_of(target);
        let away: Vec<Neighbour> = neighbours
            .iter()
            .map(|&id| {
                let cells = grid.cells_of(id);
                let c = centroid(&cells, side);
                let towards = unit((c.0 - target_centre.0, c.1 - target_centre.1));
                Neighbour { id, cells, towards }
            })
            .collect();
        let in_gap = away.iter().enumerate().any(|(i, a)| {
            away[i + 1..]
                .iter()
                .any(|b| matches!((a.towards, b.towards), (Some(x), Some(y)) if dot(x, y) < -0.5))
        });
        let mut plans: Vec<PushPlan> = Vec::new();
        for n in &away {
            if let Some(plan) = push_away(grid, geometry, n.id, &n.cells, target_centre) {
                plans.push(plan);
            }
        }
        // The target itself: away from every candidate neighbour, kept in the workspace.
        let target_plan = (!target_cells.is_empty())
            .then(|| {
                let level = grid.median_height(&target_cells) - MIN_BITE_M;
                let own = |k: usize| grid.ids[k] == target;
                let free =
                    |k: usize| !own(k) && (grid.height[k] <= TABLE_M || grid.height[k] <= level);
                let weight = |c: &Candidate| {
                    let into = away
                        .iter()
                        .filter_map(|a| a.towards)
                        .map(|u| dot(c.dir, u))
                        .fold(0.0, f32::max);
                    (into <= MAX_INTO && stays_inside(grid, c))
                        .then(|| (1.0 - into) * c.travel * ahead_factor(c))
                };
                plan_push(
                    grid,
                    geometry,
                    &target_cells,
                    &own,
                    &free,
                    &|_| false,
                    &weight,
                )
            })
            .flatten();
        if let Some(plan) = target_plan {
            if in_gap || neighbours.is_empty() {
                plans.insert(0, plan);
            } else {
                plans.push(plan);
            }
        }
        if plans.is_empty() && !target_cells.is_empty() {
            // Boxed in on every side: push the target's row, through the one neighbour behind
            // it, so that the target slides out from between the others.
            let level = grid.median_height(&target_cells) - MIN_BITE_M;
            let own = |k: usize| grid.ids[k] == target;
            let free = |k: usize| !own(k) && (grid.height[k] <= TABLE_M || grid.height[k] <= level);
            let weight = |c: &Candidate| {
                (c.crossed == 1 && stays_inside(grid, c)).then(|| c.travel * ahead_factor(c))
            };
            let through = plan_push(
                grid,
                geometry,
                &target_cells,
                &own,
                &free,
                &|_| true,
                &weight,
            );
            plans.extend(through);
        }
        if !plans.is_empty() {
            return plans[self.stuck % plans.len()].action(side);
        }
        let (pr, pc) = ((axis.point / side) as f32, (axis.point % side) as f32);
        line_push(grid, &away, axis.rotation, (pr, pc))
    }

    /// A push for a target it does not perceive (module docs, step 6).
    fn explore(&mut self, grid: &Grid<'_>, geometry: PushGeometry) -> Action {
        let side = grid.side;
        let mut objects: std::collections::BTreeMap<u16, Vec<usize>> = Default::default();
        for k in 0..side * side {
            if grid.ids[k] != NO_OBJECT && grid.height[k] > TABLE_M {
                objects.entry(grid.ids[k]).or_default().push(k);
            }
        }
        let focus = self.focus;
        let near_focus = |cells: &[usize]| {
            focus.is_some_and(|f| {
                let c = centroid(cells, side);
                (c.0 - f.0).hypot(c.1 - f.1) * grid.resolution <= FOCUS_RADIUS_M
            })
        };
        let mut ranked: Vec<(u16, f32, bool, Vec<usize>)> = objects
            .into_iter()
            .map(|(id, cells)| {
                let top = grid.max_height(&cells);
                let near = top >= STACKED_M && near_focus(&cells);
                (id, top, near, cells)
            })
            .collect();
        ranked.sort_by(|a, b| b.2.cmp(&a.2).then(b.1.total_cmp(&a.1)).then(a.0.cmp(&b.0)));
        let n = ranked.len();
        let centre = ((side as f32 - 1.0) / 2.0, (side as f32 - 1.0) / 2.0);
        for i in 0..n {
            let (id, top, _, cells) = &ranked[(self.stuck + i) % n];
            let (id, top) = (*id, *top);
            let own = |k: usize| grid.ids[k] == id;
            let free = |k: usize| !own(k) && grid.height[k] <= TABLE_M;
            // Through the pile's base: what lies lower than its top may be crossed. (Knocking
            // the top off from the layer below instead, the neighbours' rule, retrieved 17 of
            // 40 exploration trials against 27.)
            let passable = |k: usize| grid.height[k] < top;
            let weight = |c: &Candidate| {
                let inwards = unit((centre.0 - c.centroid.0, centre.1 - c.centroid.1))
                    .map_or(0.0, |u| dot(c.dir, u));
                stays_inside(grid, c).then(|| c.travel * ahead_factor(c) * (1.0 + 0.25 * inwards))
            };
            if let Some(plan) = plan_push(grid, geometry, cells, &own, &free, &passable, &weight) {
                self.focus = Some(centroid(cells, side));
                return plan.action(side);
            }
        }
        // Nothing to push from free ground: through the middle of the workspace.
        Action::at(Primitive::Push, side / 2, side / 4, 0)
    }
}

/// Where the heuristic would grasp: the target mask's cell nearest its centroid, and the
/// closing axis whose fingertips clear the neighbours most there.
struct GraspAxis {
    /// The grasp cell.
    point: usize,
    /// The mask's centroid (row, col).
    centre: (f32, f32),
    /// The rotation of the clearest closing axis.
    rotation: usize,
    /// How far the fingertips clear the highest cell under the fingers, m (negative: blocked).
    clearance: f32,
    /// The cells under both fingers.
    footprint: Vec<usize>,
    /// The fingertips' height at the bottom of the grasp, m.
    tips: f32,
}

impl GraspAxis {
    fn best(grid: &Grid<'_>, config: &opg_common::Config, mask: &[usize], target: u16) -> Self {
        let side = grid.side;
        let (cr, cc) = centroid(mask, side);
        let point = *mask
            .iter()
            .min_by(|&&a, &&b| {
                let d = |k: usize| {
                    let (r, c) = ((k / side) as f32 - cr, (k % side) as f32 - cc);
                    r * r + c * c
                };
                d(a).total_cmp(&d(b)).then(a.cmp(&b))
            })
            .expect("non-empty");
        let (pr, pc) = ((point / side) as f32, (point % side) as f32);
        let mut tops: Vec<f32> = mask
            .iter()
            .filter(|&&k| grid.ids[k] == target)
            .map(|&k| grid.height[k])
            .collect();
        tops.sort_by(f32::total_cmp);
        let top = tops
            .get(tops.len() / 2)
            .copied()
            .unwrap_or(grid.height[point]);

        // Clearance of each closing axis.
        let g = &config.sim.grasp;
        let grasp_z = (top - g.depth_below_surface).max(g.min_grasp_height);
        let tips = grasp_z - g.tip_below_grasp_point;
        let cells = |m: f32| m / grid.resolution;
        let offset = cells(g.opening / 2.0 + g.finger_thickness / 2.0);
        let axes: Vec<(usize, f32, Vec<usize>)> = (0..grid.rotations / 2)
            .map(|k| {
                let d = grid.direction(k);
                let mut footprint = Vec::new();
                for sign in [-1.0, 1.0] {
                    let centre = (pr + sign * offset * d.0, pc + sign * offset * d.1);
                    footprint.extend(grid.rectangle(
                        centre,
                        d,
                        cells(g.finger_thickness),
                        cells(g.finger_width),
                    ));
                }
                (k, tips - grid.max_height(&footprint), footprint)
            })
            .collect();
        let (rotation, clearance, footprint) = axes
            .into_iter()
            .max_by(|a, b| a.1.total_cmp(&b.1).then(b.0.cmp(&a.0)))
            .expect("at least two axes");
        GraspAxis {
            point,
            centre: (cr, cc),
            rotation,
            clearance,
            footprint,
            tips,
        }
    }
}

/// The objects other than the target whose top cells lie in `cells`, with their cell counts,
/// most first.
fn covering(grid: &Grid<'_>, target: u16, cells: &[usize]) -> Vec<(u16, usize)> {
    let mut counts: std::collections::BTreeMap<u16, usize> = Default::default();
    for &k in cells {
        let id = grid.ids[k];
        if id != target && id != NO_OBJECT {
            *counts.entry(id).or_default() += 1;
        }
    }
    let mut v: Vec<(u16, usize)> = counts.into_iter().collect();
    v.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(&b.0)));
    v
}

/// The last resort when no candidate has a free start: along the line from the target
/// through the first neighbour, from the lowest point up to [`PUSH_SEARCH_M`] beyond its
/// edge; without a neighbour, the target along the best axis from 5 cm behind it.
fn line_push(grid: &Grid<'_>, away: &[Neighbour], best_k: usize, point: (f32, f32)) -> Action {
    let side = grid.side;
    let cells = |m: f32| m / grid.resolution;
    let Some(Neighbour {
        cells: theirs,
        towards: u,
        ..
    }) = away.first()
    else {
        let d = grid.direction(best_k);
        let start = (point.0 - d.0 * cells(0.05), point.1 - d.1 * cells(0.05));
        return push_from(start, best_k, side);
    };
    let (nr, nc) = centroid(theirs, side);
    let (dr, dc) = u.unwrap_or_else(|| grid.direction(best_k));
    let back = theirs
        .iter()
        .map(|&k| -(((k / side) as f32 - nr) * dr + ((k % side) as f32 - nc) * dc))
        .fold(0.0, f32::max);
    let at = |lead: f32| (nr - dr * lead, nc - dc * lead);
    let height_at = |(r, c): (f32, f32)| {
        let clamp = |x: f32| x.round().clamp(0.0, side as f32 - 1.0) as usize;
        grid.height[clamp(r) * side + clamp(c)]
    };
    let lead = (0..=(PUSH_SEARCH_M / 0.005).round() as usize)
        .map(|i| back + cells(0.005 * i as f32 + 0.01))
        .min_by(|&a, &b| height_at(at(a)).total_cmp(&height_at(at(b))))
        .expect("at least one lead");
    push_from(at(lead), grid.rotation_towards(dr, dc), side)
}

/// A push from a (fractional) cell, clamped into the grid.
fn push_from(start: (f32, f32), rotation: usize, side: usize) -> Action {
    let clamp = |x: f32| x.round().clamp(0.0, side as f32 - 1.0) as usize;
    Action::at(Primitive::Push, clamp(start.0), clamp(start.1), rotation)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rotations_and_directions_agree() {
        let (height, ids) = (vec![0.0; 4], vec![NO_OBJECT; 4]);
        for rotations in [8, 16] {
            let grid = Grid {
                side: 2,
                resolution: 0.002,
                height: &height,
                ids: &ids,
                rotations,
            };
            for k in 0..rotations {
                let (dr, dc) = grid.direction(k);
                assert_eq!(grid.rotation_towards(dr, dc), k);
            }
            assert_eq!(grid.rotation_towards(0.0, 1.0), 0, "+col is θ = 0");
            assert_eq!(
                grid.rotation_towards(1.0, 0.0),
                rotations / 4,
                "+row is θ = 90°"
            );
        }
    }

    #[test]
    fn an_isolated_cube_is_grasped_at_once_and_a_covered_one_is_uncovered_first() {
        use crate::evaluate::{play, settled_case_scene, TrialEnd, TrialLimits};
        use opg_sim::Perception;
        let config = opg_common::Config::default();
        let perception = Perception::new(&config.sim);
        let limits = TrialLimits {
            max_actions: 10,
            max_consecutive_failures: 5,
        };
        let masks = MaskSource::Oracle;
        // A trial of a fresh heuristic on the settled case `text`.
        let play_case = |text: &str| {
            let scene = settled_case_scene(&config, text);
            let mut heuristic = Heuristic::new(&masks);
            play(&config, &perception, scene, limits, &mut heuristic).unwrap()
        };
        let r = play_case("red 4.obj -0.5 0.0 0.0255 0 0 0\n");
        assert_eq!((r.end, r.attempts()), (TrialEnd::Retrieved, 1), "{r:?}");
        // A flat block lying on the cube (occlusion 0.86): the first action is a push.
        let covered = "red 4.obj -0.5 0.0 0.0255 0 0 0\nblock 0.obj -0.5 0.0 0.075 0 0 0\n";
        let r = play_case(covered);
        assert_eq!(r.actions[0].primitive, Primitive::Push, "{r:?}");
        // The same state as the trial's last action grasps (`method.grasp_when_actions_left`
        // = 1), and pushes with the key at 0.
        let last = TrialLimits {
            max_actions: 1,
            ..limits
        };
        for (left, primitive) in [(1, Primitive::Grasp), (0, Primitive::Push)] {
            let mut config = config.clone();
            config.method.grasp_when_actions_left = left;
            let scene = settled_case_scene(&config, covered);
            let mut heuristic = Heuristic::new(&masks);
            let r = play(&config, &perception, scene, last, &mut heuristic).unwrap();
            assert_eq!(r.actions[0].primitive, primitive, "{left}: {r:?}");
        }
    }

    use opg_sim::mesh::MeshLibrary;
    use opg_sim::{ObjectSpec, Perception, Pose, Simulator};
    use rapier3d::glamx::{Quat, Vec3};

    /// The heightmap of `sim` as the heuristic reads it, and the push geometry.
    fn observe(
        config: &opg_common::Config,
        sim: &Simulator,
    ) -> (opg_sim::Observation, PushGeometry) {
        let obs = Perception::new(&config.sim).observe(sim);
        let geometry = PushGeometry::new(config, obs.heightmap.resolution);
        (obs, geometry)
    }

    fn grid_of(hm: &opg_sim::heightmap::Heightmap) -> Grid<'_> {
        Grid::of(hm, 16)
    }

    #[test]
    fn a_neighbour_pressed_against_the_target_is_pushed_away_from_free_ground() {
        // A target cube, a bar lying along y pressed against its +x face, a cube pressed
        // against the bar behind it. The old rule started between target and bar, on one of
        // them; the push must start on the table and move the bar away from the target.
        let config = opg_common::Config::default();
        let lib = MeshLibrary::get();
        let place = |mesh: &str, x: f32, yaw: f32| {
            let id = lib.find(mesh).unwrap();
            let h = lib.mesh(id).half_extents;
            let rotation = Quat::from_rotation_z(yaw);
            let half_x = (rotation * h).x.abs();
            (
                ObjectSpec {
                    mesh: id,
                    color: [200, 60, 60],
                    label: Some("block".into()),
                    pose: Pose {
                        position: Vec3::new(x, 0.0, h.z + 0.0005),
                        rotation,
                    },
                },
                half_x,
            )
        };
        let (target, t) = place("4.obj", -0.5, 0.0);
        let (mut bar, b) = place("1.obj", 0.0, std::f32::consts::FRAC_PI_2);
        bar.pose.position.x = -0.5 + t + b + 0.001;
        let (mut behind, c) = place("4.obj", 0.0, 0.0);
        behind.pose.position.x = bar.pose.position.x + b + c + 0.001;
        let mut sim = Simulator::from_specs(&config.sim, &[target, bar, behind]).unwrap();
        sim.settle();
        let (obs, geometry) = observe(&config, &sim);
        let grid = grid_of(&obs.heightmap);
        let side = grid.side;
        let target_cells = grid.cells_of(0);
        let bar_cells = grid.cells_of(1);
        assert!(!target_cells.is_empty() && !bar_cells.is_empty());
        let (tc, bc) = (centroid(&target_cells, side), centroid(&bar_cells, side));
        let u = unit((bc.0 - tc.0, bc.1 - tc.1)).unwrap();
        let plan = push_away(&grid, geometry, 1, &bar_cells, tc).expect("a free start");
        let action = plan.action(side);
        let start = action.flat_cell(side);
        assert!(
            grid.height[start] <= TABLE_M,
            "start cell at {} m",
            grid.height[start]
        );
        let footprint = grid.rectangle(plan.start, grid.direction(plan.rotation), 10.0, 10.0);
        assert!(
            grid.max_height(&footprint) <= TABLE_M,
            "the 2 cm footprint at the start is on the table: {} m",
            grid.max_height(&footprint)
        );
        assert!(
            dot(grid.direction(plan.rotation), u) > -0.1,
            "not towards the target"
        );
        let distance = |sim: &Simulator| {
            let (a, b) = (sim.pose(0).unwrap().position, sim.pose(1).unwrap().position);
            (a.truncate() - b.truncate()).length()
        };
        let before = distance(&sim);
        let outcome = sim.execute(action, &obs.heightmap).unwrap();
        assert!(
            outcome.moved.iter().any(|m| m.index == 1),
            "the bar moved: {outcome:?}"
        );
        let after = distance(&sim);
        assert!(
            after > before + 0.01,
            "the bar's distance to the target grew: {before:.3} → {after:.3} m"
        );
    }

    #[test]
    fn exploring_a_hidden_target_pushes_through_a_pile_from_the_table_and_varies_when_stuck() {
        let config = opg_common::Config::default();
        let text = include_str!("../../data/gti/preset/exploration-00.txt");
        let case = opg_sim::parse_case("e", text, &config.sim.workspace).unwrap();
        let mut sim = Simulator::from_case(&config.sim, &case).unwrap();
        sim.settle();
        let (obs, geometry) = observe(&config, &sim);
        let grid = grid_of(&obs.heightmap);
        let masks = MaskSource::Visible;
        let mut heuristic = Heuristic::new(&masks);
        let first = heuristic.explore(&grid, geometry);
        heuristic.stuck = 1;
        let second = heuristic.explore(&grid, geometry);
        for a in [first, second] {
            assert_eq!(a.primitive, Primitive::Push);
            let cell = a.flat_cell(grid.side);
            assert!(grid.height[cell] <= TABLE_M, "{a:?} starts on the table");
        }
        assert_ne!(first, second, "a push that moved nothing is not repeated");
        // The first push heads through a pile's top object (one as tall as the tallest),
        // from at most 8 cm away.
        let tallest = grid.max_height(&(0..grid.side * grid.side).collect::<Vec<_>>());
        let through_a_top = (0..grid.side * grid.side)
            .filter(|&k| grid.height[k] >= tallest - 0.002)
            .any(|k| {
                let pile = centroid(&grid.cells_of(grid.ids[k]), grid.side);
                let (dr, dc) = (pile.0 - first.row as f32, pile.1 - first.col as f32);
                let towards = dot(
                    unit((dr, dc)).unwrap(),
                    grid.direction(first.rotation_index()),
                );
                towards > 0.95 && (dr * dr + dc * dc).sqrt() * grid.resolution < 0.08
            });
        assert!(through_a_top, "{first:?} pushes through a pile's top");
    }

    #[test]
    fn rectangles_follow_their_axis() {
        let height = vec![0.0; 400];
        let ids = vec![NO_OBJECT; 400];
        let grid = Grid {
            side: 20,
            resolution: 0.002,
            height: &height,
            ids: &ids,
            rotations: 16,
        };
        // 5 cells along +col, 1 across: one row.
        let cells = grid.rectangle((10.0, 10.0), (0.0, 1.0), 4.0, 0.5);
        assert_eq!(cells, (8..=12).map(|c| 10 * 20 + c).collect::<Vec<_>>());
        let cells = grid.rectangle((10.0, 10.0), (1.0, 0.0), 4.0, 0.5);
        assert_eq!(cells, (8..=12).map(|r| r * 20 + 10).collect::<Vec<_>>());
    }
}
