//! DenseNet-121 features (Huang et al. 2017) with torchvision's parameter names, so ImageNet
//! weights exported from torchvision load by name.
//!
//! Layout under the given path (torchvision's `features.*`): `conv0` 7×7/2, `norm0`, max-pool
//! 3×3/2, four dense blocks of 6, 12, 24, 16 layers (growth 32, bottleneck 4·32) with a
//! transition (BN, ReLU, 1×1 conv halving the channels, 2×2 average pool) between blocks, and
//! `norm5`. Output: 1024 channels at stride 32, after a final ReLU (as torchvision applies it).
//!
//! `ops/export_densenet121.py` writes torchvision's `features.*` tensors (without the
//! `num_batches_tracked` counters) to a safetensors file; [`load_imagenet`] reads it.

use std::collections::{HashMap, HashSet};

use tch::nn::{self, ModuleT};
use tch::Tensor;

use crate::error::PolicyError;
use crate::params::{read_safetensors_file, tensors_by_name};

/// Dense layers per block.
pub const BLOCKS: [usize; 4] = [6, 12, 24, 16];
/// Channels each dense layer adds.
pub const GROWTH: i64 = 32;
/// Bottleneck width factor.
pub const BOTTLENECK: i64 = 4;
/// Channels of `conv0`.
pub const STEM: i64 = 64;
/// Output channels.
pub const OUT_CHANNELS: i64 = 1024;
/// Output stride.
pub const STRIDE: i64 = 32;

fn bn(p: nn::Path, c: i64) -> nn::BatchNorm {
    nn::batch_norm2d(
        p,
        c,
        nn::BatchNormConfig {
            ws_init: nn::Init::Const(1.0),
            ..Default::default()
        },
    )
}

fn conv(p: nn::Path, i: i64, o: i64, k: i64, stride: i64, padding: i64) -> nn::Conv2D {
    nn::conv2d(
        p,
        i,
        o,
        k,
        nn::ConvConfig {
            stride,
            padding,
            bias: false,
            ws_init: nn::init::DEFAULT_KAIMING_UNIFORM,
            ..Default::default()
        },
    )
}

#[derive(Debug)]
struct DenseLayer {
    norm1: nn::BatchNorm,
    conv1: nn::Conv2D,
    norm2: nn::BatchNorm,
    conv2: nn::Conv2D,
}

#[derive(Debug)]
struct Transition {
    norm: nn::BatchNorm,
    conv: nn::Conv2D,
}

/// DenseNet-121's feature extractor.
#[derive(Debug)]
pub struct DenseNetFeatures {
    conv0: nn::Conv2D,
    norm0: nn::BatchNorm,
    blocks: Vec<Vec<DenseLayer>>,
    transitions: Vec<Transition>,
    norm5: nn::BatchNorm,
}

impl DenseNetFeatures {
    /// Builds the layers under `p` (e.g. `root / "trunk" / "features"`), taking 3 channels.
    pub fn new(p: &nn::Path) -> Self {
        let conv0 = conv(p / "conv0", 3, STEM, 7, 2, 3);
        let norm0 = bn(p / "norm0", STEM);
        let mut channels = STEM;
        let mut blocks = Vec::new();
        let mut transitions = Vec::new();
        for (b, &layers) in BLOCKS.iter().enumerate() {
            let bp = p / format!("denseblock{}", b + 1);
            let mut block = Vec::new();
            for l in 0..layers {
                let lp = &bp / format!("denselayer{}", l + 1);
                let inner = BOTTLENECK * GROWTH;
                block.push(DenseLayer {
                    norm1: bn(&lp / "norm1", channels),
                    conv1: conv(&lp / "conv1", channels, inner, 1, 1, 0),
                    norm2: bn(&lp / "norm2", inner),
                    conv2: conv(&lp / "conv2", inner, GROWTH, 3, 1, 1),
                });
                channels += GROWTH;
            }
            blocks.push(block);
            if b + 1 < BLOCKS.len() {
                let tp = p / format!("transition{}", b + 1);
                transitions.push(Transition {
                    norm: bn(&tp / "norm", channels),
                    conv: conv(&tp / "conv", channels, channels / 2, 1, 1, 0),
                });
                channels /= 2;
            }
        }
        debug_assert_eq!(channels, OUT_CHANNELS);
        let norm5 = bn(p / "norm5", channels);
        DenseNetFeatures {
            conv0,
            norm0,
            blocks,
            transitions,
            norm5,
        }
    }

    /// `[N, 3, H, W]` → `[N, 1024, H/32, W/32]`.
    pub fn forward_t(&self, x: &Tensor, train: bool) -> Tensor {
        let mut x = self
            .norm0
            .forward_t(&self.conv0.forward_t(x, train), train)
            .relu()
            .max_pool2d([3, 3], [2, 2], [1, 1], [1, 1], false);
        for (b, block) in self.blocks.iter().enumerate() {
            for layer in block {
                let y = layer.norm1.forward_t(&x, train).relu();
                let y = layer.conv1.forward_t(&y, train);
                let y = layer.norm2.forward_t(&y, train).relu();
                let y = layer.conv2.forward_t(&y, train);
                x = Tensor::cat(&[x, y], 1);
            }
            if let Some(t) = self.transitions.get(b) {
                let y = t.norm.forward_t(&x, train).relu();
                x = t.conv.forward_t(&y, train).avg_pool2d(
                    [2, 2],
                    [2, 2],
                    [0, 0],
                    false,
                    true,
                    None::<i64>,
                );
            }
        }
        self.norm5.forward_t(&x, train).relu()
    }
}

/// What [`load_imagenet`] did.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct PretrainedReport {
    /// Tensors copied into the trunk.
    pub loaded: usize,
    /// File tensors deliberately skipped (torchvision's classifier and BN counters).
    pub skipped: Vec<String>,
    /// Network parameters the file does not cover (the input convolutions and the heads,
    /// which ImageNet has no weights for).
    pub not_loaded: Vec<String>,
}

/// Loads ImageNet weights in torchvision's layout (`features.*`) into the variables of `vs`
/// named `<prefix>features.*`. Strict on the trunk: every trunk tensor must be in the file
/// with its shape, and the file may hold nothing else but torchvision's classifier and BN
/// counters; anything else is an error naming the tensor.
pub fn load_imagenet(
    vs: &nn::VarStore,
    prefix: &str,
    path: &std::path::Path,
) -> Result<PretrainedReport, PolicyError> {
    let origin = path.display().to_string();
    let file = read_safetensors_file(path)?;
    let file = tensors_by_name(&file, &origin)?;
    let vars = vs.variables();
    let trunk: HashMap<&str, &Tensor> = vars
        .iter()
        .filter_map(|(n, t)| n.strip_prefix(prefix).map(|rest| (rest, t)))
        .filter(|(n, _)| n.starts_with("features."))
        .collect();
    if trunk.is_empty() {
        return Err(PolicyError::params(
            &origin,
            format!("the network has no `{prefix}features.*` trunk to load into"),
        ));
    }
    let mut skipped = Vec::new();
    for name in file.keys() {
        if !trunk.contains_key(name.as_str()) {
            if name.starts_with("classifier.") || name.ends_with(".num_batches_tracked") {
                skipped.push(name.clone());
            } else {
                return Err(PolicyError::params(
                    &origin,
                    format!("tensor `{name}` is not part of DenseNet-121's features"),
                ));
            }
        }
    }
    let mut missing: Vec<&str> = trunk
        .keys()
        .filter(|n| !file.contains_key(**n))
        .copied()
        .collect();
    if !missing.is_empty() {
        missing.sort_unstable();
        return Err(PolicyError::params(
            &origin,
            format!(
                "{} trunk tensors missing from the file, first `{}`",
                missing.len(),
                missing[0]
            ),
        ));
    }
    tch::no_grad(|| -> Result<(), PolicyError> {
        for (name, dst) in &trunk {
            let src = &file[*name];
            if src.size() != dst.size() {
                return Err(PolicyError::params(
                    &origin,
                    format!(
                        "tensor `{name}`: file shape {:?}, network shape {:?}",
                        src.size(),
                        dst.size()
                    ),
                ));
            }
            let mut dst = (*dst).shallow_clone();
            dst.copy_(src);
        }
        Ok(())
    })?;
    let covered: HashSet<String> = trunk.keys().map(|n| format!("{prefix}{n}")).collect();
    let mut not_loaded: Vec<String> = vars
        .keys()
        .filter(|n| !covered.contains(*n))
        .cloned()
        .collect();
    not_loaded.sort();
    skipped.sort();
    Ok(PretrainedReport {
        loaded: trunk.len(),
        skipped,
        not_loaded,
    })
}
