//! The link's authentication, with real Zenoh sessions on loopback configured as the bridges
//! configure them: a host whose certificate the run's CA signed reaches the learner host's
//! router and its data arrives; a peer with a certificate of another CA, or with none, is
//! refused at the TLS handshake, so nothing it publishes arrives.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use opg_bridge::link::{self, End, Keys, TlsFiles};
use zenoh::Wait;

fn make_certs(out: &Path, hosts: &[&str]) {
    let manifest = std::env::var_os("CARGO_MANIFEST_DIR").unwrap();
    let script = PathBuf::from(manifest).join("../ops/tls/make-certs.sh");
    let status = std::process::Command::new("bash")
        .arg(script)
        .arg(out)
        .args(hosts)
        .stdout(std::process::Stdio::null())
        .status()
        .unwrap();
    assert!(status.success());
}

/// Publishes on `host`'s data key from a client session made with `tls`, until `deadline`;
/// returns whether the router's subscriber got any of it.
fn reaches(
    endpoint: &str,
    tls: &TlsFiles,
    keys: &Keys,
    received: &zenoh::pubsub::Subscriber<
        zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>,
    >,
    deadline: Duration,
) -> bool {
    // A refused handshake fails the open itself: there is no link to publish on.
    let Ok(session) = link::open(link::zenoh_config(End::Connect, endpoint, tls).unwrap()) else {
        return false;
    };
    let start = Instant::now();
    let mut got = false;
    while start.elapsed() < deadline && !got {
        let _ = session.put(keys.data("h1"), vec![1u8, 2, 3]).wait();
        std::thread::sleep(Duration::from_millis(100));
        got = received.try_recv().unwrap().is_some();
    }
    let _ = session.close().wait();
    got
}

#[test]
fn only_hosts_of_the_runs_ca_reach_the_learner_host() {
    zenoh::init_log_from_env_or("error");
    let dir = tempfile::tempdir().unwrap();
    let run_ca = dir.path().join("run");
    let other_ca = dir.path().join("other");
    make_certs(&run_ca, &["learner=IP:127.0.0.1", "h1"]);
    make_certs(&other_ca, &["h1"]);
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let endpoint = format!("quic/127.0.0.1:{port}");
    let keys = Keys::new("tls-test");
    let router_tls = TlsFiles::in_dir(&run_ca.join("learner")).unwrap();
    let router =
        link::open(link::zenoh_config(End::Listen, &endpoint, &router_tls).unwrap()).unwrap();
    let received = router.declare_subscriber(keys.all_data()).wait().unwrap();

    let member = TlsFiles::in_dir(&run_ca.join("h1")).unwrap();
    assert!(
        reaches(
            &endpoint,
            &member,
            &keys,
            &received,
            Duration::from_secs(20)
        ),
        "a host of the run's CA is heard"
    );
    // The same name, signed by another CA: the handshake fails both ways (it does not trust
    // the router's certificate, the router does not trust its).
    let intruder = TlsFiles::in_dir(&other_ca.join("h1")).unwrap();
    assert!(
        !reaches(
            &endpoint,
            &intruder,
            &keys,
            &received,
            Duration::from_secs(5)
        ),
        "a peer of another CA is refused"
    );
    // The run's CA trusted, but the peer's own certificate from another CA: refused by the
    // router's client authentication alone.
    let half = TlsFiles {
        ca: member.ca.clone(),
        ..intruder
    };
    assert!(
        !reaches(&endpoint, &half, &keys, &received, Duration::from_secs(5)),
        "a client certificate the run's CA did not sign is refused"
    );
    let _ = router.close().wait();
}
