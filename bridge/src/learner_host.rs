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
    host_of_actor, BatchNumber, DataBatch, HostMetrics, ItemKind, JoinReply, JoinRequest,
    WeightsAnnounce,
};
use opg_ipc::broadcast::{rejected_broadcasts, ActionReporter, PolicyListener};
use opg_ipc::learner_protocol::{ActionReport, WeightsMessage};
use opg_replay::client::{ClientError, ReplayAdder};

use crate::flow::{Arrival, ReceiveOrder};
use crate::hosts::HostRegister;
use crate::link::{self, End, Keys, TlsFiles};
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

/// Runs the learner host's bridge until `shutdown`; `ready` gets the metrics address once
/// the endpoint listens.
pub fn run(
    config: &Config,
    options: &LearnerHostOptions,
    shutdown: Arc<AtomicBool>,
    ready: impl FnOnce(std::net::SocketAddr),
) -> anyhow::Result<LearnerHostSummary> {
    let b = &config.bridge;
    let keys = Keys::new(&config.run.name);
    let metrics = BridgeMetrics::new();
    let hosts: Arc<Mutex<BTreeMap<String, Host>>> = Arc::default();
    let page_hosts = hosts.clone();
    let hosts_page: opg_ipc::metrics::ExtraPage = (
        "/hosts/metrics",
        Arc::new(move || {
            let hosts = page_hosts.lock().expect("hosts");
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
    let endpoint = opg_ipc::metrics::serve_pages(
        &b.metrics_addr,
        metrics.registry.clone(),
        opg_ipc::metrics::ServerLimits::default(),
        vec![hosts_page],
    )
    .with_context(|| format!("serving metrics on {}", b.metrics_addr))?;
    let mut register = HostRegister::open(&options.run_dir)?;
    let fingerprint = crate::config_fingerprint(config);

    // Local iceoryx2 ports: into replay and the learner, and the learner's broadcasts.
    let mut adder = ReplayAdder::connect(config, "opg-bridge-replay", Duration::from_secs(1))?
        .with_stop_flag(shutdown.clone());
    let reporter = ActionReporter::connect(config, "opg-bridge-reports")?;
    let rejected = rejected_broadcasts(&metrics.registry, "opg_bridge_rejected_broadcasts_total");
    let mut policy = PolicyListener::connect(config, "opg-bridge-policy", rejected)?;

    let session = link::open(link::zenoh_config(
        End::Listen,
        &options.listen,
        &options.tls,
    )?)?;
    let z = |e: zenoh::Error| anyhow::anyhow!("zenoh: {e}");
    let latest: Arc<Mutex<Latest>> = Arc::default();
    let served = metrics.weights_transfers.clone();
    let for_weights = latest.clone();
    let _weights_q = session
        .declare_queryable(keys.weights_latest())
        .callback(move |q| {
            let w = for_weights.lock().expect("latest").weights.clone();
            if let Some(w) = w {
                served.inc();
                let _ = q.reply(q.key_expr().clone(), w).wait();
            }
        })
        .wait()
        .map_err(z)?;
    let for_control = latest.clone();
    let _control_q = session
        .declare_queryable(keys.control_latest())
        .callback(move |q| {
            let c = for_control.lock().expect("latest").control.clone();
            if let Some(c) = c {
                let _ = q.reply(q.key_expr().clone(), c).wait();
            }
        })
        .wait()
        .map_err(z)?;
    let joins = session.declare_queryable(keys.join()).wait().map_err(z)?;
    let data = session
        .declare_subscriber(keys.all_data())
        .wait()
        .map_err(z)?;
    let host_metrics = session
        .declare_subscriber(keys.all_metrics())
        .wait()
        .map_err(z)?;
    let alive = session
        .liveliness()
        .declare_subscriber(keys.all_alive())
        .history(true)
        .wait()
        .map_err(z)?;
    let announce = session
        .declare_publisher(keys.weights_announce())
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .wait()
        .map_err(z)?;
    let control_out = session
        .declare_publisher(keys.control())
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .wait()
        .map_err(z)?;
    ready(endpoint.addr);
    tracing::info!("listening for actor hosts on {}", options.listen);

    let mut summary = LearnerHostSummary::default();
    let mut learner_version = 0u64;
    let mut actors_alive: BTreeMap<String, std::collections::BTreeSet<u32>> = BTreeMap::new();
    let window = u64::from(b.credit_batches);
    while !shutdown.load(Ordering::Relaxed) {
        let mut busy = false;
        while let Some(query) = joins.try_recv().map_err(z)? {
            busy = true;
            let reply = answer_join(
                query.payload().map(|p| p.to_bytes().into_owned()),
                fingerprint,
                &mut register,
            );
            if let JoinReply::Accepted { host_index } = &reply {
                let name = register.name_of(*host_index).unwrap_or("?").to_string();
                let mut hosts = hosts.lock().expect("hosts");
                hosts.entry(name.clone()).or_insert_with(|| {
                    summary.hosts_joined += 1;
                    Host {
                        index: *host_index,
                        order: ReceiveOrder::new(window),
                        up: false,
                        metrics: None,
                    }
                });
                tracing::info!(host = name, host_index, "host joined");
            }
            let _ = query.reply(query.key_expr().clone(), reply.encode()).wait();
        }
        while let Some(sample) = data.try_recv().map_err(z)? {
            busy = true;
            let Some(host) = keys.host_of_data(sample.key_expr().as_str()) else {
                continue;
            };
            let host = host.to_string();
            let bytes = sample.payload().to_bytes();
            let outcome = receive_batch(
                &host,
                &bytes,
                &hosts,
                &mut adder,
                &reporter,
                &metrics,
                &mut summary,
                learner_version,
                &shutdown,
            );
            if let Some(credit) = outcome {
                let _ = session
                    .put(keys.credit(&host), credit.encode())
                    .congestion_control(zenoh::qos::CongestionControl::Block)
                    .wait();
            }
        }
        // The learner's newest weights and control, announced and kept for the asking.
        if let Some(w) = policy.latest_weights()? {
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
            latest.lock().expect("latest").weights = Some(bytes.into());
            learner_version = w.version;
            announce.put(a.encode()).wait().map_err(z)?;
        }
        if let Some(c) = policy.latest_control()? {
            busy = true;
            let bytes = c.encode();
            latest.lock().expect("latest").control = Some(bytes.clone().into());
            control_out.put(bytes).wait().map_err(z)?;
        }
        while let Some(sample) = alive.try_recv().map_err(z)? {
            busy = true;
            let Some(suffix) = keys.alive_suffix(sample.key_expr().as_str()) else {
                continue;
            };
            let up = sample.kind() == SampleKind::Put;
            let mut parts = suffix.split('/');
            let host = parts.next().unwrap_or_default().to_string();
            let actor = match (parts.next(), parts.next()) {
                (Some("actor"), Some(id)) => id.parse::<u32>().ok(),
                _ => None,
            };
            let mut hosts = hosts.lock().expect("hosts");
            match actor {
                Some(id) => {
                    let set = actors_alive.entry(host.clone()).or_default();
                    if up {
                        set.insert(id);
                    } else {
                        set.remove(&id);
                    }
                    metrics
                        .actors_alive
                        .with_label_values(&[&host])
                        .set(set.len() as i64);
                }
                None => {
                    if let Some(h) = hosts.get_mut(&host) {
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
                        actors_alive.remove(&host);
                        metrics.actors_alive.with_label_values(&[&host]).set(0);
                    }
                    metrics
                        .host_up
                        .with_label_values(&[&host])
                        .set(i64::from(up));
                }
            }
        }
        while let Some(sample) = host_metrics.try_recv().map_err(z)? {
            match HostMetrics::decode(&sample.payload().to_bytes()) {
                Ok(m) => {
                    let mut hosts = hosts.lock().expect("hosts");
                    if let Some(h) = hosts.get_mut(&m.host) {
                        h.metrics = Some((Instant::now(), m));
                    }
                }
                Err(e) => tracing::warn!("skipped host metrics: {e}"),
            }
        }
        if !busy {
            std::thread::sleep(Duration::from_millis(2));
        }
    }
    let _ = session.close().wait();
    Ok(summary)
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

/// Receives one batch of `host`: hands it on if it is the next one, and returns the credit
/// to answer with (none for a batch that is not a batch, or from a host that never joined).
#[allow(clippy::too_many_arguments)]
fn receive_batch(
    host: &str,
    bytes: &[u8],
    hosts: &Mutex<BTreeMap<String, Host>>,
    adder: &mut ReplayAdder,
    reporter: &ActionReporter,
    metrics: &BridgeMetrics,
    summary: &mut LearnerHostSummary,
    learner_version: u64,
    shutdown: &AtomicBool,
) -> Option<opg_ipc::bridge_protocol::Credit> {
    let refused = |reason: &str| metrics.refused.with_label_values(&[host, reason]).inc();
    let batch = match DataBatch::decode(bytes) {
        Ok(b) => b,
        Err(e) => {
            refused("malformed");
            tracing::warn!(host, "skipped a batch: {e}");
            return None;
        }
    };
    let (index, arrival) = {
        let mut hosts = hosts.lock().expect("hosts");
        let Some(h) = hosts.get_mut(host) else {
            refused("unknown_host");
            return None;
        };
        let number = BatchNumber {
            epoch: batch.epoch,
            seq: batch.seq,
            first_unacked: batch.first_unacked,
        };
        (h.index, h.order.arrive(number))
    };
    metrics.batches.with_label_values(&[host]).inc();
    metrics
        .bytes
        .with_label_values(&[host])
        .inc_by(bytes.len() as u64);
    metrics
        .policy_lag
        .with_label_values(&[host])
        .set(learner_version.saturating_sub(batch.weights_version) as i64);
    match arrival {
        Arrival::Repeat => {
            refused("repeat");
            summary.repeats += 1;
            summary
                .per_host
                .entry(host.to_string())
                .or_default()
                .repeats += 1;
        }
        Arrival::Gap => refused("gap"),
        Arrival::HandOn => {
            for item in &batch.items {
                hand_on(
                    host, index, item.kind, item.bytes, adder, reporter, metrics, summary, shutdown,
                );
            }
            if shutdown.load(Ordering::Relaxed) {
                // Stopped in the middle of the batch: unacknowledged, so the sender keeps it.
                return None;
            }
            summary.batches += 1;
            summary
                .per_host
                .entry(host.to_string())
                .or_default()
                .batches += 1;
            hosts
                .lock()
                .expect("hosts")
                .get_mut(host)
                .expect("known host")
                .order
                .handed_on();
        }
    }
    let hosts = hosts.lock().expect("hosts");
    Some(hosts.get(host).expect("known host").order.credit())
}

/// Hands one item to replay (a transition) or the learner (an action report), refusing one
/// whose actor is not of the sending host. Replay's absence is waited out (it restarts);
/// only a stop ends the wait.
#[allow(clippy::too_many_arguments)]
fn hand_on(
    host: &str,
    index: u16,
    kind: ItemKind,
    bytes: &[u8],
    adder: &mut ReplayAdder,
    reporter: &ActionReporter,
    metrics: &BridgeMetrics,
    summary: &mut LearnerHostSummary,
    shutdown: &AtomicBool,
) {
    let refused = |reason: &str| metrics.refused.with_label_values(&[host, reason]).inc();
    match kind {
        ItemKind::Transition => {
            let actor = match opg_ipc::wire::decode_meta(bytes) {
                Ok((_, meta)) => meta.actor_id,
                Err(_) => return refused("bad_item"),
            };
            if host_of_actor(actor) != index {
                return refused("foreign_actor");
            }
            loop {
                match adder.add_encoded(bytes) {
                    Ok(()) => break,
                    Err(ClientError::Stopped) => return,
                    Err(e) if !shutdown.load(Ordering::Relaxed) => {
                        tracing::debug!("replay did not take a transition yet: {e}");
                    }
                    Err(_) => return,
                }
            }
            summary.transitions += 1;
            summary
                .per_host
                .entry(host.to_string())
                .or_default()
                .transitions += 1;
            *summary.per_actor.entry(actor).or_default() += 1;
            metrics.items.with_label_values(&[host, "transition"]).inc();
        }
        ItemKind::ActionReport => {
            let report = match ActionReport::decode(bytes) {
                Ok(r) => r,
                Err(_) => return refused("bad_item"),
            };
            if host_of_actor(report.actor_id) != index {
                return refused("foreign_actor");
            }
            if let Err(e) = reporter.report(&report) {
                tracing::warn!("an action report did not reach the learner: {e}");
            }
            summary.action_reports += 1;
            summary
                .per_host
                .entry(host.to_string())
                .or_default()
                .action_reports += 1;
            metrics
                .items
                .with_label_values(&[host, "action_report"])
                .inc();
        }
    }
}
