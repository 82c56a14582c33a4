//! Training across hosts (ARCHITECTURE §8): three "hosts" — one learner host, two actor hosts
//! with two actors each, on the smoke profile — as network namespaces joined by veth pairs
//! with `tc netem` delay and loss on every link, each host with its own iceoryx2 namespace and
//! root. The learner trains on all four remote actors; every host gets newer weights; an actor
//! host killed outright (launcher and children, SIGKILL) is reported lost while training goes
//! on, and comes back under its name with its host index; at the end every transition an
//! actor host had acknowledged reached replay exactly once. Where namespaces cannot be made,
//! the hosts meet on loopback; where the kernel has no netem, the links are not shaped; the
//! test says which.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use opg_bridge::netns::Network;
use opg_integration_tests::launch::{wait_for, Launch};
use serde_json::Value;

/// The smoke profile with host `i`'s own iceoryx2 namespace and root.
fn host_config(dir: &Path, tag: &str, i: usize) -> PathBuf {
    let manifest = std::env::var_os("CARGO_MANIFEST_DIR").expect("run through cargo");
    let smoke =
        std::fs::read_to_string(PathBuf::from(manifest).join("../configs/smoke.toml")).unwrap();
    let root = format!("/tmp/{tag}-{i}");
    let path = dir.join(format!("host{i}.toml"));
    std::fs::write(
        &path,
        format!("{smoke}\n[ipc]\nnamespace = \"{tag}h{i}\"\nroot = \"{root}\"\n"),
    )
    .unwrap();
    path
}

fn make_certs(dir: &Path, learner_sans: &str) -> PathBuf {
    let manifest = std::env::var_os("CARGO_MANIFEST_DIR").unwrap();
    let script = PathBuf::from(manifest).join("../ops/tls/make-certs.sh");
    let out = dir.join("certs");
    let status = std::process::Command::new("bash")
        .arg(script)
        .arg(&out)
        .arg(format!("learner={learner_sans}"))
        .args(["h1", "h2", "intruder"])
        .stdout(std::process::Stdio::null())
        .status()
        .unwrap();
    assert!(status.success(), "make-certs.sh failed");
    out
}

/// The last progress line of a learner host's launch log that parses: (iteration, hosts up,
/// remote actors). While its bridge restarts, a line may show no host figures; such lines are
/// passed over.
fn learner_progress(launch: &Launch) -> Option<(u64, u64, u64)> {
    let log = launch.log();
    log.lines()
        .rev()
        .filter(|l| l.contains(" remote actors"))
        .find_map(parse_progress)
}

fn parse_progress(line: &str) -> Option<(u64, u64, u64)> {
    let number_after = |key: &str| -> Option<u64> {
        let at = line.find(key)? + key.len();
        line[at..]
            .split(|c: char| !c.is_ascii_digit())
            .next()?
            .parse()
            .ok()
    };
    let hosts = line.split(" · hosts ").nth(1)?;
    let up: u64 = hosts.split(' ').next()?.parse().ok()?;
    let remote: u64 = hosts.split(", ").nth(1)?.split(' ').next()?.parse().ok()?;
    Some((number_after("iteration ")?, up, remote))
}

fn file_contains(path: &Path, what: &str) -> bool {
    std::fs::read_to_string(path).is_ok_and(|t| t.contains(what))
}

/// Three hosts: their network (namespaces where they can be made), certificates, configs.
struct Cluster {
    dir: tempfile::TempDir,
    tag: String,
    network: Option<Network>,
    certs: PathBuf,
    port: u16,
}

impl Cluster {
    /// A cluster for the test `letter` names (tests run side by side: namespaces, devices and
    /// iceoryx2 roots carry it).
    fn new(letter: char) -> Cluster {
        let dir = tempfile::tempdir().unwrap();
        let tag = format!("oh{letter}{}", std::process::id() % 100_000);
        let network = match Network::star(&tag, 2) {
            Ok(n) => Some(n),
            Err(why) => {
                eprintln!(
                    "network namespaces are not available here ({why}): the hosts meet on \
                     loopback with separate iceoryx2 roots, and without netem"
                );
                None
            }
        };
        if let Some(n) = &network {
            match n.shape("delay 5ms loss 0.5%") {
                Ok(()) => eprintln!("links shaped: delay 5ms, loss 0.5% at each end"),
                Err(why) => {
                    eprintln!("netem is not available here ({why}): the links are not shaped")
                }
            }
        }
        let certs = make_certs(dir.path(), "IP:10.77.1.1,IP:10.77.2.1,IP:127.0.0.1");
        let port = match &network {
            Some(_) => 7447,
            None => std::net::TcpListener::bind("127.0.0.1:0")
                .unwrap()
                .local_addr()
                .unwrap()
                .port(),
        };
        Cluster {
            dir,
            tag,
            network,
            certs,
            port,
        }
    }

    fn run_dir(&self, name: &str) -> PathBuf {
        self.dir.path().join(name)
    }

    fn prefix(&self, i: usize) -> Vec<String> {
        self.network.as_ref().map_or(Vec::new(), |n| n.prefix(i))
    }

    fn tls(&self, host: &str) -> String {
        self.certs.join(host).display().to_string()
    }

    /// The learner host, with no actors of its own, once its bridge listens.
    fn learner(&self) -> Launch {
        let listen = match &self.network {
            Some(_) => format!("quic/0.0.0.0:{}", self.port),
            None => format!("quic/127.0.0.1:{}", self.port),
        };
        let config = host_config(self.dir.path(), &self.tag, 0);
        let tls = self.tls("learner");
        let extra = ["--actors", "0", "--listen", &listen, "--tls-dir", &tls];
        let learner =
            Launch::start_with(&self.prefix(0), &config, &self.run_dir("learner"), &extra);
        wait_for(
            "the learner host's bridge",
            &learner,
            Duration::from_secs(120),
            || learner.log().contains("bridge ready"),
        );
        learner
    }

    /// Actor host `i` (`h<i>`) with two actors.
    fn actor_host(&self, i: usize) -> Launch {
        let name = format!("h{i}");
        let at = match &self.network {
            Some(_) => Network::learner_address(i),
            None => "127.0.0.1".into(),
        };
        let connect = format!("quic/{at}:{}", self.port);
        let tls = self.tls(&name);
        let extra = [
            "--role",
            "actors",
            "--actors",
            "2",
            "--host",
            &name,
            "--connect",
            &connect,
            "--tls-dir",
            &tls,
        ];
        let config = host_config(self.dir.path(), &self.tag, i);
        Launch::start_with(&self.prefix(i), &config, &self.run_dir(&name), &extra)
    }
}

#[test]
fn actor_hosts_train_with_the_learner_host_leave_and_rejoin() {
    let cluster = Cluster::new('a');
    let learner = cluster.learner();
    let learner_run = cluster.run_dir("learner");
    let actor_host = |i| cluster.actor_host(i);
    let mut h1 = actor_host(1);
    let h2 = actor_host(2);
    wait_for(
        "two hosts and four remote actors training",
        &learner,
        Duration::from_secs(240),
        || {
            learner_progress(&learner)
                .is_some_and(|(it, up, remote)| up == 2 && remote == 4 && it > 40)
        },
    );
    let h1_index = h1.log().contains("joined the learner host as host ");
    assert!(h1_index, "h1 says its index; log:\n{}", h1.log());

    // An actor host vanishes: reported lost, and training goes on with the other.
    h1.kill_with_children();
    let bridge_log = learner_run.join("logs").join("bridge.log");
    wait_for(
        "h1 reported lost",
        &learner,
        Duration::from_secs(60),
        || {
            file_contains(&bridge_log, "host lost")
                && learner_progress(&learner).is_some_and(|p| p.1 == 1)
        },
    );
    let (at_loss, _, _) = learner_progress(&learner).unwrap();
    wait_for(
        "training going on without h1",
        &learner,
        Duration::from_secs(120),
        || learner_progress(&learner).is_some_and(|(it, _, _)| it > at_loss + 20),
    );

    // It comes back under its name: the same index, the current weights, training again.
    let h1 = actor_host(1);
    wait_for("h1 back", &learner, Duration::from_secs(180), || {
        learner_progress(&learner).is_some_and(|(_, up, remote)| up == 2 && remote == 4)
    });
    wait_for(
        "h1's actors acting again",
        &h1,
        Duration::from_secs(120),
        || {
            h1.log()
                .lines()
                .rev()
                .find(|l| l.contains("actor host h1 ·"))
                .is_some_and(|l| {
                    l.split(" · ")
                        .nth(1)
                        .and_then(|a| a.split(' ').next()?.parse::<u64>().ok())
                        > Some(0)
                })
        },
    );
    assert!(
        h1.log().contains("joined the learner host as host 1")
            || h1.log().contains("joined the learner host as host 2"),
        "h1 keeps an index; log:\n{}",
        h1.log()
    );

    // Orderly stops: the actor hosts drain to the learner host, then the learner host stops.
    let started = Instant::now();
    h2.ctrl_c();
    h1.ctrl_c();
    let (s2, h2_summary) = h2.finish(Duration::from_secs(120));
    let (s1, h1_summary) = h1.finish(Duration::from_secs(120));
    assert!(s2.success() && s1.success(), "{h2_summary} {h1_summary}");
    learner.ctrl_c();
    let (status, summary) = learner.finish(Duration::from_secs(180));
    assert!(status.success(), "{summary}");
    eprintln!("stopped in {:?}", started.elapsed());
    check_exactly_once(&summary, &h2_summary, &h1_summary);
    drop(cluster);
}

/// Everything each cleanly stopped actor host had acknowledged was handed on once: its
/// acknowledged items equal what the learner host's bridge handed on for it in that
/// incarnation; replay took exactly the transitions the bridge handed it; every remote actor
/// contributed; every host got newer weights.
fn check_exactly_once(learner: &Value, h2: &Value, h1_again: &Value) {
    let bridge = &learner["bridge"]["summary"];
    let per_host = &bridge["per_host"];
    eprintln!(
        "learner host's bridge: {bridge}\nreplay: {}\nh2: {}\nh1 (back): {}",
        learner["replay"], h2["bridge"], h1_again["bridge"]
    );
    let h2b = &h2["bridge"]["summary"];
    assert_eq!(h2b["batches_unacked"], 0, "h2 drained: {h2b}");
    let handed = |h: &str| {
        per_host[h]["transitions"].as_u64().unwrap_or(0)
            + per_host[h]["action_reports"].as_u64().unwrap_or(0)
    };
    assert_eq!(
        h2b["items_acked"].as_u64(),
        Some(handed("h2")),
        "every item h2 had acknowledged was handed on exactly once: {bridge}"
    );
    // h1's killed incarnation may have had batches handed on and not yet acknowledged; its
    // second incarnation drained.
    assert_eq!(h1_again["bridge"]["summary"]["batches_unacked"], 0);
    assert!(
        handed("h1")
            >= h1_again["bridge"]["summary"]["items_acked"]
                .as_u64()
                .unwrap()
    );
    assert_eq!(
        learner["replay"]["inserts"], bridge["transitions"],
        "replay took each transition the bridge handed it, once: {learner}"
    );
    let per_actor = bridge["per_actor"].as_object().unwrap();
    assert_eq!(per_actor.len(), 4, "four remote actors: {per_actor:?}");
    assert!(per_actor.values().all(|n| n.as_u64() > Some(0)));
    for h in [h2, h1_again] {
        let fetched = h["bridge"]["summary"]["weights_fetched"].as_u64().unwrap();
        assert!(fetched >= 2, "newer weights reached the host: {h}");
    }
}

/// An actor host whose configuration differs from the learner host's is refused at its join,
/// and its launch ends saying why.
#[test]
fn an_actor_host_with_another_configuration_is_refused() {
    let cluster = Cluster::new('b');
    let learner = cluster.learner();
    let changed = cluster.run_dir("changed.toml");
    let config = host_config(cluster.dir.path(), &cluster.tag, 1);
    let text = std::fs::read_to_string(&config).unwrap();
    std::fs::write(&changed, text.replace("batch_size = 4", "batch_size = 5")).unwrap();
    let name = "h1";
    let at = match &cluster.network {
        Some(_) => Network::learner_address(1),
        None => "127.0.0.1".into(),
    };
    let connect = format!("quic/{at}:{}", cluster.port);
    let tls = cluster.tls(name);
    let extra = [
        "--role",
        "actors",
        "--actors",
        "1",
        "--host",
        name,
        "--connect",
        &connect,
        "--tls-dir",
        &tls,
    ];
    let h1 = Launch::start_with(&cluster.prefix(1), &changed, &cluster.run_dir(name), &extra);
    let start = Instant::now();
    let bridge_log = cluster.run_dir(name).join("logs").join("bridge.log");
    let mut h1 = h1;
    let status = loop {
        if let Some(s) = h1.child.try_wait().unwrap() {
            break s;
        }
        assert!(
            start.elapsed() < Duration::from_secs(90),
            "still running: {}",
            h1.log()
        );
        std::thread::sleep(Duration::from_millis(200));
    };
    assert!(!status.success(), "{}", h1.log());
    assert!(
        file_contains(&bridge_log, "runs another configuration"),
        "{}",
        std::fs::read_to_string(&bridge_log).unwrap_or_default()
    );
    assert!(file_contains(
        &cluster.run_dir("learner").join("logs").join("bridge.log"),
        "refused a join"
    ));
    learner.ctrl_c();
    let (status, _) = learner.finish(Duration::from_secs(120));
    assert!(status.success());
}

/// The learner host's bridge killed outright: the launcher restarts it, the new one takes the
/// actor host in from the host register without a new join, and training goes on.
#[test]
fn a_restarted_learner_host_bridge_takes_the_actor_hosts_back() {
    let cluster = Cluster::new('c');
    let learner = cluster.learner();
    let h1 = cluster.actor_host(1);
    wait_for("h1 training", &learner, Duration::from_secs(240), || {
        learner_progress(&learner).is_some_and(|(it, up, remote)| up == 1 && remote == 2 && it > 20)
    });
    let pattern = format!(
        "opg-bridge --config {}",
        cluster.run_dir("learner").join("config.toml").display()
    );
    let killed = std::process::Command::new("pkill")
        .args(["-KILL", "-f", &pattern])
        .status()
        .unwrap();
    assert!(killed.success(), "the learner host's bridge was running");
    wait_for(
        "the bridge restarted",
        &learner,
        Duration::from_secs(60),
        || learner.log().contains("bridge restarted"),
    );
    let (at_restart, _, _) = learner_progress(&learner).unwrap();
    wait_for(
        "training through the new bridge",
        &learner,
        Duration::from_secs(120),
        || learner_progress(&learner).is_some_and(|(it, up, _)| up == 1 && it > at_restart + 20),
    );
    h1.ctrl_c();
    let (s1, h1_summary) = h1.finish(Duration::from_secs(120));
    assert!(s1.success(), "{h1_summary}");
    assert_eq!(
        h1_summary["bridge"]["summary"]["batches_unacked"], 0,
        "{h1_summary}"
    );
    learner.ctrl_c();
    let (status, summary) = learner.finish(Duration::from_secs(180));
    assert!(status.success(), "{summary}");
}

/// `opg-bridge bench` runs every measure end to end on a small load and reports each: the
/// benchmark the README's figures come from keeps working.
#[test]
fn the_bridge_benchmark_reports_every_measure() {
    let manifest = PathBuf::from(std::env::var_os("CARGO_MANIFEST_DIR").unwrap());
    let out = std::process::Command::new(opg_integration_tests::binary("opg-bridge"))
        .args(["bench", "--transitions", "300", "--versions", "2"])
        .args(["--weights-bytes", "200000", "--netem", ""])
        .arg("--make-certs")
        .arg(manifest.join("../ops/tls/make-certs.sh"))
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let report: Value = serde_json::from_slice(&out.stdout).expect("one JSON report");
    let pass = &report["unshaped"];
    assert_eq!(pass["bridge"]["transitions"], 300, "{report}");
    assert!(pass["bridge"]["transitions_per_s"].as_f64() > Some(0.0));
    assert!(pass["tls_baseline"]["mb_per_s"].as_f64() > Some(0.0));
    assert!(pass["quic_baseline"]["mb_per_s"].as_f64() > Some(0.0));
    assert!(pass["bridge_over_quic_baseline"].as_f64() > Some(0.0));
    assert!(pass["replay_on_its_host"]["transitions_per_s"].as_f64() > Some(0.0));
    let weights = pass["weights"].as_array().unwrap();
    assert_eq!(weights.len(), 1);
    assert_eq!(weights[0]["ms_to_last_host"].as_array().unwrap().len(), 2);
    assert_eq!(report["shaped"]["not_measured"], "no netem asked for");
    let rss = &report["bridge_peak_rss_mb"];
    assert_eq!(rss["actor_hosts"].as_array().unwrap().len(), 3);
    assert!(rss["learner_host"].as_f64() > Some(0.0));
}
