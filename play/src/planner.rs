//! The planner: a search policy with privileged access to the simulator (issue #16). It reads
//! the exact state — poses, the target's exact amodal mask, the heightmap's object ids — and
//! decides by trying candidate actions on clones of the scene ([`Simulator::clone`] is the same
//! simulation, bit for bit, so what a clone shows is what the real scene will do).
//!
//! On each state, at most `planner.depth` primitives ahead:
//! 1. **Grasps now**: candidate cells on and around the target's amodal mask (every
//!    `grasp_stride_cells` cells, up to `grasp_ring_cells` outside it) at every closing axis
//!    (k and k + 8 are the same parallel-jaw grasp, so 8), most promising first — fingertips
//!    clear of what stands beside the target, the axis across the target's narrow side, near
//!    its middle. The first that retrieves the target on a clone is the action.
//! 2. **A push, then grasps** (depth ≥ 2): pushes that start on free ground beside each of the
//!    target's neighbours (the ones covering its mask first) and beside the target itself, in
//!    the 16 directions, those moving a neighbour away from the target first. Each is played on
//!    a clone, the clone observed, and its best grasps tried there; the first push after which
//!    a grasp retrieves the target is the action, and that grasp is kept as the plan.
//! 3. Depth 3 adds a second push before the grasps.
//!
//! The proposer's action (the scripted heuristic's, in `opg-eval`) is always the first
//! candidate of its kind. When nothing retrieves the target within the budget, the action is
//! the push whose outcome looks best — the target least occluded and its best grasp clearest —
//! among those that moved something, else the proposer's action.
//!
//! The budget is counted in simulated primitives (`[planner]`), never in time, so a decision
//! depends only on the state: results are the same whatever the machine or worker count.

use std::sync::{Arc, Mutex};
use std::time::Instant;

use opg_common::config::{Config, PlannerConfig};
use serde::Serialize;

use crate::evaluate::{TrialPolicy, TrialState};
use crate::grid::{centroid, Grid};
use opg_sim::{
    Action, Heightmap, ObjectMasks, Observation, Outcome, Perception, Primitive, SimError,
    Simulator, NO_OBJECT,
};

/// Fingertips this far below the highest cell of a finger footprint still count as clear, m
/// (the fingers stop on what they meet; a few millimetres is still a grasp).
const CLEAR_BELOW_M: f32 = 0.004;
/// A push starts where the fingertip's footprint is lower than this: free ground, m.
const FREE_GROUND_M: f32 = 0.006;
/// Margin between a pushed object's edge and the fingertip's, m.
const PUSH_LEAD_M: f32 = 0.004;
/// How far beyond that the start may slide to find free ground, m.
const PUSH_SEARCH_M: f32 = 0.04;
/// Objects with a cell this close to the target's mask are its neighbours, m.
const NEIGHBOUR_REACH_M: f32 = 0.04;

/// What one decision cost.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct DecisionCost {
    /// Primitives simulated on clones.
    pub primitives: u32,
    /// Of those, at each depth (1, 2, 3).
    pub per_depth: [u32; 3],
    /// Wall-clock seconds (reported apart from results, which stay machine-independent).
    pub seconds: f64,
    /// Whether it found a sequence that retrieves the target.
    pub found: bool,
}

/// Where decision costs go (shared by the workers of a run).
pub type CostLog = Arc<Mutex<Vec<DecisionCost>>>;

/// The planner as a [`TrialPolicy`]. One per trial.
#[allow(missing_debug_implementations)] // holds the proposer
pub struct Planner<'a> {
    config: PlannerConfig,
    proposer: Option<Box<dyn TrialPolicy + 'a>>,
    /// The rest of a sequence found on clones; the scene follows it exactly.
    plan: Vec<Action>,
    costs: Option<CostLog>,
}

impl<'a> Planner<'a> {
    /// A planner under `config.planner`; `proposer`'s action is always a candidate; each
    /// decision's cost goes to `costs`.
    pub fn new(
        config: &Config,
        proposer: Option<Box<dyn TrialPolicy + 'a>>,
        costs: Option<CostLog>,
    ) -> Self {
        Planner {
            config: config.planner.clone(),
            proposer,
            plan: Vec::new(),
            costs,
        }
    }
}

impl TrialPolicy for Planner<'_> {
    fn act(&mut self, s: &TrialState<'_>) -> Result<Action, SimError> {
        let started = Instant::now();
        // The proposer acts on every state so that its own bookkeeping keeps up.
        let proposal = match &mut self.proposer {
            Some(p) => Some(p.act(s)?),
            None => None,
        };
        let mut search = Search {
            config: s.config,
            planner: &self.config,
            perception: s.perception,
            target: s.target,
            per_depth: [0; 3],
        };
        let mut found = false;
        let action = match self.plan.first().copied() {
            // A kept plan: verify its next step on a clone (one primitive), as the scene may
            // only differ from the clone's if something outside the planner changed it.
            Some(next) if search.verify(s.sim, s.obs, next, self.plan.len() == 1)? => {
                found = true;
                self.plan.remove(0);
                next
            }
            _ => {
                self.plan.clear();
                let node = search.explore(s.sim, s.obs, s.truth, 0, proposal)?;
                match node.plan {
                    Some(mut plan) => {
                        found = true;
                        let first = plan.remove(0);
                        self.plan = plan;
                        first
                    }
                    None => node
                        .fallback
                        .map(|(a, _)| a)
                        .or(proposal)
                        .unwrap_or_else(|| search.any_push(s.obs)),
                }
            }
        };
        if let Some(log) = &self.costs {
            let cost = DecisionCost {
                primitives: search.per_depth.iter().sum(),
                per_depth: search.per_depth,
                seconds: started.elapsed().as_secs_f64(),
                found,
            };
            log.lock().expect("cost log").push(cost);
        }
        Ok(action)
    }
}

/// What a search from one state found.
struct Node {
    /// Actions that retrieve the target, the last a grasp.
    plan: Option<Vec<Action>>,
    /// Without a plan: the best push that moved something and its state's value.
    fallback: Option<(Action, f32)>,
    /// The value of the state itself.
    value: f32,
}

/// One decision's search.
struct Search<'c> {
    config: &'c Config,
    planner: &'c PlannerConfig,
    perception: &'c Perception,
    target: usize,
    per_depth: [u32; 3],
}

impl Search<'_> {
    /// Plays `action` on a clone of `sim` (booked at `level`).
    fn try_on_clone(
        &mut self,
        sim: &Simulator,
        obs: &Observation,
        action: Action,
        level: usize,
    ) -> Result<(Simulator, Outcome), SimError> {
        self.per_depth[level.min(2)] += 1;
        let mut clone = sim.clone();
        let outcome = clone.execute(action, &obs.heightmap)?;
        Ok((clone, outcome))
    }

    /// Whether a kept plan's next action still does what it did on the clone: a final grasp
    /// still retrieves the target; a push still leaves it in the scene.
    fn verify(
        &mut self,
        sim: &Simulator,
        obs: &Observation,
        action: Action,
        last: bool,
    ) -> Result<bool, SimError> {
        let (clone, outcome) = self.try_on_clone(sim, obs, action, 0)?;
        Ok(match action.primitive {
            Primitive::Grasp => last && outcome.grasped == Some(self.target),
            Primitive::Push => !last && clone.in_scene().any(|i| i == self.target),
        })
    }

    /// Searches from a state `level` primitives ahead of the real one.
    fn explore(
        &mut self,
        sim: &Simulator,
        obs: &Observation,
        truth: &ObjectMasks,
        level: usize,
        proposal: Option<Action>,
    ) -> Result<Node, SimError> {
        let p = self.planner;
        // Only the first level's counts scale: every deeper level hangs off its pushes, so
        // each depth's total grows by `budget_scale` (not by its square or cube).
        let (grasps, pushes) = if level == 0 {
            (p.scaled(p.grasps), p.scaled(p.pushes))
        } else {
            (p.grasps_after_push as usize, p.pushes_after_push as usize)
        };
        let geometry = Geometry::new(self.config, &obs.heightmap, &truth.amodal_heightmap.bits);
        let mut grasp_list = geometry.grasp_candidates(
            self.target,
            p.grasp_stride_cells as usize,
            p.grasp_ring_cells as usize,
        );
        let value = state_value(truth, grasp_list.first().map(|g| g.1));
        if let Some(a) = proposal.filter(|a| a.primitive == Primitive::Grasp) {
            grasp_list.insert(0, (a, 0.0));
        }
        for &(action, _) in grasp_list.iter().take(grasps) {
            let (_, outcome) = self.try_on_clone(sim, obs, action, level)?;
            if outcome.grasped == Some(self.target) {
                return Ok(Node {
                    plan: Some(vec![action]),
                    fallback: None,
                    value,
                });
            }
        }
        let deeper = level + 1 < self.planner.depth as usize;
        if !deeper {
            return Ok(Node {
                plan: None,
                fallback: None,
                value,
            });
        }
        let mut push_list = geometry.push_candidates(self.target);
        if let Some(a) = proposal.filter(|a| a.primitive == Primitive::Push) {
            push_list.insert(0, a);
        }
        let mut fallback: Option<(Action, f32)> = None;
        for &action in push_list.iter().take(pushes) {
            let (clone, outcome) = self.try_on_clone(sim, obs, action, level)?;
            if !clone.in_scene().any(|i| i == self.target) {
                continue; // the target was pushed out
            }
            if outcome.moved.is_empty() && outcome.left_workspace.is_empty() {
                continue; // moved nothing: a failed action
            }
            let next_obs = self.perception.observe(&clone);
            let next_truth = self.perception.masks(&clone, &next_obs, self.target)?;
            let node = self.explore(&clone, &next_obs, &next_truth, level + 1, None)?;
            if let Some(rest) = node.plan {
                let mut plan = vec![action];
                plan.extend(rest);
                return Ok(Node {
                    plan: Some(plan),
                    fallback: None,
                    value,
                });
            }
            let reached = node.fallback.map_or(node.value, |f| f.1.max(node.value));
            if fallback.is_none_or(|(_, v)| reached > v) {
                fallback = Some((action, reached));
            }
        }
        Ok(Node {
            plan: None,
            fallback,
            value,
        })
    }

    /// A push that moves something somewhere, for a state with no candidate at all: through
    /// the tallest cell of the heightmap, from its −x side.
    fn any_push(&self, obs: &Observation) -> Action {
        let hm = &obs.heightmap;
        let k = (0..hm.height.len())
            .max_by(|&a, &b| hm.height[a].total_cmp(&hm.height[b]).then(b.cmp(&a)))
            .unwrap_or(0);
        let side = hm.size;
        Action::at(Primitive::Push, k / side, (k % side).saturating_sub(15), 0)
    }
}

/// How promising a state looks when no plan was found: the less the target is occluded and
/// the clearer its best grasp, the better.
fn state_value(truth: &ObjectMasks, best_grasp_score: Option<f32>) -> f32 {
    (1.0 - truth.occlusion_ratio) + 0.5 * best_grasp_score.unwrap_or(-1.0).clamp(-1.0, 1.0)
}

/// The heightmap geometry candidates are made from.
struct Geometry<'h> {
    grid: Grid<'h>,
    side: usize,
    height: &'h [f32],
    ids: &'h [u16],
    mask: Vec<usize>,
    in_mask: &'h [bool],
    grasp: &'h opg_common::config::GraspConfig,
    push: &'h opg_common::config::PushConfig,
}

impl<'h> Geometry<'h> {
    fn new(config: &'h Config, hm: &'h Heightmap, in_mask: &'h [bool]) -> Self {
        Geometry {
            grid: Grid::of(hm, config.sim.rotations),
            side: hm.size,
            height: &hm.height,
            ids: &hm.ids,
            mask: (0..in_mask.len()).filter(|&k| in_mask[k]).collect(),
            in_mask,
            grasp: &config.sim.grasp,
            push: &config.sim.push,
        }
    }

    fn cells(&self, metres: f32) -> f32 {
        metres / self.grid.resolution
    }

    /// The highest cell of the rectangle centred at (row, col), `along` cells long along
    /// direction `dir` and `across` cells wide; `None` if it leaves the grid.
    fn rectangle_max(
        &self,
        centre: (f32, f32),
        dir: (f32, f32),
        along: f32,
        across: f32,
    ) -> Option<f32> {
        let corner = along.hypot(across) / 2.0;
        self.grid.inside(centre, corner).then(|| {
            self.grid
                .max_height(&self.grid.rectangle(centre, dir, along, across))
        })
    }

    /// The target's principal narrow direction in the grid (rows, cols): the minor axis of
    /// its mask's second moments.
    fn minor_axis(&self) -> (f32, f32) {
        let (cr, cc) = centroid(&self.mask, self.side);
        let (mut srr, mut scc, mut src) = (0.0f32, 0.0f32, 0.0f32);
        for &k in &self.mask {
            let (r, c) = ((k / self.side) as f32 - cr, (k % self.side) as f32 - cc);
            srr += r * r;
            scc += c * c;
            src += r * c;
        }
        // The major axis angle from +col; the minor is perpendicular.
        let major = 0.5 * (2.0 * src).atan2(scc - srr);
        let minor = major + std::f32::consts::FRAC_PI_2;
        (minor.sin(), minor.cos())
    }

    /// The rows and columns the target mask spans: (first row, last row, first column, last
    /// column); call it on a non-empty mask.
    fn mask_bounds(&self) -> (usize, usize, usize, usize) {
        let side = self.side;
        let rows = self.mask.iter().map(|&k| k / side);
        let cols = self.mask.iter().map(|&k| k % side);
        (
            rows.clone().min().unwrap_or(0),
            rows.max().unwrap_or(0),
            cols.clone().min().unwrap_or(0),
            cols.max().unwrap_or(0),
        )
    }

    /// Grasp candidates (action, score), best first.
    fn grasp_candidates(&self, target: usize, stride: usize, ring: usize) -> Vec<(Action, f32)> {
        if self.mask.is_empty() {
            return Vec::new();
        }
        let side = self.side;
        let (cr, cc) = centroid(&self.mask, side);
        let minor = self.minor_axis();
        // Cells on the stride grid within `ring` cells (Chebyshev) of the mask.
        let (r_lo, r_hi, c_lo, c_hi) = self.mask_bounds();
        let near_mask = |r: usize, c: usize| {
            let (r0, r1) = (r.saturating_sub(ring), (r + ring).min(side - 1));
            let (c0, c1) = (c.saturating_sub(ring), (c + ring).min(side - 1));
            (r0..=r1).any(|rr| (c0..=c1).any(|cc| self.in_mask[rr * side + cc]))
        };
        let mut tops: Vec<f32> = self
            .mask
            .iter()
            .filter(|&&k| self.ids[k] == target as u16)
            .map(|&k| self.height[k])
            .collect();
        tops.sort_by(f32::total_cmp);
        let top = tops.get(tops.len() / 2).copied();
        let g = self.grasp;
        let offset = self.cells(g.opening / 2.0 + g.finger_thickness / 2.0);
        let mut out = Vec::new();
        let start_r = r_lo.saturating_sub(ring) / stride * stride;
        let start_c = c_lo.saturating_sub(ring) / stride * stride;
        for r in (start_r..=(r_hi + ring).min(side - 1)).step_by(stride) {
            for c in (start_c..=(c_hi + ring).min(side - 1)).step_by(stride) {
                if !near_mask(r, c) {
                    continue;
                }
                let local = top
                    .unwrap_or(self.height[r * side + c])
                    .max(self.height[r * side + c]);
                let tips = (local - g.depth_below_surface).max(g.min_grasp_height)
                    - g.tip_below_grasp_point;
                let distance = ((r as f32 - cr).powi(2) + (c as f32 - cc).powi(2)).sqrt();
                for k in 0..self.grid.rotations / 2 {
                    let d = self.grid.direction(k);
                    let mut highest = 0.0f32;
                    let mut inside = true;
                    for sign in [-1.0, 1.0] {
                        let centre = (
                            r as f32 + sign * offset * d.0,
                            c as f32 + sign * offset * d.1,
                        );
                        match self.rectangle_max(
                            centre,
                            d,
                            self.cells(g.finger_thickness),
                            self.cells(g.finger_width),
                        ) {
                            Some(h) => highest = highest.max(h),
                            None => inside = false,
                        }
                    }
                    if !inside {
                        continue;
                    }
                    let clearance = tips - highest;
                    let align = (d.0 * minor.0 + d.1 * minor.1).abs();
                    let score = (clearance >= -CLEAR_BELOW_M) as u8 as f32
                        + 0.2 * (clearance / 0.02).clamp(-1.0, 1.0)
                        + 0.5 * align
                        - 0.02 * distance
                        + 0.1 * self.in_mask[r * side + c] as u8 as f32;
                    out.push((Action::at(Primitive::Grasp, r, c, k), score));
                }
            }
        }
        out.sort_by(|a, b| {
            b.1.total_cmp(&a.1)
                .then((a.0.row, a.0.col, a.0.rotation).cmp(&(b.0.row, b.0.col, b.0.rotation)))
        });
        out
    }

    /// Push candidates, best first: for the target's neighbours (most covering, then nearest)
    /// and the target itself, from free ground behind the object in each direction; round-robin
    /// over objects so that every neighbour's best direction comes before any second best.
    fn push_candidates(&self, target: usize) -> Vec<Action> {
        if self.mask.is_empty() {
            return Vec::new();
        }
        let side = self.side;
        let reach = self.cells(NEIGHBOUR_REACH_M).ceil() as usize;
        let t = target as u16;
        // Neighbours: (id, cells of the mask it covers, cells near the mask).
        let mut near: std::collections::BTreeMap<u16, (usize, usize)> = Default::default();
        let (r_lo, r_hi, c_lo, c_hi) = self.mask_bounds();
        for &k in &self.mask {
            let id = self.ids[k];
            if id != t && id != NO_OBJECT {
                near.entry(id).or_default().0 += 1;
            }
        }
        for r in r_lo.saturating_sub(reach)..=(r_hi + reach).min(side - 1) {
            for c in c_lo.saturating_sub(reach)..=(c_hi + reach).min(side - 1) {
                let id = self.ids[r * side + c];
                if id != t && id != NO_OBJECT {
                    near.entry(id).or_default().1 += 1;
                }
            }
        }
        let mut objects: Vec<(u16, usize, usize)> = near
            .into_iter()
            .map(|(id, (cover, close))| (id, cover, close))
            .collect();
        objects.sort_by(|a, b| (b.1, b.2, a.0).cmp(&(a.1, a.2, b.0)));
        let (tr, tc) = centroid(&self.mask, side);
        let mut per_object: Vec<Vec<(Action, f32)>> = Vec::new();
        for &(id, _, _) in &objects {
            per_object.push(self.pushes_of(id, Some((tr, tc))));
        }
        // The target itself: out of its gap, in any direction.
        per_object.push(self.pushes_of(t, None));
        let mut out = Vec::new();
        let longest = per_object.iter().map(Vec::len).max().unwrap_or(0);
        for rank in 0..longest {
            for list in &per_object {
                if let Some(&(a, _)) = list.get(rank) {
                    out.push(a);
                }
            }
        }
        out
    }

    /// Pushes of object `id` from free ground behind it, one per direction that has such a
    /// start, best first: away from `from` (the target's centroid) for a neighbour; for the
    /// target, in any direction, the ones with most free room first.
    fn pushes_of(&self, id: u16, from: Option<(f32, f32)>) -> Vec<(Action, f32)> {
        let side = self.side;
        let cells: Vec<usize> = (0..side * side).filter(|&k| self.ids[k] == id).collect();
        if cells.is_empty() {
            return Vec::new();
        }
        let (nr, nc) = centroid(&cells, side);
        let tip = self.cells(self.push.tip_width);
        let mut out = Vec::new();
        for k in 0..self.grid.rotations {
            let d = self.grid.direction(k);
            let score = match from {
                Some((tr, tc)) => {
                    let (ar, ac) = (nr - tr, nc - tc);
                    let len = (ar * ar + ac * ac).sqrt().max(1e-3);
                    (d.0 * ar + d.1 * ac) / len
                }
                None => 0.0,
            };
            // The object's extent behind its centroid along −d.
            let back = cells
                .iter()
                .map(|&c| -(((c / side) as f32 - nr) * d.0 + ((c % side) as f32 - nc) * d.1))
                .fold(0.0, f32::max);
            let first = back + tip / 2.0 + self.cells(PUSH_LEAD_M);
            let steps = (self.cells(PUSH_SEARCH_M) / 2.0).ceil() as usize;
            let start = (0..=steps)
                .map(|i| first + 2.0 * i as f32)
                .find_map(|lead| {
                    let at = (nr - d.0 * lead, nc - d.1 * lead);
                    let h = self.rectangle_max(at, d, tip, tip)?;
                    (h < FREE_GROUND_M).then_some((at, lead))
                });
            let Some((at, lead)) = start else { continue };
            let score = match from {
                Some(_) => score - 0.002 * (lead - first),
                None => -0.002 * (lead - first),
            };
            out.push((
                Action::at(
                    Primitive::Push,
                    at.0.round() as usize,
                    at.1.round() as usize,
                    k,
                ),
                score,
            ));
        }
        out.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.rotation.cmp(&b.0.rotation)));
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::evaluate::{play, settled_case_scene, TrialEnd, TrialLimits, TrialRecord};

    const LIMITS: TrialLimits = TrialLimits {
        max_actions: 5,
        max_consecutive_failures: 5,
    };

    /// Plays the settled case `text` under the default config with a planner that logs its
    /// costs; the trial and the cost of each decision.
    fn plan_case(text: &str) -> (TrialRecord, Vec<DecisionCost>) {
        let config = Config::default();
        let perception = Perception::new(&config.sim);
        let log = CostLog::default();
        let mut planner = Planner::new(&config, None, Some(log.clone()));
        let scene = settled_case_scene(&config, text);
        let r = play(&config, &perception, scene, LIMITS, &mut planner).unwrap();
        let costs = log.lock().unwrap().clone();
        (r, costs)
    }

    #[test]
    fn an_isolated_cube_is_grasped_at_once() {
        let (r, costs) = plan_case("red 4.obj -0.5 0.0 0.0255 0 0 0\n");
        assert_eq!((r.end, r.attempts()), (TrialEnd::Retrieved, 1), "{r:?}");
        assert_eq!(costs.len(), 1);
        assert!(costs[0].found && costs[0].per_depth[1] == 0, "{costs:?}");
    }

    #[test]
    fn a_cube_under_a_plank_is_uncovered_then_grasped_by_plan() {
        // A flat block lying across the cube: no grasp of the cube is possible until it moves.
        let (r, costs) =
            plan_case("red 4.obj -0.5 0.0 0.0255 0 0 0\nblock 0.obj -0.5 0.0 0.075 0 0 0\n");
        assert_eq!(r.end, TrialEnd::Retrieved, "{r:?}");
        assert_eq!(r.actions[0].primitive, Primitive::Push, "{r:?}");
        assert!(
            costs[0].found,
            "the first decision found push + grasp: {costs:?}"
        );
        assert_eq!(r.attempts() as usize, costs.len());
    }

    #[test]
    fn the_same_state_gives_the_same_decision_and_budget() {
        let config = Config::default();
        let perception = Perception::new(&config.sim);
        let sim = Simulator::random(&config.sim, 15, opg_sim::Palette::Vpg, 3).unwrap();
        let obs = perception.observe(&sim);
        let target = sim.in_scene().nth(4).unwrap();
        let truth = perception.masks(&sim, &obs, target).unwrap();
        let state = TrialState {
            config: &config,
            perception: &perception,
            sim: &sim,
            obs: &obs,
            truth: &truth,
            target,
            grasp_failures: 0,
            step: 0,
            actions_left: config.eval.max_actions,
        };
        let decide = || {
            let log = CostLog::default();
            let a = Planner::new(&config, None, Some(log.clone()))
                .act(&state)
                .unwrap();
            let c = log.lock().unwrap()[0];
            (a, c.per_depth, c.found)
        };
        assert_eq!(decide(), decide());
    }
}
