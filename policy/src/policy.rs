//! The DQN and the coordinator together, as the learner trains them and the actors run them,
//! with one parameter file for both: tensors `dqn.*` and `coordinator.*`, and the architecture
//! in the safetensors metadata so a file for another network is refused by name.

use std::collections::BTreeMap;
use std::path::Path;

use opg_common::action::ActionSpace;
use opg_common::config::{NetworkConfig, Normalisation, TrunkKind};
use tch::nn::VarStore;
use tch::{Device, Tensor};

use crate::coordinator::Coordinator;
use crate::densenet::{self, PretrainedReport};
use crate::error::PolicyError;
use crate::net::QNetwork;
use crate::params::{self, copy_strict};

/// Metadata key of the architecture description.
pub const ARCHITECTURE_KEY: &str = "opg.architecture";

/// What a parameter file must agree on to be loaded: everything that changes a tensor's
/// meaning or shape.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Architecture {
    /// Trunk kind.
    pub trunk: TrunkKind,
    /// Light trunk channels (ignored by DenseNet but recorded).
    pub light_channels: [usize; 4],
    /// Head channels.
    pub head_channels: usize,
    /// Coordinator hidden width.
    pub coordinator_hidden: usize,
    /// Rotations.
    pub rotations: usize,
    /// Heightmap side.
    pub side: i64,
    /// Depth input scale.
    pub depth_scale_m: f32,
    /// The mask plane joins the heads' input (files from before the option have none).
    #[serde(default)]
    pub mask_to_heads: bool,
    /// The light trunk's stride-8 decoder (files from before the option have none).
    #[serde(default)]
    pub light_decoder: bool,
    /// The convolutions' normalisation (files from before the option used batch norm).
    #[serde(default = "batch_norm")]
    pub normalisation: Normalisation,
}

/// What a file from before `network.normalisation` was written with.
fn batch_norm() -> Normalisation {
    Normalisation::Batch
}

impl Architecture {
    fn of(cfg: &NetworkConfig, space: ActionSpace) -> Self {
        Architecture {
            trunk: cfg.trunk,
            light_channels: cfg.light_channels,
            head_channels: cfg.head_channels,
            coordinator_hidden: cfg.coordinator_hidden,
            rotations: space.rotations,
            side: space.side as i64,
            depth_scale_m: cfg.depth_scale_m,
            mask_to_heads: cfg.mask_to_heads,
            light_decoder: cfg.light_decoder && cfg.trunk == TrunkKind::Light,
            normalisation: cfg.normalisation,
        }
    }
}

/// The policy's networks and their variables.
#[derive(Debug)]
pub struct Policy {
    config: NetworkConfig,
    architecture: Architecture,
    device: Device,
    dqn_vars: VarStore,
    dqn: QNetwork,
    coordinator_vars: VarStore,
    coordinator: Coordinator,
}

impl Policy {
    /// Builds both networks, randomly initialised (seed libtorch first for a reproducible
    /// start), for the simulator's action `space` on `device`.
    pub fn new(cfg: &NetworkConfig, space: ActionSpace, device: Device) -> Self {
        let dqn_vars = VarStore::new(device);
        let dqn = QNetwork::new(&dqn_vars.root(), cfg, space);
        let coordinator_vars = VarStore::new(device);
        let coordinator = Coordinator::new(&coordinator_vars.root(), cfg.coordinator_hidden as i64);
        Policy {
            config: cfg.clone(),
            architecture: Architecture::of(cfg, space),
            device,
            dqn_vars,
            dqn,
            coordinator_vars,
            coordinator,
        }
    }

    /// Loads the configured ImageNet trunk weights (`network.pretrained`), if any.
    pub fn load_pretrained(&self) -> Result<Option<PretrainedReport>, PolicyError> {
        if self.config.pretrained.is_empty() {
            return Ok(None);
        }
        if self.config.trunk != TrunkKind::Densenet121 {
            return Err(PolicyError::params(
                &self.config.pretrained,
                "pretrained weights exist for the densenet121 trunk only",
            ));
        }
        densenet::load_imagenet(&self.dqn_vars, "trunk.", Path::new(&self.config.pretrained))
            .map(Some)
    }

    /// Copies every parameter and buffer of `other` (the same architecture) into this
    /// policy's own tensors, both networks.
    ///
    /// # Panics
    /// If the architectures differ: a programming error, not bad input (files are checked on
    /// load).
    pub fn copy_weights_from(&self, other: &Policy) {
        assert_eq!(
            self.architecture, other.architecture,
            "copying weights between different architectures"
        );
        let src = other.named_tensors();
        tch::no_grad(|| {
            for (name, mut dst) in self.named_tensors() {
                dst.copy_(&src[&name]);
            }
        });
    }

    /// The Q-networks.
    pub fn dqn(&self) -> &QNetwork {
        &self.dqn
    }

    /// The coordinator.
    pub fn coordinator(&self) -> &Coordinator {
        &self.coordinator
    }

    /// The Q-networks' variables.
    pub fn dqn_vars(&self) -> &VarStore {
        &self.dqn_vars
    }

    /// The coordinator's variables.
    pub fn coordinator_vars(&self) -> &VarStore {
        &self.coordinator_vars
    }

    /// Where the networks compute.
    pub fn device(&self) -> Device {
        self.device
    }

    /// The network configuration.
    pub fn config(&self) -> &NetworkConfig {
        &self.config
    }

    /// The architecture recorded with the parameters.
    pub fn architecture(&self) -> &Architecture {
        &self.architecture
    }

    /// Every tensor (parameters and batch-norm statistics) under its file name.
    pub fn named_tensors(&self) -> BTreeMap<String, Tensor> {
        let mut out = BTreeMap::new();
        for (prefix, vs) in [
            ("dqn.", &self.dqn_vars),
            ("coordinator.", &self.coordinator_vars),
        ] {
            for (name, t) in vs.variables() {
                out.insert(format!("{prefix}{name}"), t);
            }
        }
        out
    }

    /// Trainable scalars.
    pub fn parameter_count(&self) -> i64 {
        self.dqn_vars
            .trainable_variables()
            .iter()
            .chain(self.coordinator_vars.trainable_variables().iter())
            .map(|t| t.numel() as i64)
            .sum()
    }

    /// The parameters as safetensors bytes.
    pub fn to_safetensors(&self) -> Result<Vec<u8>, PolicyError> {
        let tensors: Vec<(String, Tensor)> = self.named_tensors().into_iter().collect();
        let mut metadata = BTreeMap::new();
        metadata.insert(
            ARCHITECTURE_KEY.to_string(),
            serde_json::to_string(&self.architecture).expect("architecture serialises"),
        );
        params::to_safetensors(&tensors, metadata)
    }

    /// Loads parameters strictly from safetensors bytes; `origin` names them in errors.
    pub fn load_safetensors(&self, bytes: &[u8], origin: &str) -> Result<(), PolicyError> {
        let file = params::from_safetensors(bytes, origin)?;
        let theirs = file.metadata.get(ARCHITECTURE_KEY).ok_or_else(|| {
            PolicyError::params(
                origin,
                format!("no `{ARCHITECTURE_KEY}` metadata: not an OPG policy file"),
            )
        })?;
        let theirs: Architecture = serde_json::from_str(theirs).map_err(|e| {
            PolicyError::params(origin, format!("unreadable `{ARCHITECTURE_KEY}`: {e}"))
        })?;
        if theirs != self.architecture {
            let (file_has, network_has) = describe_difference(&theirs, &self.architecture);
            return Err(PolicyError::params(
                origin,
                format!("written for {file_has}, this network is {network_has}"),
            ));
        }
        let src = params::tensors_by_name(&file, origin)?;
        copy_strict(&self.named_tensors(), &src, origin)
    }

    /// Writes the parameters to a file (not atomically; checkpoints wrap this).
    pub fn save_file(&self, path: &Path) -> Result<(), PolicyError> {
        let bytes = self.to_safetensors()?;
        std::fs::write(path, bytes).map_err(|source| PolicyError::Io {
            path: path.display().to_string(),
            source,
        })
    }

    /// Loads parameters strictly from a file (bounded in size).
    pub fn load_file(&self, path: &Path) -> Result<(), PolicyError> {
        let (bytes, origin) = params::read_params_bytes(path)?;
        self.load_safetensors(&bytes, &origin)
    }
}

/// The first field two architectures differ in, as "field = value" for each side.
fn describe_difference(a: &Architecture, b: &Architecture) -> (String, String) {
    macro_rules! first_difference {
        ($($field:ident)+) => {
            $(if a.$field != b.$field {
                let name = stringify!($field);
                return (format!("{name} = {:?}", a.$field), format!("{name} = {:?}", b.$field));
            })+
        };
    }
    first_difference!(trunk light_channels head_channels coordinator_hidden rotations side
        depth_scale_m mask_to_heads light_decoder normalisation);
    Default::default()
}
