//! What the diagnostics (this crate's examples, `cargo run --release -p opg-eval --example
//! NAME`) share: the configuration they run under and a policy file in its networks.

use opg_common::config::Config;
use opg_policy::Policy;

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
