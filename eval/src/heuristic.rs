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
//!    previous action was not a failed grasp.
//! 4. Otherwise it pushes a neighbour away from the target: the one that covers most of the
//!    mask, then the ones that block the best axis's footprints, in that order. The push runs
//!    along the line from the target's centroid through the neighbour's and starts on the
//!    target's side of the neighbour, at the first point beyond its edge (up to
//!    [`PUSH_SEARCH_M`]) lower than half the neighbour's height, so the fingertip meets the
//!    neighbour instead of riding over it on something taller.
//! 5. When the scene did not change since its last action (a push that moved nothing), it
//!    takes the next neighbour of that list; after two such actions it grasps if any axis is
//!    clear, whatever covers the mask.
//!
//! It reads the heightmap's object ids to tell neighbours apart: a perfect instance
//! segmentation, which the learned policies do not get.

use opg_actor::evaluate::{TrialPolicy, TrialState};
use opg_actor::sim::{Action, Primitive, SimError, NO_OBJECT, ROTATIONS};
use opg_actor::target_mask::MaskSource;

/// Fingertips this far below the highest footprint cell still count as clear, m.
pub const MIN_CLEARANCE_M: f32 = 0.004;
/// Above this share of the mask covered by other objects, it pushes first.
pub const MAX_COVERED: f32 = 0.4;
/// The push starts at least this far outside the neighbour's edge, m.
const PUSH_LEAD_M: f32 = 0.01;
/// ... and searches this far beyond it for low ground, m.
pub const PUSH_SEARCH_M: f32 = 0.04;

/// The scripted policy.
#[derive(Debug)]
pub struct Heuristic<'a> {
    masks: &'a MaskSource,
    last_grasps: u32,
    /// The heights of the last state it acted on, to see whether its action changed anything.
    last_heights: Vec<f32>,
    /// Actions in a row after which the scene was unchanged.
    stuck: usize,
}

impl<'a> Heuristic<'a> {
    /// A fresh policy for one trial, perceiving the target through `masks`.
    pub fn new(masks: &'a MaskSource) -> Self {
        Heuristic {
            masks,
            last_grasps: 0,
            last_heights: Vec::new(),
            stuck: 0,
        }
    }
}

/// Grid geometry of one state.
struct Grid<'s> {
    side: usize,
    resolution: f32,
    height: &'s [f32],
    ids: &'s [u16],
}

impl Grid<'_> {
    /// Cells within the rectangle centred at (row, col) (fractional cells), `along` cells
    /// long along direction (dr, dc) and `across` cells wide.
    fn rectangle(
        &self,
        centre: (f32, f32),
        dir: (f32, f32),
        along: f32,
        across: f32,
    ) -> Vec<usize> {
        let reach = (along.max(across) / 2.0).ceil() as i64 + 1;
        let (r0, c0) = (centre.0.round() as i64, centre.1.round() as i64);
        let mut cells = Vec::new();
        for r in r0 - reach..=r0 + reach {
            for c in c0 - reach..=c0 + reach {
                if r < 0 || c < 0 || r >= self.side as i64 || c >= self.side as i64 {
                    continue;
                }
                let (dr, dc) = (r as f32 - centre.0, c as f32 - centre.1);
                let a = dr * dir.0 + dc * dir.1;
                let b = -dr * dir.1 + dc * dir.0;
                if a.abs() <= along / 2.0 && b.abs() <= across / 2.0 {
                    cells.push(r as usize * self.side + c as usize);
                }
            }
        }
        cells
    }

    fn max_height(&self, cells: &[usize]) -> f32 {
        cells.iter().map(|&k| self.height[k]).fold(0.0, f32::max)
    }
}

/// Direction (rows, cols) of rotation index `k` (θ from +col towards +row).
fn direction(k: usize) -> (f32, f32) {
    let th = opg_actor::sim::primitives::rotation_angle(k);
    (th.sin(), th.cos())
}

/// The rotation index nearest the direction (dr, dc).
fn rotation_towards(dr: f32, dc: f32) -> usize {
    let step = std::f32::consts::TAU / ROTATIONS as f32;
    ((dr.atan2(dc).rem_euclid(std::f32::consts::TAU) / step).round() as usize) % ROTATIONS
}

fn centroid(cells: &[usize], side: usize) -> (f32, f32) {
    let n = cells.len().max(1) as f32;
    let (sr, sc) = cells.iter().fold((0.0, 0.0), |(r, c), &k| {
        (r + (k / side) as f32, c + (k % side) as f32)
    });
    (sr / n, sc / n)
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
        let grid = Grid {
            side: hm.size,
            resolution: hm.resolution,
            height: &hm.height,
            ids: &hm.ids,
        };
        let side = grid.side;
        let target = s.target as u16;
        let mut mask: Vec<usize> = (0..side * side)
            .filter(|&k| view.amodal_heightmap[k])
            .collect();
        if mask.is_empty() {
            mask = (0..side * side)
                .filter(|&k| grid.ids[k] == target)
                .collect();
        }
        if mask.is_empty() {
            // Nothing of the target is seen: push through the middle of the workspace.
            return Ok(Action {
                primitive: Primitive::Push,
                row: side / 2,
                col: side / 4,
                rotation: 0,
            });
        }
        let (cr, cc) = centroid(&mask, side);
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
        let g = &s.config.sim.grasp;
        let grasp_z = (top - g.depth_below_surface).max(g.min_grasp_height);
        let tips = grasp_z - g.tip_below_grasp_point;
        let cells = |m: f32| m / grid.resolution;
        let offset = cells(g.opening / 2.0 + g.finger_thickness / 2.0);
        let axes: Vec<(usize, f32, Vec<usize>)> = (0..ROTATIONS / 2)
            .map(|k| {
                let d = direction(k);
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
        let (best_k, clearance, footprint) = axes
            .iter()
            .max_by(|a, b| a.1.total_cmp(&b.1).then(b.0.cmp(&a.0)))
            .expect("8 axes");
        let covering = |cells: &[usize]| -> Vec<(u16, usize)> {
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
        };
        let over_mask = covering(&mask);
        let covered = over_mask.iter().map(|c| c.1).sum::<usize>() as f32 / mask.len() as f32;
        let clear = *clearance >= -MIN_CLEARANCE_M;
        let uncovered = covered < MAX_COVERED || self.stuck >= 2;
        if clear && uncovered && !last_grasp_failed {
            return Ok(Action {
                primitive: Primitive::Grasp,
                row: point / side,
                col: point % side,
                rotation: *best_k,
            });
        }

        // Push the most covering (or most blocking) neighbour away from the target.
        let blocking: Vec<usize> = footprint
            .iter()
            .copied()
            .filter(|&k| grid.height[k] > tips)
            .collect();
        let mut candidates: Vec<u16> = over_mask.iter().map(|c| c.0).collect();
        for (id, _) in covering(&blocking) {
            if !candidates.contains(&id) {
                candidates.push(id);
            }
        }
        let neighbour = (!candidates.is_empty()).then(|| candidates[self.stuck % candidates.len()]);
        let Some(neighbour) = neighbour else {
            // Nothing to move: push the target itself along the best axis, from its side.
            let d = direction(*best_k);
            let start = (pr - d.0 * cells(0.05), pc - d.1 * cells(0.05));
            return Ok(push_from(start, *best_k, side));
        };
        let theirs: Vec<usize> = (0..side * side)
            .filter(|&k| grid.ids[k] == neighbour)
            .collect();
        let (nr, nc) = centroid(&theirs, side);
        let (mut dr, mut dc) = (nr - cr, nc - cc);
        let len = (dr * dr + dc * dc).sqrt();
        if len < 1e-3 {
            (dr, dc) = direction(*best_k);
        } else {
            (dr, dc) = (dr / len, dc / len);
        }
        // The neighbour's extent towards the target, from its centroid.
        let back = theirs
            .iter()
            .map(|&k| -(((k / side) as f32 - nr) * dr + ((k % side) as f32 - nc) * dc))
            .fold(0.0, f32::max);
        let mut heights: Vec<f32> = theirs.iter().map(|&k| grid.height[k]).collect();
        heights.sort_by(f32::total_cmp);
        let low = heights.get(heights.len() / 2).copied().unwrap_or(0.0) / 2.0;
        let at = |lead: f32| (nr - dr * lead, nc - dc * lead);
        let height_at = |(r, c): (f32, f32)| {
            let clamp = |x: f32| x.round().clamp(0.0, side as f32 - 1.0) as usize;
            grid.height[clamp(r) * side + clamp(c)]
        };
        let leads: Vec<f32> = (0..=((PUSH_SEARCH_M - PUSH_LEAD_M) / 0.005).round() as usize)
            .map(|i| back + cells(PUSH_LEAD_M + 0.005 * i as f32))
            .collect();
        let lead = leads
            .iter()
            .copied()
            .find(|&l| height_at(at(l)) < low)
            .unwrap_or_else(|| {
                leads
                    .iter()
                    .copied()
                    .min_by(|&a, &b| height_at(at(a)).total_cmp(&height_at(at(b))))
                    .expect("at least one lead")
            });
        Ok(push_from(at(lead), rotation_towards(dr, dc), side))
    }
}

/// A push from a (fractional) cell, clamped into the grid.
fn push_from(start: (f32, f32), rotation: usize, side: usize) -> Action {
    let clamp = |x: f32| x.round().clamp(0.0, side as f32 - 1.0) as usize;
    Action {
        primitive: Primitive::Push,
        row: clamp(start.0),
        col: clamp(start.1),
        rotation,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rotations_and_directions_agree() {
        for k in 0..ROTATIONS {
            let (dr, dc) = direction(k);
            assert_eq!(rotation_towards(dr, dc), k);
        }
        assert_eq!(rotation_towards(0.0, 1.0), 0, "+col is θ = 0");
        assert_eq!(rotation_towards(1.0, 0.0), 4, "+row is θ = 90°");
    }

    #[test]
    fn an_isolated_cube_is_grasped_at_once_and_a_covered_one_is_uncovered_first() {
        use opg_actor::evaluate::{play, TrialEnd, TrialLimits, TrialScene};
        use opg_actor::sim::{parse_case, Perception, Simulator};
        let config = opg_common::Config::default();
        let perception = Perception::new(&config.sim);
        let limits = TrialLimits {
            max_actions: 10,
            max_consecutive_failures: 5,
        };
        let masks = MaskSource::Oracle;
        let scene = |text: &str| {
            let case = parse_case("t", text, &config.sim.workspace).unwrap();
            let mut sim = Simulator::from_case(&config.sim, &case).unwrap();
            sim.settle();
            TrialScene {
                sim,
                target: 0,
                initial_occlusion: 0.0,
            }
        };
        let alone = scene("red 4.obj -0.5 0.0 0.0255 0 0 0\n");
        let r = play(
            &config,
            &perception,
            alone,
            limits,
            &mut Heuristic::new(&masks),
        )
        .unwrap();
        assert_eq!((r.end, r.attempts()), (TrialEnd::Retrieved, 1), "{r:?}");
        // A flat block lying on the cube (occlusion 0.86): the first action is a push.
        let covered = scene("red 4.obj -0.5 0.0 0.0255 0 0 0\nblock 0.obj -0.5 0.0 0.075 0 0 0\n");
        let r = play(
            &config,
            &perception,
            covered,
            limits,
            &mut Heuristic::new(&masks),
        )
        .unwrap();
        assert_eq!(r.actions[0].primitive, Primitive::Push, "{r:?}");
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
        };
        // 5 cells along +col, 1 across: one row.
        let cells = grid.rectangle((10.0, 10.0), (0.0, 1.0), 4.0, 0.5);
        assert_eq!(cells, (8..=12).map(|c| 10 * 20 + c).collect::<Vec<_>>());
        let cells = grid.rectangle((10.0, 10.0), (1.0, 0.0), 4.0, 0.5);
        assert_eq!(cells, (8..=12).map(|r| r * 20 + 10).collect::<Vec<_>>());
    }
}
