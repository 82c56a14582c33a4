//! The policy's decision on one state (DESIGN §5): the action type — ε-greedy on the best push
//! vs best grasp Q during the first stage, the coordinator after it — then the argmax pixel and
//! rotation of that head. Shared by the training actors and the evaluator.

use opg_common::learner_protocol::Stage;
use opg_common::wire::{CoordinatorFeatures, PrimitiveKind};
use opg_policy::net::best_action;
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
}

/// Best push and best grasp Q of `[R, 2, S, S]` maps.
pub fn best_qs(q: &Tensor) -> (f32, f32) {
    (
        best_action(q, PrimitiveKind::Push).3,
        best_action(q, PrimitiveKind::Grasp).3,
    )
}

/// Chooses the action on `q` (`[R, 2, S, S]`). `coin` draws uniform numbers in [0, 1) for ε.
pub fn choose(
    policy: &Policy,
    q: &Tensor,
    features: &CoordinatorFeatures,
    stage: Stage,
    coordinator_ready: bool,
    epsilon: f32,
    mut coin: impl FnMut() -> f32,
) -> Choice {
    let (best_push, best_grasp) = (features.best_push_q, features.best_grasp_q);
    let primitive = match stage {
        Stage::EpsilonGreedy => {
            if epsilon > 0.0 && coin() < epsilon {
                if coin() < 0.5 {
                    PrimitiveKind::Push
                } else {
                    PrimitiveKind::Grasp
                }
            } else if best_grasp >= best_push {
                PrimitiveKind::Grasp
            } else {
                PrimitiveKind::Push
            }
        }
        // Until the coordinator has seen successful grasps it would only ever say "push".
        Stage::Coordinator if !coordinator_ready => {
            if best_grasp >= best_push {
                PrimitiveKind::Grasp
            } else {
                PrimitiveKind::Push
            }
        }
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
    }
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
        let c = choose(&policy, &q, &f, Stage::Coordinator, false, 0.0, || 1.0);
        assert_eq!(
            (c.primitive, c.rotation, c.row, c.col, c.q),
            (PrimitiveKind::Grasp, 3, 10, 20, 1.0)
        );
        let asked = choose(&policy, &q, &f, Stage::Coordinator, true, 0.0, || 1.0);
        let expected = if policy.coordinator().should_grasp(&f, Device::Cpu) {
            PrimitiveKind::Grasp
        } else {
            PrimitiveKind::Push
        };
        assert_eq!(asked.primitive, expected);
        // ε = 1 with a coin below ½ forces a push even though grasping looks better.
        let explored = choose(&policy, &q, &f, Stage::EpsilonGreedy, false, 1.0, || 0.25);
        assert_eq!(
            (explored.primitive, explored.rotation),
            (PrimitiveKind::Push, 5)
        );
    }
}
