//! A bridge's own metrics (`opg_bridge_*`), for both ends.

use prometheus::{
    Histogram, HistogramOpts, IntCounter, IntCounterVec, IntGauge, IntGaugeVec, Opts, Registry,
};

use opg_ipc::metrics::register;

/// Every series a bridge exports.
#[derive(Clone)]
pub struct BridgeMetrics {
    /// The registry the endpoint serves.
    pub registry: Registry,
    /// Batches sent (actor host) or received (learner host), per host.
    pub batches: IntCounterVec,
    /// Bytes of batches sent or received, per host.
    pub bytes: IntCounterVec,
    /// Items handed on: `transition` or `action_report`, per host.
    pub items: IntCounterVec,
    /// Batches sent again (actor host).
    pub resent: IntCounter,
    /// Times the actor host had items to send and no credit.
    pub credit_waits: IntCounter,
    /// Batches in flight (actor host).
    pub in_flight: IntGauge,
    /// First send to acknowledgement of a batch, seconds (actor host).
    pub round_trip: Histogram,
    /// Batches received and not handed on: `repeat`, `gap`, `malformed`, `unknown_host`,
    /// per host; items refused: `foreign_actor`, `bad_item`.
    pub refused: IntCounterVec,
    /// Whether each known host is connected (learner host).
    pub host_up: IntGaugeVec,
    /// Actors alive per host, by their liveliness tokens (learner host).
    pub actors_alive: IntGaugeVec,
    /// Learner's weights version minus the one a host's actors are served (learner host).
    pub policy_lag: IntGaugeVec,
    /// Weights version this host's actors are served.
    pub weights_version: IntGauge,
    /// Weights fetched (actor host) or served (learner host).
    pub weights_transfers: IntCounter,
    /// Publish on the learner host to local publish on an actor host, seconds, per fetch.
    pub weights_fetch_seconds: Histogram,
}

opg_ipc::debug_by_name!(BridgeMetrics);

const HOST: &str = "host";

impl BridgeMetrics {
    /// A fresh registry with every series.
    pub fn new() -> Self {
        let registry = Registry::new();
        let by_host = |name: &str, help: &str| {
            register(
                &registry,
                IntCounterVec::new(Opts::new(name, help), &[HOST]),
            )
        };
        let gauge_by_host = |name: &str, help: &str| {
            register(&registry, IntGaugeVec::new(Opts::new(name, help), &[HOST]))
        };
        let seconds = |name: &str, help: &str| {
            register(
                &registry,
                Histogram::with_opts(HistogramOpts::new(name, help).buckets(vec![
                    0.001, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0,
                ])),
            )
        };
        BridgeMetrics {
            batches: by_host("opg_bridge_batches_total", "Data batches sent or received"),
            bytes: by_host(
                "opg_bridge_bytes_total",
                "Bytes of data batches sent or received",
            ),
            items: register(
                &registry,
                IntCounterVec::new(
                    Opts::new(
                        "opg_bridge_items_total",
                        "Items sent (actor host) or handed on (learner host)",
                    ),
                    &[HOST, "kind"],
                ),
            ),
            resent: register(
                &registry,
                IntCounter::new("opg_bridge_resent_total", "Batches sent again"),
            ),
            credit_waits: register(
                &registry,
                IntCounter::new(
                    "opg_bridge_credit_waits_total",
                    "Times items waited because the learner host granted no more credit",
                ),
            ),
            in_flight: register(
                &registry,
                IntGauge::new(
                    "opg_bridge_in_flight_batches",
                    "Batches sent, not yet acknowledged",
                ),
            ),
            round_trip: seconds(
                "opg_bridge_round_trip_seconds",
                "First send of a batch to its acknowledgement",
            ),
            refused: register(
                &registry,
                IntCounterVec::new(
                    Opts::new(
                        "opg_bridge_refused_total",
                        "Batches or items received and not handed on, by reason",
                    ),
                    &[HOST, "reason"],
                ),
            ),
            host_up: gauge_by_host("opg_bridge_host_up", "1 while the actor host is connected"),
            actors_alive: gauge_by_host("opg_bridge_actors_alive", "Actors alive on the host"),
            policy_lag: gauge_by_host(
                "opg_bridge_policy_lag_versions",
                "Learner's weights version minus the host's",
            ),
            weights_version: register(
                &registry,
                IntGauge::new(
                    "opg_bridge_weights_version",
                    "Weights version this host's actors are served",
                ),
            ),
            weights_transfers: register(
                &registry,
                IntCounter::new(
                    "opg_bridge_weights_transfers_total",
                    "Weights fetched (actor host) or served (learner host)",
                ),
            ),
            weights_fetch_seconds: seconds(
                "opg_bridge_weights_fetch_seconds",
                "Announcement seen to weights published on this host",
            ),
            registry,
        }
    }
}

impl Default for BridgeMetrics {
    fn default() -> Self {
        Self::new()
    }
}
