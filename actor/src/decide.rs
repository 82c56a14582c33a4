//! The policy's decision on one state (DESIGN §5): the action type — ε-greedy during the first
//! stage, the coordinator after it (in training still a random type with probability
//! `schedule.coordinator_epsilon`) — then the argmax pixel and rotation of that head. Shared by
//! the training actors and the evaluator (which decides with ε = 0).
//!
//! The greedy action type (first stage, and while the coordinator has not yet seen enough
//! successful grasps) is "grasp when the best grasp Q exceeds T_g". Comparing the two heads'
//! best Q instead, the obvious reading, never grasps under the paper's rewards: a push earns 1
//! whenever the next best grasp Q beats T_g, an EMA of that same value, so about every other
//! push is rewarded and pushing forever is worth ≈ 1 + γ·V while a successful grasp is worth 1
//! (terminal). Measured: with the head comparison a 15-minute run pushed at almost every action
//! and retrieved 0 of 264 targets. T_g is the learner's running "good grasp" level, the
//! threshold the push reward already uses.

use opg_common::learner_protocol::Stage;
use opg_common::wire::{CoordinatorFeatures, PrimitiveKind};
use opg_policy::net::{best_action, head_index};
use opg_policy::Policy;
use tch::Tensor;

/// A decision.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Choice {
    /// Push or grasp.
    pub primitive: PrimitiveKind,
    /// Rotation index.
    pub rotation: i64,
    /// Heightmap row.
    pub row: i64,
    /// Heightmap column.
    pub col: i64,
    /// Q at the chosen action.
    pub q: f32,
    /// Drawn by exploration rather than the argmax ([`explore_grasp`]).
    pub explored: bool,
}

/// Best push and best grasp Q of `[R, 2, S, S]` maps.
pub fn best_qs(q: &Tensor) -> (f32, f32) {
    (
        best_action(q, PrimitiveKind::Push).3,
        best_action(q, PrimitiveKind::Grasp).3,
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
}

/// The greedy action type without the coordinator: grasp when the best grasp Q beats T_g.
pub fn greedy_primitive(best_grasp_q: f32, t_g: f32) -> PrimitiveKind {
    if best_grasp_q > t_g {
        PrimitiveKind::Grasp
    } else {
        PrimitiveKind::Push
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
    pub argmax: opg_common::wire::ActionRecord,
}

/// Best Q of each head and the argmax over both heads of `q`.
pub fn next_state_best(q: &Tensor) -> NextStateBest {
    let push = best_action(q, PrimitiveKind::Push);
    let grasp = best_action(q, PrimitiveKind::Grasp);
    let (primitive, (rotation, row, col, _)) = if grasp.3 >= push.3 {
        (PrimitiveKind::Grasp, grasp)
    } else {
        (PrimitiveKind::Push, push)
    };
    NextStateBest {
        push_q: push.3,
        grasp_q: grasp.3,
        argmax: opg_common::wire::ActionRecord {
            primitive,
            rotation: rotation as u8,
            row: row as u16,
            col: col as u16,
            explored: false,
        },
    }
}

/// Chooses the action on `q` (`[R, 2, S, S]`). `coin` draws uniform numbers in [0, 1) for ε.
pub fn choose(
    policy: &Policy,
    q: &Tensor,
    features: &CoordinatorFeatures,
    context: DecisionContext,
    mut coin: impl FnMut() -> f32,
) -> Choice {
    let DecisionContext {
        stage,
        coordinator_ready,
        epsilon,
        t_g,
    } = context;
    let explore = epsilon > 0.0 && coin() < epsilon;
    let primitive = match stage {
        _ if explore => {
            if coin() < 0.5 {
                PrimitiveKind::Push
            } else {
                PrimitiveKind::Grasp
            }
        }
        Stage::EpsilonGreedy => greedy_primitive(features.best_grasp_q, t_g),
        // Until the coordinator has seen successful grasps it would only ever say "push".
        Stage::Coordinator if !coordinator_ready => greedy_primitive(features.best_grasp_q, t_g),
        Stage::Coordinator => {
            if policy.coordinator().should_grasp(features, policy.device()) {
                PrimitiveKind::Grasp
            } else {
                PrimitiveKind::Push
            }
        }
    };
    let (rotation, row, col, q) = best_action(q, primitive);
    Choice {
        primitive,
        rotation,
        row,
        col,
        q,
        explored: false,
    }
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
    let rotation = pick(rotations, coin()) as i64;
    let (row, col) = ((cell / side) as i64, (cell % side) as i64);
    let value = q.double_value(&[rotation, head_index(PrimitiveKind::Grasp), row, col]) as f32;
    Some(Choice {
        primitive: PrimitiveKind::Grasp,
        rotation,
        row,
        col,
        q: value,
        explored: true,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use opg_common::config::NetworkConfig;
    use tch::{Device, Kind};

    #[test]
    fn an_unready_coordinator_is_not_asked_and_a_ready_one_decides() {
        let policy = Policy::new(&NetworkConfig::default(), 64, Device::Cpu);
        let q = Tensor::zeros([16, 2, 64, 64], (Kind::Float, Device::Cpu));
        let _ = q.get(3).get(1).get(10).get(20).fill_(1.0); // best grasp
        let _ = q.get(5).get(0).get(30).get(40).fill_(0.5); // best push
        let f = CoordinatorFeatures {
            best_push_q: 0.5,
            best_grasp_q: 1.0,
            occlusion: 0.3,
            boundary_occupancy: 0.2,
            boundary_to_mask: 0.1,
            grasp_failures: 0,
        };
        let context = |stage, coordinator_ready, epsilon, t_g| DecisionContext {
            stage,
            coordinator_ready,
            epsilon,
            t_g,
        };
        let c = choose(
            &policy,
            &q,
            &f,
            context(Stage::Coordinator, false, 0.0, 0.9),
            || 1.0,
        );
        assert_eq!(
            (c.primitive, c.rotation, c.row, c.col, c.q, c.explored),
            (PrimitiveKind::Grasp, 3, 10, 20, 1.0, false)
        );
        // The same maps with T_g above the best grasp Q: push, at the push head's argmax.
        let c = choose(
            &policy,
            &q,
            &f,
            context(Stage::Coordinator, false, 0.0, 1.0),
            || 1.0,
        );
        assert_eq!(
            (c.primitive, c.rotation, c.row, c.col),
            (PrimitiveKind::Push, 5, 30, 40)
        );
        let asked = choose(
            &policy,
            &q,
            &f,
            context(Stage::Coordinator, true, 0.0, 0.9),
            || 1.0,
        );
        let expected = if policy.coordinator().should_grasp(&f, Device::Cpu) {
            PrimitiveKind::Grasp
        } else {
            PrimitiveKind::Push
        };
        assert_eq!(asked.primitive, expected);
        // ε = 1 with a coin below ½ forces a push even though grasping looks better.
        let explored = choose(
            &policy,
            &q,
            &f,
            context(Stage::EpsilonGreedy, false, 1.0, 0.0),
            || 0.25,
        );
        assert_eq!(
            (explored.primitive, explored.rotation),
            (PrimitiveKind::Push, 5)
        );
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
            let cell = (c.row * side as i64 + c.col) as usize;
            assert!(mask[cell], "cell {cell} is outside the mask");
            assert!((0..16).contains(&c.rotation));
            assert_eq!(c.primitive, PrimitiveKind::Grasp);
            assert!(c.explored);
            let expected = ((c.rotation * 2 + 1) * 64) as usize + cell;
            assert_eq!(c.q, expected as f32, "Q read at the grasp head's cell");
            seen.insert(cell);
        }
        assert!(seen.len() >= 3, "draws reach different cells: {seen:?}");
        assert!(explore_grasp(&q, &vec![false; side * side], side, || 0.5).is_none());
    }
}
