//! `opg-bridge bench`: the bridge between real processes in network namespaces, as in a run
//! across hosts — a learner host (replay and its bridge) and three actor hosts (a bridge each),
//! each host in a namespace of its own joined to the learner host's by a veth pair, and each
//! with its own iceoryx2 root. The bench itself stands where the actors and the learner would:
//! it publishes real simulator transitions into an actor host's iceoryx2 and weights into the
//! learner host's, and watches replay and the actor hosts' local weights. It measures
//! - **throughput**: transitions from two writers on one actor host until replay has stored
//!   them all, against the same bytes as one plain mutually authenticated stream between the
//!   same two namespaces, over TLS on TCP and over QUIC ([`tls_baseline`]);
//! - **weights**: from the publish on the learner host to the last of the three actor hosts
//!   holding that version in its own iceoryx2, for each payload;
//! - **memory**: each bridge's peak resident set.
//!
//! Each measure runs on the unshaped links, then again with `tc netem` on every link where the
//! kernel has netem (the report says why not where it has none). Where namespaces cannot be
//! made, the hosts meet on loopback and the report says so.

pub mod tls_baseline;

use tls_baseline::Transport;

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc};
use std::time::{Duration, Instant, SystemTime};

use anyhow::{bail, Context, Result};
use serde_json::{json, Value};

use opg_common::config::Config;
use opg_common::transition::Transition;
use opg_ipc::broadcast::{rejected_broadcasts, Broadcaster, PolicyListener};
use opg_ipc::learner_protocol::WeightsMessage;
use opg_ipc::wire;
use opg_replay::client::ReplayAdder;

use crate::netns::Network;

/// What the benchmark runs.
#[derive(Debug, Clone)]
pub struct BenchPlan {
    /// Transitions per throughput measure (from two writers on actor host 1).
    pub transitions: u64,
    /// Real transitions to send (`opg-actor export-wire`); made with it when `None`.
    pub messages: Option<PathBuf>,
    /// Weight payloads: files sent as they are (e.g. a shipped policy.safetensors)...
    pub weights_files: Vec<PathBuf>,
    /// ... and payloads of these sizes, bytes (random, so nothing can compress them).
    pub weights_sizes: Vec<usize>,
    /// Versions published per payload.
    pub versions: u32,
    /// The `tc netem` arguments of the shaped pass (empty: none).
    pub netem: String,
    /// `ops/tls/make-certs.sh`.
    pub make_certs: PathBuf,
    /// Where the processes' logs go (default: the bench's temporary folder, removed at the end).
    pub logs: Option<PathBuf>,
    /// The configuration every host runs (its iceoryx2 namespace and root are set per host).
    pub config: Config,
}

/// Actor hosts in the bench (the weights go to all of them).
const ACTOR_HOSTS: usize = 3;
/// The learner host's bridge port, and the baseline's.
const BRIDGE_PORT: u16 = 7447;
const BASELINE_PORT: u16 = 7448;

/// One child process of the bench: its stdout lines arrive on a channel, its stderr goes to
/// a log file; SIGTERM (then SIGKILL) when dropped.
struct BenchChild {
    name: String,
    child: Child,
    lines: mpsc::Receiver<String>,
}

impl BenchChild {
    fn start(
        name: &str,
        prefix: &[String],
        exe: &Path,
        args: &[String],
        logs: &Path,
    ) -> Result<Self> {
        let log = std::fs::File::create(logs.join(format!("{name}.log")))?;
        let mut command = match prefix.split_first() {
            Some((program, rest)) => {
                let mut c = Command::new(program);
                c.args(rest).arg(exe);
                c
            }
            None => Command::new(exe),
        };
        let mut child = command
            .args(args)
            .stdout(Stdio::piped())
            .stderr(log)
            .spawn()
            .with_context(|| format!("starting {name}"))?;
        let stdout = child.stdout.take().context("stdout")?;
        let (tx, lines) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        Ok(BenchChild {
            name: name.into(),
            child,
            lines,
        })
    }

    /// The next JSON line it prints (its ready line, or its report).
    fn json_line(&mut self, timeout: Duration) -> Result<Value> {
        let deadline = Instant::now() + timeout;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.lines.recv_timeout(left) {
                Ok(line) if line.starts_with('{') => return Ok(serde_json::from_str(&line)?),
                Ok(_) => {}
                Err(mpsc::RecvTimeoutError::Timeout) => {
                    bail!(
                        "{} said nothing within {timeout:?} (see its log)",
                        self.name
                    )
                }
                Err(mpsc::RecvTimeoutError::Disconnected) => {
                    let status = self.child.wait()?;
                    bail!("{} exited with {status} (see its log)", self.name)
                }
            }
        }
    }

    fn pid(&self) -> String {
        self.child.id().to_string()
    }

    /// Asks it to stop (SIGTERM), without waiting.
    fn terminate(&self) {
        let pid = nix::unistd::Pid::from_raw(self.child.id() as i32);
        let _ = nix::sys::signal::kill(pid, nix::sys::signal::Signal::SIGTERM);
    }
}

impl Drop for BenchChild {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            self.terminate();
            let deadline = Instant::now() + Duration::from_secs(25);
            while Instant::now() < deadline {
                if let Ok(Some(_)) = self.child.try_wait() {
                    return;
                }
                std::thread::sleep(Duration::from_millis(50));
            }
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// The hosts of the bench: namespaces (or loopback), certificates, per-host configurations.
struct Hosts {
    dir: tempfile::TempDir,
    tag: String,
    network: Option<Network>,
    /// Why there are no namespaces, where there are none.
    loopback_because: Option<String>,
    configs: Vec<(Config, PathBuf)>,
    certs: PathBuf,
    logs: PathBuf,
    exe: PathBuf,
}

impl Hosts {
    fn make(plan: &BenchPlan) -> Result<Hosts> {
        let dir = tempfile::tempdir()?;
        let tag = format!("ob{}", std::process::id() % 100_000);
        let (network, loopback_because) = match Network::star(&tag, ACTOR_HOSTS) {
            Ok(n) => (Some(n), None),
            Err(why) => (None, Some(why)),
        };
        let learner_sans: Vec<String> = (1..=ACTOR_HOSTS)
            .map(|i| format!("IP:{}", Network::learner_address(i)))
            .chain(["IP:127.0.0.1".to_string()])
            .collect();
        let certs = dir.path().join("certs");
        let status = Command::new("bash")
            .arg(&plan.make_certs)
            .arg(&certs)
            .arg(format!("learner={}", learner_sans.join(",")))
            .args((1..=ACTOR_HOSTS).map(|i| format!("h{i}")))
            .stdout(Stdio::null())
            .status()
            .with_context(|| format!("running {}", plan.make_certs.display()))?;
        if !status.success() {
            bail!("{} failed ({status})", plan.make_certs.display());
        }
        let configs = (0..=ACTOR_HOSTS)
            .map(|i| {
                let mut c = plan.config.clone();
                c.ipc.namespace = Some(format!("{tag}h{i}"));
                c.ipc.root = Some(format!("/tmp/{tag}-{i}"));
                let path = dir.path().join(format!("host{i}.toml"));
                std::fs::write(&path, c.to_toml_string())?;
                Ok((c, path))
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Hosts {
            tag,
            network,
            loopback_because,
            configs,
            certs,
            logs: match &plan.logs {
                Some(l) => {
                    std::fs::create_dir_all(l)
                        .with_context(|| format!("making {}", l.display()))?;
                    l.clone()
                }
                None => dir.path().to_path_buf(),
            },
            dir,
            exe: std::env::current_exe()?,
        })
    }

    fn prefix(&self, i: usize) -> Vec<String> {
        self.network.as_ref().map_or(Vec::new(), |n| n.prefix(i))
    }

    /// Where actor host `i` reaches the learner host.
    fn learner_address(&self, i: usize) -> String {
        match self.network {
            Some(_) => Network::learner_address(i),
            None => "127.0.0.1".into(),
        }
    }

    /// Ports differ per bench on loopback, where two benches would meet.
    fn port(&self, base: u16) -> u16 {
        match self.network {
            Some(_) => base,
            None => {
                let free = std::net::TcpListener::bind("127.0.0.1:0").and_then(|l| l.local_addr());
                free.map_or(base, |a| a.port())
            }
        }
    }

    /// Where the learner host's listeners bind: every interface of its namespace, or loopback.
    fn listen_ip(&self) -> &'static str {
        match self.network {
            Some(_) => "0.0.0.0",
            None => "127.0.0.1",
        }
    }

    /// The certificates of `host` (`learner`, `h1`, ...).
    fn tls_dir(&self, host: &str) -> String {
        self.certs.join(host).display().to_string()
    }

    fn sibling(&self, name: &str) -> PathBuf {
        self.exe.with_file_name(name)
    }

    fn config_arg(&self, i: usize) -> Vec<String> {
        vec!["--config".into(), self.configs[i].1.display().to_string()]
    }

    /// Starts a process of host `host` inside its namespace.
    fn start(&self, name: &str, host: usize, exe: &Path, args: &[String]) -> Result<BenchChild> {
        self.start_in(name, host, &self.prefix(host), exe, args)
    }

    fn start_in(
        &self,
        name: &str,
        host: usize,
        prefix: &[String],
        exe: &Path,
        args: &[String],
    ) -> Result<BenchChild> {
        let mut all = self.config_arg(host);
        all.extend_from_slice(args);
        BenchChild::start(name, prefix, exe, &all, &self.logs)
    }
}

impl Drop for Hosts {
    fn drop(&mut self) {
        for i in 0..=ACTOR_HOSTS {
            let _ = std::fs::remove_dir_all(format!("/tmp/{}-{i}", self.tag));
        }
    }
}

/// The running learner host and actor hosts.
/// (Fields drop in order: the actor hosts, then the learner host's bridge, then replay.)
struct Running {
    actor_bridges: Vec<(BenchChild, u16)>,
    learner_bridge: BenchChild,
    replay: BenchChild,
    replay_metrics: std::net::SocketAddr,
}

impl Drop for Running {
    fn drop(&mut self) {
        // All actor hosts stop at once (each drains what it has in flight).
        for (b, _) in &self.actor_bridges {
            b.terminate();
        }
    }
}

fn start_hosts(hosts: &Hosts) -> Result<Running> {
    let run = |name: &str| hosts.dir.path().join(name).display().to_string();
    // Replay meets its bridge through shared memory, which namespaces do not part; it stays
    // outside them so that the bench can read its metrics on loopback.
    let mut replay = hosts.start_in(
        "replay",
        0,
        &[],
        &hosts.sibling("opg-replay"),
        &["serve".into(), "--run-dir".into(), run("replay")],
    )?;
    let ready = replay.json_line(Duration::from_secs(60))?;
    let replay_metrics = ready["metrics_addr"]
        .as_str()
        .context("replay's metrics address")?
        .parse()?;
    let port = hosts.port(BRIDGE_PORT);
    let (listen_ip, tls) = (hosts.listen_ip(), |host: &str| hosts.tls_dir(host));
    let mut learner_bridge = hosts.start(
        "bridge-learner",
        0,
        &hosts.exe,
        &[
            "learner".into(),
            "--listen".into(),
            format!("quic/{listen_ip}:{port}"),
            "--tls-dir".into(),
            tls("learner"),
            "--run-dir".into(),
            run("bridge-learner"),
        ],
    )?;
    learner_bridge.json_line(Duration::from_secs(60))?;
    let mut actor_bridges = Vec::new();
    for i in 1..=ACTOR_HOSTS {
        let name = format!("h{i}");
        let args = [
            "actors".into(),
            "--connect".into(),
            format!("quic/{}:{port}", hosts.learner_address(i)),
            "--tls-dir".into(),
            tls(&name),
            "--run-dir".into(),
            run(&name),
            "--host".into(),
            name.clone(),
            "--actors".into(),
            "2".into(),
        ];
        let mut bridge = hosts.start(&format!("bridge-{name}"), i, &hosts.exe, &args)?;
        let ready = bridge.json_line(Duration::from_secs(60))?;
        let index = ready["host_index"]
            .as_u64()
            .and_then(|i| u16::try_from(i).ok())
            .context("the actor host's index")?;
        actor_bridges.push((bridge, index));
    }
    Ok(Running {
        replay,
        replay_metrics,
        learner_bridge,
        actor_bridges,
    })
}

fn replay_inserts(addr: std::net::SocketAddr) -> Result<u64> {
    // Its metrics server may still be coming up just after its ready line.
    let mut tries = 0;
    let page = loop {
        match opg_ipc::metrics::http_get(addr, "/metrics") {
            Ok(p) => break p,
            Err(e) if tries >= 50 => return Err(e).context("replay's metrics"),
            Err(_) => tries += 1,
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    page.lines()
        .find_map(|l| l.strip_prefix("opg_replay_inserts_total "))
        .and_then(|v| v.trim().parse::<f64>().ok())
        .map(|v| v as u64)
        .context("replay's insert count")
}

/// Two writers on host `host` (as its two actors; `host_index` as the learner host gave it)
/// send `n` transitions between them, each from a pool encoded once so that the writers cost
/// little next to the bridges; the clock runs from their first send until replay has stored
/// the last. On actor host 1 this is the bridge's throughput; on the learner host (0) it is
/// replay's own, the most any bridge could deliver on this machine.
fn throughput(
    hosts: &Hosts,
    running: &Running,
    pool: &[Transition],
    n: u64,
    (host, host_index): (usize, u16),
) -> Result<Value> {
    let before = replay_inserts(running.replay_metrics)?;
    let cpu_before = cpu_of(running, host);
    let started = Instant::now();
    let writers: Vec<_> = (0..2u32)
        .map(|local| {
            let config = hosts.configs[host].0.clone();
            let actor =
                opg_ipc::bridge_protocol::actor_id(host_index, local).context("actor id")?;
            let encoded = pool
                .iter()
                .map(|t| {
                    let mut t = t.clone();
                    t.meta.actor_id = actor;
                    wire::encode_transition(&t).map_err(anyhow::Error::msg)
                })
                .collect::<Result<Vec<_>>>()?;
            let count = n / 2 + u64::from(local == 0) * (n % 2);
            Ok(std::thread::spawn(move || -> Result<u64> {
                let name = format!("bench-writer-{local}");
                let mut adder = ReplayAdder::connect(&config, &name, Duration::from_secs(30))?;
                let mut bytes = 0u64;
                for k in 0..count as usize {
                    let m = &encoded[k % encoded.len()];
                    adder.add_encoded(m)?;
                    bytes += m.len() as u64;
                }
                Ok(bytes)
            }))
        })
        .collect::<Result<_>>()?;
    let mut bytes = 0;
    for w in writers {
        bytes += w
            .join()
            .map_err(|_| anyhow::anyhow!("a writer panicked"))??;
    }
    let deadline = Instant::now() + Duration::from_secs(600);
    let stored = loop {
        let stored = replay_inserts(running.replay_metrics)? - before;
        if stored >= n || Instant::now() > deadline {
            break stored;
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let seconds = started.elapsed().as_secs_f64();
    if stored < n {
        bail!("replay stored {stored} of {n} transitions within 10 minutes");
    }
    // Cores each process kept busy while the transitions went through.
    let cores: serde_json::Map<String, Value> = cpu_of(running, host)
        .into_iter()
        .zip(cpu_before)
        .map(|((name, after), (_, before))| (name, json!((after - before) / seconds)))
        .collect();
    Ok(json!({
        "transitions": n,
        "bytes": bytes,
        "seconds": seconds,
        "transitions_per_s": n as f64 / seconds,
        "mb_per_s": bytes as f64 / seconds / 1e6,
        "cores_busy": cores,
    }))
}

/// CPU seconds so far of the processes a throughput measure on `host` runs through: the
/// writers (this process), the bridges on the way (none when `host` is the learner host), and
/// replay.
fn cpu_of(running: &Running, host: usize) -> Vec<(String, f64)> {
    let cpu = |pid: &str| opg_replay::bench::proc_cpu_seconds(pid).unwrap_or(0.0);
    let mut out = vec![("writers".to_string(), opg_replay::bench::cpu_seconds())];
    if host > 0 {
        let (bridge, _) = &running.actor_bridges[host - 1];
        out.push(("actor_host_bridge".into(), cpu(&bridge.pid())));
        out.push((
            "learner_host_bridge".into(),
            cpu(&running.learner_bridge.pid()),
        ));
    }
    out.push(("replay".into(), cpu(&running.replay.pid())));
    out
}

/// The same bytes over one stream (TLS on TCP, or QUIC) between the learner host's namespace
/// and actor host 1's.
fn baseline_throughput(
    hosts: &Hosts,
    transport: Transport,
    messages: &Path,
    bytes: u64,
    chunk: usize,
) -> Result<Value> {
    let port = hosts.port(BASELINE_PORT);
    let (listen_ip, tls) = (hosts.listen_ip(), |host: &str| hosts.tls_dir(host));
    let args = |rest: &[String]| -> Vec<String> {
        ["--transport".to_string(), transport.name().to_string()]
            .into_iter()
            .chain(rest.iter().cloned())
            .collect()
    };
    let sink_args = args(&[
        "--listen".into(),
        format!("{listen_ip}:{port}"),
        "--tls-dir".into(),
        tls("learner"),
    ]);
    let name = |end: &str| format!("{}-{end}", transport.name());
    let mut sink = hosts.start(
        &name("sink"),
        0,
        &hosts.exe,
        &[&["bench-tls-sink".to_string()], sink_args.as_slice()].concat(),
    )?;
    sink.json_line(Duration::from_secs(30))?;
    let at = hosts.learner_address(1);
    let source_args = args(&[
        "--connect".into(),
        format!("{at}:{port}"),
        "--server-name".into(),
        at.clone(),
        "--tls-dir".into(),
        tls("h1"),
        "--messages".into(),
        messages.display().to_string(),
        "--bytes".into(),
        bytes.to_string(),
        "--chunk-bytes".into(),
        chunk.to_string(),
    ]);
    let mut source = hosts.start(
        &name("source"),
        1,
        &hosts.exe,
        &[&["bench-tls-source".to_string()], source_args.as_slice()].concat(),
    )?;
    let report = source.json_line(Duration::from_secs(600))?;
    let seconds = report["seconds"].as_f64().context("the source's time")?;
    let sent = report["bytes"].as_f64().context("the source's bytes")?;
    Ok(json!({"bytes": sent, "seconds": seconds, "mb_per_s": sent / seconds / 1e6}))
}

/// One arrival of weights: (actor host, version, when).
type Arrival = (usize, u64, SystemTime);

/// Watches every actor host's iceoryx2 for weights: an [`Arrival`] each.
fn watch_weights(
    hosts: &Hosts,
    stop: Arc<AtomicBool>,
) -> Result<(mpsc::Receiver<Arrival>, Vec<std::thread::JoinHandle<()>>)> {
    let (tx, rx) = mpsc::channel();
    let registry = prometheus::Registry::new();
    let mut threads = Vec::new();
    for i in 1..=ACTOR_HOSTS {
        let rejected = rejected_broadcasts(&registry, &format!("bench_rejected_{i}"));
        let config = hosts.configs[i].0.clone();
        let (tx, stop) = (tx.clone(), stop.clone());
        let (connected_tx, connected) = mpsc::channel();
        // An iceoryx2 subscriber stays on the thread that made it.
        threads.push(std::thread::spawn(move || {
            let name = format!("bench-weights-{i}");
            let mut listener = match PolicyListener::connect(&config, &name, rejected) {
                Ok(l) => {
                    let _ = connected_tx.send(Ok(()));
                    l
                }
                Err(e) => {
                    let _ = connected_tx.send(Err(e));
                    return;
                }
            };
            while !stop.load(Ordering::Relaxed) {
                match listener.latest_weights() {
                    Ok(Some(w)) => {
                        let _ = tx.send((i, w.version, SystemTime::now()));
                    }
                    Ok(None) => std::thread::sleep(Duration::from_millis(1)),
                    Err(e) => {
                        tracing::warn!("weights on host {i}: {e}");
                        return;
                    }
                }
            }
        }));
        connected
            .recv()
            .context("a weights watcher")?
            .with_context(|| format!("watching host {i}'s weights"))?;
    }
    Ok((rx, threads))
}

/// Publishes `plan.versions` versions of each payload on the learner host and times each to
/// the last actor host holding it. `version` carries on across calls.
fn weights_latency(
    hosts: &Hosts,
    payloads: &[(String, Vec<u8>)],
    versions: u32,
    version: &mut u64,
) -> Result<Vec<Value>> {
    let stop = Arc::new(AtomicBool::new(false));
    let (arrivals, watchers) = watch_weights(hosts, stop.clone())?;
    let largest = payloads.iter().map(|p| p.1.len()).max().unwrap_or(0);
    let broadcaster = Broadcaster::connect(&hosts.configs[0].0, largest + 64)?;
    let mut out = Vec::new();
    for (label, bytes) in payloads {
        let mut times_ms = Vec::new();
        for _ in 0..versions {
            *version += 1;
            let message = WeightsMessage {
                version: *version,
                updates: *version,
                global_iteration: 0,
                safetensors: bytes,
            };
            let published = SystemTime::now();
            broadcaster.publish_weights(&message)?;
            let mut seen = [false; ACTOR_HOSTS];
            let mut last = published;
            let deadline = Instant::now() + Duration::from_secs(120);
            while seen.iter().any(|s| !s) {
                let left = deadline.saturating_duration_since(Instant::now());
                let (host, v, at) = arrivals.recv_timeout(left).with_context(|| {
                    format!("version {} ({label}) reached hosts {seen:?} only", *version)
                })?;
                if v == *version && !seen[host - 1] {
                    seen[host - 1] = true;
                    last = last.max(at);
                }
            }
            times_ms.push(last.duration_since(published)?.as_secs_f64() * 1e3);
            std::thread::sleep(Duration::from_millis(300));
        }
        let mut sorted = times_ms.clone();
        sorted.sort_by(f64::total_cmp);
        out.push(json!({
            "payload": label,
            "bytes": bytes.len(),
            "hosts": ACTOR_HOSTS,
            "ms_to_last_host": times_ms,
            "median_ms": sorted[sorted.len() / 2],
            "max_ms": sorted.last(),
        }));
    }
    stop.store(true, Ordering::Relaxed);
    for w in watchers {
        let _ = w.join();
    }
    Ok(out)
}

/// The payloads: the files as they are, and random bytes of each size.
fn weight_payloads(plan: &BenchPlan) -> Result<Vec<(String, Vec<u8>)>> {
    use rand::{RngCore, SeedableRng};
    let mut out = Vec::new();
    for f in &plan.weights_files {
        let bytes = std::fs::read(f).with_context(|| format!("reading {}", f.display()))?;
        let name = f
            .file_name()
            .map_or_else(String::new, |n| n.to_string_lossy().into_owned());
        out.push((format!("file {name}"), bytes));
    }
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    for &n in &plan.weights_sizes {
        let mut bytes = vec![0u8; n];
        rng.fill_bytes(&mut bytes);
        out.push((format!("{:.1} MB random", n as f64 / 1e6), bytes));
    }
    Ok(out)
}

/// Every measure once, on the links as they are now.
fn one_pass(
    hosts: &Hosts,
    running: &Running,
    plan: &BenchPlan,
    (messages, pool): (&Path, &[Transition]),
    payloads: &[(String, Vec<u8>)],
    version: &mut u64,
) -> Result<Value> {
    eprintln!(
        "opg-bridge bench: {} transitions through the bridge ...",
        plan.transitions
    );
    let h1 = (1, running.actor_bridges[0].1);
    let bridge = throughput(hosts, running, pool, plan.transitions, h1)?;
    eprintln!("opg-bridge bench: bridge {bridge}");
    let direct = throughput(hosts, running, pool, plan.transitions, (0, 0))?;
    eprintln!("opg-bridge bench: straight into replay on its host {direct}");
    let bytes = bridge["bytes"].as_u64().unwrap_or(0);
    let chunk = plan.config.bridge.batch_bytes as usize;
    let baseline = baseline_throughput(hosts, Transport::Tcp, messages, bytes, chunk)?;
    eprintln!("opg-bridge bench: TLS-over-TCP baseline {baseline}");
    let quic = baseline_throughput(hosts, Transport::Quic, messages, bytes, chunk)?;
    eprintln!("opg-bridge bench: QUIC baseline {quic}");
    let over = |b: &Value| {
        bridge["mb_per_s"].as_f64().unwrap_or(0.0) / b["mb_per_s"].as_f64().unwrap_or(f64::NAN)
    };
    eprintln!("opg-bridge bench: weights to {ACTOR_HOSTS} hosts ...");
    let weights = weights_latency(hosts, payloads, plan.versions, version)?;
    eprintln!("opg-bridge bench: weights {}", Value::from(weights.clone()));
    Ok(json!({
        "bridge": bridge,
        "tls_baseline": baseline,
        "bridge_over_baseline": over(&baseline),
        "quic_baseline": quic,
        "bridge_over_quic_baseline": over(&quic),
        "replay_on_its_host": direct,
        "bridge_over_replay_on_its_host": bridge["transitions_per_s"].as_f64().unwrap_or(0.0)
            / direct["transitions_per_s"].as_f64().unwrap_or(f64::NAN),
        "weights": weights,
    }))
}

/// Runs the whole benchmark.
pub fn run(plan: &BenchPlan) -> Result<Value> {
    let hosts = Hosts::make(plan)?;
    if let Some(why) = &hosts.loopback_because {
        eprintln!(
            "opg-bridge bench: no network namespaces here ({why}): the hosts meet on loopback"
        );
    }
    let messages = match &plan.messages {
        Some(m) => m.clone(),
        None => export_messages(&hosts)?,
    };
    let pool = opg_replay::bench::load_messages(&messages)?;
    let payloads = weight_payloads(plan)?;
    let running = start_hosts(&hosts)?;
    let mut version = 0;
    let unshaped = one_pass(
        &hosts,
        &running,
        plan,
        (&messages, &pool),
        &payloads,
        &mut version,
    )?;
    let shaped = match (&hosts.network, plan.netem.trim()) {
        (_, "") => json!({"not_measured": "no netem asked for"}),
        (None, _) => json!({"not_measured": "no network namespaces"}),
        (Some(net), netem) => match net.shape(netem) {
            Ok(()) => {
                eprintln!("opg-bridge bench: links shaped with netem {netem}");
                let mut pass = one_pass(
                    &hosts,
                    &running,
                    plan,
                    (&messages, &pool),
                    &payloads,
                    &mut version,
                )?;
                pass["netem"] = netem.into();
                pass
            }
            Err(why) => {
                eprintln!("opg-bridge bench: netem not available here: {why}");
                json!({"not_measured": format!("netem not available: {why}"), "netem": netem})
            }
        },
    };
    let peak_rss_mb = json!({
        "learner_host": opg_common::memory::peak_rss_mb_of(&running.learner_bridge.pid()),
        "actor_hosts": running.actor_bridges.iter()
            .map(|(b, _)| opg_common::memory::peak_rss_mb_of(&b.pid()))
            .collect::<Vec<_>>(),
        "replay": opg_common::memory::peak_rss_mb_of(&running.replay.pid()),
    });
    let sample = pool.first().context("no transitions")?;
    Ok(json!({
        "hosts": {
            "learner_host": 1,
            "actor_hosts": ACTOR_HOSTS,
            "links": if hosts.network.is_some() { "veth pairs between network namespaces" } else { "loopback" },
            "loopback_because": hosts.loopback_because,
        },
        "transitions": {
            "source": if plan.messages.is_some() { "given file (opg-actor export-wire)" } else { "opg-actor export-wire" },
            "distinct": pool.len(),
            "heightmap_side": sample.meta.side,
        },
        "bridge_settings": {
            "batch_bytes": plan.config.bridge.batch_bytes,
            "linger_ms": plan.config.bridge.linger_ms,
            "credit_batches": plan.config.bridge.credit_batches,
            // What every QUIC socket here (the bridges' and the QUIC baseline's) receives into.
            "udp_receive_buffer_bytes": crate::link::udp_receive_buffer_default(),
        },
        "unshaped": unshaped,
        "shaped": shaped,
        "bridge_peak_rss_mb": peak_rss_mb,
    }))
}

/// Real transitions for the bench: `opg-actor export-wire` on the bench's configuration.
fn export_messages(hosts: &Hosts) -> Result<PathBuf> {
    let out = hosts.dir.path().join("transitions.wire");
    eprintln!("opg-bridge bench: simulating 64 transitions (opg-actor export-wire) ...");
    let status = Command::new(hosts.sibling("opg-actor"))
        .arg("export-wire")
        .args(hosts.config_arg(0))
        .args(["--count", "64", "--out"])
        .arg(&out)
        .stdout(Stdio::null())
        .status()
        .context("running opg-actor export-wire (build it: cargo build --release --workspace)")?;
    if !status.success() {
        bail!("opg-actor export-wire failed ({status})");
    }
    Ok(out)
}
