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
