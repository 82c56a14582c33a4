//! Rewards, the adaptive push threshold T_g and the TD target (ARCHITECTURE §5, paper §III-D/E).
//!
//! The learner computes rewards from the outcome facts with its *current* T_g, so a
//! transition's reward follows the threshold as it adapts rather than freezing the value the
//! actor saw. They live here, not in the learner, because test-time learning in an evaluation
//! trial (`eval.test_time_learning_rate`) trains on the same targets.

use crate::action::Primitive;
use crate::config::{MethodConfig, MethodFamily};
use crate::transition::OutcomeFacts;

/// The reward of a transition under `method.family`.
///
/// OPG's (`opg`):
/// - Grasp: `reward_grasp_target` if the target was grasped, else `reward_grasp_inside_amodal`
///   if the grasp point lay inside its amodal mask, else 0.
/// - Push: `reward_push_enables_grasp` if the next best grasp Q exceeds T_g (with
///   `push_reward_checked`, if the checks the actor made say the push enabled a grasp:
///   [`checked_enables`]), else `reward_push_reveals` if the occlusion ratio fell by at least
///   `occlusion_drop`, else 0.
///
/// GTI's (`gti`, [`gti_reward`]).
pub fn reward(facts: &OutcomeFacts, next_best_grasp_q: f32, t_g: f32, m: &MethodConfig) -> f32 {
    if m.family == MethodFamily::Gti {
        return gti_reward(facts, m);
    }
    match *facts {
        OutcomeFacts::Grasp {
            target_grasped: true,
            ..
        } => m.reward_grasp_target,
        OutcomeFacts::Grasp {
            inside_amodal: true,
            ..
        } => m.reward_grasp_inside_amodal,
        OutcomeFacts::Grasp { .. } => 0.0,
        OutcomeFacts::Push { .. } => match checked_enables(facts, m) {
            Some(true) => m.reward_push_enables_grasp,
            Some(false) => reveals(facts, m),
            None if next_best_grasp_q > t_g => m.reward_push_enables_grasp,
            None => reveals(facts, m),
        },
    }
}

/// Under `method.push_reward_checked`, whether a push enabled a grasp by the grasps the actor
/// tried on clones: the policy's best grasp after it lifted the target and, under
/// `push_reward_relative`, the one before it did not. `None` where the rule is off or a check
/// it reads was not made (test-time learning, a lost target): the Q rule decides.
fn checked_enables(facts: &OutcomeFacts, m: &MethodConfig) -> Option<bool> {
    let OutcomeFacts::Push {
        grasp_before,
        grasp_after,
        ..
    } = *facts
    else {
        return None;
    };
    if !m.push_reward_checked {
        return None;
    }
    let after = grasp_after?;
    if !m.push_reward_relative {
        return Some(after);
    }
    Some(after && !grasp_before?)
}

/// A push's reward below "enables a grasp": `reward_push_reveals` if the occlusion ratio fell
/// by at least `occlusion_drop`, else 0.
fn reveals(facts: &OutcomeFacts, m: &MethodConfig) -> f32 {
    match *facts {
        // A small tolerance so a drop of exactly `occlusion_drop` counts despite rounding.
        OutcomeFacts::Push {
            occlusion_before,
            occlusion_after,
            ..
        } if occlusion_before - occlusion_after >= m.occlusion_drop - 1e-6 => m.reward_push_reveals,
        _ => 0.0,
    }
}

/// GTI's reward (`method.gti`, `opg_common::gti`):
/// - Grasp: `reward_grasp_target` if the target was grasped, else `reward_grasp_on_target` if
///   the grasp cell lay in the convex hull of the target's mask, else 0.
/// - Push: `reward_push_margin` if the target's margin occupancy fell by more than
///   `margin_drop`, else `reward_push_on_target` if more than `line_cells_on_target` cells of
///   the push line lay in that hull, else 0.
pub fn gti_reward(facts: &OutcomeFacts, m: &MethodConfig) -> f32 {
    let g = &m.gti;
    let f = facts.gti();
    match *facts {
        OutcomeFacts::Grasp {
            target_grasped: true,
            ..
        } => g.reward_grasp_target,
        OutcomeFacts::Grasp { .. } if f.cells_on_target > 0 => g.reward_grasp_on_target,
        OutcomeFacts::Grasp { .. } => 0.0,
        OutcomeFacts::Push { .. } if f.margin_before - f.margin_after > g.margin_drop => {
            g.reward_push_margin
        }
        OutcomeFacts::Push { .. } if f.cells_on_target > g.line_cells_on_target => {
            g.reward_push_on_target
        }
        OutcomeFacts::Push { .. } => 0.0,
    }
}

/// Whether a transition's TD target has a future term beyond being non-terminal: always under
/// OPG; under GTI only when the scene changed (more than `gti.change_cells` cells moved),
/// since an action that changed nothing leads back to the state it was taken in.
pub fn has_future(facts: &OutcomeFacts, m: &MethodConfig) -> bool {
    m.family != MethodFamily::Gti || facts.gti().changed_cells > m.gti.change_cells
}

/// The adaptive push threshold T_g.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GraspThreshold {
    value: f32,
    beta: f32,
}

impl GraspThreshold {
    /// Starts at `t_g_initial` with smoothing `t_g_beta`.
    pub fn new(m: &MethodConfig) -> Self {
        GraspThreshold {
            value: m.t_g_initial,
            beta: m.t_g_beta,
        }
    }

    /// Restores a saved value (checkpoints).
    pub fn with_value(m: &MethodConfig, value: f32) -> Self {
        GraspThreshold {
            value,
            beta: m.t_g_beta,
        }
    }

    /// The current T_g.
    pub fn value(&self) -> f32 {
        self.value
    }

    /// After a push whose next best grasp Q is `q_g`: T_g ← β·T_g + (1 − β)·Q_g.
    pub fn update_after_push(&mut self, q_g: f32) -> f32 {
        if q_g.is_finite() {
            self.value = self.beta * self.value + (1.0 - self.beta) * q_g;
        }
        self.value
    }
}

/// The largest return any policy can earn: the largest reward every step, discounted,
/// max r / (1 − γ) (2 with the paper's rewards and γ = 0.5).
pub fn value_ceiling(m: &MethodConfig) -> f32 {
    let r_max = match m.family {
        MethodFamily::Opg => [
            m.reward_grasp_target,
            m.reward_grasp_inside_amodal,
            m.reward_push_enables_grasp,
            m.reward_push_reveals,
        ]
        .into_iter()
        .fold(0.0f32, f32::max),
        MethodFamily::Gti => m.gti.largest_reward(),
    };
    r_max / (1.0 - m.gamma.max(m.grasp_gamma))
}

/// The TD target R + γ · max over both heads of Q(s′), γ the primitive's discount (`gamma`
/// for a push, `grasp_gamma` for a grasp); no future term when the target was grasped
/// (terminal). The bootstrapped max is clamped to [0, [`value_ceiling`]]: no true value
/// lies outside it, and a max over 16 × 224² cells of which only executed ones are ever
/// trained overestimates — measured without the clamp: T_g, an average of that max, reached
/// 2.7 within 360 updates, above the ceiling of 2, and every target bootstraps from it.
pub fn td_target(
    reward: f32,
    next_best_q: f32,
    terminal: bool,
    primitive: Primitive,
    m: &MethodConfig,
) -> f32 {
    let gamma = match primitive {
        Primitive::Push => m.gamma,
        Primitive::Grasp => m.grasp_gamma,
    };
    if terminal {
        reward
    } else {
        reward + gamma * next_best_q.clamp(0.0, value_ceiling(m))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::gti::GtiFacts;

    fn m() -> MethodConfig {
        MethodConfig::default()
    }

    #[test]
    fn every_grasp_reward_case() {
        let g = |target_grasped, inside_amodal| OutcomeFacts::Grasp {
            target_grasped,
            inside_amodal,
            gti: GtiFacts::default(),
        };
        assert_eq!(reward(&g(true, true), 0.0, 0.5, &m()), 1.0);
        assert_eq!(
            reward(&g(true, false), 0.0, 0.5, &m()),
            1.0,
            "grasped counts even outside the mask"
        );
        assert_eq!(reward(&g(false, true), 0.9, 0.5, &m()), 0.25);
        assert_eq!(reward(&g(false, false), 0.9, 0.5, &m()), 0.0);
    }

    #[test]
    fn every_push_reward_case() {
        let p = |before, after| OutcomeFacts::Push {
            occlusion_before: before,
            occlusion_after: after,
            grasp_before: None,
            grasp_after: None,
            gti: GtiFacts::default(),
        };
        // Next best grasp Q above T_g wins regardless of occlusion.
        assert_eq!(reward(&p(0.5, 0.5), 0.61, 0.6, &m()), 1.0);
        // Equal to T_g is not above it.
        assert_eq!(reward(&p(0.5, 0.5), 0.6, 0.6, &m()), 0.0);
        // Occlusion fell by exactly 0.1, and by more.
        assert_eq!(reward(&p(0.5, 0.4), 0.1, 0.6, &m()), 0.5);
        assert_eq!(reward(&p(0.9, 0.2), 0.1, 0.6, &m()), 0.5);
        // Fell by less, or rose.
        assert_eq!(reward(&p(0.5, 0.45), 0.1, 0.6, &m()), 0.0);
        assert_eq!(reward(&p(0.3, 0.6), 0.1, 0.6, &m()), 0.0);
    }

    #[test]
    fn a_checked_push_is_rewarded_by_the_grasp_it_enabled_not_by_the_q_that_promised_it() {
        let p = |before, after, lifted| {
            OutcomeFacts::Push {
                occlusion_before: before,
                occlusion_after: after,
                grasp_before: None,
                grasp_after: None,
                gti: GtiFacts::default(),
            }
            .with_grasp_checks(None, lifted)
        };
        let checked = MethodConfig {
            push_reward_checked: true,
            ..m()
        };
        // The grasp lifted the target: enabled, whatever the Q said.
        assert_eq!(reward(&p(0.5, 0.5, Some(true)), 0.1, 0.6, &checked), 1.0);
        // It missed: a Q above T_g earns nothing; a reveal still earns its 0.5.
        assert_eq!(reward(&p(0.5, 0.5, Some(false)), 0.9, 0.6, &checked), 0.0);
        assert_eq!(reward(&p(0.5, 0.3, Some(false)), 0.9, 0.6, &checked), 0.5);
        // Unchecked pushes fall back to the Q rule.
        assert_eq!(reward(&p(0.5, 0.5, None), 0.9, 0.6, &checked), 1.0);
        assert_eq!(reward(&p(0.5, 0.5, None), 0.1, 0.6, &checked), 0.0);
        // The paper's rule ignores the check.
        assert_eq!(reward(&p(0.5, 0.5, Some(true)), 0.1, 0.6, &m()), 0.0);
        assert_eq!(reward(&p(0.5, 0.5, Some(false)), 0.9, 0.6, &m()), 1.0);
        // A grasp's facts carry no check.
        let g = OutcomeFacts::Grasp {
            target_grasped: false,
            inside_amodal: false,
            gti: GtiFacts::default(),
        };
        assert_eq!(g.with_grasp_checks(Some(false), Some(true)), g);
    }

    #[test]
    fn a_relative_check_rewards_only_a_push_that_turned_a_miss_into_a_lift() {
        let p = |after_occlusion, before, after| {
            OutcomeFacts::Push {
                occlusion_before: 0.5,
                occlusion_after: after_occlusion,
                grasp_before: None,
                grasp_after: None,
                gti: GtiFacts::default(),
            }
            .with_grasp_checks(before, after)
        };
        let relative = MethodConfig {
            push_reward_checked: true,
            push_reward_relative: true,
            ..m()
        };
        // Missed before, lifted after: the push enabled it, whatever the Q said.
        assert_eq!(
            reward(&p(0.5, Some(false), Some(true)), 0.1, 0.6, &relative),
            1.0
        );
        // Lifted before too: the push added nothing; only a reveal earns.
        assert_eq!(
            reward(&p(0.5, Some(true), Some(true)), 0.9, 0.6, &relative),
            0.0
        );
        assert_eq!(
            reward(&p(0.3, Some(true), Some(true)), 0.9, 0.6, &relative),
            0.5
        );
        // Missed after: nothing enabled.
        assert_eq!(
            reward(&p(0.5, Some(false), Some(false)), 0.9, 0.6, &relative),
            0.0
        );
        assert_eq!(
            reward(&p(0.5, Some(true), Some(false)), 0.9, 0.6, &relative),
            0.0
        );
        // A missing check falls back to the Q rule.
        assert_eq!(reward(&p(0.5, None, Some(true)), 0.9, 0.6, &relative), 1.0);
        assert_eq!(reward(&p(0.5, None, Some(true)), 0.1, 0.6, &relative), 0.0);
        assert_eq!(reward(&p(0.5, Some(false), None), 0.1, 0.6, &relative), 0.0);
        // The absolute check ignores the grasp before.
        let absolute = MethodConfig {
            push_reward_relative: false,
            ..relative.clone()
        };
        assert_eq!(
            reward(&p(0.5, Some(true), Some(true)), 0.1, 0.6, &absolute),
            1.0
        );
    }

    #[test]
    fn t_g_follows_the_hand_computed_sequence() {
        // β = 0.95 from 0.5: 0.95·0.5 + 0.05·1.0 = 0.525; then 0.95·0.525 + 0.05·0.0 = 0.49875;
        // then 0.95·0.49875 + 0.05·0.8 = 0.5138125.
        let mut t = GraspThreshold::new(&m());
        assert!((t.update_after_push(1.0) - 0.525).abs() < 1e-6);
        assert!((t.update_after_push(0.0) - 0.49875).abs() < 1e-6);
        assert!((t.update_after_push(0.8) - 0.513_812_5).abs() < 1e-6);
        assert!(
            (t.update_after_push(f32::NAN) - 0.513_812_5).abs() < 1e-6,
            "a NaN Q does not poison T_g"
        );
        assert_eq!(GraspThreshold::with_value(&m(), 0.3).value(), 0.3);
    }

    const PUSH: Primitive = Primitive::Push;
    const GRASP: Primitive = Primitive::Grasp;

    #[test]
    fn terminal_transitions_carry_no_future_term() {
        assert_eq!(td_target(1.0, 5.0, true, GRASP, &m()), 1.0);
        assert_eq!(td_target(0.5, 5.0, true, PUSH, &m()), 0.5);
        assert_eq!(td_target(0.25, 0.8, false, PUSH, &m()), 0.65);
        let no_future = MethodConfig { gamma: 0.0, ..m() };
        assert_eq!(td_target(0.0, 0.8, false, PUSH, &no_future), 0.0);
    }

    #[test]
    fn a_failed_grasp_is_worth_its_own_reward_and_less_than_a_success() {
        // Default grasp_gamma 0: whatever the next state is worth.
        assert_eq!(td_target(0.25, 1.5, false, GRASP, &m()), 0.25);
        assert_eq!(td_target(0.0, 2.0, false, GRASP, &m()), 0.0);
        assert!(td_target(0.25, 2.0, false, GRASP, &m()) < td_target(1.0, 0.0, true, GRASP, &m()));
        // The paper's single γ: a failed grasp before a good push is worth a success.
        let paper = MethodConfig {
            grasp_gamma: 0.5,
            ..m()
        };
        assert_eq!(td_target(0.25, 1.5, false, GRASP, &paper), 1.0);
        assert_eq!(td_target(0.25, 1.5, false, PUSH, &m()), 1.0);
    }

    #[test]
    fn the_bootstrapped_value_is_clamped_to_what_any_policy_can_earn() {
        assert_eq!(value_ceiling(&m()), 2.0, "max reward 1 / (1 − 0.5)");
        // 0.5 + 0.5 · min(2.7, 2) and 0.25 + 0.5 · max(−0.4, 0).
        assert_eq!(td_target(0.5, 2.7, false, PUSH, &m()), 1.5);
        assert_eq!(td_target(0.25, -0.4, false, PUSH, &m()), 0.25);
        let bigger = MethodConfig {
            reward_push_reveals: 3.0,
            gamma: 0.75,
            ..m()
        };
        assert_eq!(value_ceiling(&bigger), 12.0);
    }

    fn gti() -> MethodConfig {
        MethodConfig {
            family: MethodFamily::Gti,
            gamma: 0.5,
            grasp_gamma: 0.5,
            ..m()
        }
    }

    fn facts(grasp: bool, target_grasped: bool, gti: GtiFacts) -> OutcomeFacts {
        if grasp {
            OutcomeFacts::Grasp {
                target_grasped,
                inside_amodal: false,
                gti,
            }
        } else {
            OutcomeFacts::Push {
                occlusion_before: 0.9,
                occlusion_after: 0.1,
                grasp_before: None,
                grasp_after: None,
                gti,
            }
        }
    }

    #[test]
    fn every_gti_reward_case() {
        let f = |cells_on_target, margin_before, margin_after| GtiFacts {
            cells_on_target,
            margin_before,
            margin_after,
            changed_cells: 1000,
        };
        let g = gti();
        // Grasps: the target, on its hull, elsewhere. OPG's inside-the-mask flag is not read.
        assert_eq!(
            reward(&facts(true, true, f(0, 0.5, 0.5)), 0.0, 0.5, &g),
            1.0
        );
        assert_eq!(
            reward(&facts(true, false, f(1, 0.5, 0.5)), 0.0, 0.5, &g),
            0.5
        );
        assert_eq!(
            reward(&facts(true, false, f(0, 0.5, 0.5)), 9.0, 0.5, &g),
            0.0
        );
        // Pushes: the margin freed by more than 0.1 wins over a line on the target; exactly
        // 0.1 is not more; six cells of the line on the hull are more than five, five are not.
        assert_eq!(
            reward(&facts(false, false, f(6, 0.6, 0.45)), 0.0, 0.5, &g),
            0.5
        );
        assert_eq!(
            reward(&facts(false, false, f(0, 0.6, 0.45)), 0.0, 0.5, &g),
            0.5
        );
        assert_eq!(
            reward(&facts(false, false, f(6, 0.5, 0.4)), 0.0, 0.5, &g),
            0.25
        );
        assert_eq!(
            reward(&facts(false, false, f(5, 0.5, 0.5)), 0.0, 0.5, &g),
            0.0
        );
        // Neither T_g nor the occlusion drop (0.9 → 0.1 here) count under GTI.
        assert_eq!(
            reward(&facts(false, false, f(0, 0.5, 0.5)), 5.0, 0.1, &g),
            0.0
        );
        assert_eq!(
            reward(&facts(false, false, f(0, 0.5, 0.5)), 5.0, 0.1, &m()),
            1.0
        );
        assert_eq!(value_ceiling(&g), 2.0, "GTI's largest reward 1 / (1 − 0.5)");
    }

    #[test]
    fn gti_has_no_future_term_when_the_scene_did_not_change() {
        let changed = |changed_cells| GtiFacts {
            changed_cells,
            ..GtiFacts::default()
        };
        let g = gti();
        assert!(
            !has_future(&facts(false, false, changed(300)), &g),
            "300 is not more"
        );
        assert!(has_future(&facts(false, false, changed(301)), &g));
        assert!(!has_future(&facts(true, false, changed(0)), &g));
        assert!(
            has_future(&facts(true, false, changed(0)), &m()),
            "OPG always has one"
        );
    }
}
