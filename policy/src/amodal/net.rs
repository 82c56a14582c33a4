//! The amodal completion network (ARCHITECTURE §6): target-conditioned, it reads the window around
//! the target's visible part — RGB, relative depth and the visible mask ([`super::window`]) —
//! and outputs amodal-mask logits on the same grid. A small U-Net: three 2× poolings with a
//! skip at each scale, two 3 × 3 convolutions with batch norm per stage. Loss: binary
//! cross-entropy plus soft Dice.

use std::collections::BTreeMap;

use tch::nn::{self, Module, ModuleT, OptimizerConfig};
use tch::{Device, Kind, Tensor};

use super::window::{input_planes, paste_back, window_around, FrameView, Window, INPUT_PLANES};
use crate::error::{PolicyError, TorchContext};
use crate::params;

/// `format` metadata of a checkpoint file.
pub const CHECKPOINT_FORMAT: &str = "opg-amodal/1";

/// The network's shape: what a checkpoint records and loading rebuilds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct NetShape {
    /// Input grid side (a multiple of 8).
    pub input_side: usize,
    /// Frame pixels the window spans before resampling.
    pub window_px: usize,
    /// Channels of the first stage (doubled at each pooling).
    pub channels: i64,
}

impl Default for NetShape {
    fn default() -> Self {
        NetShape {
            input_side: 80,
            window_px: 160,
            channels: 16,
        }
    }
}

impl NetShape {
    /// The rule it breaks, if any, naming the field.
    pub fn check(&self) -> Result<(), String> {
        let bad = |field, reason: String| Err(format!("{field}: {reason}"));
        if self.input_side < 16 || self.input_side > 512 || self.input_side % 8 != 0 {
            return bad(
                "input_side",
                format!("{} is not a multiple of 8 in 16..=512", self.input_side),
            );
        }
        if self.window_px < self.input_side / 4 || self.window_px > 2048 {
            return bad(
                "window_px",
                format!("{} is outside input_side / 4..=2048", self.window_px),
            );
        }
        if !(4..=128).contains(&self.channels) {
            return bad("channels", format!("{} is outside 4..=128", self.channels));
        }
        Ok(())
    }
}

/// Two 3 × 3 convolutions, each with batch norm and ReLU.
#[derive(Debug)]
struct Stage {
    layers: Vec<(nn::Conv2D, nn::BatchNorm)>,
}

impl Stage {
    fn new(p: nn::Path, i: i64, o: i64) -> Self {
        let conv = nn::ConvConfig {
            padding: 1,
            bias: false,
            ..Default::default()
        };
        let layers = [(i, "1"), (o, "2")]
            .into_iter()
            .map(|(inputs, k)| {
                (
                    nn::conv2d(&p / format!("conv{k}"), inputs, o, 3, conv),
                    nn::batch_norm2d(&p / format!("bn{k}"), o, Default::default()),
                )
            })
            .collect();
        Stage { layers }
    }

    fn forward_t(&self, x: &Tensor, train: bool) -> Tensor {
        self.layers.iter().fold(x.shallow_clone(), |y, (conv, bn)| {
            bn.forward_t(&conv.forward(&y), train).relu()
        })
    }
}

/// One target's predicted amodal mask over the whole camera frame.
#[derive(Debug, Clone)]
pub struct FramePrediction {
    /// The window the network saw.
    pub window: Window,
    /// The amodal mask, one flag per frame pixel (the visible mask included).
    pub mask: Vec<bool>,
}

/// The network and its variables.
#[derive(Debug)]
pub struct AmodalNet {
    vs: nn::VarStore,
    shape: NetShape,
    down: Vec<Stage>,
    middle: Stage,
    up: Vec<Stage>,
    head: nn::Conv2D,
}

impl AmodalNet {
    /// A freshly initialised network on `device` (libtorch's global RNG: seed it first).
    pub fn new(shape: NetShape, device: Device) -> Result<Self, PolicyError> {
        shape
            .check()
            .map_err(|e| PolicyError::params("amodal network", e))?;
        let vs = nn::VarStore::new(device);
        let root = vs.root();
        let c = shape.channels;
        let widths = [c, 2 * c, 4 * c];
        let mut down = Vec::new();
        let mut inputs = INPUT_PLANES as i64;
        for (k, &w) in widths.iter().enumerate() {
            down.push(Stage::new(&root / format!("down{k}"), inputs, w));
            inputs = w;
        }
        let middle = Stage::new(&root / "middle", inputs, 8 * c);
        let mut up = Vec::new();
        let mut below = 8 * c;
        for (k, &w) in widths.iter().enumerate().rev() {
            up.push(Stage::new(&root / format!("up{k}"), below + w, w));
            below = w;
        }
        let head = nn::conv2d(&root / "head", c, 1, 1, Default::default());
        Ok(AmodalNet {
            vs,
            shape,
            down,
            middle,
            up,
            head,
        })
    }

    /// The network's shape.
    pub fn shape(&self) -> NetShape {
        self.shape
    }

    /// The device its variables are on.
    pub fn device(&self) -> Device {
        self.vs.device()
    }

    /// `[N, INPUT_PLANES, S, S]` → `[N, S, S]` logits.
    pub fn forward_t(&self, x: &Tensor, train: bool) -> Tensor {
        let mut skips = Vec::with_capacity(self.down.len());
        let mut y = x.shallow_clone();
        for stage in &self.down {
            let s = stage.forward_t(&y, train);
            y = s.max_pool2d_default(2);
            skips.push(s);
        }
        y = self.middle.forward_t(&y, train);
        for stage in &self.up {
            let skip = skips.pop().expect("one skip per stage");
            let up = y.upsample_nearest2d(&skip.size()[2..], None, None);
            y = stage.forward_t(&Tensor::cat(&[up, skip], 1), train);
        }
        self.head.forward(&y).squeeze_dim(1)
    }

    /// Mean BCE plus mean soft Dice loss of `logits` against `target` (both `[N, S, S]`).
    pub fn loss(logits: &Tensor, target: &Tensor) -> Tensor {
        let bce = logits.binary_cross_entropy_with_logits::<Tensor>(
            target,
            None,
            None,
            tch::Reduction::Mean,
        );
        let p = logits.sigmoid();
        let dims: &[i64] = &[1, 2];
        let inter = (&p * target).sum_dim_intlist(dims, false, Kind::Float);
        let total = p.sum_dim_intlist(dims, false, Kind::Float)
            + target.sum_dim_intlist(dims, false, Kind::Float);
        let dice: Tensor = 1.0 - (2.0 * inter + 1.0) / (total + 1.0);
        bce + dice.mean(Kind::Float)
    }

    /// An Adam optimiser over the network's variables.
    pub fn adam(&self, learning_rate: f64) -> Result<nn::Optimizer, PolicyError> {
        nn::Adam::default()
            .build(&self.vs, learning_rate)
            .ctx(|| "building the amodal network's optimiser".into())
    }

    /// The amodal mask over the whole frame of each target `(frame, visible mask)`: the window
    /// around the visible part, one batched forward pass, the thresholded logits pasted back
    /// (the visible mask included). `None` for a target with an empty visible mask, which
    /// gives the network nothing to centre on.
    pub fn predict_frame_masks(
        &self,
        targets: &[(FrameView<'_>, &[bool])],
    ) -> Result<Vec<Option<FramePrediction>>, PolicyError> {
        let side = self.shape.input_side;
        let windows: Vec<Option<Window>> = targets
            .iter()
            .map(|(f, visible)| window_around(visible, f.width, f.height, self.shape.window_px))
            .collect();
        let planes: Vec<f32> = targets
            .iter()
            .zip(&windows)
            .filter_map(|((f, visible), w)| Some(input_planes(f, visible, w.as_ref()?, side)))
            .flatten()
            .collect();
        let batch = windows.iter().flatten().count();
        let mut flags: Vec<bool> = Vec::new();
        if batch > 0 {
            let x = Tensor::from_slice(&planes)
                .view([batch as i64, INPUT_PLANES as i64, side as i64, side as i64])
                .to_device(self.device());
            let on = tch::no_grad(|| self.forward_t(&x, false))
                .gt(0.0)
                .to_device(Device::Cpu)
                .flatten(0, -1);
            flags = Vec::<bool>::try_from(&on).ctx(|| "reading the amodal prediction".into())?;
        }
        let mut next = 0;
        Ok(targets
            .iter()
            .zip(windows)
            .map(|((f, visible), w)| {
                let w = w?;
                let grid = &flags[next * side * side..(next + 1) * side * side];
                next += 1;
                Some(FramePrediction {
                    window: w,
                    mask: paste_back(grid, side, &w, visible, f.width, f.height),
                })
            })
            .collect())
    }

    fn named_tensors(&self) -> BTreeMap<String, Tensor> {
        self.vs.variables().into_iter().collect()
    }

    /// The variables and the shape as safetensors bytes.
    pub fn to_safetensors(&self) -> Result<Vec<u8>, PolicyError> {
        let tensors: Vec<(String, Tensor)> = self.named_tensors().into_iter().collect();
        let metadata = BTreeMap::from([
            ("format".to_string(), CHECKPOINT_FORMAT.to_string()),
            ("input_side".to_string(), self.shape.input_side.to_string()),
            ("window_px".to_string(), self.shape.window_px.to_string()),
            ("channels".to_string(), self.shape.channels.to_string()),
        ]);
        params::to_safetensors(&tensors, metadata)
    }

    /// A network from bytes written by [`AmodalNet::to_safetensors`], on `device`: its shape
    /// from the metadata, then every tensor strictly. `origin` names the bytes in errors.
    pub fn from_safetensors(
        bytes: &[u8],
        origin: &str,
        device: Device,
    ) -> Result<Self, PolicyError> {
        let file = params::from_safetensors(bytes, origin)?;
        let meta = |key: &str| -> Result<&str, PolicyError> {
            file.metadata.get(key).map(String::as_str).ok_or_else(|| {
                PolicyError::params(
                    origin,
                    format!("no `{key}` metadata: not an amodal checkpoint"),
                )
            })
        };
        if meta("format")? != CHECKPOINT_FORMAT {
            return Err(PolicyError::params(
                origin,
                format!(
                    "format `{}`, expected `{CHECKPOINT_FORMAT}`",
                    meta("format")?
                ),
            ));
        }
        let number = |key: &str| -> Result<i64, PolicyError> {
            meta(key)?
                .parse()
                .map_err(|e| PolicyError::params(origin, format!("`{key}`: {e}")))
        };
        let shape = NetShape {
            input_side: number("input_side")?.max(0) as usize,
            window_px: number("window_px")?.max(0) as usize,
            channels: number("channels")?,
        };
        shape.check().map_err(|e| PolicyError::params(origin, e))?;
        let net = AmodalNet::new(shape, device)?;
        let src = params::tensors_by_name(&file, origin)?;
        tch::no_grad(|| params::copy_strict(&net.named_tensors(), &src, origin))?;
        Ok(net)
    }

    /// Loads a checkpoint file (bounded in size) onto `device`.
    pub fn load_file(path: &std::path::Path, device: Device) -> Result<Self, PolicyError> {
        let (bytes, origin) = params::read_params_bytes(path)?;
        Self::from_safetensors(&bytes, &origin, device)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shapes_round_trip_through_a_checkpoint_and_bad_ones_are_named() {
        tch::manual_seed(3);
        let shape = NetShape {
            input_side: 16,
            window_px: 32,
            channels: 4,
        };
        let net = AmodalNet::new(shape, Device::Cpu).unwrap();
        let x = Tensor::rand([2, INPUT_PLANES as i64, 16, 16], (Kind::Float, Device::Cpu));
        let y = net.forward_t(&x, false);
        assert_eq!(y.size(), [2, 16, 16]);
        let tmp = tempfile::tempdir().unwrap();
        let path = tmp.path().join("amodal.safetensors");
        std::fs::write(&path, net.to_safetensors().unwrap()).unwrap();
        let back = AmodalNet::load_file(&path, Device::Cpu).unwrap();
        assert_eq!(back.shape(), shape);
        let diff = (back.forward_t(&x, false) - y)
            .abs()
            .max()
            .double_value(&[]);
        assert_eq!(diff, 0.0, "the same outputs after loading");

        std::fs::write(&path, b"not a checkpoint").unwrap();
        let e = AmodalNet::load_file(&path, Device::Cpu)
            .unwrap_err()
            .to_string();
        assert!(e.contains("amodal.safetensors"), "{e}");
        let e = AmodalNet::new(
            NetShape {
                input_side: 20,
                ..shape
            },
            Device::Cpu,
        )
        .unwrap_err();
        assert!(e.to_string().contains("input_side"), "{e}");
    }

    #[test]
    fn the_loss_is_lowest_for_the_right_mask() {
        let target = Tensor::zeros([1, 8, 8], (Kind::Float, Device::Cpu));
        let _ = target.narrow(1, 2, 4).narrow(2, 2, 4).fill_(1.0);
        let right = (&target * 20.0) - 10.0;
        let wrong = 10.0 - (&target * 20.0);
        let half = Tensor::zeros([1, 8, 8], (Kind::Float, Device::Cpu));
        let l = |x: &Tensor| AmodalNet::loss(x, &target).double_value(&[]);
        assert!(l(&right) < 0.01, "{}", l(&right));
        assert!(l(&right) < l(&half) && l(&half) < l(&wrong));
    }
}
