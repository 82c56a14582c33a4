//! The learner host's end: a Zenoh router on the listen endpoint. It gives joining hosts their
//! index (refusing a host whose configuration differs), hands each host's batches to replay and
//! the learner in order and exactly once, answering each with credit; announces each weights
//! version and serves the latest to whoever asks (one fetch per host); forwards control
//! records; follows which hosts and actors are alive; serves the actor hosts' metrics.

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::Context;
use zenoh::sample::SampleKind;
use zenoh::Wait;

use opg_common::config::Config;
use opg_ipc::bridge_protocol::{
    host_of_actor, BatchNumber, Credit, DataBatch, HostMetrics, ItemKind, JoinReply, JoinRequest,
    WeightsAnnounce,
};
use opg_ipc::broadcast::{rejected_broadcasts, ActionReporter, PolicyListener};
use opg_ipc::learner_protocol::{ActionReport, WeightsMessage};
use opg_replay::client::{ClientError, ReplayAdder};

use crate::flow::{Arrival, ReceiveOrder};
use crate::hosts::HostRegister;
use crate::link::{self, End, Keys, TlsFiles, IDLE_WAIT};
use crate::metrics::BridgeMetrics;

/// How the learner host's bridge runs.
#[derive(Debug, Clone)]
pub struct LearnerHostOptions {
    /// The endpoint to listen on.
    pub listen: String,
    /// This host's certificate files.
    pub tls: TlsFiles,
    /// The bridge's run directory (the host register lives there).
    pub run_dir: PathBuf,
}

/// How the bridge ended.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct LearnerHostSummary {
    /// Batches handed on, over all hosts.
    pub batches: u64,
    /// Transitions handed to replay.
    pub transitions: u64,
    /// Action reports handed to the learner.
    pub action_reports: u64,
    /// Batches received again and only acknowledged.
    pub repeats: u64,
    /// Hosts that joined during this bridge's life.
    pub hosts_joined: u64,
    /// What each host's batches brought, by host name.
    pub per_host: BTreeMap<String, HostCounts>,
    /// Transitions handed to replay, by actor id.
    pub per_actor: BTreeMap<u32, u64>,
}

/// What one host's batches brought.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct HostCounts {
    /// Batches handed on.
    pub batches: u64,
    /// Transitions handed to replay.
    pub transitions: u64,
    /// Action reports handed to the learner.
    pub action_reports: u64,
    /// Batches received again and only acknowledged.
    pub repeats: u64,
}

/// One actor host as the learner host sees it.
#[derive(Debug)]
struct Host {
    index: u16,
    order: ReceiveOrder,
    up: bool,
    metrics: Option<(Instant, HostMetrics)>,
}

/// The latest weights and control, for the queryables (answered on Zenoh's threads).
#[derive(Default)]
struct Latest {
    weights: Option<zenoh::bytes::ZBytes>,
    control: Option<zenoh::bytes::ZBytes>,
}

type Fifo<T> = zenoh::handlers::FifoChannelHandler<T>;

/// The bridge's ports and state while it runs.
struct LearnerHost {
    keys: Keys,
    metrics: BridgeMetrics,
    hosts: Arc<Mutex<BTreeMap<String, Host>>>,
    register: HostRegister,
    fingerprint: u64,
    window: u64,
    adder: ReplayAdder,
    reporter: ActionReporter,
    policy: PolicyListener,
    session: zenoh::Session,
    latest: Arc<Mutex<Latest>>,
    joins: zenoh::query::Queryable<Fifo<zenoh::query::Query>>,
    data: zenoh::pubsub::Subscriber<Fifo<zenoh::sample::Sample>>,
    host_metrics: zenoh::pubsub::Subscriber<Fifo<zenoh::sample::Sample>>,
    alive: zenoh::pubsub::Subscriber<Fifo<zenoh::sample::Sample>>,
    announce: zenoh::pubsub::Publisher<'static>,
    control_out: zenoh::pubsub::Publisher<'static>,
    learner_version: u64,
    actors_alive: BTreeMap<String, std::collections::BTreeSet<u32>>,
    summary: LearnerHostSummary,
    shutdown: Arc<AtomicBool>,
}

fn z(e: zenoh::Error) -> anyhow::Error {
    anyhow::anyhow!("zenoh: {e}")
}

/// Runs the learner host's bridge until `shutdown`; `ready` gets the metrics address once
/// the endpoint listens.
pub fn run(
    config: &Config,
    options: &LearnerHostOptions,
    shutdown: Arc<AtomicBool>,
    ready: impl FnOnce(std::net::SocketAddr),
) -> anyhow::Result<LearnerHostSummary> {
    link::warn_on_small_receive_buffer();
    let metrics = BridgeMetrics::new();
    let hosts: Arc<Mutex<BTreeMap<String, Host>>> = Arc::default();
    let endpoint = serve_metrics(config, &metrics, hosts.clone())?;
    let mut bridge = LearnerHost::open(config, options, metrics, hosts, shutdown)?;
    ready(endpoint.addr);
    tracing::info!("listening for actor hosts on {}", options.listen);
    while !bridge.shutdown.load(Ordering::Relaxed) {
        let busy = bridge.answer_joins()?
            | bridge.take_batches()?
            | bridge.forward_broadcasts()?
            | bridge.follow_liveliness()?
            | bridge.take_host_metrics()?;
        if !busy {
            // Idle: wait for the next batch rather than sleep, so that one arriving now is
            // handed on (and its credit sent) at once.
            if let Some(sample) = bridge.data.recv_timeout(IDLE_WAIT).map_err(z)? {
                bridge.take_batch(&sample);
            }
        }
    }
    let _ = bridge.session.close().wait();
    Ok(bridge.summary)
}

/// The bridge's own metrics at `/metrics`, and the actor hosts' at `/hosts/metrics`.
fn serve_metrics(
    config: &Config,
    metrics: &BridgeMetrics,
    hosts: Arc<Mutex<BTreeMap<String, Host>>>,
) -> anyhow::Result<opg_ipc::metrics::MetricsEndpoint> {
    let hosts_page: opg_ipc::metrics::ExtraPage = (
        "/hosts/metrics",
        Arc::new(move || {
            let hosts = hosts.lock().expect("hosts");
            let sources: Vec<(&str, &str, &str)> = hosts
                .iter()
                .filter(|(_, h)| h.up)
                .filter_map(|(name, h)| h.metrics.as_ref().map(|m| (name, &m.1)))
                .flat_map(|(name, m)| {
                    m.processes
                        .iter()
                        .map(move |(p, t)| (name.as_str(), p.as_str(), t.as_str()))
                })
                .collect();
            crate::remote_metrics::merge(sources)
        }),
    );
    let addr = &config.bridge.metrics_addr;
    opg_ipc::metrics::serve_pages(
        addr,
        metrics.registry.clone(),
        opg_ipc::metrics::ServerLimits::default(),
        vec![hosts_page],
    )
    .with_context(|| format!("serving metrics on {addr}"))
}

impl LearnerHost {
    /// The local iceoryx2 ports, then the Zenoh router and its declarations.
    fn open(
        config: &Config,
        options: &LearnerHostOptions,
        metrics: BridgeMetrics,
        hosts: Arc<Mutex<BTreeMap<String, Host>>>,
        shutdown: Arc<AtomicBool>,
    ) -> anyhow::Result<Self> {
        let keys = Keys::new(&config.run.name);
        let register = HostRegister::open(&options.run_dir)?;
        let adder = ReplayAdder::connect(config, "opg-bridge-replay", Duration::from_secs(1))?
            .with_stop_flag(shutdown.clone());
        let reporter = ActionReporter::connect(config, "opg-bridge-reports")?;
        let rejected =
            rejected_broadcasts(&metrics.registry, "opg_bridge_rejected_broadcasts_total");
        let policy = PolicyListener::connect(config, "opg-bridge-policy", rejected)?;
        let session = link::open(link::zenoh_config(
            End::Listen,
            &options.listen,
            &options.tls,
        )?)?;
        let latest: Arc<Mutex<Latest>> = Arc::default();
        // The latest weights and control are answered on Zenoh's threads: a large reply to
        // a slow host does not hold this loop.
        let served = metrics.weights_transfers.clone();
        let for_weights = latest.clone();
        session
            .declare_queryable(keys.weights_latest())
            .callback(move |q| {
                let w = for_weights.lock().expect("latest").weights.clone();
                if let Some(w) = w {
                    served.inc();
                    let _ = q.reply(q.key_expr().clone(), w).wait();
                }
            })
            .background()
            .wait()
            .map_err(z)?;
        let for_control = latest.clone();
        session
            .declare_queryable(keys.control_latest())
            .callback(move |q| {
                let c = for_control.lock().expect("latest").control.clone();
                if let Some(c) = c {
                    let _ = q.reply(q.key_expr().clone(), c).wait();
                }
            })
            .background()
            .wait()
            .map_err(z)?;
        let block = zenoh::qos::CongestionControl::Block;
        Ok(LearnerHost {
            joins: session.declare_queryable(keys.join()).wait().map_err(z)?,
            data: session
                .declare_subscriber(keys.all_data())
                .wait()
                .map_err(z)?,
            host_metrics: session
                .declare_subscriber(keys.all_metrics())
                .wait()
                .map_err(z)?,
            alive: session
                .liveliness()
                .declare_subscriber(keys.all_alive())
                .history(true)
                .wait()
                .map_err(z)?,
            announce: session
                .declare_publisher(keys.weights_announce())
                .congestion_control(block)
                .wait()
                .map_err(z)?,
            control_out: session
                .declare_publisher(keys.control())
                .congestion_control(block)
                .wait()
                .map_err(z)?,
            keys,
            metrics,
            hosts,
            register,
            fingerprint: crate::config_fingerprint(config),
            window: u64::from(config.bridge.credit_batches),
            adder,
            reporter,
            policy,
            session,
            latest,
            learner_version: 0,
            actors_alive: BTreeMap::new(),
            summary: LearnerHostSummary::default(),
            shutdown,
        })
    }

    /// Answers join requests. Returns whether there were any.
    fn answer_joins(&mut self) -> anyhow::Result<bool> {
        let mut busy = false;
        while let Some(query) = self.joins.try_recv().map_err(z)? {
            busy = true;
            let reply = answer_join(
                query.payload().map(|p| p.to_bytes().into_owned()),
                self.fingerprint,
                &mut self.register,
            );
            if let JoinReply::Accepted { host_index } = &reply {
                let name = self
                    .register
                    .name_of(*host_index)
                    .unwrap_or("?")
                    .to_string();
                self.know(&name);
                tracing::info!(host = name, host_index, "host joined");
            }
            let _ = query.reply(query.key_expr().clone(), reply.encode()).wait();
        }
        Ok(busy)
    }

    /// Hands on the batches that arrived, answering each with credit.
    fn take_batches(&mut self) -> anyhow::Result<bool> {
        let mut busy = false;
        while let Some(sample) = self.data.try_recv().map_err(z)? {
            busy = true;
            self.take_batch(&sample);
        }
        Ok(busy)
    }

    /// One data message: handed on, and answered with its host's credit.
    fn take_batch(&mut self, sample: &zenoh::sample::Sample) {
        let Some(host) = self.keys.host_of_data(sample.key_expr().as_str()) else {
            return;
        };
        let host = host.to_string();
        let bytes = sample.payload().to_bytes();
        if let Some(credit) = self.receive_batch(&host, &bytes) {
            let _ = self
                .session
                .put(self.keys.credit(&host), credit.encode())
                .congestion_control(zenoh::qos::CongestionControl::Block)
                .wait();
        }
    }

    /// The learner's newest weights and control: announced and kept for the asking.
    fn forward_broadcasts(&mut self) -> anyhow::Result<bool> {
        let mut busy = false;
        if let Some(w) = self.policy.latest_weights()? {
            busy = true;
            let message = WeightsMessage {
                version: w.version,
                updates: w.updates,
                global_iteration: w.global_iteration,
                safetensors: &w.safetensors,
            };
            let bytes = message.encode();
            let a = WeightsAnnounce {
                version: w.version,
                bytes: bytes.len() as u64,
            };
            self.latest.lock().expect("latest").weights = Some(bytes.into());
            self.learner_version = w.version;
            self.announce.put(a.encode()).wait().map_err(z)?;
        }
        if let Some(c) = self.policy.latest_control()? {
            busy = true;
            let bytes = c.encode();
            self.latest.lock().expect("latest").control = Some(bytes.clone().into());
            self.control_out.put(bytes).wait().map_err(z)?;
        }
        Ok(busy)
    }

    /// Which hosts and actors hold liveliness tokens.
    fn follow_liveliness(&mut self) -> anyhow::Result<bool> {
        let mut busy = false;
        while let Some(sample) = self.alive.try_recv().map_err(z)? {
            busy = true;
            let Some(suffix) = self.keys.alive_suffix(sample.key_expr().as_str()) else {
                continue;
            };
            let up = sample.kind() == SampleKind::Put;
            let mut parts = suffix.split('/');
            let host = parts.next().unwrap_or_default().to_string();
            match (parts.next(), parts.next()) {
                (Some("actor"), Some(id)) => {
                    let Ok(id) = id.parse::<u32>() else { continue };
                    let set = self.actors_alive.entry(host.clone()).or_default();
                    if up {
                        set.insert(id);
                    } else {
                        set.remove(&id);
                    }
                    let n = set.len() as i64;
                    self.metrics.actors_alive.with_label_values(&[&host]).set(n);
                }
                _ => self.host_seen(&host, up),
            }
        }
        Ok(busy)
    }

    fn host_seen(&mut self, host: &str, up: bool) {
        self.know(host);
        if let Some(h) = self.hosts.lock().expect("hosts").get_mut(host) {
            if h.up != up {
                if up {
                    tracing::info!(host, "host connected");
                } else {
                    tracing::warn!(host, "host lost: its link closed or timed out");
                }
            }
            h.up = up;
        }
        if !up {
            self.actors_alive.remove(host);
            self.metrics.actors_alive.with_label_values(&[host]).set(0);
        }
        self.metrics
            .host_up
            .with_label_values(&[host])
            .set(i64::from(up));
    }

    /// Whether `host` is a host of the run, taking it in from the register if this bridge has
    /// not met it yet: after a restart of this bridge (or a resumed run), hosts that joined
    /// before send on without joining again.
    fn know(&mut self, host: &str) -> bool {
        let mut hosts = self.hosts.lock().expect("hosts");
        if hosts.contains_key(host) {
            return true;
        }
        let Some(index) = self.register.get(host) else {
            return false;
        };
        self.summary.hosts_joined += 1;
        hosts.insert(
            host.to_string(),
            Host {
                index,
                order: ReceiveOrder::new(self.window),
                up: false,
                metrics: None,
            },
        );
        true
    }

    /// Keeps each actor host's latest metrics for `/hosts/metrics`.
    fn take_host_metrics(&mut self) -> anyhow::Result<bool> {
        let mut busy = false;
        while let Some(sample) = self.host_metrics.try_recv().map_err(z)? {
            busy = true;
            match HostMetrics::decode(&sample.payload().to_bytes()) {
                Ok(m) => {
                    if let Some(h) = self.hosts.lock().expect("hosts").get_mut(&m.host) {
                        h.metrics = Some((Instant::now(), m));
                    }
                }
                Err(e) => tracing::warn!("skipped host metrics: {e}"),
            }
        }
        Ok(busy)
    }
}

/// The answer to one join request.
fn answer_join(
    payload: Option<Vec<u8>>,
    fingerprint: u64,
    register: &mut HostRegister,
) -> JoinReply {
    let refuse = |reason: String| {
        tracing::warn!("refused a join: {reason}");
        JoinReply::Refused { reason }
    };
    let Some(payload) = payload else {
        return refuse("a join without a request".into());
    };
    let request = match JoinRequest::decode(&payload) {
        Ok(r) => r,
        Err(e) => return refuse(e.to_string()),
    };
    if request.config_fingerprint != fingerprint {
        return refuse(format!(
            "host `{}` runs another configuration (fingerprint {:016x}, the learner host's is \
             {fingerprint:016x}); give every host the same --config",
            request.host, request.config_fingerprint
        ));
    }
    match register.index_of(&request.host) {
        Ok(host_index) => JoinReply::Accepted { host_index },
        Err(e) => refuse(format!("{e:#}")),
    }
}

impl LearnerHost {
    /// Receives one batch of `host`: hands it on if it is the next one, and returns the
    /// credit to answer with (none for a batch that is not a batch, from a host that never
    /// joined, or one cut short by a stop).
    fn receive_batch(&mut self, host: &str, bytes: &[u8]) -> Option<Credit> {
        let batch = match DataBatch::decode(bytes) {
            Ok(b) => b,
            Err(e) => {
                self.refused(host, "malformed");
                tracing::warn!(host, "skipped a batch: {e}");
                return None;
            }
        };
        let number = BatchNumber {
            epoch: batch.epoch,
            seq: batch.seq,
            first_unacked: batch.first_unacked,
        };
        let known = self.know(host);
        let Some((index, arrival)) = known.then(|| {
            let mut hosts = self.hosts.lock().expect("hosts");
            let h = hosts.get_mut(host).expect("known");
            (h.index, h.order.arrive(number))
        }) else {
            self.refused(host, "unknown_host");
            return None;
        };
        let m = &self.metrics;
        m.batches.with_label_values(&[host]).inc();
        m.bytes
            .with_label_values(&[host])
            .inc_by(bytes.len() as u64);
        let lag = self.learner_version.saturating_sub(batch.weights_version);
        m.policy_lag.with_label_values(&[host]).set(lag as i64);
        match arrival {
            Arrival::Repeat => {
                self.refused(host, "repeat");
                self.summary.repeats += 1;
                self.summary
                    .per_host
                    .entry(host.to_string())
                    .or_default()
                    .repeats += 1;
            }
            Arrival::Gap => self.refused(host, "gap"),
            Arrival::HandOn => {
                for item in &batch.items {
                    self.hand_on(host, index, item.kind, item.bytes);
                }
                if self.shutdown.load(Ordering::Relaxed) {
                    // Stopped in the middle of the batch: unacknowledged, the sender keeps it.
                    return None;
                }
                self.summary.batches += 1;
                self.summary
                    .per_host
                    .entry(host.to_string())
                    .or_default()
                    .batches += 1;
                if let Some(h) = self.hosts.lock().expect("hosts").get_mut(host) {
                    h.order.handed_on();
                }
            }
        }
        let hosts = self.hosts.lock().expect("hosts");
        hosts.get(host).map(|h| h.order.credit())
    }

    fn refused(&self, host: &str, reason: &str) {
        self.metrics
            .refused
            .with_label_values(&[host, reason])
            .inc();
    }

    /// Hands one item to replay (a transition) or the learner (an action report), refusing
    /// one whose actor is not of the sending host. Replay's absence is waited out (it
    /// restarts); only a stop ends the wait.
    fn hand_on(&mut self, host: &str, index: u16, kind: ItemKind, bytes: &[u8]) {
        let counts = self.summary.per_host.entry(host.to_string()).or_default();
        match kind {
            ItemKind::Transition => {
                let actor = match opg_ipc::wire::decode_meta(bytes) {
                    Ok((_, meta)) => meta.actor_id,
                    Err(_) => return self.refused(host, "bad_item"),
                };
                if host_of_actor(actor) != index {
                    return self.refused(host, "foreign_actor");
                }
                loop {
                    match self.adder.add_encoded(bytes) {
                        Ok(()) => break,
                        Err(ClientError::Stopped) => return,
                        Err(_) if self.shutdown.load(Ordering::Relaxed) => return,
                        Err(e) => tracing::debug!("replay did not take a transition yet: {e}"),
                    }
                }
                counts.transitions += 1;
                self.summary.transitions += 1;
                *self.summary.per_actor.entry(actor).or_default() += 1;
                let label = [host, "transition"];
                self.metrics.items.with_label_values(&label).inc();
            }
            ItemKind::ActionReport => {
                let report = match ActionReport::decode(bytes) {
                    Ok(r) => r,
                    Err(_) => return self.refused(host, "bad_item"),
                };
                if host_of_actor(report.actor_id) != index {
                    return self.refused(host, "foreign_actor");
                }
                if let Err(e) = self.reporter.report(&report) {
                    tracing::warn!("an action report did not reach the learner: {e}");
                }
                counts.action_reports += 1;
                self.summary.action_reports += 1;
                let label = [host, "action_report"];
                self.metrics.items.with_label_values(&label).inc();
            }
        }
    }
}
