//! The policy's decision on one state (ARCHITECTURE §5): the action type — ε-greedy during the first
//! stage, the coordinator after it (in training still an exploring draw with probability
//! `schedule.coordinator_epsilon`; `method.explore_action` says what it draws) — then the
//! argmax pixel and rotation of that head. Shared by the training actors and the evaluator
//! (which decides with ε = 0).
//!
//! In the coordinator stage `method.action_type` says who decides: the coordinator alone (the
//! paper's), the T_g rule below alone, or either (the default: grasp when the coordinator or
//! the T_g rule says grasp). The coordinator predicts only whether a grasp now succeeds; alone,
//! it kept pushing where grasping was already the better bet (config.rs has the figures).
//!
//! The greedy action type (first stage, and while the coordinator has not yet seen enough
//! successful grasps) is "grasp when the best grasp Q exceeds T_g". Comparing the two heads'
//! best Q instead, the obvious reading, never grasps under the paper's rewards: a push earns 1
//! whenever the next best grasp Q beats T_g, an EMA of that same value, so about every other
//! push is rewarded and pushing forever is worth ≈ 1 + γ·V while a successful grasp is worth 1
//! (terminal). Measured: with the head comparison a 15-minute run pushed at almost every action
//! and retrieved 0 of 264 targets. T_g is the learner's running "good grasp" level, the
//! threshold the push reward already uses.
//!
//! **A target the policy does not perceive is pushed for.** When the perceived mask is empty
//! (a target hidden from the camera under `method.amodal = "learned"` or `"visible"`), the
//! action is a push at the push head's argmax, whatever the stage, ε, the coordinator or T_g
//! say: a grasp has no cell of the target to aim at (`grasps_inside_mask` leaves an empty
//! mask's maps unrestricted, so the grasp argmax would land on whatever looks graspable),
//! while a push can uncover it, as GTI explores for a hidden target. [`choose`] applies this
//! for the training actors and the evaluator alike.

use opg_common::action::{Action, BestAction, Primitive};
use opg_common::config::{ActionTypeRule, ExploreAction, MethodFamily};
use opg_common::coordinator::CoordinatorFeatures;
use opg_common::schedule::Stage;
use opg_policy::net::{best_action, q_at};
use opg_policy::Policy;
use tch::Tensor;

/// A decision.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Choice {
    /// What to do.
    pub action: Action,
    /// Q at the chosen action.
    pub q: f32,
    /// Drawn by exploration rather than the argmax ([`explore_grasp`]).
    pub explored: bool,
}

impl Choice {
    /// A head's best action, as the policy chooses it.
    pub fn greedy(best: BestAction) -> Self {
        Choice {
            action: best.action,
            q: best.q,
            explored: false,
        }
    }

    /// An action chosen by someone else (a teacher), with its Q read from the maps `q`.
    pub fn of(action: Action, q: &Tensor) -> Self {
        Choice {
            action,
            q: q_at(q, action),
            explored: false,
        }
    }
}

/// Best push and best grasp Q of `[R, 2, S, S]` maps.
pub fn best_qs(q: &Tensor) -> (f32, f32) {
    (
        best_action(q, Primitive::Push).q,
        best_action(q, Primitive::Grasp).q,
    )
}

/// Where the schedule and the learner stand, as far as the decision needs it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DecisionContext {
    /// ε-greedy or coordinator stage.
    pub stage: Stage,
    /// The learner says the coordinator has trained on enough successful grasps.
    pub coordinator_ready: bool,
    /// ε (0 outside the ε-greedy stage, and in evaluation).
    pub epsilon: f32,
    /// The adaptive threshold T_g.
    pub t_g: f32,
    /// The ready coordinator stage's rule (`method.action_type`).
    pub rule: ActionTypeRule,
    /// The coordinator's grasp threshold (`method.coordinator_grasp_probability`).
    pub grasp_probability: f32,
    /// Whose greedy rule the first stage follows (`method.family`): OPG's T_g rule or GTI's
    /// higher best Q.
    pub family: MethodFamily,
    /// What an exploring draw (probability `epsilon`) does (`method.explore_action`).
    pub explore_action: ExploreAction,
}

impl DecisionContext {
    /// The context of `config`'s decision rule at this point of the schedule.
    pub fn new(
        config: &opg_common::config::MethodConfig,
        stage: Stage,
        coordinator_ready: bool,
        epsilon: f32,
        t_g: f32,
    ) -> Self {
        DecisionContext {
            stage,
            coordinator_ready,
            epsilon,
            t_g,
            rule: config.action_type,
            grasp_probability: config.coordinator_grasp_probability,
            family: config.family,
            explore_action: config.explore_action,
        }
    }

    /// The greedy action type without the coordinator: OPG's "best grasp Q > T_g"
    /// ([`greedy_primitive`]) or GTI's "the higher best Q" (grasp on a tie).
    fn greedy(&self, features: &CoordinatorFeatures) -> Primitive {
        match self.family {
            MethodFamily::Opg => greedy_primitive(features.best_grasp_q, self.t_g),
            MethodFamily::Gti => higher_q(features),
        }
    }
}

/// The head whose best Q is higher; grasp on a tie.
fn higher_q(features: &CoordinatorFeatures) -> Primitive {
    if features.best_grasp_q >= features.best_push_q {
        Primitive::Grasp
    } else {
        Primitive::Push
    }
}

/// The greedy action type without the coordinator: grasp when the best grasp Q beats T_g.
pub fn greedy_primitive(best_grasp_q: f32, t_g: f32) -> Primitive {
    if best_grasp_q > t_g {
        Primitive::Grasp
    } else {
        Primitive::Push
    }
}

/// What a transition records about its next state's maps `q` (`[R, 2, S, S]`), from one
/// argmax per head.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NextStateBest {
    /// Best push Q.
    pub push_q: f32,
    /// Best grasp Q.
    pub grasp_q: f32,
    /// The argmax over both heads: where the learner's double-Q target values the next state.
    pub argmax: Action,
}

/// Best Q of each head and the argmax over both heads of `q`.
pub fn next_state_best(q: &Tensor) -> NextStateBest {
    let push = best_action(q, Primitive::Push);
    let grasp = best_action(q, Primitive::Grasp);
    let argmax = if grasp.q >= push.q { grasp } else { push };
    NextStateBest {
        push_q: push.q,
        grasp_q: grasp.q,
        argmax: argmax.action,
    }
}

/// Chooses the action on `q` (`[R, 2, S, S]`). `coin` draws uniform numbers in [0, 1) for ε.
/// `target_perceived` says whether the perceived mask holds any cell
/// ([`crate::target_mask::TargetView::sees_target`]); without one the choice is the push
/// head's argmax and no coin is drawn (module docs).
pub fn choose(
    policy: &Policy,
    q: &Tensor,
    features: &CoordinatorFeatures,
    target_perceived: bool,
    context: DecisionContext,
    mut coin: impl FnMut() -> f32,
) -> Choice {
    if !target_perceived {
        return Choice::greedy(best_action(q, Primitive::Push));
    }
    let DecisionContext {
        stage,
        coordinator_ready,
        epsilon,
        t_g,
        rule,
        grasp_probability,
        ..
    } = context;
    let coordinator_says_grasp = || {
        policy
            .coordinator()
            .grasp_probability(features, policy.device())
            > f64::from(grasp_probability)
    };
    let t_g_says_grasp = features.best_grasp_q > t_g;
    let explore = epsilon > 0.0 && coin() < epsilon;
    let primitive = match stage {
        _ if explore => match context.explore_action {
            ExploreAction::Random if coin() < 0.5 => Primitive::Push,
            ExploreAction::Random | ExploreAction::Grasp => Primitive::Grasp,
        },
        // The ablation without a coordinator compares the heads in either stage.
        _ if rule == ActionTypeRule::HigherQ => higher_q(features),
        Stage::EpsilonGreedy => context.greedy(features),
        // Until the coordinator has seen successful grasps it would only ever say "push".
        Stage::Coordinator if !coordinator_ready => context.greedy(features),
        Stage::Coordinator => {
            let grasp = match rule {
                ActionTypeRule::Coordinator => coordinator_says_grasp(),
                ActionTypeRule::TG => t_g_says_grasp,
                ActionTypeRule::CoordinatorOrTG => t_g_says_grasp || coordinator_says_grasp(),
                ActionTypeRule::HigherQ => unreachable!("decided above"),
            };
            if grasp {
                Primitive::Grasp
            } else {
                Primitive::Push
            }
        }
    };
    Choice::greedy(best_action(q, primitive))
}

/// Training-only grasp exploration: a grasp at a uniformly drawn cell of the target's amodal
/// mask (`mask`, row-major, `side` × `side`) with a uniformly drawn rotation, its Q read from
/// `q` (`[R, 2, S, S]`). `None` when the mask is empty. Argmax grasps alone rarely land on a
/// target that covers 1–2 % of the workspace, and a grasp head that never sees one cannot learn
/// where the target is (`actor.grasp_exploration`).
pub fn explore_grasp(
    q: &Tensor,
    mask: &[bool],
    side: usize,
    mut coin: impl FnMut() -> f32,
) -> Option<Choice> {
    let cells: Vec<usize> = (0..mask.len()).filter(|&i| mask[i]).collect();
    if cells.is_empty() {
        return None;
    }
    let pick = |n: usize, u: f32| ((u * n as f32) as usize).min(n - 1);
    let cell = cells[pick(cells.len(), coin())];
    let rotations = q.size()[0] as usize;
    let rotation = pick(rotations, coin());
    let action = Action::at(Primitive::Grasp, cell / side, cell % side, rotation);
    Some(Choice {
        action,
        q: q_at(q, action),
        explored: true,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use opg_common::action::ActionSpace;
    use opg_common::config::{MethodConfig, NetworkConfig};
    use tch::{Device, Kind};

    /// A 64-cell map at the paper's 16 rotations: small enough for unit tests.
    const SMALL: ActionSpace = ActionSpace {
        side: 64,
        rotations: 16,
    };

    /// A head's best action planted in the Q maps: its (rotation, row, col) and its Q.
    type Planted = ((u8, u16, u16), f32);

    /// An untrained policy on [`SMALL`], Q maps zero but for the best `grasp` and the best
    /// `push`, and coordinator features with those best Qs, the scene's occlusion, a_b and a_n
    /// (`scene`) and `grasp_failures`.
    fn fixture(
        grasp: Planted,
        push: Planted,
        scene: [f32; 3],
        grasp_failures: u32,
    ) -> (Policy, Tensor, CoordinatorFeatures) {
        let policy = Policy::new(&NetworkConfig::default(), SMALL, Device::Cpu);
        let q = Tensor::zeros([16, 2, 64, 64], (Kind::Float, Device::Cpu));
        for (head, ((rotation, row, col), value)) in [(1, grasp), (0, push)] {
            let (rotation, row, col) = (i64::from(rotation), i64::from(row), i64::from(col));
            let _ = q
                .get(rotation)
                .get(head)
                .get(row)
                .get(col)
                .fill_(f64::from(value));
        }
        let [occlusion, boundary_occupancy, boundary_to_mask] = scene;
        let features = CoordinatorFeatures {
            best_push_q: push.1,
            best_grasp_q: grasp.1,
            occlusion,
            boundary_occupancy,
            boundary_to_mask,
            grasp_failures,
        };
        (policy, q, features)
    }

    /// Where a choice acts: its primitive, rotation, row and column.
    fn placed(c: &Choice) -> (Primitive, u8, u16, u16) {
        let a = c.action;
        (a.primitive, a.rotation, a.row, a.col)
    }

    #[test]
    fn an_unready_coordinator_is_not_asked_and_a_ready_one_decides() {
        let (policy, q, f) = fixture(((3, 10, 20), 1.0), ((5, 30, 40), 0.5), [0.3, 0.2, 0.1], 0);
        // The paper's rule: a ready coordinator alone decides.
        let method = MethodConfig {
            action_type: ActionTypeRule::Coordinator,
            ..MethodConfig::default()
        };
        // A decision on the target in sight, the coin always showing `coin`.
        let decide = |stage, coordinator_ready, epsilon, t_g, coin: f32| {
            let context = DecisionContext::new(&method, stage, coordinator_ready, epsilon, t_g);
            choose(&policy, &q, &f, true, context, || coin)
        };
        let c = decide(Stage::Coordinator, false, 0.0, 0.9, 1.0);
        assert_eq!(
            (placed(&c), c.q, c.explored),
            ((Primitive::Grasp, 3, 10, 20), 1.0, false)
        );
        // The same maps with T_g above the best grasp Q: push, at the push head's argmax.
        let c = decide(Stage::Coordinator, false, 0.0, 1.0, 1.0);
        assert_eq!(placed(&c), (Primitive::Push, 5, 30, 40));
        let asked = decide(Stage::Coordinator, true, 0.0, 0.9, 1.0);
        let expected = if policy.coordinator().grasp_probability(&f, Device::Cpu) > 0.5 {
            Primitive::Grasp
        } else {
            Primitive::Push
        };
        assert_eq!(asked.action.primitive, expected);
        // ε = 1 with a coin below ½ forces a push even though grasping looks better.
        let explored = decide(Stage::EpsilonGreedy, false, 1.0, 0.0, 0.25);
        assert_eq!(
            (explored.action.primitive, explored.action.rotation),
            (Primitive::Push, 5)
        );
    }

    #[test]
    fn gti_exploration_grasps_where_the_greedy_rule_and_the_coordinator_push() {
        // Push is the better head and T_g is above the best grasp: every greedy rule pushes.
        let (policy, q, f) = fixture(((3, 10, 20), 0.2), ((5, 30, 40), 0.9), [0.3, 0.2, 0.1], 0);
        let f = CoordinatorFeatures {
            best_push_q: 0.9,
            ..f
        };
        let method = |explore_action| MethodConfig {
            family: MethodFamily::Gti,
            action_type: ActionTypeRule::Coordinator,
            // A coordinator that never says grasp.
            coordinator_grasp_probability: 1.0 - 1e-6,
            explore_action,
            ..MethodConfig::default()
        };
        let decide = |explore_action, stage, epsilon, coins: &[f32]| {
            let method = method(explore_action);
            let context = DecisionContext::new(&method, stage, true, epsilon, 0.5);
            let mut coins = coins.iter().copied();
            let c = choose(&policy, &q, &f, true, context, || {
                coins.next().expect("a coin")
            });
            (placed(&c), coins.len())
        };
        let grasp = (Primitive::Grasp, 3, 10, 20);
        let push = (Primitive::Push, 5, 30, 40);
        for stage in [Stage::EpsilonGreedy, Stage::Coordinator] {
            // Exploring (first coin below ε): GTI's grasps whatever the second coin would say,
            // drawing only the one; the even-odds draw follows its second coin.
            assert_eq!(
                decide(ExploreAction::Grasp, stage, 0.3, &[0.2, 0.1]),
                (grasp, 1),
                "{stage:?}"
            );
            assert_eq!(
                decide(ExploreAction::Random, stage, 0.3, &[0.2, 0.1]),
                (push, 0),
                "{stage:?}"
            );
            assert_eq!(
                decide(ExploreAction::Random, stage, 0.3, &[0.2, 0.7]),
                (grasp, 0),
                "{stage:?}"
            );
            // Not exploring (coin at or above ε): the greedy rule or the coordinator pushes.
            assert_eq!(
                decide(ExploreAction::Grasp, stage, 0.3, &[0.3]),
                (push, 0),
                "{stage:?}"
            );
        }
    }

    #[test]
    fn each_action_type_rule_combines_the_coordinator_and_t_g_as_documented() {
        let (policy, q, f) = fixture(((2, 7, 8), 0.6), ((4, 9, 3), 0.4), [0.5, 0.4, 0.2], 1);
        let p = policy.coordinator().grasp_probability(&f, Device::Cpu) as f32;
        // Thresholds just either side of this (untrained) coordinator's probability make it
        // say grasp or push; T_g either side of the best grasp Q does the same for the rule.
        let decide = |rule, coordinator_grasps: bool, t_g_grasps: bool| {
            let method = MethodConfig {
                action_type: rule,
                coordinator_grasp_probability: if coordinator_grasps {
                    (p - 1e-3).max(1e-4)
                } else {
                    (p + 1e-3).min(1.0 - 1e-4)
                },
                ..MethodConfig::default()
            };
            let t_g = if t_g_grasps { 0.5 } else { 0.7 };
            let context = DecisionContext::new(&method, Stage::Coordinator, true, 0.0, t_g);
            let c = choose(&policy, &q, &f, true, context, || 1.0);
            let at = match c.action.primitive {
                Primitive::Grasp => (2, 7, 8),
                Primitive::Push => (4, 9, 3),
            };
            assert_eq!(
                (c.action.rotation, c.action.row, c.action.col),
                at,
                "the chosen head's argmax"
            );
            c.action.primitive == Primitive::Grasp
        };
        for coordinator_grasps in [false, true] {
            for t_g_grasps in [false, true] {
                let case = format!("coordinator {coordinator_grasps}, T_g {t_g_grasps}");
                assert_eq!(
                    decide(ActionTypeRule::Coordinator, coordinator_grasps, t_g_grasps),
                    coordinator_grasps,
                    "{case}"
                );
                assert_eq!(
                    decide(ActionTypeRule::TG, coordinator_grasps, t_g_grasps),
                    t_g_grasps,
                    "{case}"
                );
                assert_eq!(
                    decide(
                        ActionTypeRule::CoordinatorOrTG,
                        coordinator_grasps,
                        t_g_grasps
                    ),
                    coordinator_grasps || t_g_grasps,
                    "{case}"
                );
                assert!(
                    decide(ActionTypeRule::HigherQ, coordinator_grasps, t_g_grasps),
                    "{case}: the grasp head's 0.6 beats the push head's 0.4"
                );
            }
        }
        // Higher best push Q: the head comparison pushes, in the first stage too.
        let f = CoordinatorFeatures {
            best_push_q: 0.7,
            ..f
        };
        let method = MethodConfig {
            action_type: ActionTypeRule::HigherQ,
            ..MethodConfig::default()
        };
        for (stage, ready) in [(Stage::EpsilonGreedy, false), (Stage::Coordinator, false)] {
            let context = DecisionContext::new(&method, stage, ready, 0.0, 0.1);
            let c = choose(&policy, &q, &f, true, context, || 1.0);
            assert_eq!(c.action.primitive, Primitive::Push, "{stage:?}");
        }
    }

    #[test]
    fn an_empty_perceived_mask_pushes_at_the_push_argmax_under_every_rule_and_stage() {
        // The best grasp far above T_g.
        let (policy, q, f) = fixture(((3, 10, 20), 2.0), ((5, 30, 40), 0.1), [1.0, 0.0, 0.0], 0);
        let rules = [
            ActionTypeRule::Coordinator,
            ActionTypeRule::TG,
            ActionTypeRule::CoordinatorOrTG,
            ActionTypeRule::HigherQ,
        ];
        let stages = [
            (Stage::EpsilonGreedy, false, 0.0),
            (Stage::EpsilonGreedy, false, 1.0), // ε = 1: a coin would pick the type
            (Stage::Coordinator, false, 0.0),
            (Stage::Coordinator, true, 0.0),
        ];
        for rule in rules {
            for (stage, ready, epsilon) in stages {
                let method = MethodConfig {
                    action_type: rule,
                    // A coordinator that would always say grasp.
                    coordinator_grasp_probability: 1e-4,
                    ..MethodConfig::default()
                };
                let context = DecisionContext::new(&method, stage, ready, epsilon, 0.5);
                let case = format!("{rule:?}, {stage:?}, ready {ready}, ε {epsilon}");
                let seen = choose(&policy, &q, &f, true, context, || 0.9);
                assert_eq!(seen.action.primitive, Primitive::Grasp, "{case}: seen");
                let mut coins = 0;
                let hidden = choose(&policy, &q, &f, false, context, || {
                    coins += 1;
                    0.9
                });
                assert_eq!(
                    placed(&hidden),
                    (Primitive::Push, 5, 30, 40),
                    "{case}: hidden"
                );
                assert_eq!(
                    (hidden.q, hidden.explored, coins),
                    (0.1, false, 0),
                    "{case}"
                );
            }
        }
    }

    #[test]
    fn grasp_exploration_stays_inside_the_mask_and_reads_q_there() {
        let side = 8;
        let mut mask = vec![false; side * side];
        for cell in [9, 10, 17, 42] {
            mask[cell] = true;
        }
        let q = Tensor::arange(16 * 2 * 64, (Kind::Float, Device::Cpu)).view([16, 2, 8, 8]);
        let mut draws = [0.0f32, 0.0, 0.5, 0.99, 0.999, 0.3].into_iter().cycle();
        let mut seen = std::collections::BTreeSet::new();
        for _ in 0..12 {
            let c = explore_grasp(&q, &mask, side, || draws.next().unwrap()).unwrap();
            let cell = c.action.flat_cell(side);
            assert!(mask[cell], "cell {cell} is outside the mask");
            assert!((0..16).contains(&c.action.rotation));
            assert_eq!(c.action.primitive, Primitive::Grasp);
            assert!(c.explored);
            let expected = (c.action.rotation_index() * 2 + 1) * 64 + cell;
            assert_eq!(c.q, expected as f32, "Q read at the grasp head's cell");
            seen.insert(cell);
        }
        assert!(seen.len() >= 3, "draws reach different cells: {seen:?}");
        assert!(explore_grasp(&q, &vec![false; side * side], side, || 0.5).is_none());
    }

    #[test]
    fn gti_greedy_rule_compares_the_heads_where_opg_compares_with_t_g() {
        // Best grasp 0.6 above T_g 0.5 but below the best push 0.8.
        let (policy, q, f) = fixture(((2, 7, 8), 0.6), ((4, 9, 3), 0.8), [0.5, 0.4, 0.2], 0);
        let decide = |family, stage, ready| {
            let method = MethodConfig {
                family,
                action_type: ActionTypeRule::Coordinator,
                ..MethodConfig::default()
            };
            let context = DecisionContext::new(&method, stage, ready, 0.0, 0.5);
            choose(&policy, &q, &f, true, context, || 1.0)
                .action
                .primitive
        };
        for (stage, ready) in [(Stage::EpsilonGreedy, false), (Stage::Coordinator, false)] {
            assert_eq!(decide(MethodFamily::Opg, stage, ready), Primitive::Grasp);
            assert_eq!(decide(MethodFamily::Gti, stage, ready), Primitive::Push);
        }
    }
}
