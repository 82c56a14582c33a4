//! The weight broadcast end to end over iceoryx2: real networks' safetensors bytes out of a
//! learner-side broadcaster, into an actor-side listener that connects late.

use std::time::{Duration, Instant};

use opg_common::action::ActionSpace;
use opg_common::config::{Config, NetworkConfig};
use opg_common::schedule::{Stage, TargetSelection};
use opg_ipc::broadcast::{
    latest_value_qos, rejected, rejected_broadcasts, Broadcaster, PolicyListener,
};
use opg_ipc::learner_protocol::{ControlRecord, WeightsMessage};
use opg_ipc::services::{self as ipc, ServiceNames};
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
    let registry = prometheus::Registry::new();
    let counter = rejected_broadcasts(&registry, "opg_test_rejected_total");
    let mut listener = PolicyListener::connect(&config, "late-actor", counter).unwrap();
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

/// Waits until `poll` returns something.
fn until<T>(what: &str, broadcaster: &Broadcaster, mut poll: impl FnMut() -> Option<T>) -> T {
    let start = Instant::now();
    loop {
        broadcaster.update_connections();
        if let Some(v) = poll() {
            return v;
        }
        assert!(start.elapsed() < Duration::from_secs(10), "no {what}");
        std::thread::sleep(Duration::from_millis(5));
    }
}

#[test]
fn malformed_broadcasts_are_skipped_counted_and_the_next_good_ones_arrive() {
    let config = test_config("bad");
    let policy = Policy::new(&light(), SPACE, Device::Cpu);
    let bytes = policy.to_safetensors().unwrap();
    let broadcaster = Broadcaster::connect(&config, bytes.len() + 64).unwrap();
    let registry = prometheus::Registry::new();
    let counter = rejected_broadcasts(&registry, "opg_test_rejected_total");
    let mut listener = PolicyListener::connect(&config, "actor", counter.clone()).unwrap();
    // A second writer on the run's services, as a faulty or hostile process would be.
    let names = ServiceNames::new(config.ipc.namespace());
    let node = ipc::node(&config.ipc, "intruder").unwrap();
    let qos = latest_value_qos(&config);
    let writer = |service: &str| {
        ipc::open_stream(&node, service, qos)
            .unwrap()
            .publisher_builder()
            .initial_max_slice_len(64)
            .create()
            .unwrap()
    };
    let (weights_writer, control_writer) = (writer(&names.weights), writer(&names.control));
    let count = |what: &str| counter.with_label_values(&[what]).get();
    ipc::publish(&weights_writer, b"not a weights message").unwrap();
    ipc::publish(&control_writer, &[0xff; 17]).unwrap();
    until("skipped weights", &broadcaster, || {
        assert!(listener.latest_weights().unwrap().is_none());
        (count(rejected::WEIGHTS) == 1).then_some(())
    });
    until("skipped control", &broadcaster, || {
        assert!(listener.latest_control().unwrap().is_none());
        (count(rejected::CONTROL) == 1).then_some(())
    });
    // The learner's next broadcasts come through as ever.
    broadcaster
        .publish_weights(&WeightsMessage {
            version: 7,
            updates: 70,
            global_iteration: 700,
            safetensors: &bytes,
        })
        .unwrap();
    let record = ControlRecord {
        global_iteration: 700,
        updates: 70,
        weights_version: 7,
        stage: Stage::Coordinator,
        epsilon: 0.1,
        target_candidates: 7,
        obstacles: 13,
        target_selection: TargetSelection::MostOccluded,
        t_g: 0.5,
        coordinator_ready: true,
        replay: Default::default(),
    };
    broadcaster.publish_control(&record).unwrap();
    let got = until("good weights", &broadcaster, || {
        listener.latest_weights().unwrap()
    });
    assert_eq!(got.version, 7);
    let control = until("good control", &broadcaster, || {
        listener.latest_control().unwrap()
    });
    assert_eq!(control.global_iteration, 700);
    assert_eq!((count(rejected::WEIGHTS), count(rejected::CONTROL)), (1, 1));
    let exposed = prometheus::TextEncoder::new()
        .encode_to_string(&registry.gather())
        .unwrap();
    assert!(
        exposed.contains("opg_test_rejected_total{message=\"weights\"} 1"),
        "{exposed}"
    );
    drop((listener, broadcaster, weights_writer, control_writer, node));
    opg_ipc::services::remove_namespace_files(&config.ipc);
}
