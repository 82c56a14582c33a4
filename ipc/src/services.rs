//! Local inter-process plumbing on iceoryx2: the service names, the per-run namespace, the one
//! place every service is opened with its QoS, and stale-resource cleanup.
//!
//! Every process opens a service through the functions here, so writers and readers always ask
//! for the same QoS (iceoryx2 treats what an opener asks for as a minimum and refuses
//! mismatches). A namespace (from `ipc.namespace`) prefixes both the service names and
//! iceoryx2's file prefix, so runs and tests on one machine never see each other.

use core::time::Duration;

use iceoryx2::config::Config as IoxConfig;
use iceoryx2::node::NodeView;
use iceoryx2::prelude::*;

use opg_common::config::{Config, IpcConfig};

/// The payload type of every OPG service: variable-size bytes with our own bounded codecs.
pub type Bytes = [u8];
/// The iceoryx2 service flavour OPG uses (ports stay in the thread that made them).
pub type Ipc = ipc::Service;

/// Names of the services of one namespace.
#[derive(Debug, Clone)]
pub struct ServiceNames {
    /// Actors → replay: encoded transitions.
    pub transitions: String,
    /// Actors → replay: "a transition was published" wake-ups.
    pub transitions_ready: String,
    /// Learner → replay: sample requests.
    pub sample_requests: String,
    /// Learner → replay: priority updates.
    pub priorities: String,
    /// Learner → replay: "a request or update was published" wake-ups.
    pub learner_ready: String,
    /// Replay → learner: sampled batches.
    pub batches: String,
    /// Replay → learner: "a batch was published" wake-ups.
    pub batches_ready: String,
    /// Learner → actors: the latest weights (history 1: a late subscriber gets them at once).
    pub weights: String,
    /// Learner → actors: the latest control record (history 1).
    pub control: String,
    /// Actors → learner: one report per action taken.
    pub actions: String,
    /// Actors → learner: "a report was published" wake-ups.
    pub actions_ready: String,
}

impl ServiceNames {
    /// The names under `namespace`.
    pub fn new(namespace: &str) -> Self {
        let n = |s: &str| format!("{namespace}/{s}");
        ServiceNames {
            transitions: n("replay/transitions"),
            transitions_ready: n("replay/transitions/ready"),
            sample_requests: n("replay/sample-requests"),
            priorities: n("replay/priorities"),
            learner_ready: n("replay/learner/ready"),
            batches: n("replay/batches"),
            batches_ready: n("replay/batches/ready"),
            weights: n("learner/weights"),
            control: n("learner/control"),
            actions: n("learner/actions"),
            actions_ready: n("learner/actions/ready"),
        }
    }
}

/// Errors of the IPC layer, with the service they concern.
#[derive(Debug, thiserror::Error)]
#[error("iceoryx2 {what}: {detail}")]
pub struct IpcError {
    /// What was being done.
    pub what: String,
    /// iceoryx2's error.
    pub detail: String,
}

macro_rules! ctx {
    ($what:expr) => {
        |e| IpcError {
            what: $what.to_string(),
            detail: format!("{e:?}"),
        }
    };
}

/// iceoryx2's configuration for a namespace: its own file prefix (shared memory lives in one
/// flat namespace) and, if configured, its own root directory.
pub fn iceoryx_config(cfg: &IpcConfig) -> Result<IoxConfig, IpcError> {
    let mut config = IoxConfig::default();
    let prefix = format!("iox2_{}_", cfg.namespace());
    config.global.prefix = FileName::new(prefix.as_bytes()).map_err(ctx!("file prefix"))?;
    if let Some(root) = &cfg.root {
        config
            .global
            .set_root_path(&Path::new(root.as_bytes()).map_err(ctx!("root path"))?);
    }
    Ok(config)
}

/// Creates a node of the namespace. iceoryx2's own signal handling is turned off: each process
/// handles SIGINT/SIGTERM itself, in one place.
pub fn node(cfg: &IpcConfig, name: &str) -> Result<Node<Ipc>, IpcError> {
    set_log_level_from_env_or(LogLevel::Warn);
    let config = iceoryx_config(cfg)?;
    NodeBuilder::new()
        .name(&NodeName::new(name).map_err(ctx!("node name"))?)
        .config(&config)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Ipc>()
        .map_err(ctx!(format!("creating node {name}")))
}

/// Processes of one run that may hold one service open at a time: the actors
/// (`replay.max_publishers`), the learner's samplers (`replay.max_samplers`), replay, the
/// evaluator, and four to spare (a tool, a restarted process beside the node its killed
/// predecessor left until it is cleaned). Every service's node, notifier and listener limits
/// follow it, so raising `replay.max_publishers` is all a larger run needs.
pub fn max_participants(config: &Config) -> usize {
    config.replay.max_publishers + config.replay.max_samplers + 6
}

/// QoS of an event service. Every process of a run must ask for the same (iceoryx2 refuses
/// an opener that needs more than the service was created with): [`EventQos::for_run`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EventQos {
    /// Most notifiers.
    pub max_notifiers: usize,
    /// Most listeners.
    pub max_listeners: usize,
    /// Most nodes (processes) with the service open.
    pub max_nodes: usize,
}

impl EventQos {
    /// The run's event QoS: any participant may notify or listen.
    pub fn for_run(config: &Config) -> Self {
        let n = max_participants(config);
        EventQos {
            max_notifiers: n,
            max_listeners: n,
            max_nodes: n,
        }
    }
}

/// QoS of a byte-stream service.
#[derive(Debug, Clone, Copy)]
pub struct StreamQos {
    /// Most nodes (processes) with the service open: [`max_participants`].
    pub max_nodes: usize,
    /// Most publishers.
    pub max_publishers: usize,
    /// Most subscribers.
    pub max_subscribers: usize,
    /// Samples a subscriber may queue.
    pub buffer: usize,
    /// Whether a full subscriber loses its oldest sample (true) or back-pressures (false).
    pub safe_overflow: bool,
    /// Samples the publisher keeps for subscribers that connect later (0: none).
    pub history: usize,
}

/// The publish-subscribe port factory of a byte stream.
pub type Stream = iceoryx2::service::port_factory::publish_subscribe::PortFactory<Ipc, Bytes, ()>;
/// The event port factory.
pub type Event = iceoryx2::service::port_factory::event::PortFactory<Ipc>;

/// Opens (or creates) a byte stream with the given QoS.
pub fn open_stream(node: &Node<Ipc>, name: &str, qos: StreamQos) -> Result<Stream, IpcError> {
    node.service_builder(&ServiceName::new(name).map_err(ctx!(format!("service name {name}")))?)
        .publish_subscribe::<Bytes>()
        .max_publishers(qos.max_publishers)
        .max_subscribers(qos.max_subscribers)
        .max_nodes(qos.max_nodes)
        .subscriber_max_buffer_size(qos.buffer)
        .enable_safe_overflow(qos.safe_overflow)
        .history_size(qos.history)
        .open_or_create()
        .map_err(ctx!(format!("opening {name}")))
}

/// Opens (or creates) an event service with the given QoS.
pub fn open_event(node: &Node<Ipc>, name: &str, qos: EventQos) -> Result<Event, IpcError> {
    node.service_builder(&ServiceName::new(name).map_err(ctx!(format!("service name {name}")))?)
        .event()
        .max_notifiers(qos.max_notifiers)
        .max_listeners(qos.max_listeners)
        .max_nodes(qos.max_nodes)
        .open_or_create()
        .map_err(ctx!(format!("opening {name}")))
}

/// A reader of a byte stream.
pub type Subscriber = iceoryx2::port::subscriber::Subscriber<Ipc, Bytes, ()>;
/// A writer of a byte stream.
pub type Publisher = iceoryx2::port::publisher::Publisher<Ipc, Bytes, ()>;
/// The waiting side of an event service.
pub type Listener = iceoryx2::port::listener::Listener<Ipc>;
/// The waking side of an event service.
pub type Notifier = iceoryx2::port::notifier::Notifier<Ipc>;

/// Subscribes to stream `name`, opened with `qos` (the port keeps the service open).
pub fn subscriber(node: &Node<Ipc>, name: &str, qos: StreamQos) -> Result<Subscriber, IpcError> {
    open_stream(node, name, qos)?
        .subscriber_builder()
        .create()
        .map_err(ctx!(format!("subscribing to {name}")))
}

/// Listens to event service `name`.
pub fn listener(node: &Node<Ipc>, name: &str, qos: EventQos) -> Result<Listener, IpcError> {
    open_event(node, name, qos)?
        .listener_builder()
        .create()
        .map_err(ctx!(format!("listening to {name}")))
}

/// A notifier of event service `name`.
pub fn notifier(node: &Node<Ipc>, name: &str, qos: EventQos) -> Result<Notifier, IpcError> {
    open_event(node, name, qos)?
        .notifier_builder()
        .create()
        .map_err(ctx!(format!("notifying {name}")))
}

/// Connects `publisher` to the subscribers that appeared since it last looked (and hands
/// them its kept history). Sending alone does not; writers call this now and then.
pub fn update_connections(publisher: &Publisher) {
    use iceoryx2::port::update_connections::UpdateConnections;
    let _ = publisher.update_connections();
}

/// Publishes bytes on a stream; returns how many subscribers received them.
pub fn publish(publisher: &Publisher, bytes: &[u8]) -> Result<usize, IpcError> {
    let sample = publisher
        .loan_slice_uninit(bytes.len())
        .map_err(ctx!("loaning a sample"))?;
    sample
        .write_from_slice(bytes)
        .send()
        .map_err(ctx!("sending a sample"))
}

/// Removes what crashed processes of this namespace left behind; returns how many dead nodes
/// were cleaned.
pub fn cleanup_stale(cfg: &IpcConfig) -> Result<usize, IpcError> {
    let config = iceoryx_config(cfg)?;
    let mut cleaned = 0;
    Node::<Ipc>::list(&config, |state| {
        if let NodeState::Dead(view) = state {
            let id = format!("{:?}", view.id());
            match view.blocking_remove_stale_resources(Duration::from_secs(1)) {
                Ok(_) => cleaned += 1,
                Err(e) => tracing::warn!("could not clean dead iceoryx2 node {id}: {e:?}"),
            }
        }
        CallbackProgression::Continue
    })
    .map_err(ctx!("listing nodes"))?;
    Ok(cleaned)
}

/// How many nodes of this namespace are dead (crashed and not yet cleaned).
pub fn dead_nodes(cfg: &IpcConfig) -> Result<usize, IpcError> {
    let config = iceoryx_config(cfg)?;
    let mut dead = 0;
    Node::<Ipc>::list(&config, |state| {
        if matches!(state, NodeState::Dead(_)) {
            dead += 1;
        }
        CallbackProgression::Continue
    })
    .map_err(ctx!("listing nodes"))?;
    Ok(dead)
}

/// A live iceoryx2 node of a namespace: another process of a run is using it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct LiveNode {
    /// The node's name (`opg-replay`, `opg-learner-broadcast`, `opg-sampler-0`, an actor's, …).
    pub name: String,
    /// Its process, where iceoryx2 can tell.
    pub pid: Option<u32>,
}

/// The live nodes of this namespace (processes of a run that is using it).
pub fn live_nodes(cfg: &IpcConfig) -> Result<Vec<LiveNode>, IpcError> {
    let config = iceoryx_config(cfg)?;
    let mut live = Vec::new();
    Node::<Ipc>::list(&config, |state| {
        if let NodeState::Alive(view) = state {
            live.push(LiveNode {
                name: view
                    .details()
                    .as_ref()
                    .map_or_else(|| "?".into(), |d| d.name().to_string()),
                pid: view.id().pid::<Ipc>().ok().map(|p| p.value() as u32),
            });
        }
        CallbackProgression::Continue
    })
    .map_err(ctx!("listing nodes"))?;
    Ok(live)
}

/// Removes the shared-memory files of a namespace (`/dev/shm/<prefix>*`) once nothing of it
/// runs: what iceoryx2 leaves after the last node (a small management file) or after crashes.
/// Returns how many were removed. For tests, benchmarks and the launcher at the end of a run.
pub fn remove_namespace_files(cfg: &IpcConfig) -> usize {
    let prefix = format!("iox2_{}_", cfg.namespace());
    let Ok(entries) = std::fs::read_dir("/dev/shm") else {
        return 0;
    };
    entries
        .filter_map(Result::ok)
        .filter(|e| {
            e.file_name()
                .to_str()
                .is_some_and(|n| n.starts_with(&prefix))
        })
        .filter(|e| std::fs::remove_file(e.path()).is_ok())
        .count()
}
