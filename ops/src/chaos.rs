//! `opg-chaos`: a launch under fire (issue #19). Runs `opg-launch` for a given time while
//! SIGKILLing one of its processes every 30–60 s — an actor, replay, the learner, the evaluator,
//! or the launcher itself (then resumed with `--resume`) — and checks what an operator relies
//! on: training goes on after every kill (the learner's iteration and updates pass their values
//! at the kill), the learner never restarts behind its newest checkpoint and its checkpoints'
//! counts never go back, and at the end, after an orderly stop, every checkpoint and the replay
//! snapshot read back whole. It measures the recovery point: the transitions a killed replay
//! lost (items just before the kill against the items its snapshot restored).
//!
//! With `--across-hosts` the launch is a learner host (no actors of its own) and one actor host
//! on loopback, each with its own iceoryx2 namespace, joined over QUIC (ARCHITECTURE §8); the
//! victims add the learner host's bridge, the actor host's bridge, and the whole actor host —
//! its launcher and every child at once, as a machine that dies — started again after. All the
//! data comes from the actor host, so training that goes on after a kill shows the hosts joined
//! again.
//!
//! Victims come in shuffled rounds of every kind, so a 10-minute run (about 13 kills) kills each
//! at least twice (once or twice across hosts, where there are more kinds). Prints one JSON
//! report; exits 0 when every check passed.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use serde_json::{json, Value};

use opg_common::cli::ConfigArgs;

use crate::supervisor::metric_sum;

/// `opg-chaos`: SIGKILLs a launch's processes at random and checks that it recovers.
#[derive(Debug, clap::Parser)]
#[command(
    name = "opg-chaos",
    version,
    about = "Run opg-launch while SIGKILLing its processes at random; check recovery; print a JSON report"
)]
pub struct ChaosArgs {
    /// Configuration of the launch (periodic replay snapshots are turned on, every 10 s, if it
    /// has none: the recovery point is what they bound).
    #[command(flatten)]
    pub config: ConfigArgs,
    /// A fresh run directory.
    #[arg(long)]
    pub run_dir: PathBuf,
    /// How long to keep killing, minutes.
    #[arg(long, default_value_t = 10)]
    pub minutes: u64,
    /// Actor processes.
    #[arg(long, default_value_t = 2)]
    pub actors: u32,
    /// Seed of the victims and the gaps between kills.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Shortest gap between two kills, seconds.
    #[arg(long, default_value_t = 30)]
    pub min_gap_s: u64,
    /// Longest gap between two kills, seconds.
    #[arg(long, default_value_t = 60)]
    pub max_gap_s: u64,
    /// A learner host and an actor host (with the --actors) instead of one machine's launch.
    #[arg(long)]
    pub across_hosts: bool,
    /// The certificate script, for --across-hosts.
    #[arg(long, default_value = "ops/tls/make-certs.sh")]
    pub make_certs: PathBuf,
}

/// How long training may take to pass its pre-kill counts again after a kill.
const RECOVERY_TIMEOUT: Duration = Duration::from_secs(300);

/// What a killed replay may lose beyond its snapshot interval, seconds of inserts: those in
/// flight and those that arrived while the last snapshot was being written.
const RECOVERY_POINT_SLACK_S: f64 = 5.0;

/// What can be killed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Victim {
    Actor(u32),
    Replay,
    Learner,
    Evaluator,
    Launcher,
    /// The learner host's bridge.
    Bridge,
    /// The actor host's bridge.
    HostBridge,
    /// The actor host's launcher and all its children.
    ActorHost,
}

impl Victim {
    fn name(self) -> String {
        match self {
            Victim::Actor(i) => format!("actor-{i}"),
            Victim::Replay => "replay".into(),
            Victim::Learner => "learner".into(),
            Victim::Evaluator => "evaluator".into(),
            Victim::Launcher => "launcher".into(),
            Victim::Bridge => "bridge".into(),
            Victim::HostBridge => "actor-host-bridge".into(),
            Victim::ActorHost => "actor-host".into(),
        }
    }

    /// Whether it lives on the actor host (across hosts, the actors do).
    fn on_actor_host(self) -> bool {
        matches!(
            self,
            Victim::Actor(_) | Victim::HostBridge | Victim::ActorHost
        )
    }

    /// Whether process arguments `args` are this victim's (for the children, which all read
    /// the run's `config.toml`).
    fn matches(self, args: &[String]) -> bool {
        let has = |s: &str| args.iter().any(|a| a == s);
        let bin = args.first().map(String::as_str).unwrap_or("");
        match self {
            // Local index i: an actor host's ids carry its host index above the low 16 bits.
            Victim::Actor(i) => {
                bin.ends_with("opg-actor")
                    && args.windows(2).any(|w| {
                        w[0] == "--actor-id" && w[1].parse::<u32>().is_ok_and(|id| id & 0xFFFF == i)
                    })
            }
            Victim::Evaluator => bin.ends_with("opg-actor") && has("--evaluator"),
            Victim::Replay => bin.ends_with("opg-replay"),
            Victim::Learner => bin.ends_with("opg-learner"),
            Victim::Launcher => bin.ends_with("opg-launch"),
            Victim::Bridge | Victim::HostBridge => bin.ends_with("opg-bridge"),
            // Every process of the actor host.
            Victim::ActorHost => true,
        }
    }
}

/// The launch under test and where it lives.
struct Run {
    snapshot_interval_s: u64,
    bin_dir: PathBuf,
    run_dir: PathBuf,
    config_file: PathBuf,
    /// What the learner host's (or the one machine's) launch is given besides its run.
    role_args: Vec<String>,
    launcher: Child,
    launches: u32,
    /// Across hosts: the actor host.
    actor_host: Option<ActorHost>,
}

/// The actor host of a run across hosts.
struct ActorHost {
    run_dir: PathBuf,
    role_args: Vec<String>,
    launcher: Child,
    launches: u32,
}

/// Starts `opg-launch` on a run (the `index`-th launch: its log's name), leading its own
/// process group as in a terminal; `--resume` after the first when `resume`.
fn spawn_launch(
    bin_dir: &Path,
    (run_dir, config_file): (&Path, &Path),
    role_args: &[String],
    index: u32,
    resume: bool,
) -> anyhow::Result<Child> {
    use std::os::unix::process::CommandExt;
    // Beside the run: `<run>.launch-<index>.log` (the actor host's run is `<run>.h1`).
    let name = run_dir.file_name().unwrap_or_default().to_string_lossy();
    let log = run_dir.with_file_name(format!("{name}.launch-{index}.log"));
    let mut c = Command::new(bin_dir.join("opg-launch"));
    c.arg("--run-dir").arg(run_dir).args(role_args);
    if index > 1 && resume {
        c.arg("--resume");
    } else {
        c.arg("--config").arg(config_file);
    }
    c.stdout(Stdio::null())
        .stderr(std::fs::File::create(&log)?)
        .process_group(0)
        .spawn()
        .context("starting opg-launch")
}

impl Run {
    /// The launch after a killed launcher: `--resume`.
    fn resume(&mut self) -> anyhow::Result<()> {
        self.launches += 1;
        self.launcher = spawn_launch(
            &self.bin_dir,
            (&self.run_dir, &self.config_file),
            &self.role_args,
            self.launches,
            true,
        )?;
        Ok(())
    }

    /// The actor host started again on its run directory, as a machine that comes back.
    fn restart_actor_host(&mut self) -> anyhow::Result<()> {
        let h = self.actor_host.as_mut().context("no actor host")?;
        h.launches += 1;
        h.launcher = spawn_launch(
            &self.bin_dir,
            (&h.run_dir, &self.config_file),
            &h.role_args,
            h.launches,
            false,
        )?;
        Ok(())
    }

    /// The run directory whose `config.toml` the victim's processes read.
    fn run_dir_of(&self, victim: Victim) -> &Path {
        match &self.actor_host {
            Some(h) if victim.on_actor_host() => &h.run_dir,
            _ => &self.run_dir,
        }
    }

    /// Endpoints by process name, from the launcher's Prometheus targets file.
    fn endpoints(&self) -> HashMap<String, std::net::SocketAddr> {
        let text = std::fs::read_to_string(self.run_dir.join("prometheus-targets.json"))
            .unwrap_or_default();
        let v: Value = serde_json::from_str(&text).unwrap_or(Value::Null);
        v.as_array()
            .into_iter()
            .flatten()
            .filter_map(|t| {
                let name = t["labels"]["process"].as_str()?.to_string();
                Some((name, t["targets"][0].as_str()?.parse().ok()?))
            })
            .collect()
    }

    fn metric(&self, process: &str, name: &str) -> Option<f64> {
        let addr = *self.endpoints().get(process)?;
        let text = opg_ipc::metrics::http_get(addr, "/metrics").ok()?;
        text.contains(name).then(|| metric_sum(&text, name, None))
    }

    /// The learner's (global iteration, updates), when it answers.
    fn learner(&self) -> Option<(f64, f64)> {
        Some((
            self.metric("learner", "opg_learner_global_iteration")?,
            self.metric("learner", "opg_learner_updates_total")?,
        ))
    }

    /// (updates, global iteration) of the checkpoint `latest` names.
    fn latest_checkpoint(&self) -> Option<(u64, u64)> {
        let root = self.run_dir.join("learner/checkpoints");
        let name = std::fs::read_to_string(root.join("latest")).ok()?;
        let text = std::fs::read_to_string(root.join(name.trim()).join("state.json")).ok()?;
        let state: Value = serde_json::from_str(&text).ok()?;
        Some((
            state["updates"].as_u64()?,
            state["global_iteration"].as_u64()?,
        ))
    }

    /// Pids of this run's processes that `victim` designates.
    fn pids(&self, victim: Victim) -> Vec<u32> {
        if victim == Victim::Launcher {
            return vec![self.launcher.id()];
        }
        let config = self
            .run_dir_of(victim)
            .join("config.toml")
            .display()
            .to_string();
        // The actor host's launcher first, then its children, all at once.
        let launcher = match (&self.actor_host, victim) {
            (Some(h), Victim::ActorHost) => Some(h.launcher.id()),
            _ => None,
        };
        launcher
            .into_iter()
            .chain(
                processes()
                    .into_iter()
                    .filter(|(_, args)| args.contains(&config) && victim.matches(args))
                    .map(|(pid, _)| pid),
            )
            .collect()
    }

    /// The pids of the learner host's (or the one machine's) launched processes.
    fn children(&self) -> Vec<u32> {
        let config = self.run_dir.join("config.toml").display().to_string();
        processes()
            .into_iter()
            .filter(|(_, args)| args.contains(&config))
            .map(|(pid, _)| pid)
            .collect()
    }

    /// Whether any process of the run (under `run_dir`) still runs.
    fn any_child_left(&self, run_dir: &Path) -> bool {
        let config = run_dir.join("config.toml").display().to_string();
        processes().iter().any(|(_, args)| args.contains(&config))
    }

    /// Items the last restart of replay restored (its last ready line in its log).
    fn replay_restored(&self) -> Option<u64> {
        let log = std::fs::read_to_string(self.run_dir.join("logs/replay.log")).ok()?;
        log.lines()
            .rev()
            .filter_map(|l| serde_json::from_str::<Value>(l).ok())
            .find(|v| v["ready"] == true)?["restored"]
            .as_u64()
    }

    fn replay_starts(&self) -> usize {
        std::fs::read_to_string(self.run_dir.join("logs/replay.log"))
            .unwrap_or_default()
            .lines()
            .filter(|l| l.contains("\"ready\":true"))
            .count()
    }
}

/// Every process's pid and arguments, from `/proc`.
fn processes() -> Vec<(u32, Vec<String>)> {
    let Ok(entries) = std::fs::read_dir("/proc") else {
        return Vec::new();
    };
    entries
        .filter_map(|e| {
            let pid: u32 = e.ok()?.file_name().to_str()?.parse().ok()?;
            let raw = std::fs::read(format!("/proc/{pid}/cmdline")).ok()?;
            let args = raw
                .split(|&b| b == 0)
                .filter(|a| !a.is_empty())
                .map(|a| String::from_utf8_lossy(a).into_owned())
                .collect();
            Some((pid, args))
        })
        .collect()
}

/// Whether `pid` is gone for good: no longer in /proc. A SIGKILLed child whose parent died too
/// stays a zombie (its arguments empty, its pid alive to kill(2)) until init reaps it, and a
/// run started on the same namespace meanwhile would find it in use.
fn gone(pid: u32) -> bool {
    !Path::new(&format!("/proc/{pid}")).exists()
}

fn sigkill(pid: u32) {
    let _ = nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(pid as i32),
        nix::sys::signal::Signal::SIGKILL,
    );
}

fn wait_until(timeout: Duration, mut done: impl FnMut() -> bool) -> bool {
    let start = Instant::now();
    while start.elapsed() < timeout {
        if done() {
            return true;
        }
        std::thread::sleep(Duration::from_millis(500));
    }
    false
}

/// Runs the chaos run; returns the exit code.
pub fn run(args: &ChaosArgs) -> i32 {
    match chaos(args) {
        Ok(report) => {
            println!(
                "{}",
                serde_json::to_string_pretty(&report).expect("report serialises")
            );
            if report["passed"] == true {
                0
            } else {
                1
            }
        }
        Err(e) => {
            eprintln!("opg-chaos: {e:#}");
            1
        }
    }
}

fn chaos(args: &ChaosArgs) -> anyhow::Result<Value> {
    if args.run_dir.exists() {
        bail!(
            "--run-dir {} exists; give a fresh one",
            args.run_dir.display()
        );
    }
    if args.min_gap_s == 0 || args.max_gap_s < args.min_gap_s {
        bail!("--min-gap-s must be at least 1 and at most --max-gap-s");
    }
    let mut config = args.config.load()?;
    if config.replay.snapshot_interval_s == 0 {
        config.replay.snapshot_interval_s = 10;
    }
    let parent = args.run_dir.parent().unwrap_or(Path::new("."));
    std::fs::create_dir_all(parent)?;
    let config_file = args.run_dir.with_extension("toml");
    std::fs::write(&config_file, config.to_toml_string())?;
    let bin_dir = std::env::current_exe()?
        .parent()
        .context("binary folder")?
        .to_path_buf();
    let mut run = start(args, &config, bin_dir, config_file)?;
    let bridge_up = |run: &Run| !args.across_hosts || run.endpoints().contains_key("bridge");
    let expected = if args.across_hosts {
        3
    } else {
        args.actors as usize + 2
    } + usize::from(config.eval.every_iterations > 0);
    if !wait_until(Duration::from_secs(300), || {
        run.endpoints().len() == expected
            && bridge_up(&run)
            && run.learner().is_some_and(|(i, u)| u >= 3.0 && i > 0.0)
    }) {
        bail!("the launch did not come up and train within 300 s");
    }
    let mut victims: Vec<Victim> = (0..args.actors)
        .map(Victim::Actor)
        .chain([Victim::Replay, Victim::Learner, Victim::Launcher])
        .collect();
    if config.eval.every_iterations > 0 {
        victims.push(Victim::Evaluator);
    }
    if args.across_hosts {
        victims.extend([Victim::Bridge, Victim::HostBridge, Victim::ActorHost]);
    }
    let report = kill_at_random(&mut run, args, &victims);
    // However the kills went, the run stops in order and what it left is checked.
    let stopped = stop(&mut run);
    let (kills, failures) = report?;
    let mut failures = failures;
    if let Err(e) = stopped {
        failures.push(format!("{e:#}"));
    }
    let checks = final_checks(&run, &mut failures);
    let lost: Vec<u64> = kills
        .iter()
        .filter_map(|k| k["lost_transitions"].as_u64())
        .collect();
    let lost_s: Vec<f64> = kills
        .iter()
        .filter_map(|k| k["lost_seconds"].as_f64())
        .collect();
    Ok(json!({
        "passed": failures.is_empty(),
        "failures": failures,
        "minutes": args.minutes,
        "across_hosts": args.across_hosts,
        "seed": args.seed,
        "kills": kills,
        "recovery_point": {
            "snapshot_interval_s": config.replay.snapshot_interval_s,
            "replay_kills": lost.len(),
            "max_lost_transitions": lost.iter().max(),
            "max_lost_seconds_of_inserts": lost_s.iter().cloned().fold(None, |m: Option<f64>, x| Some(m.map_or(x, |m| m.max(x)))),
        },
        "final_checks": checks,
    }))
}

/// Starts the launch: one machine's, or across hosts the learner host (listening on a free
/// loopback port, no actors of its own) and then the actor host, with certificates made for
/// them beside the run.
fn start(
    args: &ChaosArgs,
    config: &opg_common::Config,
    bin_dir: PathBuf,
    config_file: PathBuf,
) -> anyhow::Result<Run> {
    let actors = args.actors.to_string();
    let (role_args, actor_host_args) = if args.across_hosts {
        let certs = args.run_dir.with_extension("certs");
        let status = Command::new("bash")
            .arg(&args.make_certs)
            .arg(&certs)
            .args(["learner=IP:127.0.0.1", "h1"])
            .stdout(Stdio::null())
            .status()
            .with_context(|| format!("running {}", args.make_certs.display()))?;
        if !status.success() {
            bail!("{} failed ({status})", args.make_certs.display());
        }
        let port = std::net::UdpSocket::bind("127.0.0.1:0")?
            .local_addr()?
            .port();
        let tls = |h: &str| certs.join(h).display().to_string();
        let learner: Vec<String> = ["--actors", "0", "--listen"]
            .map(String::from)
            .into_iter()
            .chain([
                format!("quic/127.0.0.1:{port}"),
                "--tls-dir".into(),
                tls("learner"),
            ])
            .collect();
        let host: Vec<String> = ["--role", "actors", "--actors", &actors, "--host", "h1"]
            .map(String::from)
            .into_iter()
            .chain(["--connect".into(), format!("quic/127.0.0.1:{port}")])
            .chain(["--tls-dir".into(), tls("h1")])
            .collect();
        (learner, Some(host))
    } else {
        (vec!["--actors".into(), actors], None)
    };
    let launcher = spawn_launch(&bin_dir, (&args.run_dir, &config_file), &role_args, 1, true)?;
    let mut run = Run {
        snapshot_interval_s: config.replay.snapshot_interval_s,
        bin_dir,
        run_dir: args.run_dir.clone(),
        config_file,
        role_args,
        launcher,
        launches: 1,
        actor_host: None,
    };
    if let Some(role_args) = actor_host_args {
        let run_dir = args.run_dir.with_extension("h1");
        let launcher = spawn_launch(
            &run.bin_dir,
            (&run_dir, &run.config_file),
            &role_args,
            1,
            false,
        )?;
        run.actor_host = Some(ActorHost {
            run_dir,
            role_args,
            launcher,
            launches: 1,
        });
    }
    Ok(run)
}

/// The kills, each with what it showed; and the failed checks.
type KillReport = (Vec<Value>, Vec<String>);

fn kill_at_random(
    run: &mut Run,
    args: &ChaosArgs,
    victims: &[Victim],
) -> anyhow::Result<KillReport> {
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(args.seed);
    let started = Instant::now();
    let until = Duration::from_secs(args.minutes * 60);
    let mut round: Vec<Victim> = Vec::new();
    let (mut kills, mut failures) = (Vec::new(), Vec::new());
    let mut newest_checkpoint = (0u64, 0u64);
    let recovery_point_s = run.snapshot_interval_s as f64 + RECOVERY_POINT_SLACK_S;
    while started.elapsed() < until {
        let gap = Duration::from_secs(rng.random_range(args.min_gap_s..=args.max_gap_s));
        let inserts_before = run.metric("replay", "opg_replay_inserts_total");
        let gap_started = Instant::now();
        std::thread::sleep(gap);
        if let Ok(Some(status)) = run.launcher.try_wait() {
            bail!("the launcher exited on its own ({status}); see its log");
        }
        if let Some(Ok(Some(status))) = run.actor_host.as_mut().map(|h| h.launcher.try_wait()) {
            bail!("the actor host's launcher exited on its own ({status}); see its log");
        }
        if round.is_empty() {
            round = victims.to_vec();
            round.shuffle(&mut rng);
        }
        let victim = round.pop().expect("refilled");
        let before = Before {
            started,
            inserts: inserts_before,
            gap_started,
            recovery_point_s,
        };
        let kill = kill_one(run, victim, &before, &mut newest_checkpoint);
        match kill {
            Ok((record, mut found)) => {
                eprintln!("opg-chaos: {record}");
                failures.append(&mut found);
                kills.push(record);
            }
            Err(e) => {
                failures.push(format!("killing {}: {e:#}", victim.name()));
                break;
            }
        }
    }
    Ok((kills, failures))
}

/// What a kill is measured against.
struct Before {
    /// When the chaos began.
    started: Instant,
    /// Replay's inserts when the gap before this kill began.
    inserts: Option<f64>,
    gap_started: Instant,
    /// The most seconds of inserts a killed replay may lose.
    recovery_point_s: f64,
}

/// Kills `victim`, waits for training to pass its pre-kill counts, and checks the counters.
fn kill_one(
    run: &mut Run,
    victim: Victim,
    before: &Before,
    newest_checkpoint: &mut (u64, u64),
) -> anyhow::Result<(Value, Vec<String>)> {
    let (started, inserts_before, gap_started) =
        (before.started, before.inserts, before.gap_started);
    let mut failures = Vec::new();
    let name = victim.name();
    let (iteration, updates) = run.learner().context("the learner does not answer")?;
    let checkpoint = run.latest_checkpoint();
    if let Some(c) = checkpoint {
        if c < *newest_checkpoint {
            failures.push(format!(
                "before killing {name}: latest checkpoint {c:?} is behind an earlier one {newest_checkpoint:?}"
            ));
        }
        *newest_checkpoint = c.max(*newest_checkpoint);
    }
    let items = run.metric("replay", "opg_replay_items");
    let inserts = run.metric("replay", "opg_replay_inserts_total");
    let replay_starts = run.replay_starts();
    let pids = run.pids(victim);
    if pids.is_empty() {
        bail!("no {name} process to kill");
    }
    // A killed launcher's children follow it (their parent-death signal); the relaunch
    // waits until they are gone for good.
    let children = if victim == Victim::Launcher {
        run.children()
    } else {
        Vec::new()
    };
    let at = started.elapsed().as_secs_f64();
    for pid in &pids {
        sigkill(*pid);
    }
    let killed = Instant::now();
    match victim {
        Victim::Launcher => {
            let _ = run.launcher.wait();
            if !wait_until(Duration::from_secs(120), || {
                !run.any_child_left(&run.run_dir) && children.iter().all(|&p| gone(p))
            }) {
                failures.push("children outlived the killed launcher by 120 s".into());
            }
            run.resume()?;
        }
        Victim::ActorHost => {
            if let Some(h) = run.actor_host.as_mut() {
                let _ = h.launcher.wait();
            }
            if !wait_until(Duration::from_secs(60), || pids.iter().all(|&p| gone(p))) {
                failures.push("the killed actor host's processes lingered 60 s".into());
            }
            run.restart_actor_host()?;
        }
        _ => {}
    }
    let recovered = wait_until(RECOVERY_TIMEOUT, || {
        run.learner()
            .is_some_and(|(i, u)| i > iteration && u > updates)
    });
    let mut record = json!({
        "victim": name,
        "at_s": (at * 10.0).round() / 10.0,
        "iteration_at_kill": iteration,
        "updates_at_kill": updates,
        "recovered_s": recovered.then(|| (killed.elapsed().as_secs_f64() * 10.0).round() / 10.0),
    });
    if !recovered {
        failures.push(format!(
            "training did not pass iteration {iteration} and update {updates} within {RECOVERY_TIMEOUT:?} of killing {name}"
        ));
    }
    // The learner restarts from its newest checkpoint, never from behind it.
    if let (Some((ckpt_updates, _)), Some((_, now_updates))) = (checkpoint, run.learner()) {
        if now_updates < ckpt_updates as f64 {
            failures.push(format!(
                "after killing {name}: the learner is at update {now_updates}, behind its checkpoint at {ckpt_updates}"
            ));
        }
    }
    if victim == Victim::Replay {
        let restarted = wait_until(Duration::from_secs(60), || {
            run.replay_starts() > replay_starts
        });
        match (restarted, items, run.replay_restored()) {
            (true, Some(items), Some(restored)) => {
                let lost = (items as u64).saturating_sub(restored);
                record["lost_transitions"] = json!(lost);
                // Inserts per second over the gap before the kill.
                if let (Some(a), Some(b)) = (inserts_before, inserts) {
                    let rate = (b - a) / gap_started.elapsed().as_secs_f64().max(1.0);
                    if rate > 0.0 {
                        let seconds = lost as f64 / rate;
                        record["lost_seconds"] = json!((seconds * 10.0).round() / 10.0);
                        if seconds > before.recovery_point_s {
                            failures.push(format!(
                                "killing replay lost {lost} transitions, {seconds:.1} s of inserts: more than the {} s recovery point",
                                before.recovery_point_s
                            ));
                        }
                    }
                }
            }
            _ => failures.push("replay did not report a restart with its restored items".into()),
        }
    }
    Ok((record, failures))
}

/// Ctrl-C to the launchers (each one's process group): the actor host's first, so that it
/// drains to the learner host, then the learner host's; and the orderly stops they bring.
fn stop(run: &mut Run) -> anyhow::Result<()> {
    if let Some(h) = run.actor_host.as_mut() {
        ctrl_c(&mut h.launcher, "the actor host's last launch")?;
    }
    ctrl_c(&mut run.launcher, "the last launch")
}

fn ctrl_c(launcher: &mut Child, what: &str) -> anyhow::Result<()> {
    let group = nix::unistd::Pid::from_raw(-(launcher.id() as i32));
    let _ = nix::sys::signal::kill(group, nix::sys::signal::Signal::SIGINT);
    let start = Instant::now();
    loop {
        if let Some(status) = launcher.try_wait()? {
            if !status.success() {
                bail!("{what} ended with {status} after Ctrl-C");
            }
            return Ok(());
        }
        if start.elapsed() > Duration::from_secs(300) {
            let _ = launcher.kill();
            bail!("{what} did not stop within 300 s of Ctrl-C");
        }
        std::thread::sleep(Duration::from_millis(200));
    }
}

/// Every checkpoint and the snapshot read back whole (`opg-learner check`, `opg-replay check`).
fn final_checks(run: &Run, failures: &mut Vec<String>) -> Value {
    let mut out = serde_json::Map::new();
    let config = run.run_dir.join("config.toml");
    for (bin, dir) in [("opg-learner", "learner"), ("opg-replay", "replay")] {
        let o = Command::new(run.bin_dir.join(bin))
            .arg("--config")
            .arg(&config)
            .args(["check", "--run-dir"])
            .arg(run.run_dir.join(dir))
            .output();
        let value = match o {
            Ok(o) => {
                if !o.status.success() {
                    failures.push(format!(
                        "{bin} check: {}",
                        String::from_utf8_lossy(&o.stderr).trim()
                    ));
                }
                serde_json::from_slice(&o.stdout).unwrap_or(Value::Null)
            }
            Err(e) => {
                failures.push(format!("{bin} check did not run: {e}"));
                Value::Null
            }
        };
        out.insert(dir.to_string(), value);
    }
    Value::Object(out)
}
