//! The Q-networks and the coordinator (ARCHITECTURE §5, paper §III-C/F).

use serde::{Deserialize, Serialize};

use super::Validator;

/// Which convolutional trunk the Q-networks stand on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum TrunkKind {
    /// A small convolutional stack sized for CPU runs (the default profile): stride 16, or 8
    /// with `network.light_decoder`.
    Light,
    /// DenseNet-121 features (the paper's), ImageNet weights from `network.pretrained`.
    Densenet121,
}

/// How the Q-networks' own convolutions (the input layers, the light trunk, the heads)
/// normalise their outputs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Normalisation {
    /// Batch norm (the paper's): statistics over the batch and the whole map in training,
    /// running statistics when acting.
    Batch,
    /// No statistics: a learnt scale and shift per channel. A cell's output depends on its
    /// receptive field only, in training as when acting, so a crop around a cell gives the
    /// full map's value and gradient there (`learner.loss_crop`).
    Affine,
}

/// The Q-networks and the coordinator (ARCHITECTURE §5, paper §III-C/F).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NetworkConfig {
    /// Trunk between the two input convolutions and the heads.
    pub trunk: TrunkKind,
    /// DenseNet-121 only: ImageNet weights as safetensors in torchvision's layout
    /// (`ops/export_densenet121.py`); empty: random initialisation.
    pub pretrained: String,
    /// Channels of the light trunk's four convolutions (two input layers, two trunk layers).
    pub light_channels: [usize; 4],
    /// Channels of the first head convolution (the second has half).
    pub head_channels: usize,
    /// Width of the coordinator MLP's two hidden layers.
    pub coordinator_hidden: usize,
    /// Depth heightmap scale: the network sees height / this.
    pub depth_scale_m: f32,
    /// The amodal-mask plane, average-pooled to the trunk's stride, joins the trunk features
    /// at both heads' input (not in the paper, whose mask enters with the other planes only).
    /// Default true: through four stride-2 layers of 8–64 channels the mask arrives diluted,
    /// and the grasp head put its maximum on other graspable blocks (measured: 64 % of argmax
    /// grasps outside the target's mask after 1,000 updates).
    pub mask_to_heads: bool,
    /// Light trunk only: a decoder step brings the heads to stride 8 — the stride-16 output
    /// upsampled ×2 beside the stride-8 layer's (a skip), fused by a 1×1 convolution to that
    /// layer's channels. Not the paper's (DenseNet, stride 32). Default true: the upsampled Q
    /// maps are bilinear, so their maxima sit on the coarse grid, every 16 cells = 3.2 cm at
    /// stride 16 — coarser than the 2.5–5 cm blocks. Measured, 12-minute runs with grasps
    /// inside the mask: training success (last 100 attempts) at 500 iterations 65 % at stride
    /// 16, 78 % at stride 8; random-15 at 500 iterations 30 % and 50 % (20 trials); at the cost
    /// of 3.2 → 2.4 actions/s.
    pub light_decoder: bool,
    /// Normalisation of the Q-networks' own convolutions (DenseNet-121 keeps its batch norms).
    /// Default "affine" (not the paper's "batch"): it makes the learner's cropped loss
    /// (`learner.loss_crop`) exact, and a policy behaves the same in training and acting. A
    /// layer norm over each cell's channels would be exact too, but where the rotated input is
    /// zero padding its Jacobian is 1/√ε: on a random network a gradient step of 1e-5 already
    /// overshot, where batch norm and affine follow the first-order prediction.
    pub normalisation: Normalisation,
}

impl Default for NetworkConfig {
    fn default() -> Self {
        Self {
            trunk: TrunkKind::Light,
            pretrained: String::new(),
            light_channels: [8, 16, 32, 64],
            head_channels: 64,
            coordinator_hidden: 64,
            depth_scale_m: 0.1,
            mask_to_heads: true,
            light_decoder: true,
            normalisation: Normalisation::Affine,
        }
    }
}

impl NetworkConfig {
    /// Checks this section's rules that serde cannot express, each broken one into `v`.
    pub(crate) fn validate(&self, v: &mut Validator) {
        let n = self;
        if n.light_channels.iter().any(|&c| c == 0 || c > 1024) {
            v.fail("network.light_channels", "every entry must be in 1..=1024");
        }
        if n.head_channels < 2 || n.head_channels > 1024 {
            v.fail("network.head_channels", "must be in 2..=1024");
        }
        if n.coordinator_hidden == 0 || n.coordinator_hidden > 4096 {
            v.fail("network.coordinator_hidden", "must be in 1..=4096");
        }
        v.positive("network.depth_scale_m", n.depth_scale_m);
        if n.trunk == TrunkKind::Light && !n.pretrained.is_empty() {
            v.fail(
                "network.pretrained",
                "applies to trunk = \"densenet121\" only",
            );
        }
    }
}
