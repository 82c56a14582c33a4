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
use crate::link::{self, End, Keys, TlsFiles, IDLE_WAIT, JOIN_RETRY};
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

type Fifo<T> = zenoh::handlers::FifoChannelHandler<T>;
type Subscriber = zenoh::pubsub::Subscriber<Fifo<zenoh::sample::Sample>>;

fn z(e: zenoh::Error) -> anyhow::Error {
    anyhow::anyhow!("zenoh: {e}")
}

/// The bridge's ports and state once the host has joined.
struct ActorHost<'a> {
    config: &'a Config,
    options: &'a ActorHostOptions,
    keys: Keys,
    metrics: BridgeMetrics,
    session: zenoh::Session,
    local: LocalPorts,
    _host_token: zenoh::liveliness::LivelinessToken,
    credits: Subscriber,
    announces: Subscriber,
    controls: Subscriber,
    data: zenoh::pubsub::Publisher<'static>,
    metrics_out: zenoh::pubsub::Publisher<'static>,
    window: SendWindow,
    builder: DataBatchBuilder,
    oldest_item: Option<Instant>,
    weights: WeightsState,
    actor_tokens: BTreeMap<u32, zenoh::liveliness::LivelinessToken>,
    next_actor_look: Instant,
    next_metrics: Instant,
    summary: ActorHostSummary,
}

/// Runs the actor host's bridge until `shutdown`; `ready` is called once the host has joined
/// (with its index and the metrics address).
pub fn run(
    config: &Config,
    options: &ActorHostOptions,
    shutdown: Arc<AtomicBool>,
    ready: impl FnOnce(u16, std::net::SocketAddr),
) -> Result<ActorHostSummary, ActorHostError> {
    link::warn_on_small_receive_buffer();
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
    let mut bridge = ActorHost::open(config, options, keys, metrics, session, host_index)?;
    ready(host_index, endpoint.addr);
    tracing::info!(
        host = options.host,
        host_index,
        "joined the learner host at {}",
        options.connect
    );
    let mut draining_since: Option<Instant> = None;
    loop {
        let now = Instant::now();
        if draining_since.is_none() && shutdown.load(Ordering::Relaxed) {
            draining_since = Some(now);
        }
        let busy = bridge.take_credit(now)?
            | bridge.send(now, draining_since.is_some())?
            | bridge.serve_broadcasts(now, query_timeout)?;
        bridge.look_around(now);
        if let Some(since) = draining_since {
            let drained = bridge.builder.is_empty()
                && !local_pending(&bridge.local)
                && bridge.window.in_flight() == 0;
            if drained || now.duration_since(since) >= options.drain_timeout {
                bridge.summary.batches_unacked = bridge.window.in_flight() as u64;
                break;
            }
        }
        if !busy {
            // Idle: wait for credit rather than sleep, so that a window that opens now is
            // used at once.
            if let Some(sample) = bridge.credits.recv_timeout(IDLE_WAIT).map_err(z)? {
                bridge.credit_from(Instant::now(), &sample);
            }
        }
    }
    bridge.actor_tokens.clear();
    let _ = bridge.session.close().wait();
    Ok(bridge.summary)
}

impl<'a> ActorHost<'a> {
    fn open(
        config: &'a Config,
        options: &'a ActorHostOptions,
        keys: Keys,
        metrics: BridgeMetrics,
        session: zenoh::Session,
        host_index: u16,
    ) -> anyhow::Result<Self> {
        let b = &config.bridge;
        let host = options.host.as_str();
        let now = Instant::now();
        Ok(ActorHost {
            local: LocalPorts::open(config)?,
            _host_token: session
                .liveliness()
                .declare_token(keys.alive_host(host))
                .wait()
                .map_err(z)?,
            credits: session
                .declare_subscriber(keys.credit(host))
                .wait()
                .map_err(z)?,
            announces: session
                .declare_subscriber(keys.weights_announce())
                .wait()
                .map_err(z)?,
            controls: session
                .declare_subscriber(keys.control())
                .wait()
                .map_err(z)?,
            data: session
                .declare_publisher(keys.data(host))
                .congestion_control(zenoh::qos::CongestionControl::Block)
                .wait()
                .map_err(z)?,
            // Metrics are a view, sent again soon: never worth holding the link for.
            metrics_out: session
                .declare_publisher(keys.metrics(host))
                .congestion_control(zenoh::qos::CongestionControl::Drop)
                .wait()
                .map_err(z)?,
            window: SendWindow::new(
                rand::random(),
                u64::from(b.credit_batches),
                Duration::from_millis(b.resend_after_ms),
            ),
            builder: DataBatchBuilder::new(),
            oldest_item: None,
            weights: WeightsState::default(),
            actor_tokens: BTreeMap::new(),
            next_actor_look: now,
            next_metrics: now + Duration::from_millis(b.metrics_every_ms),
            summary: ActorHostSummary {
                host_index,
                ..Default::default()
            },
            config,
            options,
            keys,
            metrics,
            session,
        })
    }

    /// Takes the learner host's credit: acknowledged batches are released.
    fn take_credit(&mut self, now: Instant) -> anyhow::Result<bool> {
        let mut busy = false;
        while let Some(sample) = self.credits.try_recv().map_err(z)? {
            busy = true;
            self.credit_from(now, &sample);
        }
        Ok(busy)
    }

    /// One credit message.
    fn credit_from(&mut self, now: Instant, sample: &zenoh::sample::Sample) {
        match Credit::decode(&sample.payload().to_bytes()) {
            Ok(c) => {
                let released = self.window.credit(now, &c);
                self.summary.batches_acked += released.batches;
                self.summary.items_acked += released.items;
                if let Some(rtt) = released.round_trip {
                    self.metrics.round_trip.observe(rtt.as_secs_f64());
                }
            }
            Err(e) => {
                let label = [self.options.host.as_str(), "malformed"];
                self.metrics.refused.with_label_values(&label).inc();
                tracing::warn!("skipped a credit message: {e}");
            }
        }
    }

    /// Takes what the actors published while credit allows a batch to go, sends a batch when
    /// it is full, has lingered, or the bridge is draining; sends overdue batches again.
    fn send(&mut self, now: Instant, draining: bool) -> anyhow::Result<bool> {
        let b = &self.config.bridge;
        let mut busy = false;
        if self.window.can_send() {
            let limit = b.batch_bytes as usize;
            busy |= fill(&self.local, &mut self.builder, &mut self.oldest_item, limit)?;
        } else if local_pending(&self.local) {
            self.metrics.credit_waits.inc();
        }
        let full = self.builder.bytes() as u64 >= b.batch_bytes;
        let linger = Duration::from_millis(b.linger_ms);
        let waited = self
            .oldest_item
            .is_some_and(|t| now.duration_since(t) >= linger);
        if !self.builder.is_empty() && self.window.can_send() && (full || waited || draining) {
            let (items, version) = (self.builder.len(), self.weights.version);
            let builder = &mut self.builder;
            let (_, bytes) = self.window.send(now, items, |n| builder.finish(n, version));
            let label = [self.options.host.as_str()];
            self.metrics.batches.with_label_values(&label).inc();
            let len = bytes.len() as u64;
            self.metrics.bytes.with_label_values(&label).inc_by(len);
            self.data.put(bytes).wait().map_err(z)?;
            self.summary.batches_sent += 1;
            self.oldest_item = None;
            busy = true;
        }
        for (_, bytes) in self.window.due_again(now) {
            self.metrics.resent.inc();
            self.data.put(bytes).wait().map_err(z)?;
        }
        self.metrics.in_flight.set(self.window.in_flight() as i64);
        Ok(busy)
    }

    /// The learner's broadcasts, into this host's iceoryx2.
    fn serve_broadcasts(&mut self, now: Instant, timeout: Duration) -> anyhow::Result<bool> {
        let mut busy = false;
        while let Some(sample) = self.announces.try_recv().map_err(z)? {
            match WeightsAnnounce::decode(&sample.payload().to_bytes()) {
                Ok(a) => self.weights.announced = self.weights.announced.max(a.version),
                Err(e) => tracing::warn!("skipped a weights announcement: {e}"),
            }
        }
        if self.weights.due(now) {
            busy = true;
            let fetched = self.weights.fetch(
                &self.session,
                &self.keys,
                &self.local,
                &self.metrics,
                timeout,
            );
            if let Some(v) = fetched {
                self.summary.weights_fetched += 1;
                tracing::debug!("weights v{v} published on this host");
            }
        }
        while let Some(sample) = self.controls.try_recv().map_err(z)? {
            publish_control(&self.local, &sample.payload().to_bytes());
            self.weights.have_control = true;
            busy = true;
        }
        // The first control record may have gone out before this host listened.
        if !self.weights.have_control && self.weights.control_due(now) {
            self.weights.control_last_try = Some(now);
            if let Some(bytes) = fetch(&self.session, &self.keys.control_latest(), timeout) {
                publish_control(&self.local, &bytes);
                self.weights.have_control = true;
            }
        }
        // Hands the latest weights and control (history) to actors that connected since.
        self.local.broadcaster.update_connections();
        Ok(busy)
    }

    /// Now and then: the actors' liveliness tokens, and the host's metrics to the learner host.
    fn look_around(&mut self, now: Instant) {
        let host = self.options.host.as_str();
        if now >= self.next_actor_look {
            self.next_actor_look = now + Duration::from_secs(1);
            track_actors(
                self.config,
                &self.session,
                &self.keys,
                host,
                &mut self.actor_tokens,
            );
        }
        if now >= self.next_metrics {
            let every = Duration::from_millis(self.config.bridge.metrics_every_ms);
            self.next_metrics = now + every;
            let m = host_metrics(host, &self.options.run_dir, &self.metrics.registry);
            let _ = self.metrics_out.put(m.encode()).wait();
        }
    }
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
    /// The announced version when `last_try` began.
    tried_for: u64,
    have_control: bool,
    control_last_try: Option<Instant>,
}

impl WeightsState {
    /// A fetch is due at once for an announcement newer than the last try's; otherwise
    /// retries (a newer version announced and not yet had, or none had yet: the first
    /// announcement may have come before this bridge listened) wait [`JOIN_RETRY`].
    fn due(&self, now: Instant) -> bool {
        let wanted = self.announced > self.version || self.version == 0;
        let fresh = self.announced > self.tried_for;
        let retry = self
            .last_try
            .is_none_or(|t| now.duration_since(t) >= JOIN_RETRY);
        wanted && (fresh || retry)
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
        self.tried_for = self.announced;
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

#[cfg(test)]
mod tests {
    use super::*;

    /// A newer announcement is fetched at once, even just after a fetch; a fetch that got
    /// nothing is tried again only after JOIN_RETRY.
    #[test]
    fn a_new_announcement_is_fetched_at_once_and_a_failed_fetch_waits() {
        let t0 = Instant::now();
        let mut w = WeightsState::default();
        assert!(w.due(t0), "nothing yet: due");
        // Fetched v1 at t0.
        (w.last_try, w.tried_for, w.version, w.announced) = (Some(t0), 1, 1, 1);
        assert!(!w.due(t0 + Duration::from_millis(10)), "nothing newer");
        w.announced = 2;
        assert!(
            w.due(t0 + Duration::from_millis(10)),
            "v2 announced: at once"
        );
        // The v2 fetch failed at t1: the retry waits.
        let t1 = t0 + Duration::from_millis(10);
        (w.last_try, w.tried_for) = (Some(t1), 2);
        assert!(!w.due(t1 + JOIN_RETRY / 2));
        assert!(w.due(t1 + JOIN_RETRY));
    }
}
