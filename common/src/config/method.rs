//! The method's constants (ARCHITECTURE §5, paper §III): discounts, T_g, rewards, the
//! coordinator's features and rule, the target mask the policy perceives.

use serde::{Deserialize, Serialize};

use super::ge_grasp::GeGraspConfig;
use super::gti::GtiConfig;
use super::Validator;

/// The constants of OPG-Policy. The paper fixes γ, β, the reward values and the 0.1 occlusion
/// drop; the initial T_g, the strip width and the occupancy height are this platform's choices.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MethodConfig {
    /// Discount γ of the TD target. Paper: 0.5.
    pub gamma: f32,
    /// Discount of a grasp's TD target (a push's uses `gamma`). The paper's is γ = 0.5 for
    /// both. Default 0: a grasp is valued by its own outcome. With γ = 0.5 a failed grasp
    /// inside the mask leaves the scene as it was, and its target 0.25 + γ·V(s′) — V(s′) the
    /// best push, ≈ 1.5, since a push earns 1 whenever the next best grasp Q beats its own
    /// running mean T_g — equals a successful grasp's 1: the grasp head could not tell success
    /// from failure (measured: T_g 1.2–1.5, argmax grasps retrieving one time in four, and a
    /// greedy policy repeating a failed grasp on unoccluded targets).
    pub grasp_gamma: f32,
    /// Smoothing β of the adaptive push threshold: T_g ← β·T_g + (1 − β)·Q_g. Paper: 0.95.
    pub t_g_beta: f32,
    /// T_g before the first push (the paper leaves it open).
    pub t_g_initial: f32,
    /// Grasp reward when the target is grasped. Paper: 1.
    pub reward_grasp_target: f32,
    /// Grasp reward when the grasp point lies inside the target's amodal mask. Paper: 0.25.
    pub reward_grasp_inside_amodal: f32,
    /// Push reward when the next best grasp Q exceeds T_g. Paper: 1.
    pub reward_push_enables_grasp: f32,
    /// What "the push enables a grasp" means for `reward_push_enables_grasp`. Off (the
    /// paper's): the next best grasp Q exceeds T_g, the policy's own estimate. On: the actor
    /// tries the policy's best grasp at the state after each push on a clone of that scene,
    /// and the push earns the reward when that grasp lifted the target (a push it could not
    /// check, e.g. in test-time learning, falls back to the Q rule). A push then earns 1 for
    /// what the next grasp does, not for what the grasp head believes of it.
    pub push_reward_checked: bool,
    /// With `push_reward_checked`, the check is relative: the push earns
    /// `reward_push_enables_grasp` only if the policy's best grasp at the state *before* it,
    /// tried on a clone too, did not lift the target. The absolute check rewards a push beside
    /// a target that was graspable already (`models/recipe-cfpush-90m-v1`: pushes that moved
    /// nothing rose from 1–2 % to 12–17 % of the random-30-hard actions). Off: absolute.
    pub push_reward_relative: bool,
    /// Push reward when the occlusion ratio fell by at least `occlusion_drop`. Paper: 0.5.
    pub reward_push_reveals: f32,
    /// Occlusion drop that earns `reward_push_reveals`. Paper: 0.1.
    pub occlusion_drop: f32,
    /// Width of the strip m_b around the amodal mask, heightmap cells. ARCHITECTURE §5: 10.
    pub boundary_strip_px: usize,
    /// A strip cell higher than this above the table is occupied by another object, m.
    pub occupied_height_m: f32,
    /// The best grasp — the argmax an actor executes, the next state's best grasp Q that the
    /// push reward, T_g and the TD target read — is taken over the cells of the target's
    /// amodal mask only (when the mask has any). Not the paper's, which takes it over the whole
    /// map and teaches the location with the 0.25 inside-the-mask reward. Default true:
    /// measured over a one-hour run, 51 % of the argmax grasps landed outside the mask or on
    /// another block, and a greedy policy that grasps elsewhere cannot retrieve the target.
    pub grasp_inside_mask: bool,
    /// How the coordinator stage picks push or grasp once the coordinator is ready (before,
    /// and in the ε-greedy stage, it is always "best grasp Q > T_g"). Paper: `coordinator`.
    /// Default `coordinator_or_t_g`: the coordinator models only whether a grasp now succeeds,
    /// and where it says push its pushes rarely make a grasp succeed within the protocol's
    /// five actions. Measured on a one-hour run's last checkpoint, 100 random-15 trials on the
    /// curve's seeds / held-out seeds: coordinator 46 / 37 %, T_g rule 58 / 56 %, either
    /// 61 / 59 %, coordinator at probability 0.3 60 / 50 %; under the coordinator alone 29 of
    /// 100 trials pushed five times and never grasped.
    pub action_type: ActionTypeRule,
    /// Training only: what an exploring action (drawn with probability ε, `[schedule]`) does
    /// to the action type. Default `random`: push or grasp with even odds. GTI's code grasps
    /// whenever it explores (`grasp`; its main.py sets the type to `1-0`), which shows its
    /// coordinator grasps its greedy rule would not try: the 90-minute GTI run with `random`
    /// trained a coordinator that pushed at 392 of 423 random-15 actions.
    pub explore_action: ExploreAction,
    /// The coordinator says grasp when its success probability exceeds this. Paper: 0.5.
    pub coordinator_grasp_probability: f32,
    /// Where the target mask the policy perceives comes from: the A heightmap plane the DQNs
    /// read, the coordinator's occlusion and strip features, the cells `grasp_inside_mask`
    /// and `actor.grasp_exploration` keep. Rewards never read it: they are the simulator's,
    /// from its exact masks, in every mode.
    pub amodal: AmodalMode,
    /// The `opg-amodal train` checkpoint `amodal = "learned"` loads; a path relative to the
    /// working directory (opg-launch saves it absolute in the run's config). Ignored by the
    /// other modes.
    pub amodal_checkpoint: String,
    /// An action after which the policy's height map did not change is not chosen again
    /// (nor any within `repeat_guard_cells` of its cell at its rotation) until the scene
    /// changes: the policy's own next best is taken instead (`opg_play::repeat_guard`). Not the
    /// paper's, which leaves a frozen greedy policy repeating it until the trial ends: on the
    /// shipped policy 60 of 78 failed random-30-hard trials and 10 of 12 failed random-15
    /// trials (seed 0) repeated an action that had just changed nothing. Default true: on that
    /// policy, 100 trials at validation seed 5000 (oracle mask), random-15 82 → 90 % and
    /// random-30-hard 22 → 29 % (cells 5; 2 cells gave 87 and 28).
    pub repeat_guard: bool,
    /// How far around an excluded action's cell the guard cuts, cells.
    pub repeat_guard_cells: u32,
    /// Pushes start within this many cells of the target's perceived mask (0: anywhere, the
    /// paper's): the push argmax is taken over those cells only, as `grasp_inside_mask` does
    /// for grasps. A push that starts farther away cannot move what covers the target.
    /// Default 20 (4 cm): with the repeat guard, the shipped policy at validation seed 5000
    /// went from 29 to 35 % on random-30-hard (40 cells: 33 %); random-15 stayed at 90 %.
    pub push_near_mask_cells: u32,
    /// Only pushes that meet something are chosen (`opg_policy::restrict::pushes_that_meet`):
    /// the push's path in the policy's height map must hold a cell `push_meet_height_m`
    /// higher than the surface its fingertip starts on. The fingertip moves at its start
    /// height, so a push over free ground, or across tops as high as its start, moves
    /// nothing. Not the paper's, whose push head learns this, slowly: a push that changes
    /// nothing is valued γ·V of the same state. Default true: at validation seed 5000 (the
    /// 90-minute checkpoint `recipe-90m-v1`, oracle mask, 100 trials) random-30-hard 52 → 57 %
    /// (pushes that moved nothing 20 → 2), with `grasp_must_clear` 70 → 77 %; random-15 93 %.
    pub push_must_meet: bool,
    /// How much higher than the start surface a cell on the path must be to count as met, m.
    pub push_meet_height_m: f32,
    /// Only grasps whose fingers clear are chosen (`opg_policy::restrict::grasps_that_clear`):
    /// the highest cell of the policy's height map under either open finger must lie at most
    /// `grasp_clear_tolerance_m` above the depth the fingertips are lowered to; a finger that
    /// lands on a neighbour closes the pads above the target. GE-Grasp's candidates pass the
    /// same test; not the paper's, whose grasp head learns it. Default true: at validation
    /// seed 5000 (as `push_must_meet`) random-15 93 → 98 % and random-30-hard 52 → 70 %
    /// (missed grasps 166 → 23 in the 200 trials); with `push_must_meet` 99 and 77 %.
    pub grasp_must_clear: bool,
    /// How far above the fingertips' depth the highest cell under a finger may lie, m.
    pub grasp_clear_tolerance_m: f32,
    /// In an evaluation trial, the last this-many actions of its budget (`eval.max_actions`)
    /// grasp whenever the policy perceives its target (0: never forced, the paper's). A
    /// push there cannot retrieve the target before the trial ends, so only a grasp can
    /// still succeed; the DQNs are trained without the horizon and do not know this. The
    /// training actors' attempts keep their scene when they end, so there a last push still
    /// helps, and they ignore the key.
    pub grasp_when_actions_left: u32,
    /// Whose method the rewards, the TD target's future term, the coordinator's inputs and
    /// examples and the first stage's greedy rule follow: `opg` (this paper's) or `gti`
    /// (Yang et al. 2020, constants in `[method.gti]`; `configs/gti.toml`).
    pub family: MethodFamily,
    /// What a policy does when it perceives none of its target: `push` at the push head's
    /// argmax (`opg_play::decide`), or `explore` with GTI's Bayesian explorer
    /// (`opg_play::explorer`: the push Q map times a prior for pushes into height steps,
    /// damped around the last pushes' end points).
    pub hidden_target: HiddenTarget,
    /// GTI's constants: read under `family = "gti"` and by the explorer.
    pub gti: GtiConfig,
    /// GE-Grasp's constants: read by its generator, decision rule and evaluator trainer
    /// (`opg_play::ge_grasp`, `opg-ge-grasp`).
    pub ge_grasp: GeGraspConfig,
}

/// Whose method a run trains (`method.family`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MethodFamily {
    /// OPG-Policy: rewards from the amodal mask, occlusion and T_g; the coordinator's six
    /// inputs; "best grasp Q > T_g" as the first stage's greedy rule.
    Opg,
    /// GTI: rewards for target-oriented actions (the convex hull of the target's mask) and
    /// effective pushes (its margin occupancy), no future term when the scene did not change,
    /// the coordinator's five inputs (OPG's without the occlusion ratio, its margin measured
    /// GTI's way) trained on target-oriented grasps only, and "the higher best Q" as the first
    /// stage's greedy rule.
    Gti,
}

/// What a policy does when it perceives none of its target (`method.hidden_target`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HiddenTarget {
    /// Push at the push head's argmax.
    Push,
    /// GTI's Bayesian explorer.
    Explore,
}

/// The source of the target mask the policy perceives (`method.amodal`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AmodalMode {
    /// The simulator's exact amodal mask (the target rendered alone).
    Oracle,
    /// The amodal module's prediction from the camera frame and the visible mask
    /// (`method.amodal_checkpoint`), projected onto the heightmap.
    Learned,
    /// The visible mask alone, as if there were no amodal module (the paper's ablation); the
    /// coordinator's occlusion feature reads 0, since nothing hidden is known.
    Visible,
}

/// The coordinator stage's action-type decision (`method.action_type`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ActionTypeRule {
    /// The paper's: grasp when the coordinator's probability exceeds
    /// `coordinator_grasp_probability`.
    Coordinator,
    /// Grasp when the best grasp Q exceeds T_g; the coordinator is trained but not asked.
    TG,
    /// Grasp when either says grasp: the coordinator can add grasps the T_g rule would push
    /// through, never take one away.
    CoordinatorOrTG,
    /// No coordinator and no T_g: the head whose best Q is higher (grasp on a tie), in every
    /// stage once ε is spent. The "without coordinator" ablation (`opg-eval --policy
    /// opg-no-coordinator`); see `actor/src/decide.rs` for why it pushes under the paper's
    /// rewards.
    HigherQ,
}

/// What an exploring action does to the action type (`method.explore_action`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ExploreAction {
    /// Push or grasp with even odds.
    Random,
    /// Grasp (GTI's code).
    Grasp,
}

impl Default for MethodConfig {
    fn default() -> Self {
        Self {
            gamma: 0.5,
            grasp_gamma: 0.0,
            t_g_beta: 0.95,
            t_g_initial: 0.5,
            reward_grasp_target: 1.0,
            reward_grasp_inside_amodal: 0.25,
            reward_push_enables_grasp: 1.0,
            push_reward_checked: false,
            push_reward_relative: false,
            reward_push_reveals: 0.5,
            occlusion_drop: 0.1,
            boundary_strip_px: 10,
            occupied_height_m: 0.005,
            grasp_inside_mask: true,
            action_type: ActionTypeRule::CoordinatorOrTG,
            explore_action: ExploreAction::Random,
            coordinator_grasp_probability: 0.5,
            amodal: AmodalMode::Oracle,
            amodal_checkpoint: String::new(),
            repeat_guard: true,
            repeat_guard_cells: 5,
            push_near_mask_cells: 20,
            push_must_meet: true,
            push_meet_height_m: 0.01,
            grasp_must_clear: true,
            grasp_clear_tolerance_m: 0.004,
            grasp_when_actions_left: 1,
            family: MethodFamily::Opg,
            hidden_target: HiddenTarget::Push,
            gti: GtiConfig::default(),
            ge_grasp: GeGraspConfig::default(),
        }
    }
}

impl MethodConfig {
    /// Checks this section's rules that serde cannot express, each broken one into `v`.
    pub(crate) fn validate(&self, v: &mut Validator) {
        let m = self;
        for (name, value) in [
            ("method.gamma", m.gamma),
            ("method.grasp_gamma", m.grasp_gamma),
            ("method.t_g_beta", m.t_g_beta),
        ] {
            if !(value.is_finite() && (0.0..1.0).contains(&value)) {
                v.fail(name, "must be in [0, 1)");
            }
        }
        if !(m.coordinator_grasp_probability > 0.0 && m.coordinator_grasp_probability < 1.0) {
            v.fail("method.coordinator_grasp_probability", "must be in (0, 1)");
        }
        if m.amodal == AmodalMode::Learned && m.amodal_checkpoint.trim().is_empty() {
            v.fail(
                "method.amodal_checkpoint",
                "must name an opg-amodal checkpoint when method.amodal = \"learned\"",
            );
        }
        if m.push_reward_relative && !m.push_reward_checked {
            v.fail(
                "method.push_reward_relative",
                "needs method.push_reward_checked = true (it says how the check is read)",
            );
        }
        for (name, value) in [
            ("method.t_g_initial", m.t_g_initial),
            ("method.reward_grasp_target", m.reward_grasp_target),
            (
                "method.reward_grasp_inside_amodal",
                m.reward_grasp_inside_amodal,
            ),
            (
                "method.reward_push_enables_grasp",
                m.reward_push_enables_grasp,
            ),
            ("method.reward_push_reveals", m.reward_push_reveals),
            ("method.occlusion_drop", m.occlusion_drop),
            ("method.occupied_height_m", m.occupied_height_m),
        ] {
            v.non_negative(name, value);
        }
        if m.boundary_strip_px == 0 || m.boundary_strip_px > 64 {
            v.fail("method.boundary_strip_px", "must be in 1..=64");
        }
        if m.repeat_guard_cells > 32 {
            v.fail("method.repeat_guard_cells", "must be in 0..=32");
        }
        if m.push_near_mask_cells > 112 {
            v.fail("method.push_near_mask_cells", "must be in 0..=112");
        }
        if !(m.push_meet_height_m > 0.0 && m.push_meet_height_m <= 0.1) {
            v.fail("method.push_meet_height_m", "must be in (0, 0.1] m");
        }
        if !(0.0..=0.05).contains(&m.grasp_clear_tolerance_m) {
            v.fail("method.grasp_clear_tolerance_m", "must be in [0, 0.05] m");
        }
        if m.grasp_when_actions_left > 100 {
            v.fail("method.grasp_when_actions_left", "must be in 0..=100");
        }
        m.gti.validate(v);
        m.ge_grasp.validate(v);
    }
}
