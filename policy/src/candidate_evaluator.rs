//! GE-Grasp's evaluators (Liu et al. 2022): one network per primitive that scores one action
//! candidate from three planes — the height map, the target's mask and the candidate's action
//! mask (the gripper's or the pushing finger's footprint) — regressing the candidate's label
//! (0, 1 effective or target-oriented, 2 target retrieved) under an L1 loss.
//!
//! ```text
//! [N, 3, S, S] ─avg-pool ×p─▶ 4 × (3×3 stride-2 conv, ReLU) ─▶ 3×3 conv, ReLU ─▶ global max ─▶ linear ─▶ [N]
//! ```
//!
//! GE-Grasp's trunk is DenseNet-121 on the planes upsampled ×2 (`network.trunk =
//! "densenet121"` builds it, for a GPU); the CPU runs use the light trunk's widths
//! (`network.light_channels`, `network.head_channels`) on planes pooled by
//! `method.ge_grasp.evaluator_pool`, so that scoring a hundred candidates per decision costs
//! about what one 16-rotation DQN inference does on the 2-core machine. Its head's max pool
//! over the whole map is GE-Grasp's.

use std::path::Path;

use opg_common::action::Primitive;
use opg_common::config::{NetworkConfig, TrunkKind};
use tch::nn::{self, Module, OptimizerConfig};
use tch::{Device, Kind, Tensor};

use crate::densenet::{self, DenseNetFeatures};
use crate::error::{PolicyError, TorchContext};

/// Planes per candidate: height, target mask, action mask.
pub const PLANES: i64 = 3;
/// Candidates per forward pass when scoring: bounds the memory of one decision.
const SCORE_CHUNK: usize = 64;

/// The evaluator's trunk (`network.trunk`).
#[derive(Debug)]
enum EvaluatorTrunk {
    /// Four stride-2 3×3 convolutions with ReLUs (`network.light_channels`).
    Light(Vec<nn::Conv2D>),
    /// DenseNet-121's features on the three planes (GE-Grasp's, for a GPU).
    DenseNet(Box<DenseNetFeatures>),
}

/// One primitive's evaluator network.
#[derive(Debug)]
struct EvaluatorNet {
    trunk: EvaluatorTrunk,
    head: nn::Conv2D,
    out: nn::Linear,
    pool: i64,
}

impl EvaluatorNet {
    fn new(p: &nn::Path, cfg: &NetworkConfig, pool: i64) -> Self {
        let (trunk, from) = match cfg.trunk {
            TrunkKind::Light => {
                let stride2 = nn::ConvConfig {
                    stride: 2,
                    padding: 1,
                    ..Default::default()
                };
                let mut convs = Vec::new();
                let mut from = PLANES;
                for (i, &c) in cfg.light_channels.iter().enumerate() {
                    let c = c as i64;
                    convs.push(nn::conv2d(
                        p / format!("conv{}", i + 1),
                        from,
                        c,
                        3,
                        stride2,
                    ));
                    from = c;
                }
                (EvaluatorTrunk::Light(convs), from)
            }
            TrunkKind::Densenet121 => (
                EvaluatorTrunk::DenseNet(Box::new(DenseNetFeatures::new(&(p / "features")))),
                densenet::OUT_CHANNELS,
            ),
        };
        let h = cfg.head_channels as i64;
        let head = nn::conv2d(
            p / "head",
            from,
            h,
            3,
            nn::ConvConfig {
                padding: 1,
                ..Default::default()
            },
        );
        let out = nn::linear(p / "out", h, 1, Default::default());
        EvaluatorNet {
            trunk,
            head,
            out,
            pool,
        }
    }

    /// `[N, 3, S, S]` → `[N]` scores (`train`: batch statistics, for DenseNet's batch norm).
    fn forward_t(&self, x: &Tensor, train: bool) -> Tensor {
        let mut y = if self.pool > 1 {
            x.avg_pool2d(
                [self.pool, self.pool],
                [self.pool, self.pool],
                [0, 0],
                false,
                true,
                None,
            )
        } else {
            x.shallow_clone()
        };
        match &self.trunk {
            EvaluatorTrunk::Light(convs) => {
                for conv in convs {
                    y = conv.forward(&y).relu();
                }
            }
            EvaluatorTrunk::DenseNet(d) => y = d.forward_t(&y, train).relu(),
        }
        let y = self.head.forward(&y).relu();
        let y = y.amax([2, 3], false);
        self.out.forward(&y).squeeze_dim(1)
    }
}

/// One candidate's planes, each `side × side` row-major: heights (m), the target's mask and
/// the action mask (0, 0.5 or 1).
#[derive(Debug, Clone, Copy)]
pub struct CandidatePlanes<'a> {
    /// Heights above the table, m.
    pub heights: &'a [f32],
    /// The target's mask as the method perceives it.
    pub target: &'a [bool],
    /// The candidate's footprint.
    pub action: &'a [f32],
}

/// Both evaluators, each with its own parameters (and its own optimiser when training).
#[derive(Debug)]
pub struct CandidateEvaluators {
    push_vs: nn::VarStore,
    grasp_vs: nn::VarStore,
    push: EvaluatorNet,
    grasp: EvaluatorNet,
    side: usize,
    depth_scale_m: f32,
    device: Device,
}

/// The parameter file's name for a primitive's evaluator inside a checkpoint folder.
pub fn weights_file(primitive: Primitive) -> &'static str {
    match primitive {
        Primitive::Push => "push-evaluator.safetensors",
        Primitive::Grasp => "grasp-evaluator.safetensors",
    }
}

impl CandidateEvaluators {
    /// Freshly initialised evaluators for `side × side` planes pooled by `pool`.
    pub fn new(cfg: &NetworkConfig, side: usize, pool: u32, device: Device) -> Self {
        let push_vs = nn::VarStore::new(device);
        let grasp_vs = nn::VarStore::new(device);
        let pool = i64::from(pool.max(1));
        let push = EvaluatorNet::new(&(push_vs.root() / "push"), cfg, pool);
        let grasp = EvaluatorNet::new(&(grasp_vs.root() / "grasp"), cfg, pool);
        CandidateEvaluators {
            push_vs,
            grasp_vs,
            push,
            grasp,
            side,
            depth_scale_m: cfg.depth_scale_m,
            device,
        }
    }

    fn net(&self, p: Primitive) -> &EvaluatorNet {
        match p {
            Primitive::Push => &self.push,
            Primitive::Grasp => &self.grasp,
        }
    }

    fn store(&self, p: Primitive) -> &nn::VarStore {
        match p {
            Primitive::Push => &self.push_vs,
            Primitive::Grasp => &self.grasp_vs,
        }
    }

    /// Candidates' planes as `[N, 3, S, S]`.
    pub fn planes_tensor(&self, candidates: &[CandidatePlanes<'_>]) -> Tensor {
        let n = self.side * self.side;
        let mut flat = Vec::with_capacity(candidates.len() * 3 * n);
        for c in candidates {
            assert!(
                c.heights.len() == n && c.target.len() == n && c.action.len() == n,
                "a candidate's planes are not {side} × {side}",
                side = self.side
            );
            flat.extend(c.heights.iter().map(|&h| h / self.depth_scale_m));
            flat.extend(c.target.iter().map(|&t| f32::from(u8::from(t))));
            flat.extend_from_slice(c.action);
        }
        let s = self.side as i64;
        Tensor::from_slice(&flat)
            .view([candidates.len() as i64, PLANES, s, s])
            .to_device(self.device)
    }

    /// The scores of `candidates` of `primitive` (no gradient).
    pub fn score(&self, primitive: Primitive, candidates: &[CandidatePlanes<'_>]) -> Vec<f32> {
        let mut scores = Vec::with_capacity(candidates.len());
        for chunk in candidates.chunks(SCORE_CHUNK) {
            scores.extend(self.score_tensor(primitive, &self.planes_tensor(chunk)));
        }
        scores
    }

    /// The scores of planes `x` (`[N, 3, S, S]`, [`Self::planes_tensor`]) under `primitive`'s
    /// evaluator (no gradient).
    pub fn score_tensor(&self, primitive: Primitive, x: &Tensor) -> Vec<f32> {
        let _guard = tch::no_grad_guard();
        let y = self
            .net(primitive)
            .forward_t(x, false)
            .to_kind(Kind::Float)
            .to_device(Device::Cpu);
        Vec::<f32>::try_from(&y).expect("a float vector")
    }

    /// The L1 loss of `primitive`'s evaluator on planes `x` (`[N, 3, S, S]`) against `labels`
    /// (`[N]`), with its graph.
    pub fn loss(&self, primitive: Primitive, x: &Tensor, labels: &Tensor) -> Tensor {
        (self.net(primitive).forward_t(x, true) - labels)
            .abs()
            .mean(Kind::Float)
    }

    /// An Adam optimiser over `primitive`'s evaluator.
    pub fn optimizer(
        &self,
        primitive: Primitive,
        learning_rate: f64,
        weight_decay: f64,
    ) -> Result<nn::Optimizer, PolicyError> {
        nn::Adam {
            wd: weight_decay,
            ..Default::default()
        }
        .build(self.store(primitive), learning_rate)
        .ctx(|| "building the evaluator's optimiser".into())
    }

    /// Writes both evaluators into folder `dir` ([`weights_file`]).
    pub fn save(&self, dir: &Path) -> Result<(), PolicyError> {
        for p in Primitive::ALL {
            let path = dir.join(weights_file(p));
            self.store(p)
                .save(&path)
                .ctx(|| format!("writing {}", path.display()))?;
        }
        Ok(())
    }

    /// Loads both evaluators from folder `dir`, strictly: a missing file, a missing tensor or
    /// one of another shape is named.
    pub fn load(&mut self, dir: &Path) -> Result<(), PolicyError> {
        for p in Primitive::ALL {
            let path = dir.join(weights_file(p));
            if !path.is_file() {
                return Err(PolicyError::params(
                    path.display().to_string(),
                    "missing: a GE-Grasp checkpoint holds both evaluators",
                ));
            }
            let store = match p {
                Primitive::Push => &mut self.push_vs,
                Primitive::Grasp => &mut self.grasp_vs,
            };
            store.load(&path).map_err(|e| {
                PolicyError::params(
                    path.display().to_string(),
                    format!("does not fit the evaluator ({e})"),
                )
            })?;
        }
        Ok(())
    }

    /// Parameters of both evaluators.
    pub fn parameter_count(&self) -> i64 {
        [&self.push_vs, &self.grasp_vs]
            .iter()
            .flat_map(|vs| vs.trainable_variables())
            .map(|t| t.numel() as i64)
            .sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn planes(side: usize, value: f32) -> (Vec<f32>, Vec<bool>, Vec<f32>) {
        (
            vec![value; side * side],
            vec![true; side * side],
            vec![value; side * side],
        )
    }

    #[test]
    fn scores_one_number_per_candidate_in_chunks() {
        let cfg = NetworkConfig::default();
        let e = CandidateEvaluators::new(&cfg, 32, 2, Device::Cpu);
        let (h, t, a) = planes(32, 0.05);
        let c = CandidatePlanes {
            heights: &h,
            target: &t,
            action: &a,
        };
        let many = vec![c; SCORE_CHUNK + 3];
        let scores = e.score(Primitive::Grasp, &many);
        assert_eq!(scores.len(), SCORE_CHUNK + 3);
        // The same planes give the same score, whichever chunk they fall in.
        assert!(
            scores.iter().all(|s| (s - scores[0]).abs() < 1e-5),
            "{scores:?}"
        );
    }

    #[test]
    fn a_few_steps_fit_two_labels_and_a_reload_keeps_the_scores() {
        let cfg = NetworkConfig::default();
        let e = CandidateEvaluators::new(&cfg, 32, 1, Device::Cpu);
        let (h, t, low) = planes(32, 0.0);
        let (_, _, high) = planes(32, 1.0);
        let cs = [
            CandidatePlanes {
                heights: &h,
                target: &t,
                action: &low,
            },
            CandidatePlanes {
                heights: &h,
                target: &t,
                action: &high,
            },
        ];
        let x = e.planes_tensor(&cs);
        let labels = Tensor::from_slice(&[0.0f32, 2.0]);
        let mut opt = e.optimizer(Primitive::Push, 1e-2, 0.0).unwrap();
        let first = f32::try_from(e.loss(Primitive::Push, &x, &labels)).unwrap();
        for _ in 0..150 {
            let loss = e.loss(Primitive::Push, &x, &labels);
            opt.backward_step(&loss);
        }
        let last = f32::try_from(e.loss(Primitive::Push, &x, &labels)).unwrap();
        assert!(last < 0.2 && last < first, "L1 loss {first} → {last}");
        let scores = e.score(Primitive::Push, &cs);
        assert!(scores[1] > scores[0] + 1.0, "{scores:?}");

        let dir = tempfile::tempdir().unwrap();
        e.save(dir.path()).unwrap();
        let mut fresh = CandidateEvaluators::new(&cfg, 32, 1, Device::Cpu);
        fresh.load(dir.path()).unwrap();
        assert_eq!(fresh.score(Primitive::Push, &cs), scores);
    }

    #[test]
    fn the_paper_trunk_builds_and_scores() {
        let cfg = NetworkConfig {
            trunk: TrunkKind::Densenet121,
            ..NetworkConfig::default()
        };
        let e = CandidateEvaluators::new(&cfg, 64, 1, Device::Cpu);
        let (h, t, a) = planes(64, 0.05);
        let c = CandidatePlanes {
            heights: &h,
            target: &t,
            action: &a,
        };
        let scores = e.score(Primitive::Push, &[c, c]);
        assert_eq!(scores.len(), 2);
        assert!(scores.iter().all(|s| s.is_finite()));
        assert!(e.parameter_count() > 10_000_000, "two DenseNet-121 trunks");
    }

    #[test]
    fn a_missing_or_misfit_file_is_named() {
        let cfg = NetworkConfig::default();
        let dir = tempfile::tempdir().unwrap();
        let mut e = CandidateEvaluators::new(&cfg, 32, 1, Device::Cpu);
        let err = e.load(dir.path()).unwrap_err().to_string();
        assert!(
            err.contains("push-evaluator.safetensors") && err.contains("missing"),
            "{err}"
        );

        let mut wide = cfg.clone();
        wide.head_channels = 32;
        CandidateEvaluators::new(&wide, 32, 1, Device::Cpu)
            .save(dir.path())
            .unwrap();
        let err = e.load(dir.path()).unwrap_err();
        assert!(err.is_bad_input(), "{err}");
        assert!(err.to_string().contains("does not fit"), "{err}");
    }
}
