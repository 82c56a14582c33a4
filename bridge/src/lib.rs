//! # opg-bridge — OPG across hosts
//!
//! iceoryx2 is host-local; `opg-bridge` carries the two flows that cross machines over Zenoh
//! (ARCHITECTURE §8), one bridge process per host, started by `opg-launch`:
//! - on an **actor host** ([`actor_host`]) it stands where replay and the learner would: it
//!   takes the local actors' transitions and action reports from iceoryx2 and sends them to
//!   the learner host in batches, and publishes the learner's weights and control locally;
//! - on the **learner host** ([`learner_host`]) it stands where the actors would: it hands the
//!   batches to replay and the learner over iceoryx2, and serves the weights and control.
//!
//! Contract: every batch an actor host's bridge has had acknowledged was handed on exactly
//! once, in order ([`flow`]); a slow replay holds the senders through credit, never drops;
//! actor ids carry their host (`host_index << 16 | local id`) and a host may only send its
//! own actors' items; links are TLS with both ends authenticated by the run's CA ([`link`]);
//! no metrics port opens beyond loopback (the actor hosts' metrics travel over the link,
//! [`remote_metrics`]). Why not iceoryx2's own Zenoh tunnel: its release (0.8) speaks an
//! older iceoryx2 than ours (0.10), and it forwards each sample as one Zenoh message with
//! neither batching, acknowledgement nor credit.
//!
//! Beside them: [`netns`], network namespaces joined by veth pairs as hosts on one machine
//! (the multi-host tests and the benchmark), and [`bench`], `opg-bridge bench`.
//!
//! Depends on `opg-ipc` (the messages, the local services), `opg-replay`'s client (the way
//! into replay) and Zenoh; never on the simulator or libtorch.

pub mod actor_host;
pub mod bench;
pub mod flow;
pub mod hosts;
pub mod learner_host;
pub mod link;
pub mod metrics;
pub mod netns;
pub mod remote_metrics;

use opg_common::config::Config;

/// What must agree between hosts of one run, as one number: the configuration as TOML, less
/// what is each host's own (its iceoryx2 namespace and root, where its amodal checkpoint
/// lies, its metrics port), and the versions of every message layout that crosses.
pub fn config_fingerprint(config: &Config) -> u64 {
    let mut c = config.clone();
    c.ipc = Default::default();
    c.method.amodal_checkpoint.clear();
    c.bridge.metrics_addr.clear();
    c.actor.metrics_addr.clear();
    c.replay.metrics_addr.clear();
    c.learner.metrics_addr.clear();
    let text = format!(
        "{}\nwire {} learner {} replay {} bridge {}",
        c.to_toml_string(),
        opg_ipc::wire::WIRE_VERSION,
        opg_ipc::learner_protocol::LEARNER_PROTOCOL_VERSION,
        opg_ipc::replay_protocol::PROTOCOL_VERSION,
        opg_ipc::bridge_protocol::BRIDGE_PROTOCOL_VERSION
    );
    // FNV-1a, 64 bits: the same on every host and Rust release.
    text.bytes().fold(0xcbf2_9ce4_8422_2325_u64, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hosts_agree_on_what_they_train_not_on_their_own_paths() {
        let a = Config::default();
        let mut b = a.clone();
        b.ipc.namespace = Some("opg-other-1234".into());
        b.method.amodal_checkpoint = "/elsewhere/amodal.safetensors".into();
        assert_eq!(config_fingerprint(&a), config_fingerprint(&b));
        b.learner.batch_size += 1;
        assert_ne!(config_fingerprint(&a), config_fingerprint(&b));
    }
}
