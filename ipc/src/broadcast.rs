//! The learner's broadcasts over iceoryx2 and the actors' action reports (ARCHITECTURE §2):
//! - [`Broadcaster`] (learner): weights and control out; the services keep the latest sample
//!   as history, so an actor that starts late has both as soon as it connects;
//! - [`PolicyListener`] (actor): the newest weights and control, between actions;
//! - [`ActionReporter`] (actor) and [`ActionReportReceiver`] (learner): one report per action.
//!
//! Weights and control are "latest value" streams: a slow subscriber loses old versions
//! (safe overflow), never the newest. Action reports also overflow safely: a learner that is
//! down must not stall the actors, and counts survive a lost report because each carries the
//! actor's running sequence number.

use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;

use crate::learner_protocol::{ActionReport, ControlRecord, WeightsMessage};
use crate::replay_protocol::ProtocolError;
use crate::services::{
    self as ipc, max_participants, publish, EventQos, Ipc, IpcError, Notifier, Publisher,
    ServiceNames, StreamQos, Subscriber,
};
use opg_common::config::Config;
use prometheus::IntCounterVec;

/// Why a broadcast or a report could not be sent or read.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum BroadcastError {
    /// The iceoryx2 transport failed.
    #[error(transparent)]
    Ipc(#[from] IpcError),
    /// A message is malformed.
    #[error(transparent)]
    Protocol(#[from] ProtocolError),
}

fn ipc_err(what: &str) -> impl Fn(&dyn std::fmt::Debug) -> IpcError + '_ {
    move |e| IpcError {
        what: what.to_string(),
        detail: format!("{e:?}"),
    }
}

macro_rules! ipc_try {
    ($e:expr, $what:expr) => {
        $e.map_err(|e| ipc_err($what)(&e))?
    };
}

crate::debug_by_name!(
    Broadcaster,
    PolicyListener,
    ActionReporter,
    ActionReportReceiver
);

/// Subscribers the weights and control streams allow: every actor plus evaluators and tools.
fn subscribers(config: &Config) -> usize {
    config.replay.max_publishers + 4
}

/// QoS of the weights and control streams: latest value kept for late subscribers.
pub fn latest_value_qos(config: &Config) -> StreamQos {
    StreamQos {
        max_nodes: max_participants(config),
        // A restarted learner may overlap its predecessor for a moment.
        max_publishers: 2,
        max_subscribers: subscribers(config),
        buffer: 1,
        safe_overflow: true,
        history: 1,
    }
}

/// QoS of the action-report stream.
pub fn action_qos(config: &Config) -> StreamQos {
    StreamQos {
        max_nodes: max_participants(config),
        max_publishers: config.replay.max_publishers + 2,
        max_subscribers: 2,
        buffer: 4096,
        safe_overflow: true,
        history: 0,
    }
}

/// The learner's side: publishes weights and control.
pub struct Broadcaster {
    _node: Node<Ipc>,
    weights: Publisher,
    control: Publisher,
}

impl Broadcaster {
    /// Opens the weights and control services; `weights_bytes` sizes the first allocation
    /// (larger messages later still go out: the allocation grows).
    pub fn connect(config: &Config, weights_bytes: usize) -> Result<Self, BroadcastError> {
        let names = ServiceNames::new(config.ipc.namespace());
        let node = ipc::node(&config.ipc, "opg-learner-broadcast")?;
        let qos = latest_value_qos(config);
        let weights_stream = ipc::open_stream(&node, &names.weights, qos)?;
        let weights = ipc_try!(
            weights_stream
                .publisher_builder()
                .initial_max_slice_len(weights_bytes.max(64))
                .allocation_strategy(AllocationStrategy::PowerOfTwo)
                .create(),
            "weights publisher"
        );
        let control_stream = ipc::open_stream(&node, &names.control, qos)?;
        let control = ipc_try!(
            control_stream
                .publisher_builder()
                .initial_max_slice_len(256)
                .create(),
            "control publisher"
        );
        Ok(Broadcaster {
            _node: node,
            weights,
            control,
        })
    }

    /// Publishes weights; returns how many subscribers got them now.
    pub fn publish_weights(&self, message: &WeightsMessage<'_>) -> Result<usize, BroadcastError> {
        let len = message.encoded_len();
        let sample = ipc_try!(
            self.weights.loan_slice_uninit(len),
            "loaning a weights sample"
        );
        let sample = sample.write_from_fn(|_| 0u8);
        let mut sample = sample;
        message.encode_into(sample.payload_mut());
        Ok(ipc_try!(sample.send(), "sending weights"))
    }

    /// Publishes a control record.
    pub fn publish_control(&self, record: &ControlRecord) -> Result<usize, BroadcastError> {
        Ok(publish(&self.control, &record.encode())?)
    }

    /// Hands the kept latest samples to subscribers that connected since the last call (iceoryx2
    /// delivers history when the publisher updates its connections); call it regularly.
    pub fn update_connections(&self) {
        let _ = self.weights.update_connections();
        let _ = self.control.update_connections();
    }
}

/// Weights as received: header fields and the parameter bytes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ReceivedWeights {
    /// Broadcast version.
    pub version: u64,
    /// Learner updates behind them.
    pub updates: u64,
    /// Global iteration when sent.
    pub global_iteration: u64,
    /// safetensors bytes (load with [`crate::Policy::load_safetensors`]).
    pub safetensors: Vec<u8>,
}

/// Broadcasts a listener skipped, by label of the counter [`rejected_broadcasts`] makes.
pub mod rejected {
    /// A weights message that does not decode.
    pub const WEIGHTS: &str = "weights";
    /// A control record that does not decode.
    pub const CONTROL: &str = "control";
    /// Weights that decode but do not load into the policy (the caller's verdict).
    pub const UNLOADABLE_WEIGHTS: &str = "unloadable_weights";
}

/// The counter of skipped broadcasts a [`PolicyListener`] keeps, registered in `registry` as
/// `name` with the label `message` (each value of [`rejected`] present from the start).
pub fn rejected_broadcasts(registry: &prometheus::Registry, name: &str) -> IntCounterVec {
    crate::metrics::counter_by_label(
        registry,
        (
            name,
            "Broadcasts skipped: weights or control messages that do not decode, weights that do not load",
        ),
        "message",
        &[
            rejected::WEIGHTS,
            rejected::CONTROL,
            rejected::UNLOADABLE_WEIGHTS,
        ],
    )
}

/// The actors' side: the newest weights and control record. A message that does not decode
/// is skipped, counted and logged, never fatal: with history 1 a restarted process would
/// otherwise read the same bad message again at each start.
pub struct PolicyListener {
    _node: Node<Ipc>,
    weights: Subscriber,
    control: Subscriber,
    rejected: IntCounterVec,
}

impl PolicyListener {
    /// Subscribes to the weights and control services; `name` names the node, `rejected`
    /// counts the messages skipped ([`rejected_broadcasts`]).
    pub fn connect(
        config: &Config,
        name: &str,
        rejected: IntCounterVec,
    ) -> Result<Self, BroadcastError> {
        let names = ServiceNames::new(config.ipc.namespace());
        let node = ipc::node(&config.ipc, name)?;
        let qos = latest_value_qos(config);
        let weights = ipc::subscriber(&node, &names.weights, qos)?;
        let control = ipc::subscriber(&node, &names.control, qos)?;
        Ok(PolicyListener {
            _node: node,
            weights,
            control,
            rejected,
        })
    }

    /// The newest well-formed weights that arrived since the last call, if any; malformed
    /// ones are skipped.
    pub fn latest_weights(&mut self) -> Result<Option<ReceivedWeights>, BroadcastError> {
        let mut newest = None;
        while let Some(sample) = ipc_try!(self.weights.receive(), "receiving weights") {
            match WeightsMessage::decode(sample.payload()) {
                Ok(m) => {
                    newest = Some(ReceivedWeights {
                        version: m.version,
                        updates: m.updates,
                        global_iteration: m.global_iteration,
                        safetensors: m.safetensors.to_vec(),
                    });
                }
                Err(e) => self.skip(rejected::WEIGHTS, &e),
            }
        }
        Ok(newest)
    }

    /// The newest well-formed control record that arrived since the last call, if any;
    /// malformed ones are skipped.
    pub fn latest_control(&mut self) -> Result<Option<ControlRecord>, BroadcastError> {
        let mut newest = None;
        while let Some(sample) = ipc_try!(self.control.receive(), "receiving control") {
            match ControlRecord::decode(sample.payload()) {
                Ok(c) => newest = Some(c),
                Err(e) => self.skip(rejected::CONTROL, &e),
            }
        }
        Ok(newest)
    }

    /// Counts and logs weights of `version` that decoded but did not load (`error`); the
    /// caller keeps the weights it has.
    pub fn skip_unloadable(&self, version: u64, error: &dyn std::fmt::Display) {
        self.skip(
            rejected::UNLOADABLE_WEIGHTS,
            &format!("weights v{version}: {error}"),
        );
    }

    fn skip(&self, what: &str, error: &dyn std::fmt::Display) {
        self.rejected.with_label_values(&[what]).inc();
        tracing::warn!("skipped a broadcast {what} message: {error}");
    }
}

/// An actor's report channel.
pub struct ActionReporter {
    _node: Node<Ipc>,
    publisher: Publisher,
    notifier: Notifier,
}

impl ActionReporter {
    /// Opens the action-report service.
    pub fn connect(config: &Config, name: &str) -> Result<Self, BroadcastError> {
        let names = ServiceNames::new(config.ipc.namespace());
        let node = ipc::node(&config.ipc, name)?;
        let publisher = ipc_try!(
            ipc::open_stream(&node, &names.actions, action_qos(config))?
                .publisher_builder()
                .initial_max_slice_len(64)
                .create(),
            "action-report publisher"
        );
        let notifier = ipc::notifier(&node, &names.actions_ready, EventQos::for_run(config))?;
        Ok(ActionReporter {
            _node: node,
            publisher,
            notifier,
        })
    }

    /// Sends one report; returns how many learners got it (0 while none runs).
    pub fn report(&self, report: &ActionReport) -> Result<usize, BroadcastError> {
        let _ = self.publisher.update_connections();
        let n = publish(&self.publisher, &report.encode())?;
        let _ = self.notifier.notify();
        Ok(n)
    }
}

/// The learner's side of the action reports.
pub struct ActionReportReceiver {
    _node: Node<Ipc>,
    subscriber: Subscriber,
}

impl ActionReportReceiver {
    /// Subscribes to the action reports.
    pub fn connect(config: &Config) -> Result<Self, BroadcastError> {
        let names = ServiceNames::new(config.ipc.namespace());
        let node = ipc::node(&config.ipc, "opg-learner-actions")?;
        let subscriber = ipc::subscriber(&node, &names.actions, action_qos(config))?;
        Ok(ActionReportReceiver {
            _node: node,
            subscriber,
        })
    }

    /// Every report waiting, in arrival order; malformed ones come as errors in place.
    pub fn drain(&mut self) -> Result<Vec<Result<ActionReport, ProtocolError>>, BroadcastError> {
        let mut out = Vec::new();
        while let Some(sample) = ipc_try!(self.subscriber.receive(), "receiving action reports") {
            out.push(ActionReport::decode(sample.payload()));
        }
        Ok(out)
    }
}
