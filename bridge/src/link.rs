//! The Zenoh link between hosts: the session's configuration (always TLS with both sides
//! authenticated, no discovery beyond the named endpoint) and the key expressions of a run.
//!
//! The learner host's bridge is a Zenoh router listening on one endpoint; each actor host's
//! bridge is a client of it. Multicast and gossip scouting are off, so a bridge meets only
//! the peer it was told of, never another run's on the same network.

use std::path::{Path, PathBuf};
use std::time::Duration;

/// How long one attempt of an actor host to open its link may take, ms.
pub const CONNECT_TIMEOUT_MS: u64 = 2000;

/// How long a silent link lasts before Zenoh closes it (and the learner host sees the host's
/// liveliness token go), ms.
pub const LEASE_MS: u64 = 3000;

/// The certificate files one host holds (`ops/tls/make-certs.sh` makes them): the run's CA,
/// and this host's certificate and key, signed by it.
#[derive(Debug, Clone)]
pub struct TlsFiles {
    /// The CA both sides check the other's certificate against.
    pub ca: PathBuf,
    /// This host's certificate (PEM).
    pub certificate: PathBuf,
    /// Its private key (PEM).
    pub private_key: PathBuf,
}

impl TlsFiles {
    /// The files of folder `dir` ([`TLS_FILES`]). Each must exist.
    pub fn in_dir(dir: &Path) -> anyhow::Result<Self> {
        opg_ipc::bridge_protocol::check_tls_dir(dir).map_err(anyhow::Error::msg)?;
        let [ca, certificate, private_key] = TLS_FILES.map(|f| dir.join(f));
        Ok(TlsFiles {
            ca,
            certificate,
            private_key,
        })
    }
}

use opg_ipc::bridge_protocol::TLS_FILES;
pub use opg_ipc::bridge_protocol::{check_endpoint, DEFAULT_LISTEN};

/// Which end of the link this bridge is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum End {
    /// The learner host: listens.
    Listen,
    /// An actor host: connects, and keeps trying while the learner host is away.
    Connect,
}

fn json(s: &str) -> String {
    serde_json::to_string(s).expect("a string serialises")
}

/// The Zenoh configuration of one end.
pub fn zenoh_config(end: End, endpoint: &str, tls: &TlsFiles) -> anyhow::Result<zenoh::Config> {
    check_endpoint(endpoint).map_err(anyhow::Error::msg)?;
    let mut c = zenoh::Config::default();
    let path = |p: &Path| json(&p.display().to_string());
    let mut set = |key: &str, value: String| {
        c.insert_json5(key, &value)
            .map_err(|e| anyhow::anyhow!("zenoh setting {key} = {value}: {e}"))
    };
    match end {
        End::Listen => {
            set("mode", json("router"))?;
            set("listen/endpoints", format!("[{}]", json(endpoint)))?;
            set("listen/exit_on_failure", "true".into())?;
        }
        End::Connect => {
            set("mode", json("client"))?;
            set("connect/endpoints", format!("[{}]", json(endpoint)))?;
            // Opening fails after CONNECT_TIMEOUT_MS (the caller tries again); once
            // connected, a lost link is retried for as long as the session lives.
            set("connect/exit_on_failure", "true".into())?;
            set("connect/timeout_ms", CONNECT_TIMEOUT_MS.to_string())?;
            set(
                "connect/retry",
                "{period_init_ms: 200, period_max_ms: 2000, period_increase_factor: 2}".into(),
            )?;
        }
    }
    set("scouting/multicast/enabled", "false".into())?;
    set("scouting/gossip/enabled", "false".into())?;
    set("transport/link/tx/lease", LEASE_MS.to_string())?;
    set("transport/link/tx/keep_alive", "4".into())?;
    set("transport/link/tls/root_ca_certificate", path(&tls.ca))?;
    set("transport/link/tls/enable_mtls", "true".into())?;
    set("transport/link/tls/verify_name_on_connect", "true".into())?;
    set(
        "transport/link/tls/listen_certificate",
        path(&tls.certificate),
    )?;
    set(
        "transport/link/tls/listen_private_key",
        path(&tls.private_key),
    )?;
    set(
        "transport/link/tls/connect_certificate",
        path(&tls.certificate),
    )?;
    set(
        "transport/link/tls/connect_private_key",
        path(&tls.private_key),
    )?;
    Ok(c)
}

/// Opens the session: a learner host's fails when its endpoint cannot be bound, an actor
/// host's when the learner host cannot be reached within [`CONNECT_TIMEOUT_MS`] (or refuses
/// its certificate).
pub fn open(config: zenoh::Config) -> anyhow::Result<zenoh::Session> {
    use zenoh::Wait;
    zenoh::open(config)
        .wait()
        .map_err(|e| anyhow::anyhow!("opening the Zenoh session: {e}"))
}

/// The key expressions of one run.
#[derive(Debug, Clone)]
pub struct Keys {
    root: String,
}

impl Keys {
    /// The keys of run `run_name` (characters Zenoh keys cannot hold become `_`).
    pub fn new(run_name: &str) -> Self {
        let chunk: String = run_name
            .chars()
            .map(|c| {
                if c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-') {
                    c
                } else {
                    '_'
                }
            })
            .collect();
        let chunk = if chunk.is_empty() {
            "run".into()
        } else {
            chunk
        };
        Keys {
            root: format!("opg/{chunk}"),
        }
    }

    /// Actor host → learner host: data batches of `host`.
    pub fn data(&self, host: &str) -> String {
        format!("{}/data/{host}", self.root)
    }
    /// Every host's data batches.
    pub fn all_data(&self) -> String {
        format!("{}/data/*", self.root)
    }
    /// Learner host → actor host: credit for `host`.
    pub fn credit(&self, host: &str) -> String {
        format!("{}/credit/{host}", self.root)
    }
    /// The join queryable.
    pub fn join(&self) -> String {
        format!("{}/join", self.root)
    }
    /// New weights versions.
    pub fn weights_announce(&self) -> String {
        format!("{}/weights/announce", self.root)
    }
    /// The latest weights, for the asking.
    pub fn weights_latest(&self) -> String {
        format!("{}/weights/latest", self.root)
    }
    /// Control records, as published.
    pub fn control(&self) -> String {
        format!("{}/control", self.root)
    }
    /// The latest control record, for the asking.
    pub fn control_latest(&self) -> String {
        format!("{}/control/latest", self.root)
    }
    /// Liveliness token of `host`.
    pub fn alive_host(&self, host: &str) -> String {
        format!("{}/alive/{host}", self.root)
    }
    /// Liveliness token of actor `actor_id` on `host`.
    pub fn alive_actor(&self, host: &str, actor_id: u32) -> String {
        format!("{}/alive/{host}/actor/{actor_id}", self.root)
    }
    /// Every liveliness token of the run.
    pub fn all_alive(&self) -> String {
        format!("{}/alive/**", self.root)
    }
    /// The part of an `alive` key after `alive/`: `host` or `host/actor/id`.
    pub fn alive_suffix<'k>(&self, key: &'k str) -> Option<&'k str> {
        key.strip_prefix(&self.root)?.strip_prefix("/alive/")
    }
    /// The host of a data key.
    pub fn host_of_data<'k>(&self, key: &'k str) -> Option<&'k str> {
        key.strip_prefix(&self.root)?.strip_prefix("/data/")
    }
    /// Actor host → learner host: the host's metrics.
    pub fn metrics(&self, host: &str) -> String {
        format!("{}/metrics/{host}", self.root)
    }
    /// Every host's metrics.
    pub fn all_metrics(&self) -> String {
        format!("{}/metrics/*", self.root)
    }
}

/// How long an actor host waits between join attempts while the learner host is away.
pub const JOIN_RETRY: Duration = Duration::from_millis(500);

/// The receive buffer a loaded QUIC link wants, bytes. Zenoh 1.10 gives its QUIC socket no
/// buffer of its own, so it has the kernel's default (`net.core.rmem_default`, 208 KB on most
/// systems); at a few hundred MB/s that overflows in bursts, datagrams drop and QUIC's
/// congestion control slows the link (`opg-bridge bench`: about a fifth less throughput).
pub const ADVISED_UDP_RECEIVE_BUFFER: u64 = 4 << 20;

/// The kernel's default receive buffer of a new socket, bytes, where it can be read.
pub fn udp_receive_buffer_default() -> Option<u64> {
    std::fs::read_to_string("/proc/sys/net/core/rmem_default")
        .ok()?
        .trim()
        .parse()
        .ok()
}

/// Says once, at start, when the link's socket will have less than
/// [`ADVISED_UDP_RECEIVE_BUFFER`] to receive into, and how to give it more.
pub fn warn_on_small_receive_buffer() {
    if let Some(bytes) = udp_receive_buffer_default().filter(|&b| b < ADVISED_UDP_RECEIVE_BUFFER) {
        tracing::warn!(
            "the QUIC link's socket gets the kernel's default receive buffer, {bytes} bytes; \
             under load datagrams will drop: `sysctl -w net.core.rmem_default={} \
             net.core.rmem_max={}` on this host (README: Across hosts)",
            ADVISED_UDP_RECEIVE_BUFFER,
            ADVISED_UDP_RECEIVE_BUFFER
        );
    }
}

/// How long a bridge with nothing to do waits for the message it waits on most (the learner
/// host: a data batch; an actor host: credit) before it looks at everything else again.
pub const IDLE_WAIT: Duration = Duration::from_millis(2);

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn endpoints_are_quic_with_an_address_and_a_port() {
        assert!(check_endpoint("quic/127.0.0.1:7447").is_ok());
        assert!(check_endpoint("quic/[::1]:7447").is_ok());
        assert!(check_endpoint("quic/learner.cluster:7447").is_ok());
        for (bad, says) in [
            ("tcp/127.0.0.1:7447", "QUIC (TLS 1.3) only"),
            ("tls/10.0.0.1:7447", "write quic/10.0.0.1:7447"),
            ("quic/127.0.0.1", "no :<port>"),
            ("quic/:7447", "no address"),
            ("quic/host:http", "not a port"),
        ] {
            let e = check_endpoint(bad).unwrap_err().to_string();
            assert!(e.contains(says), "{bad}: {e}");
        }
    }

    #[test]
    fn keys_of_a_run_and_their_parts() {
        let k = Keys::new("my run/1");
        assert_eq!(k.data("h1"), "opg/my_run_1/data/h1");
        assert_eq!(k.host_of_data("opg/my_run_1/data/h1"), Some("h1"));
        assert_eq!(
            k.alive_suffix(&k.alive_actor("h1", 65536)),
            Some("h1/actor/65536")
        );
        assert_eq!(k.host_of_data("opg/other/data/h1"), None);
    }

    #[test]
    fn the_zenoh_configuration_takes_every_setting() {
        let dir = tempfile::tempdir().unwrap();
        let tls = TlsFiles {
            ca: dir.path().join("ca.pem"),
            certificate: dir.path().join("host.pem"),
            private_key: dir.path().join("host.key"),
        };
        zenoh_config(End::Listen, DEFAULT_LISTEN, &tls).unwrap();
        zenoh_config(End::Connect, "quic/10.0.0.1:7447", &tls).unwrap();
        assert!(zenoh_config(End::Connect, "tcp/10.0.0.1:7447", &tls).is_err());
        assert!(zenoh_config(End::Connect, "tls/10.0.0.1:7447", &tls).is_err());
        let e = TlsFiles::in_dir(dir.path()).unwrap_err().to_string();
        assert!(e.contains("ca.pem is missing"), "{e}");
    }
}
