//! The coordinator (ARCHITECTURE §5, paper §III-F): a 3-layer MLP that reads
//! (q_p, q_g, o, a_b, a_n, f_c) and outputs the probability that grasping now succeeds; the
//! actor grasps when it exceeds `method.coordinator_grasp_probability` (paper: 0.5). Trained with binary cross-entropy on grasp outcomes only.
//!
//! The features themselves are computed once, in `opg_common::coordinator`, for the actor
//! that decides and the transition it records.

use opg_common::coordinator::CoordinatorFeatures;
use tch::nn::{self, Module};
use tch::{Device, Tensor};

/// Inputs per decision.
pub const FEATURES: i64 = 6;
/// f_c enters the network capped at this count: beyond it more failures tell nothing new
/// and an unbounded input would dominate the others.
pub const MAX_GRASP_FAILURES: u32 = 10;

/// The feature vector in the network's order.
pub fn feature_vector(f: &CoordinatorFeatures) -> [f32; FEATURES as usize] {
    [
        f.best_push_q,
        f.best_grasp_q,
        f.occlusion,
        f.boundary_occupancy,
        f.boundary_to_mask,
        f.grasp_failures.min(MAX_GRASP_FAILURES) as f32,
    ]
}

/// `[N, 6]` features on `device`.
pub fn features_tensor(fs: &[CoordinatorFeatures], device: Device) -> Tensor {
    let flat: Vec<f32> = fs.iter().flat_map(feature_vector).collect();
    Tensor::from_slice(&flat)
        .view([fs.len() as i64, FEATURES])
        .to_device(device)
}

/// 6 → hidden → hidden → 1 with ReLUs; the output is a logit.
#[derive(Debug)]
pub struct Coordinator {
    fc1: nn::Linear,
    fc2: nn::Linear,
    fc3: nn::Linear,
}

impl Coordinator {
    /// Builds the MLP under `p`.
    pub fn new(p: &nn::Path, hidden: i64) -> Self {
        Coordinator {
            fc1: nn::linear(p / "fc1", FEATURES, hidden, Default::default()),
            fc2: nn::linear(p / "fc2", hidden, hidden, Default::default()),
            fc3: nn::linear(p / "fc3", hidden, 1, Default::default()),
        }
    }

    /// `[N, 6]` → `[N]` logits.
    pub fn logits(&self, x: &Tensor) -> Tensor {
        let y = self.fc1.forward(x).relu();
        let y = self.fc2.forward(&y).relu();
        self.fc3.forward(&y).squeeze_dim(1)
    }

    /// Probability that grasping now succeeds.
    pub fn grasp_probability(&self, f: &CoordinatorFeatures, device: Device) -> f64 {
        tch::no_grad(|| {
            self.logits(&features_tensor(std::slice::from_ref(f), device))
                .sigmoid()
                .double_value(&[0])
        })
    }
}
