//! The client side of replay: [`ReplayAdder`] for actors (the only path from an actor to
//! replay) and [`ReplaySampler`] for the learner. Both own their iceoryx2 ports, so each lives
//! in the thread that created it.
//!
//! Delivery: an adder keeps a transition until replay has taken it. While replay is down or
//! restarting (its subscriber is gone), a send reaches nobody; the adder retries until
//! `delivery_timeout` and only then reports [`ClientError::ReplayUnavailable`], so a replay
//! restart loses nothing an actor was sending.

use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;

use opg_common::action::Primitive;
use opg_common::config::Config;
use opg_common::transition::Transition;
use opg_ipc::replay_protocol::{
    Batch, BatchStatus, PriorityUpdate, ProtocolError, ReplayCounts, SampleRequest,
};
use opg_ipc::services::{
    self as ipc, EventQos, IpcError, Listener, Notifier, Publisher, ServiceNames, Subscriber,
};
use opg_ipc::wire::encode_transition_sent_at;

use crate::service::{batches_qos, bounded_publisher, learner_qos, publish, transitions_qos};

/// How long one blocked send waits on a full replay buffer before the adder re-checks.
const SEND_BLOCK: Duration = Duration::from_millis(500);
/// Pause between attempts while replay is not there.
const RETRY_PAUSE: Duration = Duration::from_millis(10);

/// Errors of the replay clients.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ClientError {
    /// iceoryx2 failure.
    #[error(transparent)]
    Ipc(#[from] IpcError),
    /// The transition could not be encoded.
    #[error("cannot encode transition: {0}")]
    Encode(String),
    /// Replay did not take the message within the timeout.
    #[error("replay did not take the message within {0:?} (is opg-replay running?)")]
    ReplayUnavailable(Duration),
    /// Replay answered with a malformed batch.
    #[error(transparent)]
    Protocol(#[from] ProtocolError),
    /// The caller's stop flag was raised while the message waited for replay.
    #[error("stopped while waiting for replay")]
    Stopped,
}

fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

opg_ipc::debug_by_name!(ReplayAdder, ReplaySampler);

/// The actor's handle on replay.
pub struct ReplayAdder {
    _node: Node<ipc::Ipc>,
    publisher: Publisher,
    notifier: Notifier,
    delivery_timeout: Duration,
    sent: u64,
    stop: Option<std::sync::Arc<std::sync::atomic::AtomicBool>>,
}

impl ReplayAdder {
    /// Opens the transitions service of the configured namespace.
    pub fn connect(
        config: &Config,
        name: &str,
        delivery_timeout: Duration,
    ) -> Result<Self, ClientError> {
        let names = ServiceNames::new(config.ipc.namespace());
        let node = ipc::node(&config.ipc, name)?;
        let stream = ipc::open_stream(&node, &names.transitions, transitions_qos(config))?;
        let publisher = bounded_publisher(&stream, 64 << 10, SEND_BLOCK, "transitions publisher")?;
        let notifier = ipc::notifier(&node, &names.transitions_ready, EventQos::for_run(config))?;
        Ok(ReplayAdder {
            _node: node,
            publisher,
            notifier,
            delivery_timeout,
            sent: 0,
            stop: None,
        })
    }

    /// Gives up waiting for replay (with [`ClientError::Stopped`]) once `stop` is raised, so a
    /// process told to stop is not held by a replay that is already gone.
    pub fn with_stop_flag(mut self, stop: std::sync::Arc<std::sync::atomic::AtomicBool>) -> Self {
        self.stop = Some(stop);
        self
    }

    /// Encodes, stamps and delivers a transition.
    pub fn add(&mut self, transition: &Transition) -> Result<(), ClientError> {
        let bytes = encode_transition_sent_at(transition, now_ns()).map_err(ClientError::Encode)?;
        self.add_encoded(&bytes)
    }

    /// Delivers an already encoded message (retrying while replay is away).
    pub fn add_encoded(&mut self, bytes: &[u8]) -> Result<(), ClientError> {
        let start = Instant::now();
        loop {
            match publish(&self.publisher, bytes) {
                Ok(n) if n > 0 => {
                    let _ = self.notifier.notify();
                    self.sent += 1;
                    return Ok(());
                }
                // Nobody took it (replay down or not yet connected), or replay's buffer stayed full.
                Ok(_) | Err(_) => {}
            }
            if start.elapsed() > self.delivery_timeout {
                return Err(ClientError::ReplayUnavailable(self.delivery_timeout));
            }
            if self
                .stop
                .as_ref()
                .is_some_and(|s| s.load(std::sync::atomic::Ordering::Relaxed))
            {
                return Err(ClientError::Stopped);
            }
            let _ = self.notifier.notify();
            std::thread::sleep(RETRY_PAUSE);
            let _ = self.publisher.update_connections();
        }
    }

    /// Transitions delivered so far.
    pub fn sent(&self) -> u64 {
        self.sent
    }
}

/// What a sample call got.
#[derive(Debug)]
pub enum SampleResult {
    /// A batch of items.
    Batch(Batch),
    /// Replay refused for now (not enough data, rate limited, nothing of that primitive).
    NotReady(BatchStatus),
}

/// The learner's handle on replay.
pub struct ReplaySampler {
    _node: Node<ipc::Ipc>,
    requests: Publisher,
    priorities: Publisher,
    learner_notifier: Notifier,
    batches: Subscriber,
    batch_listener: Listener,
    sampler_id: u32,
    next_request: u64,
    bad_batches: u64,
    replay_counts: ReplayCounts,
}

impl ReplaySampler {
    /// Opens the learner-side services of the configured namespace.
    pub fn connect(config: &Config, sampler_id: u32) -> Result<Self, ClientError> {
        let names = ServiceNames::new(config.ipc.namespace());
        let node = ipc::node(&config.ipc, &format!("opg-sampler-{sampler_id}"))?;
        // A replay that stops reading (hung, or stopped with SIGSTOP) fills these streams'
        // buffers; a send then fails after SEND_BLOCK instead of holding the learner forever.
        let req_stream = ipc::open_stream(&node, &names.sample_requests, learner_qos(config))?;
        let requests = bounded_publisher(&req_stream, 256, SEND_BLOCK, "requests publisher")?;
        let pri_stream = ipc::open_stream(&node, &names.priorities, learner_qos(config))?;
        let priorities =
            bounded_publisher(&pri_stream, 16 << 10, SEND_BLOCK, "priorities publisher")?;
        // Connected now, so that the first sends reach a replay that is already there.
        let _ = requests.update_connections();
        let _ = priorities.update_connections();
        let learner_notifier =
            ipc::notifier(&node, &names.learner_ready, EventQos::for_run(config))?;
        let batches = ipc::subscriber(&node, &names.batches, batches_qos(config))?;
        ipc_try!(batches.update_connections(), "connecting to replay");
        let batch_listener = ipc::listener(&node, &names.batches_ready, EventQos::for_run(config))?;
        Ok(ReplaySampler {
            _node: node,
            requests,
            priorities,
            learner_notifier,
            batches,
            batch_listener,
            sampler_id,
            next_request: 0,
            bad_batches: 0,
            replay_counts: ReplayCounts::default(),
        })
    }

    /// Asks for a batch and waits for the answer. `hold` is how long replay may hold the
    /// request for the rate limiter; the call gives up `hold + 2 s` after sending.
    pub fn sample(
        &mut self,
        batch_size: u32,
        primitive: Option<Primitive>,
        hold: Duration,
    ) -> Result<SampleResult, ClientError> {
        self.next_request += 1;
        let request = SampleRequest {
            sampler_id: self.sampler_id,
            request_id: self.next_request,
            batch_size,
            primitive,
            timeout_ms: hold.as_millis().min(u32::MAX as u128) as u32,
        }
        .encode();
        let give_up = hold + Duration::from_secs(2);
        let start = Instant::now();
        let _ = self.batches.update_connections();
        // Until replay's subscriber is attached a request reaches nobody: resend until it lands.
        loop {
            // An error is a send that replay's full buffer refused for SEND_BLOCK.
            if publish(&self.requests, &request).is_ok_and(|n| n > 0) {
                let _ = self.learner_notifier.notify();
                break;
            }
            if start.elapsed() > give_up {
                return Err(ClientError::ReplayUnavailable(give_up));
            }
            std::thread::sleep(RETRY_PAUSE);
            let _ = self.requests.update_connections();
        }
        loop {
            while let Some(sample) = ipc_try!(self.batches.receive(), "receiving batches") {
                // A batch that does not decode is skipped and counted, never fatal: it may
                // be another sampler's, and the next request brings a good one.
                let batch = match Batch::decode(sample.payload()) {
                    Ok(b) => b,
                    Err(e) => {
                        self.bad_batches += 1;
                        tracing::warn!("skipped a batch that does not decode: {e}");
                        continue;
                    }
                };
                if batch.sampler_id != self.sampler_id || batch.request_id != self.next_request {
                    continue; // another learner's, or an answer to a request we gave up on
                }
                self.replay_counts = batch.counts;
                return Ok(match batch.status {
                    BatchStatus::Ok => SampleResult::Batch(batch),
                    other => SampleResult::NotReady(other),
                });
            }
            let left = give_up.saturating_sub(start.elapsed());
            if left.is_zero() {
                return Err(ClientError::ReplayUnavailable(give_up));
            }
            let _ = self
                .batch_listener
                .timed_wait(|_| {}, left.min(Duration::from_millis(50)));
        }
    }

    /// Replay's limiter counts in its latest answer (zero before the first).
    pub fn replay_counts(&self) -> ReplayCounts {
        self.replay_counts
    }

    /// Batches received that did not decode, since connecting.
    pub fn bad_batches(&self) -> u64 {
        self.bad_batches
    }

    /// Sends new priorities (|δ| per key). A replay that does not take them within
    /// [`SEND_BLOCK`] (hung; its buffer full) gives [`ClientError::ReplayUnavailable`], and
    /// the rest of `updates` is not sent: priorities are refreshed by later updates anyway.
    pub fn update_priorities(&mut self, updates: &[(u64, f64)]) -> Result<(), ClientError> {
        for chunk in updates.chunks(opg_ipc::replay_protocol::MAX_ITEMS) {
            let bytes = PriorityUpdate {
                updates: chunk.to_vec(),
            }
            .encode();
            publish(&self.priorities, &bytes)
                .map_err(|_| ClientError::ReplayUnavailable(SEND_BLOCK))?;
        }
        let _ = self.learner_notifier.notify();
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use opg_ipc::replay_protocol::encode_batch;

    /// A stand-in replay that answers one request with garbage, then with the real answer.
    fn garbage_then_answer(config: &Config) -> std::thread::JoinHandle<()> {
        let config = config.clone();
        std::thread::spawn(move || {
            let names = ServiceNames::new(config.ipc.namespace());
            let node = ipc::node(&config.ipc, "fake-replay").unwrap();
            let requests =
                ipc::subscriber(&node, &names.sample_requests, learner_qos(&config)).unwrap();
            let batches = ipc::open_stream(&node, &names.batches, batches_qos(&config))
                .unwrap()
                .publisher_builder()
                .initial_max_slice_len(256)
                .create()
                .unwrap();
            let ready =
                ipc::notifier(&node, &names.batches_ready, EventQos::for_run(&config)).unwrap();
            let start = Instant::now();
            let request = loop {
                assert!(start.elapsed() < Duration::from_secs(10), "no request");
                if let Some(s) = requests.receive().unwrap() {
                    break SampleRequest::decode(s.payload()).unwrap();
                }
                let _ = batches.update_connections();
                std::thread::sleep(Duration::from_millis(5));
            };
            // Sent once the sampler's subscriber is connected, so it cannot be lost.
            while publish(&batches, b"garbage on the batches stream").unwrap() == 0 {
                assert!(start.elapsed() < Duration::from_secs(10), "no sampler");
                let _ = batches.update_connections();
                std::thread::sleep(Duration::from_millis(5));
            }
            let mut answer = Vec::new();
            encode_batch(
                &mut answer,
                request.sampler_id,
                request.request_id,
                BatchStatus::NotEnoughData,
                Default::default(),
                std::iter::empty(),
            );
            publish(&batches, &answer).unwrap();
            let _ = ready.notify();
        })
    }

    #[test]
    fn a_batch_that_does_not_decode_is_skipped_and_counted() {
        let mut config = Config::default();
        config.ipc.namespace = Some(format!("sb{}", std::process::id()));
        let mut sampler = ReplaySampler::connect(&config, 3).unwrap();
        let fake = garbage_then_answer(&config);
        let got = sampler.sample(8, None, Duration::from_secs(3)).unwrap();
        assert!(
            matches!(got, SampleResult::NotReady(BatchStatus::NotEnoughData)),
            "{got:?}"
        );
        assert_eq!(sampler.bad_batches(), 1);
        fake.join().unwrap();
        drop(sampler);
        opg_ipc::services::remove_namespace_files(&config.ipc);
    }
}
