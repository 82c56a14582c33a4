//! The actor host's end: joins the learner host, then takes the local actors' transitions and
//! action reports from iceoryx2 (as replay would on the learner host) and sends them in
//! batches within the credit the learner host grants; fetches each new weights version once
//! and the control records, and publishes them locally (as the learner would); tells the
//! learner host by liveliness tokens that the host and each of its actors are alive; sends
//! the host's metrics along.

use std::collections::{BTreeMap, BTreeSet};
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::Context;
use zenoh::Wait;

use opg_common::config::Config;
use opg_ipc::bridge_protocol::{
    Credit, DataBatchBuilder, HostMetrics, ItemKind, JoinReply, JoinRequest, WeightsAnnounce,
};
use opg_ipc::broadcast::{action_qos, Broadcaster};
use opg_ipc::learner_protocol::{ControlRecord, WeightsMessage};
use opg_ipc::services::{self as ipc, ServiceNames};
use opg_replay::service::transitions_qos;

use crate::flow::SendWindow;
use crate::link::{self, End, Keys, TlsFiles, JOIN_RETRY};
use crate::metrics::BridgeMetrics;

/// How an actor host's bridge runs.
#[derive(Debug, Clone)]
pub struct ActorHostOptions {
    /// This host's name (unique in the run; the learner host keeps its index by it).
    pub host: String,
    /// The learner host's endpoint.
    pub connect: String,
    /// This host's certificate files.
    pub tls: TlsFiles,
    /// The run directory of this host (the launcher's Prometheus targets file is read from
    /// it, to send the local processes' metrics along).
    pub run_dir: PathBuf,
    /// Actors this host runs.
    pub actors: u32,
    /// How long the final drain waits for acknowledgements.
    pub drain_timeout: Duration,
}

/// How the bridge ended.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct ActorHostSummary {
    /// The index the learner host gave this host.
    pub host_index: u16,
    /// Batches sent (first sends).
    pub batches_sent: u64,
    /// Batches acknowledged.
    pub batches_acked: u64,
    /// Items acknowledged.
    pub items_acked: u64,
    /// Batches still unacknowledged at the end (lost with this process).
    pub batches_unacked: u64,
    /// Weights versions fetched.
    pub weights_fetched: u64,
}

/// Whether a run of the bridge ended by being refused (bad input: exit 2) or failed.
#[derive(Debug, thiserror::Error)]
pub enum ActorHostError {
    /// The learner host refused the join.
    #[error("the learner host refused this host: {0}")]
    Refused(String),
    /// Anything else.
    #[error(transparent)]
    Failed(#[from] anyhow::Error),
}

/// The local iceoryx2 side: what the actors publish, and where the learner's broadcasts go.
struct LocalPorts {
    _node: iceoryx2::node::Node<ipc::Ipc>,
    transitions: ipc::Subscriber,
    actions: ipc::Subscriber,
    broadcaster: Broadcaster,
}

impl LocalPorts {
    fn open(config: &Config) -> anyhow::Result<Self> {
        let names = ServiceNames::new(config.ipc.namespace());
        let node = ipc::node(&config.ipc, "opg-bridge")?;
        let transitions = ipc::subscriber(&node, &names.transitions, transitions_qos(config))?;
        let actions = ipc::subscriber(&node, &names.actions, action_qos(config))?;
        let broadcaster = Broadcaster::connect(config, 1 << 20)?;
        Ok(LocalPorts {
            _node: node,
            transitions,
            actions,
            broadcaster,
        })
    }
}

/// Runs the actor host's bridge until `shutdown`; `ready` is called once the host has joined
/// (with its index and the metrics address).
pub fn run(
    config: &Config,
    options: &ActorHostOptions,
    shutdown: Arc<AtomicBool>,
    ready: impl FnOnce(u16, std::net::SocketAddr),
) -> Result<ActorHostSummary, ActorHostError> {
    let b = &config.bridge;
    let keys = Keys::new(&config.run.name);
    let metrics = BridgeMetrics::new();
    let endpoint = opg_ipc::metrics::serve(&b.metrics_addr, metrics.registry.clone())
        .with_context(|| format!("serving metrics on {}", b.metrics_addr))?;
    let zenoh_config = link::zenoh_config(End::Connect, &options.connect, &options.tls)?;
    let Some(session) = connect(zenoh_config, &options.connect, &shutdown) else {
        return Ok(ActorHostSummary::default());
    };
    let query_timeout = Duration::from_millis(b.query_timeout_ms);
    let Some(host_index) = join(&session, &keys, config, options, query_timeout, &shutdown)? else {
        return Ok(ActorHostSummary::default());
    };
    let mut summary = ActorHostSummary {
        host_index,
        ..Default::default()
    };
    let host = options.host.as_str();
    let local = LocalPorts::open(config)?;
    let z = |e: zenoh::Error| anyhow::anyhow!("zenoh: {e}");
    let _host_token = session
        .liveliness()
        .declare_token(keys.alive_host(host))
        .wait()
        .map_err(z)?;
    let credits = session
        .declare_subscriber(keys.credit(host))
        .wait()
        .map_err(z)?;
    let announces = session
        .declare_subscriber(keys.weights_announce())
        .wait()
        .map_err(z)?;
    let controls = session
        .declare_subscriber(keys.control())
        .wait()
        .map_err(z)?;
    let data = session
        .declare_publisher(keys.data(host))
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .wait()
        .map_err(z)?;
    let metrics_out = session
        .declare_publisher(keys.metrics(host))
        .congestion_control(zenoh::qos::CongestionControl::Drop)
        .wait()
        .map_err(z)?;
    ready(host_index, endpoint.addr);
    tracing::info!(
        host,
        host_index,
        "joined the learner host at {}",
        options.connect
    );

    let epoch: u64 = rand::random();
    let mut window = SendWindow::new(
        epoch,
        u64::from(b.credit_batches),
        Duration::from_millis(b.resend_after_ms),
    );
    let mut builder = DataBatchBuilder::new();
    let mut oldest_item: Option<Instant> = None;
    let mut weights = WeightsState::default();
    let mut actor_tokens: BTreeMap<u32, zenoh::liveliness::LivelinessToken> = BTreeMap::new();
    let mut next_actor_look = Instant::now();
    let mut next_metrics = Instant::now() + Duration::from_millis(b.metrics_every_ms);
    let linger = Duration::from_millis(b.linger_ms);
    let mut draining_since: Option<Instant> = None;
    let label = [host];

    loop {
        let now = Instant::now();
        let mut busy = false;
        if draining_since.is_none() && shutdown.load(Ordering::Relaxed) {
            draining_since = Some(now);
        }
        // Acknowledgements first: they make room.
        while let Some(sample) = credits.try_recv().map_err(z)? {
            match Credit::decode(&sample.payload().to_bytes()) {
                Ok(c) => {
                    let released = window.credit(now, &c);
                    summary.batches_acked += released.batches;
                    summary.items_acked += released.items;
                    if let Some(rtt) = released.round_trip {
                        metrics.round_trip.observe(rtt.as_secs_f64());
                    }
                }
                Err(e) => {
                    metrics
                        .refused
                        .with_label_values(&[host, "malformed"])
                        .inc();
                    tracing::warn!("skipped a credit message: {e}");
                }
            }
            busy = true;
        }
        // Take what the actors published while credit allows a batch to go.
        if window.can_send() {
            busy |= fill(
                &local,
                &mut builder,
                &mut oldest_item,
                b.batch_bytes as usize,
            )?;
        } else if local_pending(&local) {
            metrics.credit_waits.inc();
        }
        let full = builder.bytes() as u64 >= b.batch_bytes;
        let waited = oldest_item.is_some_and(|t| now.duration_since(t) >= linger);
        if !builder.is_empty() && window.can_send() && (full || waited || draining_since.is_some())
        {
            let items = builder.len();
            let version = weights.version;
            let (_, bytes) = window.send(now, items, |n| builder.finish(n, version));
            metrics.batches.with_label_values(&label).inc();
            metrics
                .bytes
                .with_label_values(&label)
                .inc_by(bytes.len() as u64);
            data.put(bytes).wait().map_err(z)?;
            summary.batches_sent += 1;
            oldest_item = None;
            busy = true;
        }
        for (_, bytes) in window.due_again(now) {
            metrics.resent.inc();
            data.put(bytes).wait().map_err(z)?;
        }
        metrics.in_flight.set(window.in_flight() as i64);

        // The learner's broadcasts, into this host's iceoryx2.
        while let Some(sample) = announces.try_recv().map_err(z)? {
            match WeightsAnnounce::decode(&sample.payload().to_bytes()) {
                Ok(a) => weights.announced = weights.announced.max(a.version),
                Err(e) => tracing::warn!("skipped a weights announcement: {e}"),
            }
        }
        if weights.due(now) {
            busy = true;
            if let Some(v) = weights.fetch(&session, &keys, &local, &metrics, query_timeout) {
                summary.weights_fetched += 1;
                tracing::debug!("weights v{v} published on this host");
            }
        }
        while let Some(sample) = controls.try_recv().map_err(z)? {
            publish_control(&local, &sample.payload().to_bytes());
            weights.have_control = true;
            busy = true;
        }
        // The first control record may have gone out before this host listened.
        if !weights.have_control && weights.control_due(now) {
            weights.control_last_try = Some(now);
            if let Some(bytes) = fetch(&session, &keys.control_latest(), query_timeout) {
                publish_control(&local, &bytes);
                weights.have_control = true;
            }
        }
        // Hands the latest weights and control (history) to actors that connected since.
        local.broadcaster.update_connections();

        if now >= next_actor_look {
            next_actor_look = now + Duration::from_secs(1);
            track_actors(config, &session, &keys, host, &mut actor_tokens);
        }
        if now >= next_metrics {
            next_metrics = now + Duration::from_millis(b.metrics_every_ms);
            let m = host_metrics(host, &options.run_dir, &metrics.registry);
            let _ = metrics_out.put(m.encode()).wait();
        }

        if let Some(since) = draining_since {
            let drained = builder.is_empty() && !local_pending(&local) && window.in_flight() == 0;
            if drained || now.duration_since(since) >= options.drain_timeout {
                summary.batches_unacked = window.in_flight() as u64;
                break;
            }
        }
        if !busy {
            std::thread::sleep(Duration::from_millis(2));
        }
    }
    drop(actor_tokens);
    let _ = session.close().wait();
    Ok(summary)
}

/// Opens the link, trying again until the learner host answers (or `shutdown`).
fn connect(config: zenoh::Config, endpoint: &str, shutdown: &AtomicBool) -> Option<zenoh::Session> {
    let mut told = false;
    while !shutdown.load(Ordering::Relaxed) {
        match link::open(config.clone()) {
            Ok(session) => return Some(session),
            Err(e) if !told => {
                tracing::info!("waiting for the learner host at {endpoint}: {e:#}");
                told = true;
            }
            Err(_) => {}
        }
        std::thread::sleep(JOIN_RETRY);
    }
    None
}

/// Asks the learner host for this host's index until it answers (or `shutdown`).
fn join(
    session: &zenoh::Session,
    keys: &Keys,
    config: &Config,
    options: &ActorHostOptions,
    timeout: Duration,
    shutdown: &AtomicBool,
) -> Result<Option<u16>, ActorHostError> {
    let request = JoinRequest {
        host: options.host.clone(),
        config_fingerprint: crate::config_fingerprint(config),
        actors: options.actors,
    };
    let mut told = false;
    while !shutdown.load(Ordering::Relaxed) {
        if let Some(bytes) = query(session, &keys.join(), Some(request.encode()), timeout) {
            match JoinReply::decode(&bytes).context("the learner host's join reply")? {
                JoinReply::Accepted { host_index } => return Ok(Some(host_index)),
                JoinReply::Refused { reason } => return Err(ActorHostError::Refused(reason)),
            }
        }
        if !told {
            tracing::info!("waiting for the learner host at {}", options.connect);
            told = true;
        }
        std::thread::sleep(JOIN_RETRY);
    }
    Ok(None)
}

/// One query's first good answer, if any came within `timeout`.
fn query(
    session: &zenoh::Session,
    key: &str,
    payload: Option<Vec<u8>>,
    timeout: Duration,
) -> Option<Vec<u8>> {
    let get = session.get(key).timeout(timeout);
    let replies = match payload {
        Some(p) => get.payload(p).wait(),
        None => get.wait(),
    }
    .ok()?;
    while let Ok(reply) = replies.recv() {
        if let Ok(sample) = reply.result() {
            return Some(sample.payload().to_bytes().into_owned());
        }
    }
    None
}

fn fetch(session: &zenoh::Session, key: &str, timeout: Duration) -> Option<Vec<u8>> {
    query(session, key, None, timeout)
}

/// Moves what the actors published into the batch, up to `limit` bytes. Returns whether
/// anything was taken.
fn fill(
    local: &LocalPorts,
    builder: &mut DataBatchBuilder,
    oldest: &mut Option<Instant>,
    limit: usize,
) -> anyhow::Result<bool> {
    let mut took = false;
    for (subscriber, kind) in [
        (&local.actions, ItemKind::ActionReport),
        (&local.transitions, ItemKind::Transition),
    ] {
        while builder.bytes() < limit {
            let Some(sample) = subscriber
                .receive()
                .map_err(|e| anyhow::anyhow!("iceoryx2 receive: {e:?}"))?
            else {
                break;
            };
            if builder.push(kind, sample.payload()) {
                oldest.get_or_insert_with(Instant::now);
                took = true;
            } else {
                tracing::warn!(
                    "dropped a {} bytes {kind:?} too large for a batch",
                    sample.payload().len()
                );
            }
        }
    }
    Ok(took)
}

fn local_pending(local: &LocalPorts) -> bool {
    local.transitions.has_samples().unwrap_or(false) || local.actions.has_samples().unwrap_or(false)
}

fn publish_control(local: &LocalPorts, bytes: &[u8]) {
    match ControlRecord::decode(bytes) {
        Ok(c) => {
            if let Err(e) = local.broadcaster.publish_control(&c) {
                tracing::warn!("publishing control locally: {e}");
            }
        }
        Err(e) => tracing::warn!("skipped a control record from the learner host: {e}"),
    }
}

/// The weights this host serves, and what the learner host has announced.
#[derive(Debug, Default)]
struct WeightsState {
    version: u64,
    announced: u64,
    last_try: Option<Instant>,
    have_control: bool,
    control_last_try: Option<Instant>,
}

impl WeightsState {
    /// A fetch is due for a newer announced version, or while this host has none yet (the
    /// first announcement may have come before this bridge listened), at most every
    /// [`JOIN_RETRY`].
    fn due(&self, now: Instant) -> bool {
        let wanted = self.announced > self.version || self.version == 0;
        wanted
            && self
                .last_try
                .is_none_or(|t| now.duration_since(t) >= JOIN_RETRY)
    }

    /// A fetch of the latest control record is due, at most every [`JOIN_RETRY`].
    fn control_due(&self, now: Instant) -> bool {
        self.control_last_try
            .is_none_or(|t| now.duration_since(t) >= JOIN_RETRY)
    }

    fn fetch(
        &mut self,
        session: &zenoh::Session,
        keys: &Keys,
        local: &LocalPorts,
        metrics: &BridgeMetrics,
        timeout: Duration,
    ) -> Option<u64> {
        let started = Instant::now();
        self.last_try = Some(started);
        let bytes = fetch(session, &keys.weights_latest(), timeout)?;
        let message = match WeightsMessage::decode(&bytes) {
            Ok(m) => m,
            Err(e) => {
                tracing::warn!("skipped weights from the learner host: {e}");
                return None;
            }
        };
        if message.version <= self.version {
            return None;
        }
        if let Err(e) = local.broadcaster.publish_weights(&message) {
            tracing::warn!("publishing weights locally: {e}");
            return None;
        }
        self.version = message.version;
        self.announced = self.announced.max(message.version);
        metrics.weights_version.set(message.version as i64);
        metrics.weights_transfers.inc();
        metrics
            .weights_fetch_seconds
            .observe(started.elapsed().as_secs_f64());
        Some(message.version)
    }
}

/// Keeps one liveliness token per local actor that iceoryx2 shows alive.
fn track_actors(
    config: &Config,
    session: &zenoh::Session,
    keys: &Keys,
    host: &str,
    tokens: &mut BTreeMap<u32, zenoh::liveliness::LivelinessToken>,
) {
    let Ok(nodes) = ipc::live_nodes(&config.ipc) else {
        return;
    };
    let alive: BTreeSet<u32> = nodes
        .iter()
        .filter_map(|n| n.name.strip_prefix("opg-actor-")?.parse().ok())
        .collect();
    tokens.retain(|id, _| alive.contains(id));
    for id in alive {
        if let std::collections::btree_map::Entry::Vacant(slot) = tokens.entry(id) {
            if let Ok(t) = session
                .liveliness()
                .declare_token(keys.alive_actor(host, id))
                .wait()
            {
                slot.insert(t);
            }
        }
    }
}

/// This host's processes' metrics: the bridge's own, and each target the launcher listed.
fn host_metrics(host: &str, run_dir: &std::path::Path, own: &prometheus::Registry) -> HostMetrics {
    use prometheus::Encoder;
    let mut processes = Vec::new();
    let mut text = Vec::new();
    let _ = prometheus::TextEncoder::new().encode(&own.gather(), &mut text);
    processes.push((
        "bridge".to_string(),
        String::from_utf8_lossy(&text).into_owned(),
    ));
    let targets = std::fs::read(run_dir.join("prometheus-targets.json"))
        .ok()
        .and_then(|b| serde_json::from_slice::<Vec<serde_json::Value>>(&b).ok())
        .unwrap_or_default();
    for t in targets {
        let name = t["labels"]["process"].as_str().unwrap_or_default();
        let addr = t["targets"][0].as_str().and_then(|a| a.parse().ok());
        if name == "bridge" || !opg_ipc::bridge_protocol::valid_host_name(name) {
            continue;
        }
        let Some(addr) = addr else { continue };
        if let Ok(response) = opg_ipc::metrics::http_get(addr, "/metrics") {
            if let Some((_, body)) = response.split_once("\r\n\r\n") {
                processes.push((name.to_string(), body.to_string()));
            }
        }
    }
    HostMetrics {
        host: host.to_string(),
        processes,
    }
}
