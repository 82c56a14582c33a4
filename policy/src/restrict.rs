//! Which actions a decision may take its argmax over (ARCHITECTURE §5): the Q maps with the
//! excluded cells at −∞. Every restriction reads only the state the policy sees (height map
//! and perceived mask), so the training actors and the evaluator apply the same ones.
//!
//! - `method.grasp_inside_mask` ([`grasps_inside_mask`]): grasps on the target's mask.
//! - `method.push_near_mask_cells` ([`pushes_near_mask`]): pushes that start near it.
//! - `method.push_must_meet` ([`pushes_that_meet`]): pushes whose path, in the height map,
//!   holds something standing above the surface the fingertip starts on.
//! - `method.grasp_must_clear` ([`grasps_that_clear`]): grasps whose fingers reach their
//!   depth beside the cell instead of landing on a neighbour (GE-Grasp's candidate test).
//!
//! A restriction that would leave its head nothing to choose keeps that head's maps as they
//! were: a target the policy does not perceive restricts nothing, and a scene where no push
//! near the target meets anything still gets its best push near the target.

use opg_common::action::{rotation_angle, Primitive};
use opg_common::config::{Config, SimConfig};
use tch::{Device, Kind, Tensor};

use crate::input::{DEPTH_PLANE, MASK_PLANE};
use crate::net::head_index;

/// The restrictions one decision applies, from `method.*` and the push primitive's geometry.
#[derive(Debug, Clone, PartialEq)]
pub struct Restrictions {
    /// `method.grasp_inside_mask`.
    pub grasp_inside_mask: bool,
    /// `method.push_near_mask_cells` (0: off).
    pub push_near_mask_cells: u32,
    /// `method.push_must_meet`, with the cells a push covers.
    pub push_reach: Option<PushReach>,
    /// `method.grasp_must_clear`, with the cells the fingers land on.
    pub grasp_clearance: Option<GraspClearance>,
}

impl Restrictions {
    /// The restrictions `config` asks for.
    pub fn of(config: &Config) -> Self {
        let m = &config.method;
        Restrictions {
            grasp_inside_mask: m.grasp_inside_mask,
            push_near_mask_cells: m.push_near_mask_cells,
            push_reach: m.push_must_meet.then(|| {
                PushReach::new(
                    &config.sim,
                    m.push_meet_height_m,
                    config.network.depth_scale_m,
                )
            }),
            grasp_clearance: m.grasp_must_clear.then(|| {
                GraspClearance::new(
                    &config.sim,
                    m.grasp_clear_tolerance_m,
                    config.network.depth_scale_m,
                )
            }),
        }
    }

    /// None at all: every cell of both heads.
    pub fn none() -> Self {
        Restrictions {
            grasp_inside_mask: false,
            push_near_mask_cells: 0,
            push_reach: None,
            grasp_clearance: None,
        }
    }

    /// The cells either head can still choose on `state` (`[S, S]`, bool), when both heads are
    /// confined near the perceived mask (`grasp_inside_mask` and `push_near_mask_cells`) and
    /// the mask holds a cell; `None` when every cell may be chosen. Q outside it need not be
    /// computed ([`crate::net::QNetwork::infer_within`]): [`Restrictions::apply`] cuts it.
    pub fn region(&self, state: &Tensor) -> Option<Tensor> {
        if !self.grasp_inside_mask || self.push_near_mask_cells == 0 {
            return None;
        }
        let mask = single(state).get(MASK_PLANE).gt(0.5);
        if mask.any().int64_value(&[]) == 0 {
            return None;
        }
        Some(dilate(&mask, i64::from(self.push_near_mask_cells)))
    }

    /// `q` (`[R, 2, S, S]`, the maps of `state`, `[5, S, S]` or `[1, 5, S, S]`) restricted.
    pub fn apply(&self, q: &Tensor, state: &Tensor) -> Tensor {
        // One copy, then each restriction cuts its head in place: a decision's maps are
        // 16 × 2 × 224² floats, and a copy per restriction was a visible share of an actor's time.
        let q = q.copy();
        if self.grasp_inside_mask {
            cut_grasps_outside_mask(&q, state);
        }
        if self.push_near_mask_cells > 0 {
            cut_pushes_far_from_mask(&q, state, i64::from(self.push_near_mask_cells));
        }
        if let Some(reach) = &self.push_reach {
            reach.cut(&q, state);
        }
        if let Some(clearance) = &self.grasp_clearance {
            clearance.cut(&q, state);
        }
        q
    }
}

/// The first state of `[1, 5, S, S]`, or `[5, S, S]` as it is.
fn single(state: &Tensor) -> Tensor {
    if state.dim() == 4 {
        state.get(0)
    } else {
        state.shallow_clone()
    }
}

/// Sets `primitive`'s head of `q` to −∞ where `cut` (`[S, S]` or `[R, S, S]`, broadcast over
/// rotations) holds, in place: `q` is the caller's own copy.
fn cut_head(q: &Tensor, primitive: Primitive, cut: &Tensor) {
    let _ = q
        .select(1, head_index(primitive))
        .masked_fill_(&cut.to_device(q.device()), f64::NEG_INFINITY);
}

/// `q` (`[R, 2, S, S]`, the maps of one state `state`, `[5, S, S]` or `[1, 5, S, S]`) with
/// every grasp cell outside the state's amodal-mask plane at −∞, so that no grasp argmax lands
/// off the target (`method.grasp_inside_mask`). Push maps are untouched; a state with an empty
/// mask keeps its maps (there is nothing to restrict to).
pub fn grasps_inside_mask(q: &Tensor, state: &Tensor) -> Tensor {
    let q = q.copy();
    cut_grasps_outside_mask(&q, state);
    q
}

/// [`grasps_inside_mask`] on the caller's copy `q`, in place.
fn cut_grasps_outside_mask(q: &Tensor, state: &Tensor) {
    let outside = single(state).get(MASK_PLANE).le(0.5);
    if outside.all().int64_value(&[]) == 0 {
        cut_head(q, Primitive::Grasp, &outside);
    }
}

/// `q` (`[R, 2, S, S]`, the maps of one state `state`, `[5, S, S]` or `[1, 5, S, S]`) with
/// every push cell farther than `cells` cells (in either axis) from the state's amodal-mask
/// plane at −∞, so that no push argmax starts where it cannot move anything near the target
/// (`method.push_near_mask_cells`). Grasp maps are untouched; a state with an empty mask (a
/// target the policy does not perceive) keeps its maps: it pushes to find it.
pub fn pushes_near_mask(q: &Tensor, state: &Tensor, cells: i64) -> Tensor {
    let q = q.copy();
    cut_pushes_far_from_mask(&q, state, cells);
    q
}

/// [`pushes_near_mask`] on the caller's copy `q`, in place.
fn cut_pushes_far_from_mask(q: &Tensor, state: &Tensor, cells: i64) {
    let mask = single(state).get(MASK_PLANE).gt(0.5);
    if mask.any().int64_value(&[]) == 0 {
        return;
    }
    let near = dilate(&mask, cells);
    cut_head(q, Primitive::Push, &near.logical_not());
}

/// The cells of `mask` (`[S, S]`, bool) and every cell within `cells` of one in either axis: a
/// square window's maximum, taken as a column window's then a row window's. The same as one
/// (2·cells + 1)² pool and 2·(2·cells + 1) comparisons a cell instead of (2·cells + 1)²: at 20
/// cells the single pool was the largest item of an actor's profile.
pub fn dilate(mask: &Tensor, cells: i64) -> Tensor {
    let k = 2 * cells + 1;
    mask.to_kind(Kind::Float)
        .unsqueeze(0)
        .unsqueeze(0)
        .max_pool2d([k, 1], [1, 1], [cells, 0], [1, 1], false)
        .max_pool2d([1, k], [1, 1], [0, cells], [1, 1], false)
        .squeeze_dims([0, 1])
        .gt(0.5)
}

/// Points of a push's footprint and path are taken this many cells apart, along the push and
/// across it. At 2 mm cells that is 4 mm: a block (2.5 cm and more) cannot slip between them.
const SAMPLE_CELLS: f32 = 2.0;

/// The cells a push covers, per rotation, as (row, col) offsets from its start cell; and how
/// high above the start surface something must stand to count as met.
///
/// The push primitive (the simulator's `primitives`) lowers a square fingertip onto the
/// highest thing under it at the start cell, keeps it `sim.push.clearance` above that, and
/// moves it `sim.push.length` along θ at that height. It moves an object only when something
/// on its path stands higher than where it started: a push over free ground, or along the
/// tops of blocks as tall as the one it starts on, moves nothing.
#[derive(Debug, Clone, PartialEq)]
pub struct PushReach {
    /// Per rotation: the fingertip's square at the start.
    start: Vec<Vec<(i32, i32)>>,
    /// Per rotation: the band the fingertip sweeps beyond its start square.
    path: Vec<Vec<(i32, i32)>>,
    /// Met: higher than the start surface by this much, in the height plane's units.
    meet: f32,
    /// The largest |row| or |col| offset of any point, any rotation.
    extent: i32,
}

impl PushReach {
    /// The reach of `sim`'s push at each of its rotations on its height-map grid; met means
    /// `meet_height_m` above the start surface, the height plane being height /
    /// `depth_scale_m`.
    pub fn new(sim: &SimConfig, meet_height_m: f32, depth_scale_m: f32) -> Self {
        let cell = sim.heightmap.resolution;
        let half = sim.push.tip_width / cell / 2.0;
        let length = sim.push.length / cell;
        let (start, path) = (0..sim.rotations)
            .map(|k| {
                let th = rotation_angle(k, sim.rotations);
                // θ is measured from +col towards +row (`rotation_angle`): (rows, cols).
                let dir = (th.sin(), th.cos());
                (
                    band(dir, -half, half, half),
                    band(dir, half, length + half, half),
                )
            })
            .unzip();
        let extent = [&start, &path]
            .into_iter()
            .flatten()
            .flatten()
            .map(|&(dr, dc): &(i32, i32)| dr.abs().max(dc.abs()))
            .max()
            .unwrap_or(0);
        PushReach {
            start,
            path,
            meet: meet_height_m / depth_scale_m,
            extent,
        }
    }

    /// Rotations this reach was made for.
    pub fn rotations(&self) -> usize {
        self.start.len()
    }

    /// [`pushes_that_meet`] on the caller's copy `q`, in place.
    fn cut(&self, q: &Tensor, state: &Tensor) {
        let rotations = self.rotations();
        cut_disallowed(q, state, Primitive::Push, rotations, |h, side, k, r, c| {
            self.meets(h, side, k, r, c)
        });
    }

    /// Whether the push at rotation `k` from (row, col) meets anything on `height` (the height
    /// plane, `side` × `side`, row-major). Cells off the map count as nothing.
    pub fn meets(&self, height: &[f32], side: usize, k: usize, row: usize, col: usize) -> bool {
        let reach = self.extent as usize;
        if (reach..side.saturating_sub(reach)).contains(&row)
            && (reach..side.saturating_sub(reach)).contains(&col)
        {
            // Every point on the map: no bounds to check (most cells near a target).
            let (base, side) = ((row * side + col) as isize, side as isize);
            let at =
                |&(dr, dc): &(i32, i32)| height[(base + dr as isize * side + dc as isize) as usize];
            let surface = self.start[k].iter().map(at).fold(0.0, f32::max);
            return self.path[k].iter().any(|o| at(o) > surface + self.meet);
        }
        self.meets_near_border(height, side, k, row, col)
    }

    /// [`PushReach::meets`] with every point's bounds checked.
    fn meets_near_border(
        &self,
        height: &[f32],
        side: usize,
        k: usize,
        row: usize,
        col: usize,
    ) -> bool {
        let at = |&(dr, dc): &(i32, i32)| cell_height(height, side, row, col, dr, dc);
        let surface = self.start[k].iter().filter_map(at).fold(0.0, f32::max);
        self.path[k]
            .iter()
            .filter_map(at)
            .any(|h| h > surface + self.meet)
    }
}

/// Offsets (rows, cols) of the band `from..=to` cells along `dir` and `half_width` cells
/// either side of it, sampled every [`SAMPLE_CELLS`], each once.
fn band(dir: (f32, f32), from: f32, to: f32, half_width: f32) -> Vec<(i32, i32)> {
    let points = |a: f32, b: f32| {
        let n = ((b - a) / SAMPLE_CELLS).ceil().max(1.0) as usize;
        (0..=n).map(move |i| a + (b - a) * i as f32 / n as f32)
    };
    let mut cells: Vec<(i32, i32)> = points(from, to)
        .flat_map(|a| {
            points(-half_width, half_width).map(move |b| {
                (
                    (a * dir.0 + b * dir.1).round() as i32,
                    (a * dir.1 - b * dir.0).round() as i32,
                )
            })
        })
        .collect();
    cells.sort_unstable();
    cells.dedup();
    cells
}

/// The grasp at each rotation, as the fingers see it: (row, col) offsets of both fingers'
/// footprints from the grasp cell, and the depths the simulator's grasp reaches.
///
/// The simulator's grasp lowers the open fingers until the grasp point is
/// `sim.grasp.depth_below_surface` below the height at the cell (not below
/// `min_grasp_height`); the fingertips are `tip_below_grasp_point` lower still. A finger that
/// meets something first stops on it, and the pads then close above what they were meant to
/// hold. A grasp clears when the highest cell under either finger lies at most `tolerance`
/// above the fingertips' depth (GE-Grasp generates only grasps whose height profile clears;
/// our heuristic grasps only along a clear axis, with a 4 mm tolerance).
#[derive(Debug, Clone, PartialEq)]
pub struct GraspClearance {
    /// Per rotation: the cells under both fingers.
    fingers: Vec<Vec<(i32, i32)>>,
    /// In the height plane's units, as the rest.
    depth_below_surface: f32,
    min_grasp_height: f32,
    tip_below_grasp_point: f32,
    tolerance: f32,
}

impl GraspClearance {
    /// `sim`'s grasp at each of its rotations on its height-map grid, `tolerance_m` allowed,
    /// the height plane being height / `depth_scale_m`.
    pub fn new(sim: &SimConfig, tolerance_m: f32, depth_scale_m: f32) -> Self {
        let g = &sim.grasp;
        let cell = sim.heightmap.resolution;
        let offset = (g.opening + g.finger_thickness) / 2.0 / cell;
        let (thickness, half_width) = (g.finger_thickness / cell, g.finger_width / cell / 2.0);
        let fingers = (0..sim.rotations)
            .map(|k| {
                let th = rotation_angle(k, sim.rotations);
                let dir = (th.sin(), th.cos());
                let mut cells = Vec::new();
                for centre in [-offset, offset] {
                    cells.extend(band(
                        dir,
                        centre - thickness / 2.0,
                        centre + thickness / 2.0,
                        half_width,
                    ));
                }
                cells
            })
            .collect();
        let plane = |m: f32| m / depth_scale_m;
        GraspClearance {
            fingers,
            depth_below_surface: plane(g.depth_below_surface),
            min_grasp_height: plane(g.min_grasp_height),
            tip_below_grasp_point: plane(g.tip_below_grasp_point),
            tolerance: plane(tolerance_m),
        }
    }

    /// Rotations this clearance was made for.
    pub fn rotations(&self) -> usize {
        self.fingers.len()
    }

    /// [`grasps_that_clear`] on the caller's copy `q`, in place.
    fn cut(&self, q: &Tensor, state: &Tensor) {
        let rotations = self.rotations();
        cut_disallowed(q, state, Primitive::Grasp, rotations, |h, side, k, r, c| {
            self.clears(h, side, k, r, c)
        });
    }

    /// Whether the grasp at rotation `k` on (row, col) clears, on `height` (the height plane,
    /// `side` × `side`, row-major). Cells off the map count as table.
    pub fn clears(&self, height: &[f32], side: usize, k: usize, row: usize, col: usize) -> bool {
        let local = height[row * side + col];
        let grasp_point = (local - self.depth_below_surface).max(self.min_grasp_height);
        let tips = grasp_point - self.tip_below_grasp_point;
        let highest = self.fingers[k]
            .iter()
            .filter_map(|&(dr, dc)| cell_height(height, side, row, col, dr, dc))
            .fold(0.0, f32::max);
        highest <= tips + self.tolerance
    }
}

/// The height at (row + dr, col + dc), or None off the map.
fn cell_height(
    height: &[f32],
    side: usize,
    row: usize,
    col: usize,
    dr: i32,
    dc: i32,
) -> Option<f32> {
    let (r, c) = (row as i64 + i64::from(dr), col as i64 + i64::from(dc));
    let inside = (0..side as i64).contains(&r) && (0..side as i64).contains(&c);
    inside.then(|| height[r as usize * side + c as usize])
}

/// Sets the cells of `primitive`'s head of `q` (the caller's copy) for which
/// `allowed(height, side, k, row, col)` fails to −∞, in place, examining only cells still open
/// (finite); when no open cell is allowed the maps are left as they were. `rotations`: what
/// the geometry behind `allowed` was made for.
fn cut_disallowed(
    q: &Tensor,
    state: &Tensor,
    primitive: Primitive,
    rotations: usize,
    allowed: impl Fn(&[f32], usize, usize, usize, usize) -> bool,
) {
    let state = single(state);
    let side = state.size()[1] as usize;
    let head = q.select(1, head_index(primitive));
    assert_eq!(
        head.size()[0] as usize,
        rotations,
        "the Q maps' rotations and the restriction's geometry disagree"
    );
    let cpu = |t: Tensor| -> Vec<f32> {
        Vec::try_from(
            t.flatten(0, -1)
                .to_kind(Kind::Float)
                .to_device(Device::Cpu)
                .contiguous(),
        )
        .expect("a float tensor")
    };
    let height = cpu(state.get(DEPTH_PLANE));
    let values = cpu(head);
    let n = side * side;
    let mut any_kept = false;
    let cut: Vec<usize> = (0..rotations * n)
        .filter(|&i| values[i].is_finite())
        .filter(|&i| {
            let (k, cell) = (i / n, i % n);
            let kept = allowed(&height, side, k, cell / side, cell % side);
            any_kept |= kept;
            !kept
        })
        .collect();
    if !any_kept || cut.is_empty() {
        return;
    }
    // Index into the flat [R, 2, S, S] maps: only the cut cells are written.
    assert!(q.is_contiguous(), "restrictions write into their own copy");
    let h = head_index(primitive) as usize;
    let index: Vec<i64> = cut
        .iter()
        .map(|&i| ((i / n * 2 + h) * n + i % n) as i64)
        .collect();
    let index = Tensor::from_slice(&index).to_device(q.device());
    let _ = q.view([-1]).index_fill_(0, &index, f64::NEG_INFINITY);
}

/// `q` (`[R, 2, S, S]`, the maps of one state `state`, `[5, S, S]` or `[1, 5, S, S]`) with
/// every grasp whose fingers land on something ([`GraspClearance`]) at −∞
/// (`method.grasp_must_clear`). Push maps are untouched; when no open grasp clears, the maps
/// are kept as they were.
pub fn grasps_that_clear(q: &Tensor, state: &Tensor, clearance: &GraspClearance) -> Tensor {
    let q = q.copy();
    clearance.cut(&q, state);
    q
}

/// `q` (`[R, 2, S, S]`, the maps of one state `state`, `[5, S, S]` or `[1, 5, S, S]`) with
/// every push that meets nothing at −∞ (`method.push_must_meet`, [`PushReach`]). Only cells
/// still open (finite) are examined, so after [`pushes_near_mask`] this costs little. Grasp
/// maps are untouched; when no open push meets anything the maps are kept as they were.
pub fn pushes_that_meet(q: &Tensor, state: &Tensor, reach: &PushReach) -> Tensor {
    let q = q.copy();
    reach.cut(&q, state);
    q
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_unchecked_reach_agrees_with_the_checked_one_everywhere_inside() {
        let sim = SimConfig::default();
        let reach = PushReach::new(&sim, 0.01, 0.1);
        let side = 224;
        // Blocks of random heights on a table, as the height plane holds them.
        let mut height = vec![0.0f32; side * side];
        let mut state = 12345u64;
        let mut next = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 33) as usize
        };
        for _ in 0..40 {
            let (r, c, h) = (next() % side, next() % side, (next() % 60) as f32 / 100.0);
            for dr in 0..(5 + next() % 20) {
                for dc in 0..(5 + next() % 20) {
                    if r + dr < side && c + dc < side {
                        height[(r + dr) * side + c + dc] = h;
                    }
                }
            }
        }
        let (mut met, mut checked) = (0, 0);
        for k in 0..reach.rotations() {
            for row in (0..side).step_by(3) {
                for col in (0..side).step_by(3) {
                    let fast = reach.meets(&height, side, k, row, col);
                    assert_eq!(fast, reach.meets_near_border(&height, side, k, row, col));
                    met += fast as u32;
                    checked += 1;
                }
            }
        }
        assert!(
            met > 0 && met < checked,
            "{met} of {checked} pushes meet something"
        );
    }
}
