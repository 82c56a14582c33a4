//! Evaluation trials (ARCHITECTURE §7) with fixed seeds, so every evaluation point and every method
//! sees the same scenes: a random scene of `objects` blocks, a target (random, or the most
//! occluded), and the greedy policy (ε = 0) until the target is retrieved, `max_actions` pass,
//! or `max_consecutive_failures` actions in a row fail (a grasp that does not retrieve the
//! target, or a push that moves nothing). With `eval.test_time_learning_rate` > 0 the policy
//! learns from each of the trial's own actions as it goes ([`crate::test_time`]).
//!
//! [`play`] keeps that bookkeeping for any [`TrialPolicy`] on any [`TrialScene`]: the
//! learning-curve evaluator plays the trained policy ([`DqnPlayer`]) on random scenes, and
//! `opg-eval` every method on every suite.

use opg_common::config::Config;
use opg_common::coordinator::features_for;
use opg_common::rewards::{reward, td_target};
use opg_common::schedule::Stage;
use opg_common::transition::{Measured, OutcomeFacts};
use opg_policy::input::states_tensor;
use opg_policy::net::best_action;
use opg_policy::restrict::Restrictions;
use opg_policy::Policy;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use tch::Tensor;

use crate::decide::{best_qs, choose, DecisionContext};
use crate::explorer::Explorer;
use crate::repeat_guard::RepeatGuard;
use crate::target_mask::MaskSource;
use crate::test_time::TestTimeLearner;
use opg_sim::masks::{occlusion_stats, OcclusionStats};
use opg_sim::{Action, ObjectMasks, Observation, Perception, Primitive, SimError, Simulator};

/// Which target a trial asks for.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub enum TrialTarget {
    /// A random visible object.
    Random,
    /// The most occluded visible object.
    MostOccluded,
}

/// One protocol.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Protocol {
    /// Objects per scene.
    pub objects: usize,
    /// Target choice.
    pub target: TrialTarget,
    /// Actions per trial at most.
    pub max_actions: u32,
    /// A trial ends after this many failed actions in a row.
    pub max_consecutive_failures: u32,
    /// Trials.
    pub trials: u32,
    /// Seed of trial 0 (trial i uses seed + i).
    pub seed: u64,
}

/// What one trial did.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TrialResult {
    /// Trial index.
    pub trial: u32,
    /// The target was retrieved.
    pub success: bool,
    /// Grasp attempts.
    pub grasps: u32,
    /// Push attempts.
    pub pushes: u32,
    /// Occlusion ratio of the target at the start.
    pub initial_occlusion: f32,
}

/// The protocol's figures.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EvalSummary {
    /// Trials run.
    pub trials: u32,
    /// Fraction of trials that retrieved the target.
    pub success_rate: f64,
    /// Mean grasp + push attempts per trial (all trials).
    pub mean_attempts: f64,
    /// Mean attempts over the successful trials.
    pub mean_attempts_successful: f64,
    /// Every trial.
    pub results: Vec<TrialResult>,
}

/// The greedy decision context of an evaluation under `config`'s rule: the learner's stage,
/// coordinator readiness and T_g, with ε = 0.
pub fn greedy_context(
    config: &Config,
    stage: Stage,
    coordinator_ready: bool,
    t_g: f32,
) -> DecisionContext {
    DecisionContext::new(&config.method, stage, coordinator_ready, 0.0, t_g)
}

/// Trial `index`'s scene (seed `protocol.seed + index`) and its target, as every method and
/// every diagnostic sees them.
pub fn trial_scene(
    config: &Config,
    perception: &Perception,
    protocol: &Protocol,
    index: u32,
) -> Result<(Simulator, OcclusionStats), SimError> {
    let seed = protocol.seed.wrapping_add(index as u64);
    let sim = Simulator::random(&config.sim, protocol.objects, opg_sim::Palette::Vpg, seed)?;
    let obs = perception.observe(&sim);
    let stats: Vec<_> = occlusion_stats(&sim, &perception.camera, &obs.frame)
        .into_iter()
        .filter(|s| s.visible_pixels > 0)
        .collect();
    if stats.is_empty() {
        return Err(SimError::Scene(format!(
            "trial {index}: no object is visible"
        )));
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed);
    let pick = match protocol.target {
        TrialTarget::Random => stats[rng.random_range(0..stats.len())],
        TrialTarget::MostOccluded => *stats
            .iter()
            .max_by(|a, b| a.occlusion_ratio.total_cmp(&b.occlusion_ratio))
            .expect("non-empty"),
    };
    Ok((sim, pick))
}

/// The limits a trial runs under.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct TrialLimits {
    /// Actions at most.
    pub max_actions: u32,
    /// The trial ends after this many failed actions in a row.
    pub max_consecutive_failures: u32,
}

/// The scene a trial starts from and the object it asks for.
#[derive(Debug)]
pub struct TrialScene {
    /// The settled scene.
    pub sim: Simulator,
    /// The target's object index.
    pub target: usize,
    /// The target's occlusion ratio at the start.
    pub initial_occlusion: f32,
}

/// What a trial shows its policy before each action.
#[derive(Debug, Clone, Copy)]
pub struct TrialState<'a> {
    /// The configuration the trial runs under.
    pub config: &'a Config,
    /// Camera and heightmap projector.
    pub perception: &'a Perception,
    /// The scene (policies read only what a robot could sense: `obs`; the scripted baseline
    /// also reads object ids of the heightmap, a perfect instance segmentation).
    pub sim: &'a Simulator,
    /// This action's observation.
    pub obs: &'a Observation,
    /// The simulator's exact masks of the target; a policy perceives them through its own
    /// [`MaskSource`].
    pub truth: &'a ObjectMasks,
    /// The target's object index.
    pub target: usize,
    /// Failed grasps so far (a coordinator feature).
    pub grasp_failures: u32,
    /// Actions so far.
    pub step: u32,
    /// Actions left in the trial's budget, this one included (`u32::MAX` in training, whose
    /// attempts keep their scene when they end).
    pub actions_left: u32,
}

/// A policy under evaluation: one action per state.
pub trait TrialPolicy {
    /// The next action.
    fn act(&mut self, state: &TrialState<'_>) -> Result<Action, SimError>;
}

/// What one action of a trial did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum ActionResult {
    /// A grasp that retrieved the target.
    Retrieved,
    /// A grasp that lifted another object.
    GraspedOther,
    /// A grasp that lifted nothing.
    GraspMissed,
    /// A push that moved at least one object.
    Pushed,
    /// A push that moved nothing.
    PushedNothing,
}

impl ActionResult {
    /// Whether the action counts towards the consecutive-failure limit: a grasp that did not
    /// retrieve the target, or a push that moved nothing.
    pub fn failed(self) -> bool {
        !matches!(self, ActionResult::Retrieved | ActionResult::Pushed)
    }
}

/// One action of a trial.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub struct ActionLog {
    /// Push or grasp.
    pub primitive: Primitive,
    /// Heightmap row.
    pub row: usize,
    /// Heightmap column.
    pub col: usize,
    /// Rotation index.
    pub rotation: usize,
    /// What it did.
    pub result: ActionResult,
}

/// Why a trial ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum TrialEnd {
    /// The target was retrieved.
    Retrieved,
    /// The action limit was reached.
    ActionLimit,
    /// `max_consecutive_failures` actions in a row failed.
    ConsecutiveFailures,
    /// The target left the workspace.
    TargetLost,
}

/// What a trial did, action by action.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TrialRecord {
    /// The target was retrieved.
    pub success: bool,
    /// Why the trial ended.
    pub end: TrialEnd,
    /// Grasp attempts.
    pub grasps: u32,
    /// Push attempts.
    pub pushes: u32,
    /// The target's occlusion ratio at the start.
    pub initial_occlusion: f32,
    /// Every action.
    pub actions: Vec<ActionLog>,
}

impl TrialRecord {
    /// Grasp and push attempts.
    pub fn attempts(&self) -> u32 {
        self.grasps + self.pushes
    }
}

/// Plays one trial (ARCHITECTURE §7): `policy` acts until the target is retrieved or leaves the
/// workspace, `limits.max_actions` pass, or `limits.max_consecutive_failures` actions in a row
/// fail.
pub fn play(
    config: &Config,
    perception: &Perception,
    scene: TrialScene,
    limits: TrialLimits,
    policy: &mut dyn TrialPolicy,
) -> Result<TrialRecord, SimError> {
    let TrialScene {
        mut sim,
        target,
        initial_occlusion,
    } = scene;
    let mut record = TrialRecord {
        success: false,
        end: TrialEnd::ActionLimit,
        grasps: 0,
        pushes: 0,
        initial_occlusion,
        actions: Vec::new(),
    };
    let (mut failures_in_row, mut grasp_failures) = (0, 0);
    for step in 0..limits.max_actions {
        let obs = perception.observe(&sim);
        let truth = perception.masks(&sim, &obs, target)?;
        let state = TrialState {
            config,
            perception,
            sim: &sim,
            obs: &obs,
            truth: &truth,
            target,
            grasp_failures,
            step,
            actions_left: limits.max_actions - step,
        };
        let action = policy.act(&state)?;
        let outcome = sim.execute(action, &obs.heightmap)?;
        let result = match action.primitive {
            Primitive::Grasp => {
                record.grasps += 1;
                match outcome.grasped {
                    Some(i) if i == target => ActionResult::Retrieved,
                    Some(_) => ActionResult::GraspedOther,
                    None => ActionResult::GraspMissed,
                }
            }
            Primitive::Push => {
                record.pushes += 1;
                // Pushed out of the workspace counts as moved.
                if outcome.moved.is_empty() && outcome.left_workspace.is_empty() {
                    ActionResult::PushedNothing
                } else {
                    ActionResult::Pushed
                }
            }
        };
        record.actions.push(ActionLog {
            primitive: action.primitive,
            row: action.row.into(),
            col: action.col.into(),
            rotation: action.rotation.into(),
            result,
        });
        if result == ActionResult::Retrieved {
            record.success = true;
            record.end = TrialEnd::Retrieved;
            break;
        }
        if action.primitive == Primitive::Grasp {
            grasp_failures += 1;
        }
        if !sim.in_scene().any(|i| i == target) {
            record.end = TrialEnd::TargetLost;
            break;
        }
        failures_in_row = if result.failed() {
            failures_in_row + 1
        } else {
            0
        };
        if failures_in_row >= limits.max_consecutive_failures {
            record.end = TrialEnd::ConsecutiveFailures;
            break;
        }
    }
    Ok(record)
}

/// The previous action of a trial, kept for test-time learning until its next state is seen.
struct Pending {
    state: Tensor,
    action: Action,
    inside_amodal: bool,
    occlusion_before: f32,
}

/// The trained DQNs and coordinator as a [`TrialPolicy`]: greedy under `context`, perceiving
/// the target through `masks`, learning from each of its own actions when
/// `eval.test_time_learning_rate` > 0 (on its own copy of the weights: make one per trial).
/// On an empty perceived mask (a hidden target under `learned` or `visible`) it pushes at the
/// push head's argmax, as [`choose`] rules for training too.
#[allow(missing_debug_implementations)] // holds networks and tensors
pub struct DqnPlayer<'a> {
    config: &'a Config,
    policy: &'a Policy,
    learner: Option<TestTimeLearner>,
    masks: &'a MaskSource,
    context: DecisionContext,
    pending: Option<Pending>,
    guard: Option<RepeatGuard>,
    explorer: Option<Explorer>,
}

impl<'a> DqnPlayer<'a> {
    /// A player for one trial.
    pub fn new(
        config: &'a Config,
        policy: &'a Policy,
        masks: &'a MaskSource,
        context: DecisionContext,
    ) -> Self {
        let learner = (config.eval.test_time_learning_rate > 0.0)
            .then(|| TestTimeLearner::new(config, policy));
        DqnPlayer {
            config,
            policy,
            learner,
            masks,
            context,
            pending: None,
            guard: RepeatGuard::new(
                config
                    .method
                    .repeat_guard
                    .then_some(config.method.repeat_guard_cells as usize),
            ),
            explorer: Explorer::for_method(&config.method, config.sim.heightmap_side()),
        }
    }
}

/// Q maps of one state `[1, 5, S, S]`, as the decision reads them.
fn q_maps(config: &Config, policy: &Policy, x: &Tensor) -> Tensor {
    policy.dqn().restricted_maps(x, &Restrictions::of(config))
}

impl TrialPolicy for DqnPlayer<'_> {
    fn act(&mut self, s: &TrialState<'_>) -> Result<Action, SimError> {
        let (config, m, context) = (self.config, &self.config.method, self.context);
        let policy = self.learner.as_ref().map_or(self.policy, |l| l.policy());
        // The exact masks give the test-time learner its rewards; the policy sees `view`.
        let view = self.masks.view(s.perception, s.obs, s.truth)?;
        let state = view.wire_heightmaps(s.obs);
        let x = states_tensor(&[&state], config.network.depth_scale_m, policy.device());
        let mut q = q_maps(config, policy, &x);
        if let (Some(learner), Some(p)) = (&self.learner, self.pending.take()) {
            // The previous action's TD target as the learner would form it (the trial goes on,
            // so it was not terminal), one step, and this state's maps again.
            let (next_push, next_grasp) = best_qs(&q);
            let facts = OutcomeFacts::of(
                p.action.primitive,
                Measured {
                    target_grasped: false,
                    inside_amodal: p.inside_amodal,
                    occlusion_before: p.occlusion_before,
                    occlusion_after: s.truth.occlusion_ratio,
                    // Test-time learning forms OPG's targets; GTI's facts are not measured here.
                    gti: Default::default(),
                },
            );
            let r = reward(&facts, next_grasp, context.t_g, m);
            let y = td_target(r, next_push.max(next_grasp), false, p.action.primitive, m);
            learner.learn(&p.state, &p.action, y);
            q = q_maps(config, policy, &x);
        }
        let side = config.sim.heightmap_side();
        if let Some(guard) = &mut self.guard {
            guard.observe(&s.obs.heightmap.height, side);
            guard.exclude(&mut q);
        }
        let features = features_for(
            m,
            &view.amodal_heightmap,
            &s.obs.heightmap.height,
            side,
            view.occlusion_ratio,
            best_qs(&q),
            s.grasp_failures,
        );
        // A hidden target the mask source cannot see: push (crate::decide's rule), or explore.
        let c = match self.explorer.as_mut().filter(|_| !view.sees_target()) {
            Some(e) => e.explore(
                &q,
                &s.obs.heightmap.height,
                config.sim.push_length_cells(),
                &m.gti,
            ),
            None => choose(policy, &q, &features, view.sees_target(), context, || 1.0),
        };
        // The budget's last actions: a push there cannot be followed by the grasp it enables.
        let action = if s.actions_left <= m.grasp_when_actions_left && view.sees_target() {
            best_action(&q, Primitive::Grasp).action
        } else {
            c.action
        };
        if let Some(guard) = &mut self.guard {
            guard.acted(action, &s.obs.heightmap.height);
        }
        if self.learner.is_some() {
            self.pending = Some(Pending {
                state: x,
                action,
                inside_amodal: s.truth.amodal_heightmap.bits[action.flat_cell(side)],
                occlusion_before: s.truth.occlusion_ratio,
            });
        }
        Ok(action)
    }
}

/// Runs trial `index` of a random protocol with the trained policy; the policy perceives its
/// target through `masks` (`method.amodal`).
pub fn trial(
    config: &Config,
    policy: &Policy,
    masks: &MaskSource,
    context: DecisionContext,
    protocol: &Protocol,
    index: u32,
) -> Result<TrialResult, SimError> {
    let perception = Perception::new(&config.sim);
    let (sim, pick) = trial_scene(config, &perception, protocol, index)?;
    let scene = TrialScene {
        sim,
        target: pick.index,
        initial_occlusion: pick.occlusion_ratio,
    };
    let limits = TrialLimits {
        max_actions: protocol.max_actions,
        max_consecutive_failures: protocol.max_consecutive_failures,
    };
    let mut player = DqnPlayer::new(config, policy, masks, context);
    let record = play(config, &perception, scene, limits, &mut player)?;
    Ok(TrialResult {
        trial: index,
        success: record.success,
        grasps: record.grasps,
        pushes: record.pushes,
        initial_occlusion: record.initial_occlusion,
    })
}

/// Runs every trial of a protocol.
pub fn run(
    config: &Config,
    policy: &Policy,
    masks: &MaskSource,
    context: DecisionContext,
    protocol: &Protocol,
) -> Result<EvalSummary, SimError> {
    let results: Vec<TrialResult> = (0..protocol.trials)
        .map(|i| trial(config, policy, masks, context, protocol, i))
        .collect::<Result<_, _>>()?;
    let n = results.len().max(1) as f64;
    let attempts = |r: &TrialResult| (r.grasps + r.pushes) as f64;
    let successes: Vec<&TrialResult> = results.iter().filter(|r| r.success).collect();
    Ok(EvalSummary {
        trials: protocol.trials,
        success_rate: successes.len() as f64 / n,
        mean_attempts: results.iter().map(attempts).sum::<f64>() / n,
        mean_attempts_successful: if successes.is_empty() {
            f64::NAN
        } else {
            successes.iter().map(|r| attempts(r)).sum::<f64>() / successes.len() as f64
        },
        results,
    })
}

/// A settled case written inline, with object 0 as the target: the fixture of the players'
/// unit tests.
#[cfg(test)]
pub(crate) fn settled_case_scene(config: &Config, text: &str) -> TrialScene {
    let case = opg_sim::parse_case("test", text, &config.sim.workspace).expect("a valid case");
    let mut sim = Simulator::from_case(&config.sim, &case).expect("a valid scene");
    sim.settle();
    TrialScene {
        sim,
        target: 0,
        initial_occlusion: 0.0,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::Device;

    /// A fixed case: the target cube at the workspace centre, a block on the left and a
    /// cube near the right edge.
    const CASE: &str = "\
red 4.obj -0.5 0.0 0.0255 0 0 0
block 4.obj -0.65 0.1 0.0255 0 0 0
block 4.obj -0.31 -0.1 0.0255 0 0 0
";

    /// Plays a fixed list of actions, given as world (x, y) and rotation.
    struct Script(Vec<(Primitive, f32, f32, usize)>);

    impl TrialPolicy for Script {
        fn act(&mut self, s: &TrialState<'_>) -> Result<Action, SimError> {
            let (primitive, x, y, rotation) = self.0[s.step as usize % self.0.len()];
            let (row, col) = s
                .perception
                .projector
                .cell_of(x, y)
                .expect("in the workspace");
            Ok(Action::at(primitive, row, col, rotation))
        }
    }

    fn play_script(target: usize, limits: (u32, u32), script: Script) -> TrialRecord {
        let config = Config::default();
        let case = opg_sim::parse_case("fixed", CASE, &config.sim.workspace).unwrap();
        let mut sim = Simulator::from_case(&config.sim, &case).unwrap();
        sim.settle();
        let perception = Perception::new(&config.sim);
        let scene = TrialScene {
            sim,
            target,
            initial_occlusion: 0.0,
        };
        let limits = TrialLimits {
            max_actions: limits.0,
            max_consecutive_failures: limits.1,
        };
        let mut script = script;
        play(&config, &perception, scene, limits, &mut script).unwrap()
    }

    use Primitive::{Grasp, Push};
    /// A push in the far corner, away from the workspace: moves nothing.
    const NOTHING: (Primitive, f32, f32, usize) = (Push, -0.72, -0.22, 8);
    /// A grasp on the empty table.
    const MISS: (Primitive, f32, f32, usize) = (Grasp, -0.6, -0.15, 0);
    /// A grasp across the target cube.
    const TAKE: (Primitive, f32, f32, usize) = (Grasp, -0.5, 0.0, 0);
    /// A push of the left block along +x.
    const SHOVE: (Primitive, f32, f32, usize) = (Push, -0.69, 0.1, 0);

    #[test]
    fn a_trial_ends_on_success_counting_every_attempt() {
        let r = play_script(0, (5, 5), Script(vec![NOTHING, MISS, TAKE, NOTHING]));
        assert!(r.success);
        assert_eq!(r.end, TrialEnd::Retrieved);
        assert_eq!((r.pushes, r.grasps, r.attempts()), (1, 2, 3));
        let results: Vec<ActionResult> = r.actions.iter().map(|a| a.result).collect();
        assert_eq!(
            results,
            [
                ActionResult::PushedNothing,
                ActionResult::GraspMissed,
                ActionResult::Retrieved
            ]
        );
        assert_eq!((r.actions[2].row, r.actions[2].col), (112, 111));
    }

    #[test]
    fn a_trial_ends_at_the_action_limit_or_after_five_failures_in_a_row() {
        let r = play_script(0, (3, 5), Script(vec![NOTHING]));
        assert_eq!(
            (r.end, r.attempts(), r.success),
            (TrialEnd::ActionLimit, 3, false)
        );
        let r = play_script(0, (10, 5), Script(vec![NOTHING, MISS]));
        assert_eq!(
            (r.end, r.pushes, r.grasps),
            (TrialEnd::ConsecutiveFailures, 3, 2)
        );
        // A push that moves something breaks the run of failures: 4 + 1 + 5 = 10 actions.
        let mut steps = vec![NOTHING; 4];
        steps.push(SHOVE);
        steps.extend([NOTHING; 5]);
        let r = play_script(0, (20, 5), Script(steps));
        assert_eq!(r.actions[4].result, ActionResult::Pushed);
        assert_eq!((r.end, r.attempts()), (TrialEnd::ConsecutiveFailures, 10));
    }

    #[test]
    fn a_trial_ends_when_the_target_leaves_the_workspace() {
        // The right cube (x = -0.31, 3.4 cm from the edge) pushed along +x.
        let r = play_script(2, (5, 5), Script(vec![(Push, -0.35, -0.1, 0)]));
        assert_eq!(
            (r.end, r.attempts(), r.success),
            (TrialEnd::TargetLost, 1, false)
        );
        assert_eq!(r.actions[0].result, ActionResult::Pushed);
    }

    #[test]
    fn the_trained_player_pushes_for_a_target_its_mask_does_not_show() {
        // GTI's exploration-00 hides its target under a pile; under `visible` the perceived
        // mask is empty, and a policy whose grasp head says grasp (T_g = −∞) pushes anyway.
        let config = Config::default();
        let text = include_str!("../../data/gti/preset/exploration-00.txt");
        let case = opg_sim::parse_case("exploration-00", text, &config.sim.workspace).unwrap();
        let target = case.target.unwrap();
        let mut sim = Simulator::from_case(&config.sim, &case).unwrap();
        sim.settle();
        tch::manual_seed(0);
        let policy = Policy::new(&config.network, config.sim.action_space(), Device::Cpu);
        let perception = Perception::new(&config.sim);
        let limits = TrialLimits {
            max_actions: 1,
            max_consecutive_failures: 5,
        };
        let context = greedy_context(&config, Stage::EpsilonGreedy, false, f32::NEG_INFINITY);
        for (masks, pushes) in [(MaskSource::Visible, true), (MaskSource::Oracle, false)] {
            let scene = TrialScene {
                sim: sim.clone(),
                target,
                initial_occlusion: 1.0,
            };
            let mut player = DqnPlayer::new(&config, &policy, &masks, context);
            let r = play(&config, &perception, scene, limits, &mut player).unwrap();
            assert_eq!(
                r.actions[0].primitive == Primitive::Push,
                pushes,
                "{:?}: {r:?}",
                masks.mode()
            );
        }
    }

    #[test]
    fn the_trained_player_grasps_on_the_last_actions_of_its_budget() {
        // T_g = +∞ and no coordinator yet: the greedy rule says push at every action, until
        // the budget's last `grasp_when_actions_left` actions.
        let mut config = Config::default();
        let case = opg_sim::parse_case("fixed", CASE, &config.sim.workspace).unwrap();
        let mut sim = Simulator::from_case(&config.sim, &case).unwrap();
        sim.settle();
        tch::manual_seed(0);
        let policy = Policy::new(&config.network, config.sim.action_space(), Device::Cpu);
        let perception = Perception::new(&config.sim);
        let limits = TrialLimits {
            max_actions: 4,
            max_consecutive_failures: 10,
        };
        let context = greedy_context(&config, Stage::EpsilonGreedy, false, f32::INFINITY);
        for (left, expected) in [(0, "pppp"), (1, "pppg"), (2, "ppgg")] {
            config.method.grasp_when_actions_left = left;
            let scene = TrialScene {
                sim: sim.clone(),
                target: 0,
                initial_occlusion: 0.0,
            };
            let mut player = DqnPlayer::new(&config, &policy, &MaskSource::Oracle, context);
            let r = play(&config, &perception, scene, limits, &mut player).unwrap();
            let played: String = r
                .actions
                .iter()
                .map(|a| {
                    if a.primitive == Primitive::Push {
                        'p'
                    } else {
                        'g'
                    }
                })
                .collect();
            // A grasp that retrieves the target ends the trial early.
            assert!(
                expected.starts_with(&played) && (played.len() == 4 || r.success),
                "grasp_when_actions_left = {left}: {played} ({r:?})"
            );
            assert_eq!(
                played.matches('g').count() > 0,
                left > 0,
                "{left}: {played}"
            );
        }
    }

    #[test]
    fn test_time_learning_keeps_trials_independent_and_the_base_policy_unchanged() {
        let mut config = Config::default();
        config.eval.test_time_learning_rate = 0.01;
        tch::manual_seed(0);
        let policy = Policy::new(&config.network, config.sim.action_space(), Device::Cpu);
        let base = policy.to_safetensors().expect("weights");
        let protocol = Protocol {
            objects: 4,
            target: TrialTarget::Random,
            max_actions: 3,
            max_consecutive_failures: 3,
            trials: 2,
            seed: 7,
        };
        let context = greedy_context(&config, Stage::EpsilonGreedy, false, 0.5);
        let first =
            trial(&config, &policy, &MaskSource::Oracle, context, &protocol, 1).expect("trial 1");
        assert!(
            first.grasps + first.pushes >= 2 || first.success,
            "it learned at least once"
        );
        trial(&config, &policy, &MaskSource::Oracle, context, &protocol, 0).expect("trial 0");
        let again = trial(&config, &policy, &MaskSource::Oracle, context, &protocol, 1)
            .expect("trial 1 again");
        assert_eq!(
            first, again,
            "trial 1 does not depend on what ran before it"
        );
        assert!(
            policy.to_safetensors().expect("weights") == base,
            "the trials learned on their own copies"
        );
    }
}
