//! A GE-Grasp checkpoint folder, as `opg-ge-grasp train` writes it and `opg-eval --policy
//! ge-grasp` reads it:
//!
//! ```text
//! DIR/push-evaluator.safetensors    DIR/grasp-evaluator.safetensors   the two evaluators
//! DIR/config.toml                   the configuration it was trained under (networks, generator)
//! DIR/training.json                 the dataset, the split, every held-out measurement, the one kept
//! ```
//!
//! Each file is written under a temporary name and renamed, so a folder never mixes two
//! measurements' weights with each other.

use std::fs;
use std::path::Path;

use opg_common::config::Config;
use opg_policy::candidate_evaluator::{weights_file, CandidateEvaluators};
use opg_sim::Primitive;
use serde::Serialize;
use tch::Device;

use crate::dataset::Dataset;
use crate::error::GeError;
use crate::train::{TrainOptions, Validation};

/// The configuration's file name in a checkpoint folder.
pub const CONFIG_FILE: &str = "config.toml";
/// The training record's file name in a checkpoint folder.
pub const RECORD_FILE: &str = "training.json";

/// Label counts of one primitive's candidates: [0, effective or target-oriented, retrieved].
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct LabelCounts {
    /// Candidates trained on.
    pub train: usize,
    /// Candidates held out.
    pub held_out: usize,
    /// Candidates labelled 0, `label_effective` and `label_target_grasped`.
    pub by_label: [usize; 3],
}

/// What a checkpoint was trained on and how training went.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TrainingRecord {
    /// Master seed of the dataset's generation.
    pub dataset_seed: u64,
    /// States in the dataset.
    pub states: usize,
    /// Push candidates.
    pub push: LabelCounts,
    /// Grasp candidates.
    pub grasp: LabelCounts,
    /// Seed of the training.
    pub seed: u64,
    /// Updates run (both evaluators).
    pub updates: u64,
    /// Training seconds.
    pub seconds: f64,
    /// Parameters of both evaluators.
    pub parameters: i64,
    /// Every held-out measurement.
    pub validations: Vec<Validation>,
    /// The measurement whose weights the folder holds.
    pub kept: Option<Validation>,
}

type Refs = (Vec<(usize, usize)>, Vec<(usize, usize)>);

impl TrainingRecord {
    pub(crate) fn new(
        config: &Config,
        data: &Dataset,
        options: &TrainOptions,
        splits: &[Refs; 2],
    ) -> Self {
        let g = &config.method.ge_grasp;
        let counts = |(train, held): &Refs| {
            let mut by_label = [0usize; 3];
            for &(s, c) in train.iter().chain(held) {
                let l = data.states[s].candidates[c].label;
                let k = if l >= g.label_target_grasped {
                    2
                } else if l >= g.label_effective && l > 0.0 {
                    1
                } else {
                    0
                };
                by_label[k] += 1;
            }
            LabelCounts {
                train: train.len(),
                held_out: held.len(),
                by_label,
            }
        };
        let side = config.sim.heightmap_side();
        TrainingRecord {
            dataset_seed: data.header.seed,
            states: data.states.len(),
            push: counts(&splits[0]),
            grasp: counts(&splits[1]),
            seed: options.seed,
            updates: 0,
            seconds: 0.0,
            parameters: CandidateEvaluators::new(
                &config.network,
                side,
                g.evaluator_pool,
                Device::Cpu,
            )
            .parameter_count(),
            validations: Vec::new(),
            kept: None,
        }
    }
}

fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), GeError> {
    let tmp = path.with_extension("partial");
    fs::write(&tmp, bytes)
        .and_then(|()| fs::rename(&tmp, path))
        .map_err(|e| GeError::io(path, e))
}

/// Writes the evaluators, the configuration and the record into `dir`.
pub fn write(
    dir: &Path,
    config: &Config,
    evaluators: &CandidateEvaluators,
    record: &TrainingRecord,
) -> Result<(), GeError> {
    let staging = dir.join(".partial");
    fs::create_dir_all(&staging).map_err(|e| GeError::io(&staging, e))?;
    evaluators.save(&staging)?;
    for p in Primitive::ALL {
        let name = weights_file(p);
        fs::rename(staging.join(name), dir.join(name))
            .map_err(|e| GeError::io(&dir.join(name), e))?;
    }
    fs::remove_dir(&staging).map_err(|e| GeError::io(&staging, e))?;
    write_atomic(&dir.join(CONFIG_FILE), config.to_toml_string().as_bytes())?;
    write_record(dir, record)
}

/// (Re)writes the training record of `dir`.
pub fn write_record(dir: &Path, record: &TrainingRecord) -> Result<(), GeError> {
    let json = serde_json::to_vec_pretty(record).expect("a record serialises");
    write_atomic(&dir.join(RECORD_FILE), &json)
}

/// Reads the checkpoint folder `dir`: its configuration, and both evaluators built as it says
/// and loaded strictly.
pub fn load(dir: &Path, device: Device) -> Result<(Config, CandidateEvaluators), GeError> {
    let file = dir.join(CONFIG_FILE);
    if !file.is_file() {
        return Err(GeError::format(
            dir,
            format!("not a GE-Grasp checkpoint folder: no {CONFIG_FILE} (opg-ge-grasp train writes one)"),
        ));
    }
    let config = Config::from_file(&file).map_err(|e| GeError::format(&file, e.to_string()))?;
    let g = &config.method.ge_grasp;
    let mut evaluators = CandidateEvaluators::new(
        &config.network,
        config.sim.heightmap_side(),
        g.evaluator_pool,
        device,
    );
    evaluators.load(dir)?;
    Ok((config, evaluators))
}
