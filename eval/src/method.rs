//! The methods `opg-eval` compares and what each needs: a learner checkpoint for the learned
//! ones, the configuration they were trained under, and per worker its own copy of the
//! networks.
//!
//! - `opg`: the trained DQNs and coordinator under the run's `method.action_type`, greedy, in
//!   the coordinator stage with the checkpoint's readiness and T_g, perceiving the target
//!   through `method.amodal`.
//! - `opg-no-coordinator`: the same checkpoint, the head with the higher best Q decides
//!   (`action_type = "higher_q"`). Trained that way for the paper's ablation.
//! - `opg-visible`: the visible mask where OPG feeds the amodal one (`amodal = "visible"`);
//!   meant for a checkpoint trained with `method.amodal = "visible"` (the paper's ablation);
//!   results.json records what the checkpoint's run was trained with.
//! - `gti`: GTI (Yang et al. 2020) as `configs/gti.toml` trains it, fed the visible mask as
//!   published; its checkpoint must come from a `method.family = "gti"` run.
//! - `gti-amodal`: the same checkpoint fed the amodal mask (`--amodal learned` for the
//!   paper's GTI-amodal), as the OPG paper compares it.
//! - `ge-grasp`: GE-Grasp (Liu et al. 2022): its candidate generator, the two evaluators
//!   `opg-ge-grasp train` fitted (`--checkpoint` names that folder) and its decision rule, fed
//!   the visible mask as published.
//! - `heuristic`: the scripted baseline (`opg_play::heuristic`), no checkpoint.
//! - `planner`: the privileged search on cloned simulators (`opg_play::planner`), with the
//!   heuristic's action always among its candidates; no checkpoint. Its figures are a lower
//!   bound on what each suite allows.

use std::path::{Path, PathBuf};

use opg_common::config::{ActionTypeRule, AmodalMode, Config, MethodFamily};
use opg_common::schedule::Stage;
use opg_play::decide::DecisionContext;
use opg_play::evaluate::{play, DqnPlayer, TrialLimits, TrialRecord, TrialScene};
use opg_play::ge_grasp::GeGraspPlayer;
use opg_play::planner::{CostLog, Planner};
use opg_play::target_mask::MaskSource;
use opg_policy::candidate_evaluator::CandidateEvaluators;
use opg_policy::checkpoint;
use opg_policy::Policy;
use opg_sim::{Perception, SimError};
use serde::Serialize;

use opg_play::heuristic::Heuristic;

/// A method on the command line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, clap::ValueEnum)]
#[serde(rename_all = "kebab-case")]
pub enum Method {
    /// OPG-Policy: DQNs and coordinator.
    Opg,
    /// OPG without the coordinator: the higher best Q decides.
    OpgNoCoordinator,
    /// OPG fed the visible mask.
    OpgVisible,
    /// GTI, fed the visible mask.
    Gti,
    /// GTI fed the amodal mask.
    GtiAmodal,
    /// GE-Grasp: generated candidates, scored by its evaluators.
    GeGrasp,
    /// The scripted baseline.
    Heuristic,
    /// The privileged search on cloned simulators.
    Planner,
}

impl Method {
    /// The name, as the command line spells it.
    pub fn name(self) -> &'static str {
        match self {
            Method::Opg => "opg",
            Method::OpgNoCoordinator => "opg-no-coordinator",
            Method::OpgVisible => "opg-visible",
            Method::Gti => "gti",
            Method::GtiAmodal => "gti-amodal",
            Method::GeGrasp => "ge-grasp",
            Method::Heuristic => "heuristic",
            Method::Planner => "planner",
        }
    }

    /// Whether it needs `--checkpoint`.
    pub fn learned(self) -> bool {
        !matches!(self, Method::Heuristic | Method::Planner)
    }

    /// `config` as this method runs it.
    pub fn configure(self, mut config: Config) -> Config {
        match self {
            Method::OpgNoCoordinator => config.method.action_type = ActionTypeRule::HigherQ,
            Method::OpgVisible | Method::Gti | Method::GeGrasp => {
                config.method.amodal = AmodalMode::Visible
            }
            Method::Opg | Method::GtiAmodal | Method::Heuristic | Method::Planner => {}
        }
        config
    }

    /// The family a learned method's checkpoint must have been trained as.
    pub fn family(self) -> Option<MethodFamily> {
        match self {
            Method::Opg | Method::OpgNoCoordinator | Method::OpgVisible => Some(MethodFamily::Opg),
            Method::Gti | Method::GtiAmodal => Some(MethodFamily::Gti),
            Method::GeGrasp | Method::Heuristic | Method::Planner => None,
        }
    }

    /// Refuses a configuration this method cannot run: a checkpoint trained as the other
    /// family (its run's `method.family`), or GTI-amodal fed the visible mask.
    pub fn check(self, config: &Config) -> Result<(), MethodError> {
        if let Some(family) = self.family() {
            if config.method.family != family {
                return Err(MethodError::Checkpoint(format!(
                    "--policy {} needs a checkpoint trained with method.family = \"{}\"; this \
                     configuration has \"{}\"",
                    self.name(),
                    family_name(family),
                    family_name(config.method.family)
                )));
            }
        }
        if self == Method::GtiAmodal && config.method.amodal == AmodalMode::Visible {
            return Err(MethodError::Usage(
                "--policy gti-amodal feeds an amodal mask: use --amodal learned (or oracle); \
                 the visible mask is --policy gti"
                    .into(),
            ));
        }
        Ok(())
    }
}

fn family_name(f: MethodFamily) -> &'static str {
    match f {
        MethodFamily::Opg => "opg",
        MethodFamily::Gti => "gti",
    }
}

/// Why a method could not be set up: bad input (exit 2).
#[derive(Debug, thiserror::Error)]
pub enum MethodError {
    /// The checkpoint is missing, incomplete or for other networks.
    #[error("--checkpoint: {0}")]
    Checkpoint(String),
    /// A learned method without `--checkpoint`, or the heuristic with one.
    #[error("{0}")]
    Usage(String),
}

/// A loaded learner checkpoint.
#[derive(Debug, Clone, Serialize)]
pub struct CheckpointInfo {
    /// The `ckpt-*` folder.
    pub dir: PathBuf,
    /// Updates it was saved after.
    pub updates: u64,
    /// Global iteration it was saved at.
    pub global_iteration: u64,
    /// T_g at that point.
    pub t_g: f32,
    /// Whether the coordinator had seen enough successful grasps to decide.
    pub coordinator_ready: bool,
    /// The run's `method.amodal` during training, when its config.toml was found.
    pub trained_amodal: Option<AmodalMode>,
    /// The run config it was evaluated under, when it was found beside the checkpoint.
    #[serde(skip)]
    pub run_config: Option<Config>,
    #[serde(skip)]
    weights: Vec<u8>,
}

/// Reads the checkpoint `path` designates: a `ckpt-*` folder, a learner run directory or its
/// `checkpoints/` folder, or an `opg-launch` run directory (its `learner/`).
pub fn load_checkpoint(path: &Path) -> Result<CheckpointInfo, MethodError> {
    let bad = |e: &dyn std::fmt::Display| MethodError::Checkpoint(e.to_string());
    let dir = checkpoint::resolve(path)
        .or_else(|first| checkpoint::resolve(&path.join("learner")).map_err(|_| first))
        .map_err(|e| bad(&e))?;
    let state = checkpoint::read_state(&dir).map_err(|e| bad(&e))?;
    let weights = checkpoint::read_policy(&dir, &state).map_err(|e| bad(&e))?;
    // <run>/learner/checkpoints/ckpt-N → <run>/config.toml, as opg-launch writes it.
    let run_config_file = dir.ancestors().nth(3).map(|run| run.join("config.toml"));
    let run_config = match run_config_file {
        Some(f) if f.is_file() => Some(Config::from_file(&f).map_err(|e| bad(&e))?),
        _ => None,
    };
    let positives_needed = run_config
        .as_ref()
        .map_or(Config::default().learner.coordinator_min_positives, |c| {
            c.learner.coordinator_min_positives
        });
    Ok(CheckpointInfo {
        dir,
        updates: state.updates,
        global_iteration: state.global_iteration,
        t_g: state.t_g,
        coordinator_ready: state.coordinator_positives >= positives_needed,
        trained_amodal: run_config.as_ref().map(|c| c.method.amodal),
        run_config,
        weights,
    })
}

/// A GE-Grasp checkpoint folder (`opg-ge-grasp train`), checked by loading it once.
#[derive(Debug, Clone, Serialize)]
pub struct GeGraspCheckpoint {
    /// The folder.
    pub dir: PathBuf,
    /// Its `training.json`: the dataset, the split and the kept measurement.
    pub training: serde_json::Value,
    /// The configuration it was trained under (its `config.toml`).
    #[serde(skip)]
    pub run_config: Config,
}

/// Reads the GE-Grasp checkpoint folder `path`.
pub fn load_ge_grasp_checkpoint(path: &Path) -> Result<GeGraspCheckpoint, MethodError> {
    let (run_config, _) = opg_ge_grasp::checkpoint::load(path, tch::Device::Cpu)
        .map_err(|e| MethodError::Checkpoint(e.to_string()))?;
    let record = path.join(opg_ge_grasp::checkpoint::RECORD_FILE);
    let training = std::fs::read(&record)
        .ok()
        .and_then(|b| serde_json::from_slice(&b).ok())
        .unwrap_or(serde_json::Value::Null);
    Ok(GeGraspCheckpoint {
        dir: path.to_path_buf(),
        training,
        run_config,
    })
}

/// The trained parameters a learned method plays.
#[derive(Debug, Clone, Serialize)]
#[serde(untagged)]
pub enum Trained {
    /// A learner checkpoint (OPG's or GTI's networks).
    Learner(CheckpointInfo),
    /// GE-Grasp's evaluators.
    GeGrasp(GeGraspCheckpoint),
}

impl Trained {
    /// What `method` plays from `path`.
    pub fn load(method: Method, path: &Path) -> Result<Self, MethodError> {
        match method {
            Method::GeGrasp => load_ge_grasp_checkpoint(path).map(Trained::GeGrasp),
            _ => load_checkpoint(path).map(Trained::Learner),
        }
    }

    /// The configuration it was trained under, when known.
    pub fn run_config(&self) -> Option<&Config> {
        match self {
            Trained::Learner(c) => c.run_config.as_ref(),
            Trained::GeGrasp(c) => Some(&c.run_config),
        }
    }
}

/// One worker's copy of a method, ready to play trials.
pub enum Worker {
    /// A learned method: its networks and mask source.
    Learned {
        /// The networks (this worker's own copy).
        policy: Box<Policy>,
        /// The perceived mask.
        masks: MaskSource,
        /// The greedy decision context.
        context: DecisionContext,
    },
    /// GE-Grasp: its evaluators (built as its checkpoint's configuration says) and mask source.
    GeGrasp {
        /// The evaluators (this worker's own copy).
        evaluators: Box<CandidateEvaluators>,
        /// The perceived mask.
        masks: MaskSource,
    },
    /// The scripted baseline and its mask source.
    Heuristic(MaskSource),
    /// The planner (reading the exact masks) and where its decisions' costs go.
    Planner(CostLog),
}

impl std::fmt::Debug for Worker {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Worker::Learned { masks, .. } => write!(f, "Worker::Learned({:?})", masks.mode()),
            Worker::GeGrasp { masks, .. } => write!(f, "Worker::GeGrasp({:?})", masks.mode()),
            Worker::Heuristic(m) => write!(f, "Worker::Heuristic({:?})", m.mode()),
            Worker::Planner(_) => write!(f, "Worker::Planner"),
        }
    }
}

impl Worker {
    /// A planner worker whose decisions' costs go to `costs` (shared across workers).
    pub fn planner(costs: CostLog) -> Self {
        Worker::Planner(costs)
    }

    /// A worker for `method` under `config` (already [`Method::configure`]d), on the CPU.
    pub fn new(
        method: Method,
        config: &Config,
        checkpoint: Option<&Trained>,
    ) -> anyhow::Result<Self> {
        if method == Method::Planner {
            return Ok(Worker::Planner(CostLog::default()));
        }
        let masks = MaskSource::from_config(&config.method, tch::Device::Cpu)?;
        if method == Method::Heuristic {
            return Ok(Worker::Heuristic(masks));
        }
        let trained = checkpoint.ok_or_else(|| {
            MethodError::Usage(format!("--policy {} needs --checkpoint", method.name()))
        })?;
        let ckpt = match trained {
            Trained::GeGrasp(ge) => {
                let (_, evaluators) = opg_ge_grasp::checkpoint::load(&ge.dir, tch::Device::Cpu)
                    .map_err(|e| MethodError::Checkpoint(e.to_string()))?;
                return Ok(Worker::GeGrasp {
                    evaluators: Box::new(evaluators),
                    masks,
                });
            }
            Trained::Learner(ckpt) => ckpt,
        };
        if method == Method::GeGrasp {
            return Err(MethodError::Checkpoint(format!(
                "{}: --policy ge-grasp plays a GE-Grasp checkpoint folder (opg-ge-grasp train), \
                 not a learner checkpoint",
                ckpt.dir.display()
            ))
            .into());
        }
        let policy = Policy::new(&config.network, config.sim.action_space(), tch::Device::Cpu);
        policy
            .load_safetensors(&ckpt.weights, &ckpt.dir.display().to_string())
            .map_err(|e| MethodError::Checkpoint(e.to_string()))?;
        let context = DecisionContext::new(
            &config.method,
            Stage::Coordinator,
            ckpt.coordinator_ready,
            0.0,
            ckpt.t_g,
        );
        Ok(Worker::Learned {
            policy: Box::new(policy),
            masks,
            context,
        })
    }

    /// Plays one trial from `scene`.
    pub fn play(
        &self,
        config: &Config,
        perception: &Perception,
        scene: TrialScene,
        limits: TrialLimits,
    ) -> Result<TrialRecord, SimError> {
        match self {
            Worker::Learned {
                policy,
                masks,
                context,
            } => {
                let mut player = DqnPlayer::new(config, policy, masks, *context);
                play(config, perception, scene, limits, &mut player)
            }
            Worker::GeGrasp { evaluators, masks } => {
                let mut player = GeGraspPlayer::new(config, evaluators, masks);
                play(config, perception, scene, limits, &mut player)
            }
            Worker::Heuristic(masks) => {
                let mut player = Heuristic::new(masks);
                play(config, perception, scene, limits, &mut player)
            }
            Worker::Planner(costs) => {
                // The planner reads the exact state; so does its proposer.
                let oracle = MaskSource::Oracle;
                let proposer = Box::new(Heuristic::new(&oracle));
                let mut player = Planner::new(config, Some(proposer), Some(costs.clone()));
                play(config, perception, scene, limits, &mut player)
            }
        }
    }
}
