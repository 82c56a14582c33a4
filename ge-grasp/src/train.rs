//! Training (`opg-ge-grasp train`): both evaluators regress their candidates' labels under an
//! L1 loss (GE-Grasp's), one primitive per update in turn, each with its own Adam. A held-out
//! share of the states (whole states, so no candidate of a training state is scored)
//! measures both every `validate_every` updates; the checkpoint with the lowest held-out loss
//! (the mean of the two) is kept.
//!
//! Batches are augmented with the eight flips and quarter turns of the whole input (the
//! camera looks straight down and the labels do not depend on the scene's orientation).

use std::path::Path;
use std::time::{Duration, Instant};

use opg_common::config::Config;
use opg_common::seeds::mix;
use opg_play::ge_grasp::{action_mask, target_plane};
use opg_policy::candidate_evaluator::{CandidateEvaluators, CandidatePlanes};
use opg_sim::Primitive;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use tch::{Device, Tensor};

use crate::checkpoint::{self, TrainingRecord};
use crate::dataset::Dataset;
use crate::error::GeError;

/// When to stop and how often to measure.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrainOptions {
    /// Stop after this long ...
    pub max_duration: Duration,
    /// ... or this many updates (both primitives together), whichever comes first.
    pub max_updates: u64,
    /// Updates between held-out measurements.
    pub validate_every: u64,
    /// Seed of the initialisation, the split and the batches.
    pub seed: u64,
}

/// Held-out losses at one measurement.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Validation {
    /// Updates so far.
    pub updates: u64,
    /// Seconds since training began.
    pub seconds: f64,
    /// Held-out L1 of the push evaluator.
    pub push_l1: f32,
    /// Held-out L1 of the grasp evaluator.
    pub grasp_l1: f32,
    /// Held-out grasps scored at least `grasp_threshold` whose label is the target's
    /// retrieval, over those scored so (the decision's precision; NaN when none is).
    pub grasp_precision: f32,
}

/// A candidate of the dataset: state index and candidate index.
type Ref = (usize, usize);

/// Splits the candidates of `primitive` into (training, held-out) by their state.
fn split(data: &Dataset, primitive: Primitive, share: f32, seed: u64) -> (Vec<Ref>, Vec<Ref>) {
    let mut train = Vec::new();
    let mut held = Vec::new();
    for (s, state) in data.states.iter().enumerate() {
        let u = (mix(seed, s as u64) >> 11) as f64 / (1u64 << 53) as f64;
        let into = if u < f64::from(share) {
            &mut held
        } else {
            &mut train
        };
        for (c, cand) in state.candidates.iter().enumerate() {
            if cand.action.primitive == primitive {
                into.push((s, c));
            }
        }
    }
    (train, held)
}

/// The planes and labels of `refs` as `[N, 3, S, S]` and `[N]`.
fn batch(
    config: &Config,
    evaluators: &CandidateEvaluators,
    data: &Dataset,
    refs: &[Ref],
) -> (Tensor, Tensor) {
    let owned: Vec<(Vec<f32>, Vec<bool>, Vec<f32>)> = refs
        .iter()
        .map(|&(s, c)| {
            let state = &data.states[s];
            let action = state.candidates[c].action;
            (
                state.heights_m(),
                target_plane(&state.visible_mask()),
                action_mask(config, action),
            )
        })
        .collect();
    let planes: Vec<CandidatePlanes<'_>> = owned
        .iter()
        .map(|(h, t, a)| CandidatePlanes {
            heights: h,
            target: t,
            action: a,
        })
        .collect();
    let labels: Vec<f32> = refs
        .iter()
        .map(|&(s, c)| data.states[s].candidates[c].label)
        .collect();
    (
        evaluators.planes_tensor(&planes),
        Tensor::from_slice(&labels),
    )
}

/// One of the eight flips and quarter turns of `x`'s last two axes.
fn augment(x: &Tensor, k: u8) -> Tensor {
    let turned = x.rot90(i64::from(k % 4), [2, 3]);
    if k >= 4 {
        turned.flip([3])
    } else {
        turned
    }
}

/// Held-out L1 of `primitive` over `refs`, and for grasps the decision's precision.
fn measure(
    config: &Config,
    evaluators: &CandidateEvaluators,
    data: &Dataset,
    primitive: Primitive,
    refs: &[Ref],
) -> (f32, f32) {
    let _guard = tch::no_grad_guard();
    let g = &config.method.ge_grasp;
    let (mut l1, mut chosen, mut right) = (0.0f64, 0usize, 0usize);
    for chunk in refs.chunks(64) {
        let (x, labels) = batch(config, evaluators, data, chunk);
        let loss = f64::try_from(evaluators.loss(primitive, &x, &labels)).expect("a scalar");
        l1 += loss * chunk.len() as f64;
        if primitive == Primitive::Grasp {
            let owned: Vec<f32> = Vec::try_from(&labels).expect("labels");
            let scores = evaluators.score_tensor(primitive, &x);
            for (s, l) in scores.iter().zip(&owned) {
                if *s >= g.grasp_threshold {
                    chosen += 1;
                    right += usize::from(*l >= g.label_target_grasped);
                }
            }
        }
    }
    let mean = if refs.is_empty() {
        f32::NAN
    } else {
        (l1 / refs.len() as f64) as f32
    };
    let precision = if chosen == 0 {
        f32::NAN
    } else {
        right as f32 / chosen as f32
    };
    (mean, precision)
}

/// Trains both evaluators on `data` under `config` and writes the best checkpoint into `out`
/// (`checkpoint`), calling `progress` with each measurement.
pub fn train(
    config: &Config,
    data: &Dataset,
    options: &TrainOptions,
    out: &Path,
    mut progress: impl FnMut(&Validation),
) -> Result<TrainingRecord, GeError> {
    let g = &config.method.ge_grasp;
    let side = config.sim.heightmap_side();
    if data.header.side as usize != side || data.header.rotations as usize != config.sim.rotations {
        return Err(GeError::Settings(format!(
            "the dataset's {0} × {0} map at {1} rotations is not this configuration's {2} × {2} at {3}",
            data.header.side, data.header.rotations, side, config.sim.rotations
        )));
    }
    if options.validate_every == 0 || options.max_updates == 0 {
        return Err(GeError::Settings(
            "--validate-every and --max-updates must be at least 1".into(),
        ));
    }
    tch::manual_seed(options.seed as i64);
    let evaluators = CandidateEvaluators::new(&config.network, side, g.evaluator_pool, Device::Cpu);
    let mut optimizers = [
        evaluators.optimizer(Primitive::Push, g.train_learning_rate, g.train_weight_decay)?,
        evaluators.optimizer(
            Primitive::Grasp,
            g.train_learning_rate,
            g.train_weight_decay,
        )?,
    ];
    let splits = Primitive::ALL.map(|p| split(data, p, g.train_validation_share, options.seed));
    if splits.iter().any(|(train, _)| train.is_empty()) {
        return Err(GeError::Settings(format!(
            "the dataset holds {} push and {} grasp candidates: both evaluators need some to train on",
            data.candidates(Primitive::Push),
            data.candidates(Primitive::Grasp)
        )));
    }
    let mut rng = ChaCha8Rng::seed_from_u64(mix(options.seed, 0x7a));
    let started = Instant::now();
    let mut record = TrainingRecord::new(config, data, options, &splits);
    let mut best = f32::INFINITY;
    let mut updates = 0u64;
    loop {
        let done = updates >= options.max_updates || started.elapsed() >= options.max_duration;
        if updates > 0 && (updates % options.validate_every == 0 || done) {
            let (push_l1, _) = measure(config, &evaluators, data, Primitive::Push, &splits[0].1);
            let (grasp_l1, grasp_precision) =
                measure(config, &evaluators, data, Primitive::Grasp, &splits[1].1);
            let v = Validation {
                updates,
                seconds: started.elapsed().as_secs_f64(),
                push_l1,
                grasp_l1,
                grasp_precision,
            };
            progress(&v);
            record.validations.push(v);
            // Without held-out states (a tiny dataset), the latest weights are kept.
            let loss = if push_l1.is_nan() || grasp_l1.is_nan() {
                0.0
            } else {
                (push_l1 + grasp_l1) / 2.0
            };
            if loss <= best {
                best = loss;
                record.kept = Some(v);
                checkpoint::write(out, config, &evaluators, &record)?;
            }
        }
        if done {
            break;
        }
        let (k, primitive) = if updates % 2 == 0 {
            (0, Primitive::Push)
        } else {
            (1, Primitive::Grasp)
        };
        let train = &splits[k].0;
        let refs: Vec<Ref> = (0..g.train_batch)
            .map(|_| train[rng.random_range(0..train.len())])
            .collect();
        let (x, labels) = batch(config, &evaluators, data, &refs);
        let x = augment(&x, rng.random_range(0..8));
        let loss = evaluators.loss(primitive, &x, &labels);
        optimizers[k].backward_step(&loss);
        updates += 1;
    }
    record.seconds = started.elapsed().as_secs_f64();
    record.updates = updates;
    checkpoint::write_record(out, &record)?;
    Ok(record)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_eight_augmentations_are_distinct_and_keep_values() {
        let x = Tensor::arange(9, (tch::Kind::Float, Device::Cpu)).view([1, 1, 3, 3]);
        let all: Vec<Vec<f32>> = (0..8)
            .map(|k| Vec::<f32>::try_from(augment(&x, k).flatten(0, -1)).unwrap())
            .collect();
        for (i, a) in all.iter().enumerate() {
            let mut sorted = a.clone();
            sorted.sort_by(f32::total_cmp);
            assert_eq!(sorted, (0..9).map(|v| v as f32).collect::<Vec<_>>());
            for b in &all[i + 1..] {
                assert_ne!(a, b);
            }
        }
    }
}
