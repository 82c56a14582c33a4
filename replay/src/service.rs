//! The `opg-replay` service loop: one thread owns the store and every iceoryx2 port, wakes on
//! iceoryx2 events (transitions published, requests or priorities published) or a short
//! timeout, and in each round applies priority updates, queues sample requests, drains
//! transitions as far as the rate limiter allows, answers the requests it can, and hands due
//! snapshots to a writer thread. One owner means no locks on the hot path; the work per item
//! (a CRC, a copy into shared storage) is far below what the two cores can do.

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::port::{BackpressureAction, BackpressureInfo};
use iceoryx2::prelude::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use opg_common::config::Config;
use opg_common::ipc::{self, IpcError, ServiceNames, StreamQos};
use opg_common::replay_protocol::{encode_batch, BatchStatus, PriorityUpdate, SampleRequest};
use opg_common::wire::{decode_meta, PrimitiveKind, RejectReason};

use crate::metrics::ReplayMetrics;
use crate::rate_limiter::{Admission, RateLimiter};
use crate::snapshot::{self, RestoreOutcome};
use crate::store::ReplayStore;

/// How long one wait for events lasts before the loop looks around anyway.
const POLL: Duration = Duration::from_millis(20);
/// Transitions taken per round before requests get their turn.
const DRAIN_PER_ROUND: usize = 256;
/// How long a batch publish may wait on a slow learner before the batch is dropped.
const BATCH_SEND_TIMEOUT: Duration = Duration::from_millis(500);

/// QoS of the transitions stream: back-pressure (no transition is dropped), buffer per replay.
pub fn transitions_qos(config: &Config) -> StreamQos {
    StreamQos {
        max_publishers: config.replay.max_publishers,
        max_subscribers: 2,
        buffer: 64,
        safe_overflow: false,
        history: 0,
    }
}

/// QoS of the learner → replay streams (requests, priorities).
pub fn learner_qos(config: &Config) -> StreamQos {
    StreamQos {
        max_publishers: config.replay.max_samplers,
        max_subscribers: 2,
        buffer: 64,
        safe_overflow: false,
        history: 0,
    }
}

/// QoS of the batches stream.
pub fn batches_qos(config: &Config) -> StreamQos {
    StreamQos {
        max_publishers: 1,
        max_subscribers: config.replay.max_samplers,
        buffer: 4,
        safe_overflow: false,
        history: 0,
    }
}

/// Errors that stop the service.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ServiceError {
    /// iceoryx2 set-up or transport failure.
    #[error(transparent)]
    Ipc(#[from] IpcError),
    /// The metrics endpoint could not be bound.
    #[error("metrics endpoint {addr}: {source}")]
    Metrics {
        /// The address.
        addr: String,
        /// Why.
        source: std::io::Error,
    },
    /// The final snapshot could not be written.
    #[error(transparent)]
    Snapshot(#[from] snapshot::SnapshotError),
}

fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

/// A request waiting for the rate limiter.
struct Pending {
    request: SampleRequest,
    received: Instant,
    deadline: Instant,
    waited: bool,
}

/// What a finished run did.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct ServiceSummary {
    /// Items restored from a snapshot at start.
    pub restored: u64,
    /// Items stored at exit.
    pub items: u64,
    /// Transitions inserted during the run.
    pub inserts: u64,
    /// Batches served.
    pub batches: u64,
    /// Median publish → sampleable latency, ms (exact, over every insert of the run).
    pub insert_latency_p50_ms: f64,
    /// 99th percentile of the same, ms.
    pub insert_latency_p99_ms: f64,
}

/// Exact latency quantiles over a run (bounded: beyond a million samples, the oldest are kept).
#[derive(Debug, Default)]
struct LatencyRecorder {
    samples_ms: Vec<f64>,
}

impl LatencyRecorder {
    const LIMIT: usize = 1 << 20;
    fn record(&mut self, ms: f64) {
        if self.samples_ms.len() < Self::LIMIT {
            self.samples_ms.push(ms);
        }
    }
    fn quantile(&self, q: f64) -> f64 {
        if self.samples_ms.is_empty() {
            return 0.0;
        }
        let mut s = self.samples_ms.clone();
        s.sort_by(f64::total_cmp);
        s[((s.len() - 1) as f64 * q).round() as usize]
    }
}

/// Where the service reports its state once it is up (for tests and the launcher).
#[derive(Debug, Clone)]
pub struct ServiceInfo {
    /// The metrics endpoint.
    pub metrics_addr: std::net::SocketAddr,
    /// Items restored from a snapshot.
    pub restored: u64,
    /// Dead iceoryx2 nodes cleaned at start.
    pub cleaned_nodes: usize,
}

/// Runs the replay service until `shutdown` is set; then writes a final snapshot.
/// `on_ready` is called once every port is open and the snapshot restored.
pub fn run(
    config: &Config,
    run_dir: &Path,
    shutdown: Arc<AtomicBool>,
    on_ready: impl FnOnce(&ServiceInfo),
) -> Result<ServiceSummary, ServiceError> {
    let r = &config.replay;
    let names = ServiceNames::new(&config.ipc.namespace);
    let cleaned_nodes = ipc::cleanup_stale(&config.ipc)?;
    if cleaned_nodes > 0 {
        tracing::warn!(
            cleaned_nodes,
            "removed iceoryx2 resources of crashed processes"
        );
    }
    let node = ipc::node(&config.ipc, "opg-replay")?;
    let transitions = ipc::open_stream(&node, &names.transitions, transitions_qos(config))?;
    let transitions_sub = ipc_try!(
        transitions.subscriber_builder().create(),
        "transitions subscriber"
    );
    let transitions_ready = ipc::open_event(&node, &names.transitions_ready)?;
    let transitions_listener = ipc_try!(
        transitions_ready.listener_builder().create(),
        "transitions listener"
    );
    let requests = ipc::open_stream(&node, &names.sample_requests, learner_qos(config))?;
    let requests_sub = ipc_try!(
        requests.subscriber_builder().create(),
        "requests subscriber"
    );
    let priorities = ipc::open_stream(&node, &names.priorities, learner_qos(config))?;
    let priorities_sub = ipc_try!(
        priorities.subscriber_builder().create(),
        "priorities subscriber"
    );
    let learner_ready = ipc::open_event(&node, &names.learner_ready)?;
    let learner_listener = ipc_try!(
        learner_ready.listener_builder().create(),
        "learner listener"
    );
    let batches = ipc::open_stream(&node, &names.batches, batches_qos(config))?;
    // A learner that stopped reading must not stall the actors' replay.
    let batch_pub = bounded_publisher(&batches, 1 << 20, BATCH_SEND_TIMEOUT, "batches publisher")?;
    let batches_ready = ipc::open_event(&node, &names.batches_ready)?;
    let batch_notifier = ipc_try!(
        batches_ready.notifier_builder().create(),
        "batches notifier"
    );
    // Attach to writers that already exist, so their back-pressure holds from the first sample.
    ipc_try!(
        transitions_sub.update_connections(),
        "connecting to writers"
    );
    ipc_try!(requests_sub.update_connections(), "connecting to samplers");
    ipc_try!(
        priorities_sub.update_connections(),
        "connecting to samplers"
    );

    let mut store = ReplayStore::new(r);
    let mut limiter = RateLimiter::new(r.min_size_to_sample, r.samples_per_insert, r.error_buffer);
    let snapshot_dir = run_dir.to_path_buf();
    let max_snapshot = r.capacity_bytes + r.capacity_items as u64 * 64 + (1 << 20);
    let restored = match snapshot::restore(&snapshot_dir, &mut store, max_snapshot) {
        RestoreOutcome::Missing => 0,
        RestoreOutcome::Restored(c) => {
            // The limiter continues where it stopped, as Reverb restores it with a checkpoint.
            limiter.set_counts(c.inserts.max(store.len() as u64), c.samples);
            tracing::info!(items = store.len(), "restored replay snapshot");
            store.len() as u64
        }
        RestoreOutcome::SetAside { error, set_aside } => {
            tracing::error!(
                "{error}; moved to {} and starting empty",
                set_aside.display()
            );
            0
        }
    };
    let metrics = ReplayMetrics::new();
    let endpoint = opg_common::metrics::serve(&r.metrics_addr, metrics.registry.clone()).map_err(
        |source| ServiceError::Metrics {
            addr: r.metrics_addr.clone(),
            source,
        },
    )?;
    tracing::info!("replay metrics at http://{}/metrics", endpoint.addr);
    on_ready(&ServiceInfo {
        metrics_addr: endpoint.addr,
        restored,
        cleaned_nodes,
    });

    let waitset = ipc_try!(
        WaitSetBuilder::new()
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Ipc>(),
        "waitset"
    );
    let transitions_guard = ipc_try!(
        waitset.attach_notification(&transitions_listener),
        "waitset attach"
    );
    let learner_guard = ipc_try!(
        waitset.attach_notification(&learner_listener),
        "waitset attach"
    );

    let mut rng = ChaCha8Rng::seed_from_u64(config.run.seed ^ r.seed ^ 0x5265_706c_6179);
    let mut pending: VecDeque<Pending> = VecDeque::new();
    let mut batch_buf = Vec::new();
    let mut snapshotter = Snapshotter::new(snapshot_dir.clone(), r.snapshot_interval_s);
    let start_inserts = store.counters().inserts;
    let mut insert_waiting = false;
    let mut latencies = LatencyRecorder::default();
    let mut last_connect = Instant::now();

    while !shutdown.load(Ordering::Relaxed) {
        ipc_try!(
            waitset.wait_and_process_once_with_timeout(
                |id| {
                    if id.has_event_from(&transitions_guard) {
                        let _ = transitions_listener.try_wait(|_| {});
                    }
                    if id.has_event_from(&learner_guard) {
                        let _ = learner_listener.try_wait(|_| {});
                    }
                    CallbackProgression::Continue
                },
                POLL,
            ),
            "waiting for events"
        );
        if last_connect.elapsed() > Duration::from_millis(200) {
            // New writers and samplers are picked up by receive(); this also covers quiet ones.
            let _ = transitions_sub.update_connections();
            let _ = requests_sub.update_connections();
            let _ = priorities_sub.update_connections();
            let _ = batch_pub.update_connections();
            last_connect = Instant::now();
        }
        // 1. Priority updates.
        while let Some(sample) = ipc_try!(priorities_sub.receive(), "receiving priorities") {
            match PriorityUpdate::decode(sample.payload()) {
                Ok(u) => {
                    let before = store.counters();
                    store.update_priorities(&u.updates);
                    let after = store.counters();
                    metrics
                        .priority_updates
                        .with_label_values(&["applied"])
                        .inc_by(after.priority_updates - before.priority_updates);
                    metrics
                        .priority_updates
                        .with_label_values(&["stale"])
                        .inc_by(after.stale_updates - before.stale_updates);
                }
                Err(e) => {
                    tracing::warn!("{e}");
                    metrics.rejects.with_label_values(&["protocol"]).inc();
                }
            }
        }
        // 2. Sample requests join the queue.
        while let Some(sample) = ipc_try!(requests_sub.receive(), "receiving requests") {
            match SampleRequest::decode(sample.payload()) {
                Ok(request) => {
                    let received = Instant::now();
                    let deadline = received + Duration::from_millis(request.timeout_ms as u64);
                    pending.push_back(Pending {
                        request,
                        received,
                        deadline,
                        waited: false,
                    });
                }
                Err(e) => {
                    tracing::warn!("{e}");
                    metrics.rejects.with_label_values(&["protocol"]).inc();
                }
            }
        }
        // 3. Transitions, while the rate limiter lets inserts through (when it may hold them:
        //    `replay.block_inserts`). Held transitions stay in iceoryx2's buffer and
        //    back-pressure the writers.
        for _ in 0..DRAIN_PER_ROUND {
            if r.block_inserts && limiter.can_insert() != Admission::Go {
                if !insert_waiting {
                    metrics
                        .rate_limiter_waits
                        .with_label_values(&["insert"])
                        .inc();
                    insert_waiting = true;
                }
                break;
            }
            insert_waiting = false;
            let Some(sample) = ipc_try!(transitions_sub.receive(), "receiving transitions") else {
                break;
            };
            let bytes = sample.payload();
            if bytes.len() > r.max_message_bytes {
                tracing::debug!(
                    "rejected a {}-byte message (limit {})",
                    bytes.len(),
                    r.max_message_bytes
                );
                metrics
                    .rejects
                    .with_label_values(&[RejectReason::Oversized.label()])
                    .inc();
                continue;
            }
            match decode_meta(bytes) {
                Ok((_, meta)) => {
                    store.insert(meta, Arc::from(bytes));
                    drop(sample);
                    limiter.inserted();
                    metrics.inserts.inc();
                    if meta.sent_at_ns > 0 {
                        let latency = now_ns().saturating_sub(meta.sent_at_ns) as f64 * 1e-9;
                        metrics.insert_latency.observe(latency);
                        latencies.record(latency * 1e3);
                    }
                }
                Err(e) => {
                    tracing::debug!("{e}");
                    metrics.rejects.with_label_values(&[e.reason.label()]).inc();
                }
            }
        }
        // 4. Answer what can be answered, in order.
        let now = Instant::now();
        let mut still_pending = VecDeque::new();
        while let Some(mut p) = pending.pop_front() {
            let n = p.request.batch_size as u64;
            let pool = p.request.primitive.map_or(store.len(), |k| store.len_of(k));
            let admission = limiter.can_sample(n);
            let status = match admission {
                Admission::Go if pool == 0 => Some(BatchStatus::Empty),
                Admission::Go => None,
                Admission::WaitForMinSize if now >= p.deadline => Some(BatchStatus::NotEnoughData),
                Admission::WaitForRatio if now >= p.deadline => Some(BatchStatus::RateLimited),
                _ => {
                    if !p.waited {
                        metrics
                            .rate_limiter_waits
                            .with_label_values(&["sample"])
                            .inc();
                        p.waited = true;
                    }
                    still_pending.push_back(p);
                    continue;
                }
            };
            match status {
                Some(refusal) => encode_batch(
                    &mut batch_buf,
                    p.request.sampler_id,
                    p.request.request_id,
                    refusal,
                    std::iter::empty(),
                ),
                None => {
                    let items = store.sample(n as usize, p.request.primitive, &mut rng);
                    limiter.sampled(items.len() as u64);
                    metrics.samples.inc_by(items.len() as u64);
                    encode_batch(
                        &mut batch_buf,
                        p.request.sampler_id,
                        p.request.request_id,
                        BatchStatus::Ok,
                        items
                            .iter()
                            .map(|it| (it.key, it.probability, it.weight, &it.message[..])),
                    );
                }
            }
            match publish(&batch_pub, &batch_buf) {
                Ok(_) => {
                    let _ = batch_notifier.notify();
                    metrics.batches.inc();
                    metrics
                        .sample_latency
                        .observe(p.received.elapsed().as_secs_f64());
                }
                Err(e) => tracing::warn!("batch for sampler {} dropped: {e}", p.request.sampler_id),
            }
        }
        pending = still_pending;
        // 5. Gauges and snapshots.
        metrics.items.set(store.len() as i64);
        metrics
            .items_by_primitive
            .with_label_values(&["push"])
            .set(store.len_of(PrimitiveKind::Push) as i64);
        metrics
            .items_by_primitive
            .with_label_values(&["grasp"])
            .set(store.len_of(PrimitiveKind::Grasp) as i64);
        metrics.stored_bytes.set(store.bytes() as i64);
        metrics.raw_bytes.set(store.raw_bytes() as i64);
        let evictions = store.counters().evictions;
        if evictions > metrics.evictions.get() {
            metrics
                .evictions
                .inc_by(evictions - metrics.evictions.get());
        }
        snapshotter.poll(&store, &limiter, &metrics);
    }
    tracing::info!(
        items = store.len(),
        "shutting down: writing the final snapshot"
    );
    let (inserts, samples) = limiter.counts();
    snapshotter.finish();
    snapshot::write(&snapshot_dir, &snapshot::capture(&store), inserts, samples)?;
    Ok(ServiceSummary {
        restored,
        items: store.len() as u64,
        inserts: store.counters().inserts - start_inserts,
        batches: metrics.batches.get(),
        insert_latency_p50_ms: latencies.quantile(0.5),
        insert_latency_p99_ms: latencies.quantile(0.99),
    })
}

/// A byte-stream publisher whose slices grow as needed (from `initial_len` bytes) and whose
/// sends wait at most `block` on a full subscriber before failing, so a stalled or dead reader
/// cannot stall the writer.
pub fn bounded_publisher(
    stream: &ipc::Stream,
    initial_len: usize,
    block: Duration,
    what: &str,
) -> Result<iceoryx2::port::publisher::Publisher<ipc::Ipc, ipc::Bytes, ()>, IpcError> {
    Ok(ipc_try!(
        stream
            .publisher_builder()
            .initial_max_slice_len(initial_len)
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
            .set_backpressure_handler(move |info: &BackpressureInfo| {
                if info.elapsed_time > block {
                    BackpressureAction::DiscardDataAndFail
                } else {
                    BackpressureAction::Retry
                }
            })
            .create(),
        what
    ))
}

pub use opg_common::ipc::publish;

/// Periodic snapshots: the loop captures (cheap, shared buffers), a thread writes.
struct Snapshotter {
    dir: PathBuf,
    interval: Option<Duration>,
    last: Instant,
    writer: Option<std::thread::JoinHandle<Result<(u64, f64), snapshot::SnapshotError>>>,
}

impl Snapshotter {
    fn new(dir: PathBuf, interval_s: u64) -> Self {
        Snapshotter {
            dir,
            interval: (interval_s > 0).then(|| Duration::from_secs(interval_s)),
            last: Instant::now(),
            writer: None,
        }
    }

    fn poll(&mut self, store: &ReplayStore, limiter: &RateLimiter, metrics: &ReplayMetrics) {
        if self.writer.as_ref().is_some_and(|w| w.is_finished()) {
            match self.writer.take().expect("checked").join() {
                Ok(Ok((bytes, secs))) => {
                    metrics.snapshots.inc();
                    metrics.snapshot_seconds.set(secs);
                    tracing::info!(bytes, secs, "replay snapshot written");
                }
                Ok(Err(e)) => tracing::error!("replay snapshot failed: {e}"),
                Err(_) => tracing::error!("replay snapshot writer panicked"),
            }
        }
        let Some(interval) = self.interval else {
            return;
        };
        if self.writer.is_some() || self.last.elapsed() < interval {
            return;
        }
        self.last = Instant::now();
        let items = snapshot::capture(store);
        let (inserts, samples) = limiter.counts();
        let dir = self.dir.clone();
        self.writer = Some(std::thread::spawn(move || {
            let t = Instant::now();
            snapshot::write(&dir, &items, inserts, samples).map(|b| (b, t.elapsed().as_secs_f64()))
        }));
    }

    /// Waits for a snapshot in flight (the final one must not race it for the rename).
    fn finish(&mut self) {
        if let Some(w) = self.writer.take() {
            let _ = w.join();
        }
    }
}
