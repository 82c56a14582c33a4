//! What the diagnostics (this crate's examples, `cargo run --release -p opg-eval --example
//! NAME`) share: the configuration they run under and a policy file in its networks.

use opg_common::config::Config;
use opg_play::evaluate::{trial_scene, Protocol};
use opg_policy::input::states_tensor;
use opg_policy::Policy;
use opg_sim::masks::OcclusionStats;
use opg_sim::{ObjectMasks, Observation, Perception, Simulator};
use tch::Tensor;

/// The configuration `OPG_CONFIG` names, or the embedded default.
pub fn config() -> anyhow::Result<Config> {
    Ok(match std::env::var("OPG_CONFIG") {
        Ok(file) => Config::from_file(std::path::Path::new(&file))?,
        Err(_) => Config::default(),
    })
}

/// `config`'s networks on the CPU with the weights of the policy file at `path` (strictly).
pub fn policy(config: &Config, path: &str) -> anyhow::Result<Policy> {
    let policy = Policy::new(&config.network, config.sim.action_space(), tch::Device::Cpu);
    policy.load_file(std::path::Path::new(path))?;
    Ok(policy)
}

/// A policy file on the learning curve's trial scenes, for the diagnostics that look at the
/// first decision of each.
#[derive(Debug)]
pub struct FirstStates {
    /// What the diagnostic runs under ([`config`]).
    pub config: Config,
    /// The policy file's networks ([`policy`]).
    pub policy: Policy,
    /// Camera and heightmap projection of `config`.
    pub perception: Perception,
    protocol: Protocol,
}

/// A trial's scene before its first action, with the policy's input.
#[derive(Debug)]
pub struct FirstState {
    /// The scene.
    pub sim: Simulator,
    /// The trial's target.
    pub target: OcclusionStats,
    /// What the camera sees.
    pub obs: Observation,
    /// The target's masks (exact, from the simulator).
    pub masks: ObjectMasks,
    /// The networks' input for this state (a batch of one).
    pub input: Tensor,
}

impl FirstStates {
    /// The policy at `policy_path` on the curve protocol's first `trials` scenes.
    pub fn open(policy_path: &str, trials: u32) -> anyhow::Result<Self> {
        let config = config()?;
        let policy = policy(&config, policy_path)?;
        let protocol = Protocol {
            trials,
            ..crate::curve::protocol(&config)
        };
        let perception = Perception::new(&config.sim);
        Ok(Self {
            config,
            policy,
            perception,
            protocol,
        })
    }

    /// Trial `index`'s first state.
    pub fn state(&self, index: u32) -> anyhow::Result<FirstState> {
        let (sim, target) = trial_scene(&self.config, &self.perception, &self.protocol, index)?;
        let obs = self.perception.observe(&sim);
        let masks = self.perception.masks(&sim, &obs, target.index)?;
        let state = obs.wire_heightmaps(Some(&masks));
        let depth_scale_m = self.config.network.depth_scale_m;
        let input = states_tensor(&[&state], depth_scale_m, tch::Device::Cpu);
        Ok(FirstState {
            sim,
            target,
            obs,
            masks,
            input,
        })
    }
}
