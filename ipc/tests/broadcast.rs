//! The weight broadcast end to end over iceoryx2: real networks' safetensors bytes out of a
//! learner-side broadcaster, into an actor-side listener that connects late.

use std::time::{Duration, Instant};

use opg_common::action::ActionSpace;
use opg_common::config::{Config, NetworkConfig};
use opg_ipc::broadcast::{Broadcaster, PolicyListener};
use opg_ipc::learner_protocol::WeightsMessage;
use opg_policy::Policy;
use tch::Device;

const SPACE: ActionSpace = ActionSpace {
    side: 224,
    rotations: 16,
};

fn light() -> NetworkConfig {
    NetworkConfig::default()
}

fn test_config(tag: &str) -> Config {
    let mut c = Config::default();
    c.ipc.namespace = Some(format!("pt{tag}{}", std::process::id()));
    c
}

#[test]
fn a_late_subscriber_gets_the_latest_weights_at_once() {
    let config = test_config("w");
    let policy = Policy::new(&light(), SPACE, Device::Cpu);
    let bytes = policy.to_safetensors().unwrap();
    let broadcaster = Broadcaster::connect(&config, bytes.len() + 64).unwrap();
    for version in 1..=3 {
        let m = WeightsMessage {
            version,
            updates: version * 10,
            global_iteration: 100 + version,
            safetensors: &bytes,
        };
        broadcaster.publish_weights(&m).unwrap();
    }
    // Connects after all three went out.
    let mut listener = PolicyListener::connect(&config, "late-actor").unwrap();
    let start = Instant::now();
    let got = loop {
        broadcaster.update_connections();
        if let Some(w) = listener.latest_weights().unwrap() {
            break w;
        }
        assert!(
            start.elapsed() < Duration::from_secs(10),
            "no weights arrived"
        );
        std::thread::sleep(Duration::from_millis(5));
    };
    assert_eq!(
        (got.version, got.updates, got.global_iteration),
        (3, 30, 103)
    );
    let fresh = Policy::new(&light(), SPACE, Device::Cpu);
    fresh
        .load_safetensors(&got.safetensors, "broadcast")
        .unwrap();
    drop((listener, broadcaster));
    opg_ipc::services::remove_namespace_files(&config.ipc);
}
