//! The push and grasp deep Q-networks (ARCHITECTURE §5, paper §III-C):
//!
//! ```text
//! state [N, 5, S, S] ─pad, R(θ_k)─▶ [N, 5, P, P] ─▶ input convolutions ×2 ─▶ trunk ─┬▶ push head  ─┐
//!                                                                                  └▶ grasp head ─┤
//!   Q [N, 2, S, S] ◀──── R(−θ_k), bilinear upsampling and crop in one resampling ◀───────────────────────────────┘
//! ```
//!
//! One trunk is shared by both heads; each head is three convolutions (3×3, 1×1, 1×1). The
//! light trunk (CPU runs) is four stride-2 3×3 convolutions counting the two input layers,
//! optionally followed by a decoder step back to stride 8 (`network.light_decoder`);
//! the paper's trunk is DenseNet-121 behind two stride-1 input layers that map the five
//! planes to the three channels its ImageNet weights expect.
//!
//! Channel 0 of the output is the push Q map, channel 1 the grasp Q map.

use opg_common::action::{Action, ActionSpace, BestAction, Primitive};
use opg_common::config::{NetworkConfig, Normalisation, TrunkKind};
use tch::nn::{self, ModuleT};
use tch::Tensor;

use crate::densenet::{self, DenseNetFeatures};
use crate::input::{INPUT_CHANNELS, MASK_PLANE};
use crate::restrict::{grasps_inside_mask, Restrictions};
use crate::rotation::{self, Direction};

/// Output channel of a primitive's Q map, as a tensor index ([`Primitive::head`]).
pub fn head_index(p: Primitive) -> i64 {
    p.head() as i64
}

/// A normalisation layer ([`Normalisation`]).
#[derive(Debug)]
enum Norm {
    Batch(nn::BatchNorm),
    /// No statistics: a learnt `[1, C, 1, 1]` scale and shift.
    Affine {
        scale: Tensor,
        shift: Tensor,
    },
}

impl Norm {
    fn new(p: nn::Path, channels: i64, kind: Normalisation) -> Self {
        match kind {
            Normalisation::Batch => Norm::Batch(nn::batch_norm2d(
                &p / "bn",
                channels,
                nn::BatchNormConfig {
                    ws_init: nn::Init::Const(1.0),
                    ..Default::default()
                },
            )),
            Normalisation::Affine => {
                let p = &p / "affine";
                Norm::Affine {
                    scale: p.var("scale", &[1, channels, 1, 1], nn::Init::Const(1.0)),
                    shift: p.var("shift", &[1, channels, 1, 1], nn::Init::Const(0.0)),
                }
            }
        }
    }

    fn forward_t(&self, x: &Tensor, train: bool) -> Tensor {
        match self {
            Norm::Batch(bn) => bn.forward_t(x, train),
            Norm::Affine { scale, shift } => x * scale + shift,
        }
    }
}

/// Convolution, normalisation and (optionally) ReLU.
#[derive(Debug)]
struct ConvBn {
    conv: nn::Conv2D,
    norm: Norm,
    relu: bool,
}

impl ConvBn {
    /// A k × k convolution from `i` to `o` channels at `stride`, normalised by `norm`, ReLU
    /// if `relu`.
    fn new(
        p: nn::Path,
        (i, o): (i64, i64),
        k: i64,
        stride: i64,
        relu: bool,
        norm: Normalisation,
    ) -> Self {
        ConvBn {
            conv: nn::conv2d(
                &p / "conv",
                i,
                o,
                k,
                nn::ConvConfig {
                    stride,
                    padding: k / 2,
                    bias: false,
                    ..Default::default()
                },
            ),
            norm: Norm::new(p, o, norm),
            relu,
        }
    }

    fn forward_t(&self, x: &Tensor, train: bool) -> Tensor {
        let y = self.norm.forward_t(&self.conv.forward_t(x, train), train);
        if self.relu {
            y.relu()
        } else {
            y
        }
    }
}

#[derive(Debug)]
enum Trunk {
    /// The stride-8 and stride-16 layers, and the optional decoder's fusing convolution.
    Light(Box<LightTrunk>),
    DenseNet(Box<DenseNetFeatures>),
}

/// The light trunk's layers after the input convolutions.
#[derive(Debug)]
struct LightTrunk {
    stride8: ConvBn,
    stride16: ConvBn,
    /// `network.light_decoder`: fuses the upsampled stride-16 output with the stride-8 one.
    decoder: Option<ConvBn>,
}

/// A push or grasp head: conv 3×3 → BN → ReLU → conv 1×1 → BN → ReLU → conv 1×1 → one map.
#[derive(Debug)]
struct Head {
    conv1: ConvBn,
    conv2: ConvBn,
    conv3: nn::Conv2D,
}

impl Head {
    fn new(p: nn::Path, input: i64, channels: i64, norm: Normalisation) -> Self {
        Head {
            conv1: ConvBn::new(&p / "conv1", (input, channels), 3, 1, true, norm),
            conv2: ConvBn::new(&p / "conv2", (channels, channels / 2), 1, 1, true, norm),
            conv3: nn::conv2d(&p / "conv3", channels / 2, 1, 1, Default::default()),
        }
    }

    fn forward_t(&self, x: &Tensor, train: bool) -> Tensor {
        let y = self.conv1.forward_t(x, train);
        let y = self.conv2.forward_t(&y, train);
        self.conv3.forward_t(&y, train)
    }
}

/// Sizes fixed at construction.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct NetShape {
    /// Heightmap side S.
    pub side: i64,
    /// Padded side P.
    pub padded: i64,
    /// Rotations.
    pub rotations: i64,
    /// Output stride of the trunk.
    pub stride: i64,
}

/// Input pixels beyond a coarse cell's own that its value depends on, on either side, in the
/// light trunk: through conv1–conv4 (3 × 3, stride 2) a stride-16 cell m reads input pixels
/// [16m − 15, 16m + 15]; the decoder's stride-8 cell k reads [8k − 23, 8k + 15]; the heads' 3 × 3
/// convolution adds one coarse cell each way: [8k − 31, 8k + 23] at stride 8 and [16m − 31,
/// 16m + 31] at stride 16. 32 covers both; the crop test would fail with less.
const LIGHT_FIELD_PX: i64 = 32;

/// A crop's origin and size stay on the grid of the trunk's deepest layer (stride 16), so each
/// layer samples the crop where it samples the whole map.
const CROP_GRID_PX: i64 = 16;

/// The part of one row's rotated input `[P, P]` a set of cells depends on.
#[derive(Debug, Clone)]
struct CropWindow {
    /// Each cell's position in the coarse map, (column, row) in coarse cells, continuous.
    coarse: Vec<(f64, f64)>,
    /// First and one-past-last input pixel needed, rows then columns, on the crop grid.
    rows: (i64, i64),
    cols: (i64, i64),
}

impl CropWindow {
    /// The window of `cells` (heightmap cells) at rotation angle `angle`.
    fn around(cells: &[Action], angle: f64, shape: NetShape) -> Self {
        let NetShape {
            side,
            padded,
            stride,
            ..
        } = shape;
        // As [`rotation::resample`] back to the world: normalised input = (S / P) R(−θ) out.
        let (s, c) = (-angle).sin_cos();
        let k = side as f64 / padded as f64;
        let coarse_side = (padded / stride) as f64;
        let coarse: Vec<(f64, f64)> = cells
            .iter()
            .map(|a| {
                let x = (2.0 * a.col as f64 + 1.0) / side as f64 - 1.0;
                let y = (2.0 * a.row as f64 + 1.0) / side as f64 - 1.0;
                let (xi, yi) = (k * (c * x - s * y), k * (s * x + c * y));
                (
                    ((xi + 1.0) * coarse_side - 1.0) / 2.0,
                    ((yi + 1.0) * coarse_side - 1.0) / 2.0,
                )
            })
            .collect();
        // The bilinear taps floor(u) and floor(u) + 1, widened by the receptive field.
        let span = |values: Vec<f64>| {
            let lo = values.iter().copied().fold(f64::INFINITY, f64::min).floor() as i64;
            let hi = values
                .iter()
                .copied()
                .fold(f64::NEG_INFINITY, f64::max)
                .floor() as i64
                + 1;
            let first = (lo * stride - LIGHT_FIELD_PX).div_euclid(CROP_GRID_PX) * CROP_GRID_PX;
            let end = hi * stride + stride + LIGHT_FIELD_PX;
            let end = (end + CROP_GRID_PX - 1).div_euclid(CROP_GRID_PX) * CROP_GRID_PX;
            (first.max(0), end.min(padded))
        };
        CropWindow {
            cols: span(coarse.iter().map(|p| p.0).collect()),
            rows: span(coarse.iter().map(|p| p.1).collect()),
            coarse,
        }
    }

    /// Input pixels the window spans on its wider side.
    fn width(&self) -> i64 {
        (self.rows.1 - self.rows.0).max(self.cols.1 - self.cols.0)
    }

    /// (top, left) of a `width`-pixel crop holding the window inside the `padded` map.
    fn origin(&self, width: i64, padded: i64) -> (i64, i64) {
        (
            self.rows.0.min(padded - width),
            self.cols.0.min(padded - width),
        )
    }
}

/// The push and grasp Q-networks on one shared trunk.
#[derive(Debug)]
pub struct QNetwork {
    input_layers: [ConvBn; 2],
    trunk: Trunk,
    push_head: Head,
    grasp_head: Head,
    /// The mask plane, pooled to the trunk's stride, joins the heads' input.
    mask_to_heads: bool,
    norm: Normalisation,
    shape: NetShape,
}

impl QNetwork {
    /// Builds the network under `p` for the action `space` (heightmap side, rotations).
    pub fn new(p: &nn::Path, cfg: &NetworkConfig, space: ActionSpace) -> Self {
        let side = space.side as i64;
        let [c0, c1, c2, c3] = cfg.light_channels.map(|c| c as i64);
        let norm = cfg.normalisation;
        let (input_layers, trunk, trunk_out, stride) = match cfg.trunk {
            TrunkKind::Light => (
                [
                    ConvBn::new(
                        p / "input" / "conv1",
                        (INPUT_CHANNELS, c0),
                        3,
                        2,
                        true,
                        norm,
                    ),
                    ConvBn::new(p / "input" / "conv2", (c0, c1), 3, 2, true, norm),
                ],
                Trunk::Light(Box::new(LightTrunk {
                    stride8: ConvBn::new(p / "trunk" / "conv3", (c1, c2), 3, 2, true, norm),
                    stride16: ConvBn::new(p / "trunk" / "conv4", (c2, c3), 3, 2, true, norm),
                    decoder: cfg.light_decoder.then(|| {
                        ConvBn::new(p / "trunk" / "decoder", (c3 + c2, c2), 1, 1, true, norm)
                    }),
                })),
                if cfg.light_decoder { c2 } else { c3 },
                if cfg.light_decoder { 8 } else { 16 },
            ),
            TrunkKind::Densenet121 => (
                [
                    ConvBn::new(
                        p / "input" / "conv1",
                        (INPUT_CHANNELS, 16),
                        3,
                        1,
                        true,
                        norm,
                    ),
                    // No ReLU: conv0's ImageNet weights expect normalised, signed colour.
                    ConvBn::new(p / "input" / "conv2", (16, 3), 3, 1, false, norm),
                ],
                Trunk::DenseNet(Box::new(DenseNetFeatures::new(&(p / "trunk" / "features")))),
                densenet::OUT_CHANNELS,
                densenet::STRIDE,
            ),
        };
        let h = cfg.head_channels as i64;
        let head_in = trunk_out + cfg.mask_to_heads as i64;
        QNetwork {
            input_layers,
            trunk,
            push_head: Head::new(p / "push_head", head_in, h, norm),
            grasp_head: Head::new(p / "grasp_head", head_in, h, norm),
            mask_to_heads: cfg.mask_to_heads,
            norm,
            shape: NetShape {
                side,
                padded: rotation::padded_side(side, stride),
                rotations: space.rotations as i64,
                stride,
            },
        }
    }

    /// The sizes.
    pub fn shape(&self) -> NetShape {
        self.shape
    }

    /// Both heads on inputs already in their primitive frames: `[N, 5, P, P]` →
    /// `[N, 2, P / stride, P / stride]`, the coarse Q maps before upsampling.
    pub fn forward_canonical(&self, x: &Tensor, train: bool) -> Tensor {
        let mut y = self.input_layers[0].forward_t(x, train);
        y = self.input_layers[1].forward_t(&y, train);
        let mut features = match &self.trunk {
            Trunk::Light(light) => {
                let fine = light.stride8.forward_t(&y, train);
                let coarse = light.stride16.forward_t(&fine, train);
                match &light.decoder {
                    None => coarse,
                    Some(fuse) => {
                        let size = fine.size();
                        let up = coarse.upsample_nearest2d([size[2], size[3]], None, None);
                        fuse.forward_t(&Tensor::cat(&[up, fine], 1), train)
                    }
                }
            }
            Trunk::DenseNet(d) => d.forward_t(&y, train),
        };
        if self.mask_to_heads {
            // The fraction of each output cell's footprint the target covers.
            let s = self.shape.stride;
            let mask = x.narrow(1, MASK_PLANE, 1).avg_pool2d(
                [s, s],
                [s, s],
                [0, 0],
                false,
                true,
                None::<i64>,
            );
            features = Tensor::cat(&[features, mask], 1);
        }
        Tensor::cat(
            &[
                self.push_head.forward_t(&features, train),
                self.grasp_head.forward_t(&features, train),
            ],
            1,
        )
    }

    /// Q maps of both primitives for item i at rotation `rotations[i]`:
    /// `[N, 5, S, S]` → `[N, 2, S, S]`, indexed like the heightmap. Padding, rotation into the
    /// primitive frame, bilinear upsampling, rotation back and cropping are two resamplings
    /// ([`rotation::resample`]).
    pub fn q_maps(&self, states: &Tensor, rotations: &[i64], train: bool) -> Tensor {
        let NetShape { side, padded, .. } = self.shape;
        let angles = rotation::angles(rotations, self.shape.rotations);
        let ratio = padded as f64 / side as f64;
        let x = rotation::resample(
            states,
            &angles,
            Direction::IntoPrimitiveFrame,
            ratio,
            padded,
        );
        let coarse = self.forward_canonical(&x, train);
        rotation::resample(&coarse, &angles, Direction::BackToWorld, 1.0 / ratio, side)
    }

    /// Q at chosen cells: for each row `n` of `states` (`[N, 5, S, S]`), the values of the
    /// actions `cells[n]` (heightmap cell, head, and a rotation all of the row's share),
    /// concatenated in order: `[Σ |cells[n]|]`.
    ///
    /// With `crop`, each row's network runs on the part of its rotated input those cells
    /// depend on ([`QNetwork::crop_exact`] says when that equals the whole map, values and
    /// gradients); without, on the whole map ([`QNetwork::q_maps`]).
    pub fn q_at_cells(
        &self,
        states: &Tensor,
        cells: &[Vec<Action>],
        train: bool,
        crop: bool,
    ) -> Tensor {
        assert_eq!(
            states.size()[0] as usize,
            cells.len(),
            "one list of cells per state"
        );
        let rotations: Vec<i64> = cells
            .iter()
            .map(|row| {
                let k = row.first().expect("every row asks for a cell").rotation;
                assert!(
                    row.iter().all(|a| a.rotation == k),
                    "a row's cells share its rotation"
                );
                k as i64
            })
            .collect();
        if crop {
            assert!(
                self.crop_exact(),
                "a cropped Q needs the light trunk and affine normalisation"
            );
            return self.q_at_cells_cropped(states, &rotations, cells, train);
        }
        let maps = self.q_maps(states, &rotations, train);
        let side = self.shape.side;
        let index: Vec<i64> = cells
            .iter()
            .enumerate()
            .flat_map(|(n, row)| {
                row.iter().map(move |a| {
                    ((n as i64 * 2 + head_index(a.primitive)) * side + a.row as i64) * side
                        + a.col as i64
                })
            })
            .collect();
        maps.flatten(0, -1)
            .index_select(0, &Tensor::from_slice(&index).to_device(maps.device()))
    }

    /// Whether a crop gives the whole map's values and gradients: every layer is local (the
    /// light trunk) and no normalisation reaches across cells (affine, or batch norm outside
    /// training — not what the learner needs).
    pub fn crop_exact(&self) -> bool {
        matches!(self.trunk, Trunk::Light(_))
            && self.norm == Normalisation::Affine
            && self.shape.padded % CROP_GRID_PX == 0
    }

    fn q_at_cells_cropped(
        &self,
        states: &Tensor,
        rotations: &[i64],
        cells: &[Vec<Action>],
        train: bool,
    ) -> Tensor {
        let values = self.both_heads_cropped(states, rotations, cells, train);
        let most = values.size()[3];
        let index: Vec<i64> = cells
            .iter()
            .enumerate()
            .flat_map(|(n, row)| {
                row.iter()
                    .enumerate()
                    .map(move |(j, a)| (n as i64 * 2 + head_index(a.primitive)) * most + j as i64)
            })
            .collect();
        values
            .flatten(0, -1)
            .index_select(0, &Tensor::from_slice(&index).to_device(values.device()))
    }

    /// Both heads' Q at `cells[n]` of row `n` (`[N, 2, 1, M]`, M the longest row; a shorter
    /// row repeats its last cell), each row's network run on the crop those cells depend on.
    fn both_heads_cropped(
        &self,
        states: &Tensor,
        rotations: &[i64],
        cells: &[Vec<Action>],
        train: bool,
    ) -> Tensor {
        let NetShape {
            side,
            padded,
            stride,
            ..
        } = self.shape;
        let angles = rotation::angles(rotations, self.shape.rotations);
        let windows: Vec<CropWindow> = cells
            .iter()
            .zip(&angles)
            .map(|(row, &angle)| CropWindow::around(row, angle, self.shape))
            .collect();
        let width = windows
            .iter()
            .map(CropWindow::width)
            .max()
            .expect("rows")
            .min(padded);
        let origins: Vec<(i64, i64)> = windows.iter().map(|w| w.origin(width, padded)).collect();
        let into_frame = (
            Direction::IntoPrimitiveFrame,
            padded as f64 / side as f64,
            padded,
        );
        let crops = rotation::resample_windows(states, &angles, into_frame, &origins, width);
        let coarse = self.forward_canonical(&crops, train);
        // One bilinear read per cell, at the same coarse position as the whole map's
        // resampling back to the world (grid_sample, align_corners = false, zeros outside).
        let coarse_width = (width / stride) as f64;
        let most = cells.iter().map(Vec::len).max().expect("rows");
        let mut grid = Vec::with_capacity(cells.len() * most * 2);
        for (w, row) in windows.iter().zip(cells) {
            let (top, left) = w.origin(width, padded);
            for j in 0..most {
                let (u, v) = w.coarse[j.min(row.len() - 1)];
                let u = u - (left / stride) as f64;
                let v = v - (top / stride) as f64;
                grid.push(((2.0 * u + 1.0) / coarse_width - 1.0) as f32);
                grid.push(((2.0 * v + 1.0) / coarse_width - 1.0) as f32);
            }
        }
        let grid = Tensor::from_slice(&grid)
            .view([cells.len() as i64, 1, most as i64, 2])
            .to_device(coarse.device())
            .to_kind(coarse.kind());
        coarse.grid_sampler(&grid, 0, 0, false) // [N, 2, 1, most]
    }

    /// Inference for one state `[5, S, S]` (or `[1, 5, S, S]`) at every rotation, batched:
    /// `[R, 2, S, S]` (rotation, primitive, row, col). No gradients, batch norm in eval mode.
    pub fn infer(&self, state: &Tensor) -> Tensor {
        let state = as_batch_of_one(state);
        let r = self.shape.rotations;
        let ks: Vec<i64> = (0..r).collect();
        tch::no_grad(|| self.q_maps(&state.expand([r, -1, -1, -1], false), &ks, false))
    }

    /// The Q maps a decision reads for one state `[1, 5, S, S]`: every rotation, both heads,
    /// with `restrictions` applied ([`Restrictions::apply`]). No gradients, eval mode.
    pub fn restricted_maps(&self, state: &Tensor, restrictions: &Restrictions) -> Tensor {
        let q = self.infer_within(state, restrictions.region(state).as_ref());
        restrictions.apply(&q, state)
    }

    /// [`QNetwork::infer`] where only the cells of `region` (`[S, S]`, bool) can be chosen: the
    /// same maps at those cells, to float rounding, and −∞ at every other. With the light
    /// trunk and affine normalisation ([`QNetwork::crop_exact`]) each rotation's network runs
    /// on the crop of its rotated input that the region depends on, as the learner's loss
    /// does; a region around a target is a fraction of the map, and inference was the largest
    /// phase of an actor's action. Otherwise, or without a region, the whole map.
    pub fn infer_within(&self, state: &Tensor, region: Option<&Tensor>) -> Tensor {
        let Some(region) = region else {
            return self.infer(state);
        };
        let side = self.shape.side;
        // The region's flat cell indices; none when the network cannot be cropped exactly.
        let flat: Vec<i64> = if self.crop_exact() {
            let cells = region.flatten(0, -1).nonzero().squeeze_dim(1);
            Vec::try_from(cells.to_device(tch::Device::Cpu)).expect("cell indices")
        } else {
            Vec::new()
        };
        if flat.is_empty() {
            let outside = region.logical_not().to_device(state.device());
            return self.infer(state).masked_fill(&outside, f64::NEG_INFINITY);
        }
        let state = as_batch_of_one(state);
        let r = self.shape.rotations;
        let rotations: Vec<i64> = (0..r).collect();
        let cells: Vec<Vec<Action>> = rotations
            .iter()
            .map(|&k| {
                flat.iter()
                    .map(|&i| {
                        let (row, col) = ((i / side) as usize, (i % side) as usize);
                        Action::at(Primitive::Push, row, col, k as usize)
                    })
                    .collect()
            })
            .collect();
        let values = tch::no_grad(|| {
            self.both_heads_cropped(
                &state.expand([r, -1, -1, -1], false),
                &rotations,
                &cells,
                false,
            )
        })
        .squeeze_dim(2); // [R, 2, C]
        let index = Tensor::from_slice(&flat).to_device(values.device());
        let mut maps = Tensor::full(
            [r, 2, side * side],
            f64::NEG_INFINITY,
            (values.kind(), values.device()),
        );
        let _ = maps.index_copy_(2, &index, &values);
        maps.view([r, 2, side, side])
    }

    /// Best (push, grasp) Q over every rotation and every cell, for each of `states`
    /// (`[N, 5, S, S]`), `chunk` rotations per forward pass; the grasp over the target's mask
    /// only with `grasp_inside_mask` ([`grasps_inside_mask`]). No gradients, eval mode.
    pub fn best_q(&self, states: &Tensor, chunk: i64, grasp_inside_mask: bool) -> Vec<(f32, f32)> {
        let n = states.size()[0];
        (0..n)
            .map(|i| {
                let mut q = self.infer_chunked(&states.get(i), chunk);
                if grasp_inside_mask {
                    q = grasps_inside_mask(&q, &states.get(i));
                }
                let best = |head: i64| q.select(1, head).max().double_value(&[]) as f32;
                (best(0), best(1))
            })
            .collect()
    }

    fn infer_chunked(&self, state: &Tensor, chunk: i64) -> Tensor {
        let r = self.shape.rotations;
        if chunk >= r {
            return self.infer(state);
        }
        let state = state.unsqueeze(0);
        let parts: Vec<Tensor> = (0..r)
            .step_by(chunk.max(1) as usize)
            .map(|k0| {
                let ks: Vec<i64> = (k0..(k0 + chunk).min(r)).collect();
                let batch = state.expand([ks.len() as i64, -1, -1, -1], false);
                tch::no_grad(|| self.q_maps(&batch, &ks, false))
            })
            .collect();
        Tensor::cat(&parts, 0)
    }
}

/// One state `[5, S, S]` as `[1, 5, S, S]`; `[1, 5, S, S]` as it is.
fn as_batch_of_one(state: &Tensor) -> Tensor {
    if state.dim() == 3 {
        state.unsqueeze(0)
    } else {
        state.shallow_clone()
    }
}

/// The argmax of `[R, 2, S, S]` Q maps for one primitive.
pub fn best_action(q: &Tensor, primitive: Primitive) -> BestAction {
    let m = q.select(1, head_index(primitive));
    let size = m.size();
    let (side_r, side_c) = (size[1], size[2]);
    let flat = m.flatten(0, -1);
    let i = flat.argmax(0, false).int64_value(&[]);
    let value = flat.double_value(&[i]) as f32;
    let at = |v: i64| usize::try_from(v).expect("an argmax index is not negative");
    BestAction {
        action: Action::at(
            primitive,
            at((i / side_c) % side_r),
            at(i % side_c),
            at(i / (side_r * side_c)),
        ),
        q: value,
    }
}

/// Q of `action` in `[R, 2, S, S]` maps.
pub fn q_at(q: &Tensor, action: Action) -> f32 {
    q.double_value(&[
        action.rotation as i64,
        head_index(action.primitive),
        action.row as i64,
        action.col as i64,
    ]) as f32
}
