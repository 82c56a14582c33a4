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

use opg_common::action::Primitive;
use opg_common::config::Config;
use opg_ipc::replay_protocol::{
    encode_batch, BatchStatus, PriorityUpdate, ReplayCounts, SampleRequest,
};
use opg_ipc::services::{
    self as ipc, max_participants, EventQos, IpcError, Listener, Notifier, Publisher, ServiceNames,
    StreamQos, Subscriber,
};
use opg_ipc::wire::{decode_meta, RejectReason};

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
        max_nodes: max_participants(config),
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
        max_nodes: max_participants(config),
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
        max_nodes: max_participants(config),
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

/// Sample requests replay holds at once, per sampler the configuration allows: a learner has
/// one outstanding (two around a timeout), so more are repeats or a misbehaving client, and
/// the newest beyond the cap is refused (counted) rather than queued.
const PENDING_PER_SAMPLER: usize = 4;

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
    /// Size of the final snapshot, bytes.
    pub snapshot_bytes: u64,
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
    let names = ServiceNames::new(config.ipc.namespace());
    let cleaned_nodes = ipc::cleanup_stale(&config.ipc)?;
    if cleaned_nodes > 0 {
        tracing::warn!(
            cleaned_nodes,
            "removed iceoryx2 resources of crashed processes"
        );
    }
    let ports = Ports::open(config, &names)?;

    let mut store = ReplayStore::new(r);
    let mut limiter = RateLimiter::for_replay(r);
    let snapshot_dir = run_dir.to_path_buf();
    let restored = restore(r, &snapshot_dir, &mut store, &mut limiter);
    let metrics = ReplayMetrics::new();
    let endpoint =
        opg_ipc::metrics::serve(&r.metrics_addr, metrics.registry.clone()).map_err(|source| {
            ServiceError::Metrics {
                addr: r.metrics_addr.clone(),
                source,
            }
        })?;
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
        waitset.attach_notification(&ports.transitions_listener),
        "waitset attach"
    );
    let learner_guard = ipc_try!(
        waitset.attach_notification(&ports.learner_listener),
        "waitset attach"
    );

    let mut replay = Replay {
        store,
        limiter,
        metrics,
        rng: ChaCha8Rng::seed_from_u64(config.run.seed ^ r.seed ^ 0x5265_706c_6179),
        pending: VecDeque::new(),
        max_pending: PENDING_PER_SAMPLER * config.replay.max_samplers,
        batch_buf: Vec::new(),
        insert_waiting: false,
        latencies: LatencyRecorder::default(),
    };
    let mut snapshotter = Snapshotter::new(snapshot_dir.clone(), r.snapshot_interval_s);
    let start_inserts = replay.store.counters().inserts;
    let mut last_connect = Instant::now();

    // An error of the loop (iceoryx2 failing to wait or receive) still ends with the final
    // snapshot below; only then is it returned.
    let mut serve = || -> Result<(), ServiceError> {
        while !shutdown.load(Ordering::Relaxed) {
            ipc_try!(
                waitset.wait_and_process_once_with_timeout(
                    |id| {
                        if id.has_event_from(&transitions_guard) {
                            let _ = ports.transitions_listener.try_wait(|_| {});
                        }
                        if id.has_event_from(&learner_guard) {
                            let _ = ports.learner_listener.try_wait(|_| {});
                        }
                        CallbackProgression::Continue
                    },
                    POLL,
                ),
                "waiting for events"
            );
            if last_connect.elapsed() > Duration::from_millis(200) {
                // New writers and samplers are picked up by receive(); this also covers quiet ones.
                let _ = ports.transitions_sub.update_connections();
                let _ = ports.requests_sub.update_connections();
                let _ = ports.priorities_sub.update_connections();
                let _ = ports.batch_pub.update_connections();
                last_connect = Instant::now();
            }
            replay.apply_priorities(&ports.priorities_sub)?;
            replay.queue_requests(&ports.requests_sub)?;
            replay.insert_transitions(&ports.transitions_sub, r)?;
            replay.answer_requests(&ports.batch_pub, &ports.batch_notifier);
            replay.update_gauges();
            snapshotter.poll(&replay.store, &replay.limiter, &replay.metrics);
        }
        Ok(())
    };
    let served = serve();
    if let Err(e) = &served {
        tracing::error!("replay stops on an error, after its final snapshot: {e}");
    }
    let Replay {
        store,
        limiter,
        metrics,
        latencies,
        ..
    } = replay;
    tracing::info!(
        items = store.len(),
        "shutting down: writing the final snapshot"
    );
    let (inserts, samples) = limiter.counts();
    snapshotter.finish();
    let snapshot = snapshot::write(&snapshot_dir, &snapshot::capture(&store), inserts, samples);
    served?;
    let snapshot_bytes = snapshot?;
    Ok(ServiceSummary {
        snapshot_bytes,
        restored,
        items: store.len() as u64,
        inserts: store.counters().inserts - start_inserts,
        batches: metrics.batches.get(),
        insert_latency_p50_ms: latencies.quantile(0.5),
        insert_latency_p99_ms: latencies.quantile(0.99),
    })
}

/// Every iceoryx2 port the service uses (each keeps its service open) and the node they belong
/// to (fields drop in order: ports first, the node last).
struct Ports {
    transitions_sub: Subscriber,
    transitions_listener: Listener,
    requests_sub: Subscriber,
    priorities_sub: Subscriber,
    learner_listener: Listener,
    batch_pub: Publisher,
    batch_notifier: Notifier,
    _node: Node<ipc::Ipc>,
}

impl Ports {
    /// Opens every service with its QoS and attaches to the writers and samplers that already
    /// exist, so their back-pressure holds from the first sample.
    fn open(config: &Config, names: &ServiceNames) -> Result<Self, ServiceError> {
        let node = ipc::node(&config.ipc, "opg-replay")?;
        let transitions_sub = ipc::subscriber(&node, &names.transitions, transitions_qos(config))?;
        let transitions_listener =
            ipc::listener(&node, &names.transitions_ready, EventQos::for_run(config))?;
        let requests_sub = ipc::subscriber(&node, &names.sample_requests, learner_qos(config))?;
        let priorities_sub = ipc::subscriber(&node, &names.priorities, learner_qos(config))?;
        let learner_listener =
            ipc::listener(&node, &names.learner_ready, EventQos::for_run(config))?;
        let batches = ipc::open_stream(&node, &names.batches, batches_qos(config))?;
        // A learner that stopped reading must not stall the actors' replay.
        let batch_pub =
            bounded_publisher(&batches, 1 << 20, BATCH_SEND_TIMEOUT, "batches publisher")?;
        let batch_notifier = ipc::notifier(&node, &names.batches_ready, EventQos::for_run(config))?;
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
        Ok(Ports {
            _node: node,
            transitions_sub,
            transitions_listener,
            requests_sub,
            priorities_sub,
            learner_listener,
            batch_pub,
            batch_notifier,
        })
    }
}

/// The largest snapshot a store of this configuration writes, bytes: the bound its restore
/// reads up to.
pub fn max_snapshot_bytes(r: &opg_common::config::ReplayConfig) -> u64 {
    r.capacity_bytes + r.capacity_items as u64 * 64 + (1 << 20)
}

/// Restores the snapshot in `dir`, if any, into the store and the limiter's counts; returns
/// the items restored. A snapshot that does not read is set aside, and the service starts empty.
fn restore(
    r: &opg_common::config::ReplayConfig,
    dir: &Path,
    store: &mut ReplayStore,
    limiter: &mut RateLimiter,
) -> u64 {
    match snapshot::restore(dir, store, max_snapshot_bytes(r)) {
        RestoreOutcome::Missing => 0,
        RestoreOutcome::Restored(c) => {
            // The limiter continues where it stopped, as Reverb restores it with a checkpoint.
            // Counts of actions, not items (counterfactual labels are items but no action).
            limiter.set_counts(c.inserts, c.samples);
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
    }
}

/// The service's state between rounds: the store, the rate limiter, the queued requests.
struct Replay {
    store: ReplayStore,
    limiter: RateLimiter,
    metrics: ReplayMetrics,
    rng: ChaCha8Rng,
    pending: VecDeque<Pending>,
    /// Most requests `pending` holds.
    max_pending: usize,
    batch_buf: Vec<u8>,
    /// The limiter is holding inserts (counted once per wait).
    insert_waiting: bool,
    latencies: LatencyRecorder,
}

impl Replay {
    /// Step 1 of a round: the learner's priority updates.
    fn apply_priorities(&mut self, sub: &Subscriber) -> Result<(), ServiceError> {
        while let Some(sample) = ipc_try!(sub.receive(), "receiving priorities") {
            match PriorityUpdate::decode(sample.payload()) {
                Ok(u) => {
                    let before = self.store.counters();
                    self.store.update_priorities(&u.updates);
                    let after = self.store.counters();
                    let counted = &self.metrics.priority_updates;
                    counted
                        .with_label_values(&["applied"])
                        .inc_by(after.priority_updates - before.priority_updates);
                    counted
                        .with_label_values(&["stale"])
                        .inc_by(after.stale_updates - before.stale_updates);
                }
                Err(e) => {
                    tracing::warn!("{e}");
                    self.metrics.rejects.with_label_values(&["protocol"]).inc();
                }
            }
        }
        Ok(())
    }

    /// Step 2: sample requests join the queue.
    fn queue_requests(&mut self, sub: &Subscriber) -> Result<(), ServiceError> {
        while let Some(sample) = ipc_try!(sub.receive(), "receiving requests") {
            match SampleRequest::decode(sample.payload()) {
                Ok(request) if self.pending.len() >= self.max_pending => {
                    tracing::warn!(
                        "sample request {} of sampler {} refused: {} requests already wait",
                        request.request_id,
                        request.sampler_id,
                        self.pending.len()
                    );
                    self.metrics
                        .rejects
                        .with_label_values(&["queue_full"])
                        .inc();
                }
                Ok(request) => {
                    let received = Instant::now();
                    let deadline = received + Duration::from_millis(request.timeout_ms as u64);
                    self.pending.push_back(Pending {
                        request,
                        received,
                        deadline,
                        waited: false,
                    });
                }
                Err(e) => {
                    tracing::warn!("{e}");
                    self.metrics.rejects.with_label_values(&["protocol"]).inc();
                }
            }
        }
        Ok(())
    }

    /// Step 3: transitions, while the rate limiter lets inserts through (when it may hold
    /// them: `replay.block_inserts`). Held transitions stay in iceoryx2's buffer and
    /// back-pressure the writers.
    fn insert_transitions(
        &mut self,
        sub: &Subscriber,
        r: &opg_common::config::ReplayConfig,
    ) -> Result<(), ServiceError> {
        for _ in 0..DRAIN_PER_ROUND {
            if r.block_inserts && self.limiter.can_insert() != Admission::Go {
                self.metrics.count_wait("insert", &mut self.insert_waiting);
                break;
            }
            self.insert_waiting = false;
            let Some(sample) = ipc_try!(sub.receive(), "receiving transitions") else {
                break;
            };
            let bytes = sample.payload();
            if bytes.len() > r.max_message_bytes {
                tracing::debug!(
                    "rejected a {}-byte message (limit {})",
                    bytes.len(),
                    r.max_message_bytes
                );
                self.metrics
                    .rejects
                    .with_label_values(&[RejectReason::Oversized.label()])
                    .inc();
                continue;
            }
            match decode_meta(bytes) {
                Ok((_, meta)) => {
                    self.store.insert(meta, Arc::from(bytes));
                    drop(sample);
                    // The ratio counts actions: a label (a grasp tried on a clone, a
                    // relabelled copy) is stored and sampled but was never taken, as the
                    // actors' pacing and `replay.samples_per_insert` count it.
                    if meta.is_action() {
                        self.limiter.inserted();
                    }
                    self.metrics.inserts.inc();
                    if meta.sent_at_ns > 0 {
                        let latency = now_ns().saturating_sub(meta.sent_at_ns) as f64 * 1e-9;
                        self.metrics.insert_latency.observe(latency);
                        self.latencies.record(latency * 1e3);
                    }
                }
                Err(e) => {
                    tracing::debug!("{e}");
                    let reason = e.reason.label();
                    self.metrics.rejects.with_label_values(&[reason]).inc();
                }
            }
        }
        Ok(())
    }

    /// Step 4: answer what can be answered, in order; the rest waits for the limiter or its
    /// deadline.
    fn answer_requests(&mut self, batch_pub: &Publisher, notifier: &Notifier) {
        let now = Instant::now();
        let mut still_pending = VecDeque::new();
        while let Some(mut p) = self.pending.pop_front() {
            let n = p.request.batch_size as u64;
            let pool = p
                .request
                .primitive
                .map_or(self.store.len(), |k| self.store.len_of(k));
            let status = match self.limiter.can_sample(n, self.store.len() as u64) {
                Admission::Go if pool == 0 => Some(BatchStatus::Empty),
                Admission::Go => None,
                Admission::WaitForMinSize if now >= p.deadline => Some(BatchStatus::NotEnoughData),
                Admission::WaitForRatio if now >= p.deadline => Some(BatchStatus::RateLimited),
                _ => {
                    self.metrics.count_wait("sample", &mut p.waited);
                    still_pending.push_back(p);
                    continue;
                }
            };
            self.encode_answer(&p.request, status);
            match publish(batch_pub, &self.batch_buf) {
                Ok(_) => {
                    let _ = notifier.notify();
                    self.metrics.batches.inc();
                    self.metrics
                        .sample_latency
                        .observe(p.received.elapsed().as_secs_f64());
                }
                Err(e) => tracing::warn!("batch for sampler {} dropped: {e}", p.request.sampler_id),
            }
        }
        self.pending = still_pending;
    }

    /// Encodes the answer to `request` into the batch buffer: `refusal`, or a sampled batch.
    fn encode_answer(&mut self, request: &SampleRequest, refusal: Option<BatchStatus>) {
        let (sampler, id) = (request.sampler_id, request.request_id);
        let counts = |limiter: &RateLimiter| {
            let (inserts, samples) = limiter.counts();
            ReplayCounts { inserts, samples }
        };
        match refusal {
            Some(refusal) => encode_batch(
                &mut self.batch_buf,
                sampler,
                id,
                refusal,
                counts(&self.limiter),
                std::iter::empty(),
            ),
            None => {
                let n = request.batch_size as usize;
                let items = self.store.sample(n, request.primitive, &mut self.rng);
                self.limiter.sampled(items.len() as u64);
                self.metrics.samples.inc_by(items.len() as u64);
                encode_batch(
                    &mut self.batch_buf,
                    sampler,
                    id,
                    BatchStatus::Ok,
                    counts(&self.limiter),
                    items
                        .iter()
                        .map(|it| (it.key, it.probability, it.weight, &it.message[..])),
                );
            }
        }
    }

    /// Step 5: the gauges.
    fn update_gauges(&self) {
        let (store, metrics) = (&self.store, &self.metrics);
        metrics.items.set(store.len() as i64);
        for (label, primitive) in [("push", Primitive::Push), ("grasp", Primitive::Grasp)] {
            metrics
                .items_by_primitive
                .with_label_values(&[label])
                .set(store.len_of(primitive) as i64);
        }
        metrics.stored_bytes.set(store.bytes() as i64);
        metrics.raw_bytes.set(store.raw_bytes() as i64);
        let evictions = store.counters().evictions;
        if evictions > metrics.evictions.get() {
            metrics
                .evictions
                .inc_by(evictions - metrics.evictions.get());
        }
    }
}

/// Retries of a send to a full subscriber before each further retry sleeps [`BLOCKED_PAUSE`].
/// iceoryx2 alone yields the core some 10,000 times before it sleeps; on a small machine
/// those yields take the CPU the reader needs to empty its buffer (a blocked writer kept
/// a third of a core busy in `opg-bridge bench`).
const BLOCKED_SPINS: u64 = 32;
/// How long a blocked send sleeps between its later retries.
const BLOCKED_PAUSE: Duration = Duration::from_micros(200);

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
                    if info.retries > BLOCKED_SPINS {
                        std::thread::sleep(BLOCKED_PAUSE);
                    }
                    BackpressureAction::Retry
                }
            })
            .create(),
        what
    ))
}

pub use opg_ipc::services::publish;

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
                Ok(Err(e)) => {
                    metrics.snapshot_failures.inc();
                    tracing::error!("replay snapshot failed: {e}");
                }
                Err(_) => {
                    metrics.snapshot_failures.inc();
                    tracing::error!("replay snapshot writer panicked");
                }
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
