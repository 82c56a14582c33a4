//! Training (`opg-amodal train`): every sample of a dataset becomes the network's window
//! (`opg_policy::amodal::window`); a held-out share of the scenes (whole scenes, so no view of a training
//! scene is scored) measures each epoch; the checkpoint with the best held-out loss is kept.
//!
//! Batches are augmented with the window's eight flips and quarter turns (the camera looks
//! straight down, so the scene's statistics do not depend on them).

use std::path::Path;
use std::time::Instant;

use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use serde::Serialize;
use tch::{Device, Kind, Tensor};

use opg_policy::amodal::window::{input_planes, mask_grid, window_around, INPUT_PLANES};
use opg_policy::amodal::{AmodalNet, NetShape};

use crate::dataset::{Dataset, SampleId};
use crate::error::AmodalError;

/// Training hyperparameters: one visible block.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrainOptions {
    /// The network's shape.
    pub shape: NetShape,
    /// Passes over the training samples.
    pub epochs: usize,
    /// Samples per step.
    pub batch_size: usize,
    /// Adam learning rate.
    pub learning_rate: f64,
    /// Share of the scenes held out, by index: scene i is held out when i mod round(1 / f)
    /// is the last residue.
    pub held_out_fraction: f64,
    /// Seed of the initialisation, shuffling and augmentation.
    pub seed: u64,
}

impl Default for TrainOptions {
    fn default() -> Self {
        TrainOptions {
            shape: NetShape::default(),
            epochs: 12,
            batch_size: 16,
            learning_rate: 2e-3,
            held_out_fraction: 0.1,
            seed: 0,
        }
    }
}

/// Windows of a set of samples, as tensors on the CPU.
#[derive(Debug)]
pub struct Windows {
    /// `[N, INPUT_PLANES, S, S]`.
    pub inputs: Tensor,
    /// `[N, S, S]` amodal masks (0 / 1).
    pub targets: Tensor,
    /// Occlusion ratio of each sample.
    pub occlusion: Vec<f32>,
    /// The samples, in the tensors' order.
    pub ids: Vec<SampleId>,
}

/// Loads `ids` from `dataset` and cuts each sample's window (scenes in parallel).
pub fn windows(
    dataset: &Dataset,
    ids: &[SampleId],
    shape: NetShape,
) -> Result<Windows, AmodalError> {
    let side = shape.input_side;
    let mut scenes: Vec<usize> = ids.iter().map(|id| id.scene).collect();
    scenes.dedup();
    let per_scene = scenes
        .par_iter()
        .map(|&scene| {
            let record = dataset.load_scene(scene)?;
            let mut out = Vec::new();
            for id in ids.iter().filter(|id| id.scene == scene) {
                let sample = record
                    .sample(id.target)
                    .ok_or_else(|| AmodalError::Format {
                        path: dataset.dir.join(&dataset.manifest.scenes[scene].file),
                        reason: format!("no target {}", id.target),
                    })?;
                let w = window_around(
                    &sample.visible,
                    sample.width,
                    sample.height,
                    shape.window_px,
                )
                .ok_or_else(|| AmodalError::Format {
                    path: dataset.dir.join(&dataset.manifest.scenes[scene].file),
                    reason: format!("target {} has an empty visible mask", id.target),
                })?;
                let planes = input_planes(&sample.frame(), &sample.visible, &w, side);
                let target = mask_grid(&sample.amodal, sample.width, &w, side);
                out.push((*id, planes, target, sample.occlusion));
            }
            Ok(out)
        })
        .collect::<Result<Vec<_>, AmodalError>>()?;
    let all: Vec<_> = per_scene.into_iter().flatten().collect();
    let n = all.len() as i64;
    let s = side as i64;
    let planes: Vec<f32> = all.iter().flat_map(|a| a.1.iter().copied()).collect();
    let targets: Vec<f32> = all.iter().flat_map(|a| a.2.iter().copied()).collect();
    Ok(Windows {
        inputs: Tensor::from_slice(&planes).view([n, INPUT_PLANES as i64, s, s]),
        targets: Tensor::from_slice(&targets).view([n, s, s]),
        occlusion: all.iter().map(|a| a.3).collect(),
        ids: all.iter().map(|a| a.0).collect(),
    })
}

/// Splits a dataset's samples into (training, held-out) by scene index.
pub fn split(dataset: &Dataset, held_out_fraction: f64) -> (Vec<SampleId>, Vec<SampleId>) {
    let period = if held_out_fraction <= 0.0 {
        usize::MAX
    } else {
        (1.0 / held_out_fraction).round().max(2.0) as usize
    };
    dataset
        .sample_ids()
        .into_iter()
        .partition(|id| period == usize::MAX || id.scene % period != period - 1)
}

/// One epoch's figures.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct EpochReport {
    /// 1-based epoch.
    pub epoch: usize,
    /// Mean training loss.
    pub train_loss: f64,
    /// Mean held-out loss.
    pub held_out_loss: f64,
    /// Mean held-out IoU on the window grid (logit > 0 against the target).
    pub held_out_iou: f64,
    /// Seconds since training began.
    pub seconds: f64,
}

/// Flips and turns a batch `[N, C, S, S]` by one of the eight symmetries of the square.
fn augment(x: &Tensor, k: u8) -> Tensor {
    let turned = x.rot90((k % 4) as i64, [2, 3]);
    if k >= 4 {
        turned.flip([3])
    } else {
        turned
    }
}

/// Mean loss and mean IoU of `net` on `w` (evaluation mode), in batches.
pub fn measure(net: &AmodalNet, w: &Windows, batch_size: usize) -> (f64, f64) {
    let n = w.ids.len() as i64;
    if n == 0 {
        return (0.0, 0.0);
    }
    let (mut loss, mut iou) = (0.0, 0.0);
    tch::no_grad(|| {
        let mut start = 0;
        while start < n {
            let len = (batch_size as i64).min(n - start);
            let x = w.inputs.narrow(0, start, len).to_device(net.device());
            let t = w.targets.narrow(0, start, len).to_device(net.device());
            let logits = net.forward_t(&x, false);
            loss += AmodalNet::loss(&logits, &t).double_value(&[]) * len as f64;
            let p = logits.gt(0.0).to_kind(Kind::Float);
            let inter = (&p * &t).sum_dim_intlist([1, 2].as_slice(), false, Kind::Float);
            let union =
                (&p + &t)
                    .clamp(0.0, 1.0)
                    .sum_dim_intlist([1, 2].as_slice(), false, Kind::Float);
            let per = (inter / union.clamp_min(1.0))
                .sum(Kind::Float)
                .double_value(&[]);
            iou += per;
            start += len;
        }
    });
    (loss / n as f64, iou / n as f64)
}

/// Writes `net` to `path` atomically.
pub fn save(net: &AmodalNet, path: &Path) -> Result<(), AmodalError> {
    let bytes = net
        .to_safetensors()
        .map_err(|e| AmodalError::Torch(e.to_string()))?;
    crate::dataset::write_atomic(path, &bytes)
}

/// Loads a checkpoint written by [`save`]; a file that is not one is named.
pub fn load(path: &Path, device: Device) -> Result<AmodalNet, AmodalError> {
    AmodalNet::load_file(path, device).map_err(|e| AmodalError::Format {
        path: path.to_path_buf(),
        reason: e.to_string(),
    })
}

/// Trains on `dataset` and writes the best checkpoint to `out`. `report` sees each epoch;
/// `step` is called with (steps done, steps in all).
pub fn train(
    dataset: &Dataset,
    options: &TrainOptions,
    out: &Path,
    device: Device,
    mut report: impl FnMut(&EpochReport),
    step: impl Fn(usize, usize),
) -> Result<Vec<EpochReport>, AmodalError> {
    // The shape first: cutting windows for a shape the network refuses is wasted work.
    options
        .shape
        .check()
        .map_err(|reason| AmodalError::Settings {
            field: "network",
            reason,
        })?;
    if options.epochs == 0 || options.batch_size == 0 || options.learning_rate <= 0.0 {
        return Err(AmodalError::Settings {
            field: "epochs / batch_size / learning_rate",
            reason: "must be positive".into(),
        });
    }
    let (train_ids, held_ids) = split(dataset, options.held_out_fraction);
    if train_ids.is_empty() {
        return Err(AmodalError::Settings {
            field: "data",
            reason: format!("{} holds no training sample", dataset.dir.display()),
        });
    }
    let train_set = windows(dataset, &train_ids, options.shape)?;
    let held_set = windows(dataset, &held_ids, options.shape)?;
    tch::manual_seed(options.seed as i64);
    let net =
        AmodalNet::new(options.shape, device).map_err(|e| AmodalError::Torch(e.to_string()))?;
    let mut opt = net
        .adam(options.learning_rate)
        .map_err(|e| AmodalError::Torch(e.to_string()))?;
    let mut rng = ChaCha8Rng::seed_from_u64(options.seed);
    let n = train_set.ids.len();
    let steps_per_epoch = n.div_ceil(options.batch_size);
    let total_steps = steps_per_epoch * options.epochs;
    let started = Instant::now();
    let mut reports = Vec::new();
    let mut best = f64::INFINITY;
    for epoch in 1..=options.epochs {
        let mut order: Vec<i64> = (0..n as i64).collect();
        order.shuffle(&mut rng);
        let mut sum = 0.0;
        for (k, chunk) in order.chunks(options.batch_size).enumerate() {
            let index = Tensor::from_slice(chunk);
            let sym: u8 = rng.random_range(0..8);
            let x = augment(&train_set.inputs.index_select(0, &index), sym).to_device(device);
            let t = augment(&train_set.targets.index_select(0, &index).unsqueeze(1), sym)
                .squeeze_dim(1)
                .to_device(device);
            let loss = AmodalNet::loss(&net.forward_t(&x, true), &t);
            opt.backward_step(&loss);
            sum += loss.double_value(&[]) * chunk.len() as f64;
            step((epoch - 1) * steps_per_epoch + k + 1, total_steps);
        }
        let (held_out_loss, held_out_iou) = if held_set.ids.is_empty() {
            measure(&net, &train_set, options.batch_size)
        } else {
            measure(&net, &held_set, options.batch_size)
        };
        let r = EpochReport {
            epoch,
            train_loss: sum / n as f64,
            held_out_loss,
            held_out_iou,
            seconds: started.elapsed().as_secs_f64(),
        };
        if held_out_loss < best {
            best = held_out_loss;
            save(&net, out)?;
        }
        report(&r);
        reports.push(r);
    }
    Ok(reports)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::generate::{dataset_for_tests, GenerateOptions};

    #[test]
    fn a_tiny_training_run_lowers_the_loss_and_eval_scores_the_baseline_at_zero() {
        let (tmp, data) = dataset_for_tests(&GenerateOptions {
            scenes: 4,
            seed: 5,
            objects: [6, 8],
            max_occlusion: 0.9,
        });
        let dataset = Dataset::open(&data).unwrap();
        let (train_ids, held) = split(&dataset, 0.5);
        assert!(train_ids.iter().all(|id| id.scene % 2 == 0));
        assert!(held.iter().all(|id| id.scene % 2 == 1) && !held.is_empty());

        let train_options = TrainOptions {
            shape: NetShape {
                input_side: 24,
                window_px: 96,
                channels: 4,
            },
            epochs: 4,
            batch_size: 8,
            learning_rate: 1e-2,
            held_out_fraction: 0.5,
            seed: 1,
        };
        let ckpt = tmp.path().join("amodal.safetensors");
        let mut seen = Vec::new();
        let reports = train(
            &dataset,
            &train_options,
            &ckpt,
            Device::Cpu,
            |r| seen.push(r.epoch),
            |_, _| {},
        )
        .unwrap();
        assert_eq!(seen, [1, 2, 3, 4]);
        let (first, last) = (reports[0].train_loss, reports[3].train_loss);
        assert!(last < first, "training loss {first} → {last}");
        assert!(ckpt.exists());

        let net = load(&ckpt, Device::Cpu).unwrap();
        let out = tmp.path().join("eval");
        let report = crate::eval::evaluate(&net, &dataset, &out, |_, _| {}).unwrap();
        assert_eq!(report.samples, dataset.sample_ids().len());
        let baseline = report.visible_baseline.overall;
        assert!(baseline.occluded_samples > 0);
        assert_eq!(
            baseline.invisible_iou, 0.0,
            "the visible mask predicts no hidden part"
        );
        assert!(baseline.amodal_iou < 1.0);
        assert!(out.join("eval.json").exists() && out.join("examples.png").exists());
        let json: serde_json::Value =
            serde_json::from_slice(&std::fs::read(out.join("eval.json")).unwrap()).unwrap();
        assert_eq!(json["model"]["bands"][2]["band"], "0.4-0.6");
    }

    #[test]
    fn the_eight_symmetries_are_distinct_and_keep_the_mask_with_its_input() {
        let x = Tensor::arange(2 * 9, (Kind::Float, Device::Cpu)).view([1, 2, 3, 3]);
        let mut seen = Vec::new();
        for k in 0..8 {
            let y = augment(&x, k);
            let values: Vec<f32> = Vec::try_from(y.flatten(0, -1)).unwrap();
            assert!(!seen.contains(&values), "symmetry {k} repeats another");
            // Plane 1 is plane 0 + 9 under every symmetry: planes move together.
            let diff = (y.get(0).get(1) - y.get(0).get(0) - 9.0)
                .abs()
                .max()
                .double_value(&[]);
            assert_eq!(diff, 0.0);
            seen.push(values);
        }
    }
}
