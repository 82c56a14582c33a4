//! The launcher's supervision (ARCHITECTURE §2): replay, learner and N actors as child processes with
//! per-process logs, restarts with back-off up to a limit, children reaped (tokio waits on each,
//! which is waitpid — iceoryx2 cannot see an unreaped zombie as dead), a live progress line,
//! and an orderly stop: actors first, then the bridge, then the learner (final checkpoint),
//! then replay (snapshot).
//!
//! Across hosts ([`HostPlan`], ARCHITECTURE §8) the learner host adds a bridge listening for
//! actor hosts, and an actor host runs only a bridge and its actors, whose ids carry the host
//! index the bridge was given on joining.
//!
//! Each child leads a process group of its own, so a terminal's Ctrl-C reaches the launcher
//! alone and the stop order holds; each asks the kernel to SIGTERM it should the launcher die
//! (`opg_ipc::shutdown`). A restart waits for its ready line on a task of its own — the loop
//! goes on watching and restarting the others — and a child silent past the ready timeout is
//! killed. Restart limits count a streak, which a stable uptime ends.

use std::collections::VecDeque;
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::Stdio;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::Context;
use opg_common::config::Config;
use serde_json::Value;
use tokio::io::{AsyncBufReadExt, AsyncWriteExt, BufReader};
use tokio::process::{Child, Command};
use tokio::sync::mpsc;

/// The OpenMP variable the children get as `PASSIVE` unless the launcher's environment sets it.
/// libtorch's OpenMP threads otherwise spin after each parallel region (GNU OpenMP's active
/// wait), and with more processes than cores the spinning takes the time the actors and the
/// other libtorch pool need: `opg-learner bench` beside two busy processes on the 2-core machine
/// gave 1.80 updates/s with the default and 2.77 with `PASSIVE`.
pub const OMP_WAIT_POLICY: &str = "OMP_WAIT_POLICY";

/// Supervision limits.
#[derive(Debug, Clone, Copy)]
pub struct Limits {
    /// Restarts allowed per process before the launcher gives up.
    pub max_restarts: u32,
    /// First restart delay; doubles per restart up to `max_backoff`.
    pub first_backoff: Duration,
    /// Longest restart delay.
    pub max_backoff: Duration,
    /// How long a process may take to print its ready line.
    pub ready_timeout: Duration,
    /// How long a process may take to stop after SIGTERM before it is killed.
    pub stop_timeout: Duration,
    /// Uptime after which a process's restart streak starts again from zero.
    pub stable_uptime: Duration,
}

impl Default for Limits {
    fn default() -> Self {
        Limits {
            max_restarts: 5,
            first_backoff: Duration::from_secs(1),
            max_backoff: Duration::from_secs(30),
            ready_timeout: Duration::from_secs(300),
            stop_timeout: Duration::from_secs(120),
            stable_uptime: Duration::from_secs(600),
        }
    }
}

/// Which process.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Role {
    /// `opg-replay serve`.
    Replay,
    /// `opg-learner train`.
    Learner,
    /// `opg-actor --actor-id N`.
    Actor(u32),
    /// `opg-actor --evaluator`: the learning curve.
    Evaluator,
    /// `opg-bridge`: this host's end of the link between hosts.
    Bridge,
}

impl Role {
    /// Name for logs and messages.
    pub fn name(self) -> String {
        match self {
            Role::Replay => "replay".into(),
            Role::Learner => "learner".into(),
            Role::Actor(i) => format!("actor-{i}"),
            Role::Evaluator => "evaluator".into(),
            Role::Bridge => "bridge".into(),
        }
    }

    /// Where the process stands in the stop order: the actors and the evaluator first (they
    /// produce), then the bridge (it hands on what they produced), then the learner (its
    /// final checkpoint), then replay (its snapshot then holds all the learner trained on).
    fn stop_stage(self) -> u8 {
        match self {
            Role::Actor(_) | Role::Evaluator => 0,
            Role::Bridge => 1,
            Role::Learner => 2,
            Role::Replay => 3,
        }
    }

    /// Whether the run stops when this process runs out of restarts. The evaluator only draws
    /// the learning curve: without it, training goes on.
    pub fn critical(self) -> bool {
        !matches!(self, Role::Evaluator)
    }
}

/// One supervised process.
struct Process {
    role: Role,
    state: State,
    restarts: Restarts,
    metrics: Option<SocketAddr>,
    last_line: Option<Value>,
    ready_line: Option<Value>,
}

/// Where a process is in its life.
enum State {
    /// Not running: waiting for its restart time, or (`None`) left stopped.
    Stopped { restart_at: Option<Instant> },
    /// Started and waiting for its ready line, on a task of its own so that the loop goes on
    /// restarting and watching the others meanwhile.
    Starting(tokio::task::JoinHandle<anyhow::Result<Started>>),
    /// Ready since `since`.
    Running {
        child: Child,
        lines: mpsc::UnboundedReceiver<String>,
        since: Instant,
    },
}

/// A child that printed its ready line.
struct Started {
    child: Child,
    lines: mpsc::UnboundedReceiver<String>,
    metrics: Option<SocketAddr>,
    line: Value,
}

/// A process's restarts: all of them, and the current streak, which the limit and the back-off
/// read. A process that stays up for [`Limits::stable_uptime`] ends its streak, so a run of
/// days is not stopped by five unrelated crashes spread over it.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Restarts {
    /// Every restart of this launch.
    pub total: u32,
    /// Restarts since the process last stayed up for the stable uptime.
    pub streak: u32,
}

impl Restarts {
    /// Counts a restart; returns the back-off before it, and whether the streak is past
    /// `max_restarts`.
    pub fn count(&mut self, limits: &Limits) -> (Duration, bool) {
        self.total += 1;
        self.streak += 1;
        let delay = limits
            .first_backoff
            .saturating_mul(1 << (self.streak - 1).min(16))
            .min(limits.max_backoff);
        (delay, self.streak > limits.max_restarts)
    }

    /// Notes that the process has been up for `uptime`: long enough ends the streak.
    pub fn note_uptime(&mut self, uptime: Duration, limits: &Limits) {
        if uptime >= limits.stable_uptime {
            self.streak = 0;
        }
    }
}

/// Where a run lives and what runs in it.
#[derive(Debug, Clone)]
pub struct Plan {
    /// Folder of the binaries.
    pub bin_dir: PathBuf,
    /// The run directory.
    pub run_dir: PathBuf,
    /// The resolved config file the children read.
    pub config_file: PathBuf,
    /// Actor count.
    pub actors: u32,
    /// Stop at this global iteration.
    pub max_iterations: Option<u64>,
    /// Stop once the launch has run this long.
    pub max_duration: Option<Duration>,
    /// Limits.
    pub limits: Limits,
    /// This host's part in the run.
    pub hosts: HostPlan,
    /// Added to each local actor's index for its actor id: 0 on the learner host, the host
    /// index `<< 16` on an actor host (known once its bridge has joined).
    pub actor_id_base: u32,
}

/// This host's part in a run.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum HostPlan {
    /// Everything on this machine: replay, learner, evaluator and the actors.
    Single,
    /// The learner host: the same, and a bridge listening for actor hosts.
    Learner {
        /// Endpoint the bridge listens on.
        listen: String,
        /// This host's certificate files.
        tls_dir: PathBuf,
    },
    /// An actor host: a bridge joined to the learner host, and the actors.
    Actors {
        /// The learner host's endpoint.
        connect: String,
        /// This host's certificate files.
        tls_dir: PathBuf,
        /// This host's name in the run.
        host: String,
    },
}

impl HostPlan {
    /// The processes of this host, in start order: the learner needs replay, the bridge the
    /// learner's broadcasts, the actors the learner's (or the bridge's) first weights.
    fn roles(&self, actors: u32, evaluator: bool) -> Vec<Role> {
        let actors = (0..actors).map(Role::Actor);
        match self {
            HostPlan::Actors { .. } => std::iter::once(Role::Bridge).chain(actors).collect(),
            HostPlan::Single | HostPlan::Learner { .. } => [Role::Replay, Role::Learner]
                .into_iter()
                .chain(matches!(self, HostPlan::Learner { .. }).then_some(Role::Bridge))
                .chain(actors)
                .chain(evaluator.then_some(Role::Evaluator))
                .collect(),
        }
    }
}

impl Plan {
    fn learner_dir(&self) -> PathBuf {
        self.run_dir.join("learner")
    }

    fn command(&self, role: Role) -> Command {
        let (bin, args): (&str, Vec<String>) = match role {
            Role::Replay => (
                "opg-replay",
                vec![
                    "serve".into(),
                    "--run-dir".into(),
                    self.run_dir.join("replay").display().to_string(),
                ],
            ),
            Role::Learner => {
                let dir = self.learner_dir();
                let mut args = vec![
                    "train".into(),
                    "--run-dir".into(),
                    dir.display().to_string(),
                ];
                // A restarted or resumed learner continues from its newest checkpoint.
                if dir.join("checkpoints").join("latest").is_file() {
                    args.push("--resume".into());
                    args.push(dir.display().to_string());
                }
                ("opg-learner", args)
            }
            Role::Actor(i) => (
                "opg-actor",
                vec!["--actor-id".into(), (self.actor_id_base | i).to_string()],
            ),
            Role::Bridge => {
                let mut args: Vec<String> = match &self.hosts {
                    HostPlan::Actors {
                        connect,
                        tls_dir,
                        host,
                    } => vec![
                        "actors".into(),
                        "--connect".into(),
                        connect.clone(),
                        "--tls-dir".into(),
                        tls_dir.display().to_string(),
                        "--host".into(),
                        host.clone(),
                        "--actors".into(),
                        self.actors.to_string(),
                        "--run-dir".into(),
                        self.run_dir.display().to_string(),
                    ],
                    HostPlan::Learner { listen, tls_dir } => vec![
                        "learner".into(),
                        "--listen".into(),
                        listen.clone(),
                        "--tls-dir".into(),
                        tls_dir.display().to_string(),
                        "--run-dir".into(),
                        self.run_dir.join("bridge").display().to_string(),
                    ],
                    HostPlan::Single => Vec::new(),
                };
                args.shrink_to_fit();
                ("opg-bridge", args)
            }
            Role::Evaluator => (
                "opg-actor",
                vec![
                    "--evaluator".into(),
                    "--run-dir".into(),
                    self.run_dir.display().to_string(),
                ],
            ),
        };
        let mut c = Command::new(self.bin_dir.join(bin));
        c.arg("--config").arg(&self.config_file).args(args);
        if std::env::var_os(OMP_WAIT_POLICY).is_none() {
            c.env(OMP_WAIT_POLICY, "PASSIVE");
        }
        c
    }
}

/// What the progress line shows, from the processes' metrics.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Progress {
    /// Actions by all actors (learner's count).
    pub iteration: f64,
    /// Learner updates.
    pub updates: f64,
    /// Replay items.
    pub replay_items: f64,
    /// Last loss.
    pub loss: f64,
    /// T_g.
    pub t_g: f64,
    /// Attempts retrieved / failed, summed over actors.
    pub retrieved: f64,
    /// See `retrieved`.
    pub failed: f64,
    /// Highest weights version an actor uses, and the learner's.
    pub actor_version: f64,
    /// Learner's weights version.
    pub learner_version: f64,
    /// Actions of this host's actors (the most seen: a restarted actor counts from 0).
    pub local_actions: f64,
    /// Learner host: actor hosts connected, and actors alive on them.
    pub hosts_up: f64,
    /// See `hosts_up`.
    pub remote_actors: f64,
    /// Bridge batches received (learner host) or sent (actor host).
    pub batches: f64,
    /// Actor host: batches in flight.
    pub in_flight: f64,
    /// Actor host: weights version its actors are served.
    pub host_weights: f64,
}

/// Sums every series of `name` in a Prometheus text exposition.
pub fn metric_sum(text: &str, name: &str, label: Option<&str>) -> f64 {
    text.lines()
        .filter(|l| !l.starts_with('#'))
        .filter(|l| {
            l.strip_prefix(name)
                .is_some_and(|rest| rest.starts_with(' ') || rest.starts_with('{'))
        })
        .filter(|l| label.is_none_or(|lab| l.contains(lab)))
        .filter_map(|l| l.split_whitespace().last()?.parse::<f64>().ok())
        .sum()
}

fn scrape(addr: Option<SocketAddr>) -> String {
    addr.and_then(|a| opg_ipc::metrics::http_get(a, "/metrics").ok())
        .unwrap_or_default()
}

/// Starts `role`'s child and waits for its ready line, at most the ready timeout. A child that
/// exits first or stays silent is killed and reaped before the error returns.
async fn start_child(plan: Plan, role: Role, log_dir: PathBuf) -> anyhow::Result<Started> {
    let log_path = log_dir.join(format!("{}.log", role.name()));
    let log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&log_path)
        .with_context(|| format!("opening {}", log_path.display()))?;
    let mut child = plan
        .command(role)
        .stdout(Stdio::piped())
        .stderr(Stdio::from(log.try_clone()?))
        .stdin(Stdio::null())
        // A group of its own: a terminal's Ctrl-C (SIGINT to the foreground group) reaches only
        // the launcher, which then stops the children in order.
        .process_group(0)
        // Stop on their own should this launcher die without stopping them (SIGKILL).
        .env(
            opg_ipc::shutdown::EXIT_WITH_PARENT_ENV,
            std::process::id().to_string(),
        )
        .kill_on_drop(true)
        .spawn()
        .with_context(|| format!("starting {}", role.name()))?;
    let stdout = child.stdout.take().expect("piped");
    let (tx, mut lines) = mpsc::unbounded_channel();
    let mut log = tokio::fs::File::from_std(log);
    tokio::spawn(async move {
        let mut lines = BufReader::new(stdout).lines();
        while let Ok(Some(line)) = lines.next_line().await {
            let _ = log.write_all(format!("{line}\n").as_bytes()).await;
            let _ = tx.send(line);
        }
    });
    let deadline = tokio::time::Instant::now() + plan.limits.ready_timeout;
    let failure = loop {
        let line = match tokio::time::timeout_at(deadline, lines.recv()).await {
            Err(_) => {
                break format!(
                    "{} printed no ready line in {:?}; killed",
                    role.name(),
                    plan.limits.ready_timeout
                )
            }
            Ok(None) => {
                break format!(
                    "{} exited before it was ready (see {})",
                    role.name(),
                    log_path.display()
                )
            }
            Ok(Some(line)) => line,
        };
        if let Ok(v) = serde_json::from_str::<Value>(&line) {
            if v["ready"] == true {
                let metrics = v["metrics_addr"].as_str().and_then(|s| s.parse().ok());
                return Ok(Started {
                    child,
                    lines,
                    metrics,
                    line: v,
                });
            }
        }
    };
    let _ = child.kill().await;
    anyhow::bail!(failure)
}

impl Process {
    fn new(role: Role) -> Self {
        Process {
            role,
            state: State::Stopped { restart_at: None },
            restarts: Restarts::default(),
            metrics: None,
            last_line: None,
            ready_line: None,
        }
    }

    fn running(&self) -> bool {
        matches!(self.state, State::Running { .. })
    }

    fn ready(&mut self, started: Started) {
        self.metrics = started.metrics;
        self.ready_line = Some(started.line);
        self.state = State::Running {
            child: started.child,
            lines: started.lines,
            since: Instant::now(),
        };
    }

    /// After an exit or a failed start (`what`): counts a restart and schedules it after the
    /// back-off. Past the limit, a critical process gives the reason to stop the run; any
    /// other is left stopped and the run goes on.
    fn schedule_restart(&mut self, plan: &Plan, what: &str) -> Option<String> {
        let (delay, exhausted) = self.restarts.count(&plan.limits);
        let (name, max) = (self.role.name(), plan.limits.max_restarts);
        eprintln!(
            "opg-launch: {name} {what}; restart {} of {max} in {delay:?}",
            self.restarts.streak
        );
        self.state = State::Stopped {
            restart_at: Some(Instant::now() + delay),
        };
        if !exhausted {
            return None;
        }
        if self.role.critical() {
            return Some(format!("{name} exceeded {max} restarts"));
        }
        eprintln!("opg-launch: {name} exceeded {max} restarts; the run goes on without it");
        self.state = State::Stopped { restart_at: None };
        None
    }

    /// One look at the process: lines read, a stable uptime noted, an exit or the end of a
    /// start (ready or failed) handled, a due restart begun. Returns whether it became ready,
    /// and why to stop the run if it ran out of restarts.
    async fn step(&mut self, plan: &Plan, log_dir: &Path) -> (bool, Option<String>) {
        self.drain_lines();
        match &mut self.state {
            State::Running { child, since, .. } => {
                self.restarts.note_uptime(since.elapsed(), &plan.limits);
                match child.try_wait() {
                    Ok(Some(status)) => {
                        let what = format!("exited ({status})");
                        (false, self.schedule_restart(plan, &what))
                    }
                    _ => (false, None),
                }
            }
            State::Starting(task) if task.is_finished() => match task.await {
                Ok(Ok(started)) => {
                    self.ready(started);
                    eprintln!("opg-launch: {} restarted", self.role.name());
                    (true, None)
                }
                Ok(Err(e)) => (
                    false,
                    self.schedule_restart(plan, &format!("failed to start: {e:#}")),
                ),
                Err(e) => (
                    false,
                    self.schedule_restart(plan, &format!("start task failed: {e}")),
                ),
            },
            State::Starting(_) => (false, None),
            State::Stopped { restart_at } => {
                if restart_at.is_some_and(|t| Instant::now() >= t) {
                    let task = start_child(plan.clone(), self.role, log_dir.to_path_buf());
                    self.state = State::Starting(tokio::spawn(task));
                }
                (false, None)
            }
        }
    }

    fn drain_lines(&mut self) {
        if let State::Running { lines, .. } = &mut self.state {
            while let Ok(line) = lines.try_recv() {
                if let Ok(v) = serde_json::from_str::<Value>(&line) {
                    self.last_line = Some(v);
                }
            }
        }
    }

    /// Sends SIGTERM to a running child (the first half of [`Process::stop`], so that many can
    /// stop at once).
    fn ask_to_stop(&self) {
        if let State::Running { child, .. } = &self.state {
            if let Some(pid) = child.id() {
                let _ = nix::sys::signal::kill(
                    nix::unistd::Pid::from_raw(pid as i32),
                    nix::sys::signal::Signal::SIGTERM,
                );
            }
        }
    }

    /// SIGTERM, then SIGKILL after `timeout`; a start still under way is abandoned (its child,
    /// not yet ready, has nothing to save and is killed).
    async fn stop(&mut self, timeout: Duration) -> Option<std::process::ExitStatus> {
        self.ask_to_stop();
        let state = std::mem::replace(&mut self.state, State::Stopped { restart_at: None });
        let (mut child, mut lines) = match state {
            State::Running { child, lines, .. } => (child, lines),
            State::Starting(task) => {
                task.abort();
                let _ = task.await;
                return None;
            }
            State::Stopped { .. } => return None,
        };
        let status = match tokio::time::timeout(timeout, child.wait()).await {
            Ok(s) => s.ok(),
            Err(_) => {
                tracing::warn!(
                    "{} did not stop in {timeout:?}; killing it",
                    self.role.name()
                );
                let _ = child.kill().await;
                child.wait().await.ok()
            }
        };
        // The last lines (the learner's summary) are read after the exit, until the pipe
        // closes.
        let drain = async {
            while let Some(line) = lines.recv().await {
                if let Ok(v) = serde_json::from_str::<Value>(&line) {
                    self.last_line = Some(v);
                }
            }
        };
        let _ = tokio::time::timeout(Duration::from_secs(5), drain).await;
        let status_text = status.map_or("unknown status".into(), |s| s.to_string());
        eprintln!("opg-launch: {} stopped ({status_text})", self.role.name());
        status
    }
}

/// How the launch ended.
#[derive(Debug, Clone)]
pub struct Outcome {
    /// Final progress.
    pub progress: Progress,
    /// The learner's summary line.
    pub learner_summary: Option<Value>,
    /// Replay's summary line (written after its final snapshot).
    pub replay_summary: Option<Value>,
    /// The bridge's summary line.
    pub bridge_summary: Option<Value>,
    /// Restarts, per process.
    pub restarts: Vec<(String, u32)>,
    /// Why it stopped.
    pub reason: String,
}

fn human_eta(seconds: f64) -> String {
    if !seconds.is_finite() {
        return "–".into();
    }
    let s = seconds as u64;
    format!("{}:{:02}:{:02}", s / 3600, (s / 60) % 60, s % 60)
}

/// Runs the plan until `shutdown`, `max_iterations`, or a process exceeding its restarts.
pub async fn supervise(
    plan: &Plan,
    config: &Config,
    shutdown: Arc<AtomicBool>,
) -> anyhow::Result<Outcome> {
    let launched = Instant::now();
    let log_dir = plan.run_dir.join("logs");
    std::fs::create_dir_all(&log_dir)?;
    let mut plan = plan.clone();
    let mut procs: Vec<Process> = plan
        .hosts
        .roles(plan.actors, config.eval.every_iterations > 0)
        .into_iter()
        .map(Process::new)
        .collect();
    // The first start is in order, each process ready before the next begins.
    for p in procs.iter_mut() {
        if shutdown.load(Ordering::Relaxed) {
            break;
        }
        match start_child(plan.clone(), p.role, log_dir.clone()).await {
            Ok(started) => {
                p.ready(started);
                if let (Role::Bridge, HostPlan::Actors { host, .. }) = (p.role, &plan.hosts) {
                    // The actors' ids carry the index the learner host gave this host.
                    let index = p.ready_line.as_ref().and_then(|v| v["host_index"].as_u64());
                    let index = u16::try_from(index.unwrap_or(0)).unwrap_or(0);
                    anyhow::ensure!(index > 0, "the bridge reported no host index");
                    plan.actor_id_base = u32::from(index) << 16;
                    eprintln!("opg-launch: host {host} joined the learner host as host {index}");
                }
                eprintln!(
                    "opg-launch: {} ready, metrics at http://{}/metrics",
                    p.role.name(),
                    p.metrics.map_or("?".into(), |a| a.to_string())
                );
            }
            // Training needs every other process; the evaluator it can restart later.
            Err(e) if !p.role.critical() => {
                let _ = p.schedule_restart(&plan, &format!("failed to start: {e:#}"));
            }
            Err(e) => {
                stop_in_order(&mut procs, plan.limits.stop_timeout).await;
                return Err(e);
            }
        }
    }
    write_targets(&plan.run_dir, &procs_snapshot(&procs), &config.run.name);

    let plan = &plan;
    let mut ticker = tokio::time::interval(Duration::from_millis(500));
    let mut watch = Watch::new();
    let reason = loop {
        ticker.tick().await;
        if shutdown.load(Ordering::Relaxed) {
            break "signal".to_string();
        }
        let (restarted, give_up) = restart_exited(&mut procs, plan, &log_dir).await;
        if restarted {
            write_targets(&plan.run_dir, &procs_snapshot(&procs), &config.run.name);
        }
        if let Some(why) = give_up {
            break why;
        }
        watch.scrape(&procs);
        if let Some(k) = plan.max_iterations {
            if watch.progress.iteration >= k as f64 {
                break format!("reached {k} iterations");
            }
        }
        if let Some(limit) = plan.max_duration {
            if launched.elapsed() >= limit {
                break format!(
                    "reached the {} time limit",
                    crate::launch::human_duration(limit)
                );
            }
        }
        watch.print(plan);
    };

    eprintln!("opg-launch: stopping ({reason}): actors, then the bridge, then the learner (final checkpoint), then replay (snapshot)");
    let learner_status = stop_in_order(&mut procs, plan.limits.stop_timeout).await;
    let last_line = |role: Role, key: &str| {
        find(&procs, role)
            .and_then(|p| p.last_line.clone())
            .filter(|v| v.get(key).is_some())
    };
    let learner_summary = last_line(Role::Learner, "checkpoint");
    let replay_summary = last_line(Role::Replay, "snapshot_bytes");
    let bridge_summary = last_line(Role::Bridge, "bridge");
    if let Some(s) = learner_status {
        if !s.success() {
            eprintln!("opg-launch: the learner exited with {s} while stopping");
        }
    }
    Ok(Outcome {
        progress: watch.progress,
        learner_summary,
        replay_summary,
        bridge_summary,
        restarts: procs
            .iter()
            .map(|p| (p.role.name(), p.restarts.total))
            .collect(),
        reason,
    })
}

/// The process of `role`, if this host runs one.
fn find(procs: &[Process], role: Role) -> Option<&Process> {
    procs.iter().find(|p| p.role == role)
}

/// Stops the processes stage by stage ([`Role::stop_stage`]); within a stage all at once
/// (each actor finishes its action first). Returns the learner's exit status.
async fn stop_in_order(
    procs: &mut [Process],
    timeout: Duration,
) -> Option<std::process::ExitStatus> {
    let mut learner_status = None;
    for stage in 0..=3 {
        for p in procs.iter().filter(|p| p.role.stop_stage() == stage) {
            p.ask_to_stop();
        }
        for p in procs.iter_mut().filter(|p| p.role.stop_stage() == stage) {
            let status = p.stop(timeout).await;
            if p.role == Role::Learner {
                learner_status = status;
            }
        }
    }
    learner_status
}

/// One look at every process (see [`Process::step`]). Returns whether any became ready again,
/// and why to give up when a critical one ran out of restarts.
async fn restart_exited(
    procs: &mut [Process],
    plan: &Plan,
    log_dir: &Path,
) -> (bool, Option<String>) {
    let mut give_up = None;
    let mut restarted = false;
    for p in procs.iter_mut() {
        let (ready, why) = p.step(plan, log_dir).await;
        restarted |= ready;
        give_up = give_up.or(why);
    }
    (restarted, give_up)
}

/// The run's progress as the children's metrics show it, and the progress line.
struct Watch {
    progress: Progress,
    started: Instant,
    last_print: Instant,
    /// (when, iteration, updates) over the last 30 s: the rates.
    history: VecDeque<(Instant, f64, f64)>,
    /// The last 100 attempts' results.
    recent: VecDeque<bool>,
    /// Retrieved and failed attempts at the last look.
    last_attempts: (f64, f64),
}

impl Watch {
    fn new() -> Self {
        Watch {
            progress: Progress::default(),
            started: Instant::now(),
            last_print: Instant::now() - Duration::from_secs(10),
            history: VecDeque::new(),
            recent: VecDeque::new(),
            last_attempts: (0.0, 0.0),
        }
    }

    /// Reads the learner's, replay's and actors' metrics into the progress.
    fn scrape(&mut self, procs: &[Process]) {
        let progress = &mut self.progress;
        let of = |role: Role| {
            find(procs, role).map_or(String::new(), |p| scrape(p.metrics.filter(|_| p.running())))
        };
        let (learner, replay, bridge) = (of(Role::Learner), of(Role::Replay), of(Role::Bridge));
        if !bridge.is_empty() {
            progress.hosts_up = metric_sum(&bridge, "opg_bridge_host_up", None);
            progress.remote_actors = metric_sum(&bridge, "opg_bridge_actors_alive", None);
            progress.batches = metric_sum(&bridge, "opg_bridge_batches_total", None);
            progress.in_flight = metric_sum(&bridge, "opg_bridge_in_flight_batches", None);
            progress.host_weights = metric_sum(&bridge, "opg_bridge_weights_version", None);
        }
        if !learner.is_empty() {
            progress.iteration = metric_sum(&learner, "opg_learner_global_iteration", None);
            progress.updates = metric_sum(&learner, "opg_learner_updates_total", None);
            progress.loss = metric_sum(&learner, "opg_learner_loss", None);
            progress.t_g = metric_sum(&learner, "opg_learner_t_g", None);
            progress.learner_version = metric_sum(&learner, "opg_learner_weights_version", None);
        }
        if !replay.is_empty() {
            progress.replay_items = metric_sum(&replay, "opg_replay_items", None);
        }
        let (mut retrieved, mut failed, mut version, mut actions) = (0.0, 0.0, 0.0f64, 0.0);
        for p in procs.iter().filter(|p| matches!(p.role, Role::Actor(_))) {
            let text = scrape(p.metrics.filter(|_| p.running()));
            actions += metric_sum(&text, "opg_actor_actions_total", None);
            retrieved += metric_sum(&text, "opg_actor_attempts_total", Some("retrieved"));
            failed += metric_sum(&text, "opg_actor_attempts_total", Some("failed"));
            version = version.max(metric_sum(&text, "opg_actor_weights_version", None));
        }
        // Attempts since the last look, into the window of the last 100.
        let (dr, df) = (
            (retrieved - self.last_attempts.0).max(0.0),
            (failed - self.last_attempts.1).max(0.0),
        );
        self.last_attempts = (retrieved, failed);
        for _ in 0..df as usize {
            self.recent.push_back(false);
        }
        for _ in 0..dr as usize {
            self.recent.push_back(true);
        }
        while self.recent.len() > 100 {
            self.recent.pop_front();
        }
        progress.retrieved += dr;
        progress.failed += df;
        progress.actor_version = version;
        progress.local_actions = progress.local_actions.max(actions);
        if find(procs, Role::Learner).is_none() {
            // An actor host: its own actions are its progress.
            progress.iteration = progress.local_actions;
        }
        let now = Instant::now();
        self.history
            .push_back((now, progress.iteration, progress.updates));
        while self.history.len() > 2
            && now.duration_since(self.history[0].0) > Duration::from_secs(30)
        {
            self.history.pop_front();
        }
    }

    /// The progress line, every 2 s.
    fn print(&mut self, plan: &Plan) {
        let now = Instant::now();
        if now.duration_since(self.last_print) < Duration::from_secs(2) {
            return;
        }
        self.last_print = now;
        let progress = &self.progress;
        let (t0, i0, u0) = self.history[0];
        let dt = now.duration_since(t0).as_secs_f64().max(1e-3);
        let actions_per_s = (progress.iteration - i0) / dt;
        let updates_per_s = (progress.updates - u0) / dt;
        let recent = &self.recent;
        let success = if recent.is_empty() {
            "–".to_string()
        } else {
            format!(
                "{:.0}% of {}",
                100.0 * recent.iter().filter(|&&r| r).count() as f64 / recent.len() as f64,
                recent.len()
            )
        };
        let eta = plan.max_iterations.map(|k| {
            let left = (k as f64 - progress.iteration).max(0.0);
            let eta = if actions_per_s > 0.0 {
                human_eta(left / actions_per_s)
            } else {
                "–".into()
            };
            format!(" · ETA {eta}")
        });
        if let HostPlan::Actors { host, .. } = &plan.hosts {
            eprintln!(
                "[{}] actor host {host} · {:.0} actions ({:.2}/s) · success {} · {:.0} batches sent, {:.0} in flight · weights v{:.0}",
                human_eta(self.started.elapsed().as_secs_f64()),
                progress.local_actions,
                actions_per_s,
                success,
                progress.batches,
                progress.in_flight,
                progress.host_weights,
            );
            return;
        }
        let hosts = match &plan.hosts {
            HostPlan::Learner { .. } => format!(
                " · hosts {:.0} up, {:.0} remote actors",
                progress.hosts_up, progress.remote_actors
            ),
            _ => String::new(),
        };
        eprintln!(
            "[{}] iteration {:.0} · {:.2} actions/s · replay {:.0} · {:.0} updates ({:.1}/s) · loss {:.4} · T_g {:.3} · success {} · weights v{:.0}/v{:.0}{}{hosts}",
            human_eta(self.started.elapsed().as_secs_f64()),
            progress.iteration,
            actions_per_s,
            progress.replay_items,
            progress.updates,
            updates_per_s,
            progress.loss,
            progress.t_g,
            success,
            progress.actor_version,
            progress.learner_version,
            eta.unwrap_or_default()
        );
    }
}

fn procs_snapshot(procs: &[Process]) -> Vec<(String, Option<SocketAddr>)> {
    procs.iter().map(|p| (p.role.name(), p.metrics)).collect()
}

/// Writes `prometheus-targets.json` (Prometheus file service discovery) for the run.
fn write_targets(run_dir: &Path, procs: &[(String, Option<SocketAddr>)], run: &str) {
    let targets: Vec<Value> = procs
        .iter()
        .filter_map(|(name, addr)| {
            let addr = (*addr)?;
            let job = name.split('-').next().unwrap_or(name);
            Some(serde_json::json!({
                "targets": [addr.to_string()],
                "labels": {"job": format!("opg-{job}"), "process": name, "run": run}
            }))
        })
        .collect();
    let path = run_dir.join("prometheus-targets.json");
    let tmp = run_dir.join(".prometheus-targets.json.tmp");
    if std::fs::write(
        &tmp,
        serde_json::to_vec_pretty(&targets).unwrap_or_default(),
    )
    .is_ok()
    {
        let _ = std::fs::rename(&tmp, &path);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fake_plan(bin_dir: &Path, run_dir: &Path, limits: Limits) -> Plan {
        Plan {
            bin_dir: bin_dir.to_path_buf(),
            run_dir: run_dir.to_path_buf(),
            config_file: run_dir.join("config.toml"),
            actors: 1,
            max_iterations: None,
            max_duration: None,
            limits,
            hosts: HostPlan::Single,
            actor_id_base: 0,
        }
    }

    #[test]
    fn each_host_starts_its_processes_in_order_and_stops_them_producers_first() {
        let tls = PathBuf::from("tls");
        let learner = HostPlan::Learner {
            listen: "quic/127.0.0.1:7447".into(),
            tls_dir: tls.clone(),
        };
        let actors = HostPlan::Actors {
            connect: "quic/10.0.0.1:7447".into(),
            tls_dir: tls,
            host: "h1".into(),
        };
        use Role::*;
        assert_eq!(
            HostPlan::Single.roles(2, true),
            [Replay, Learner, Actor(0), Actor(1), Evaluator]
        );
        assert_eq!(learner.roles(1, false), [Replay, Learner, Bridge, Actor(0)]);
        assert_eq!(actors.roles(2, true), [Bridge, Actor(0), Actor(1)]);
        let mut by_stage = [Replay, Learner, Bridge, Actor(3), Evaluator];
        by_stage.sort_by_key(|r| r.stop_stage());
        assert_eq!(by_stage, [Actor(3), Evaluator, Bridge, Learner, Replay]);
        // An actor host's actors carry its index; the bridge is told its part.
        let dir = tempfile::tempdir().unwrap();
        let mut plan = fake_plan(dir.path(), dir.path(), Limits::default());
        plan.hosts = actors;
        plan.actor_id_base = 3 << 16;
        let args = |role| {
            let c = plan.command(role);
            c.as_std()
                .get_args()
                .map(|a| a.to_string_lossy().into_owned())
                .collect::<Vec<_>>()
        };
        assert!(args(Actor(1)).ends_with(&["--actor-id".into(), "196609".into()]));
        let bridge = args(Bridge);
        assert!(
            bridge.contains(&"actors".into()) && bridge.contains(&"h1".into()),
            "{bridge:?}"
        );
    }

    /// The tests that write scripts and start them hold this: a script written while another
    /// thread forks is open in that child until it execs, and running it then fails with
    /// "Text file busy".
    static SCRIPTS: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());

    /// Writes an executable shell script `name` into `dir`.
    fn script(dir: &Path, name: &str, body: &str) {
        use std::os::unix::fs::PermissionsExt;
        let path = dir.join(name);
        std::fs::write(&path, format!("#!/bin/sh\n{body}\n")).unwrap();
        std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o755)).unwrap();
    }

    #[test]
    fn a_restart_streak_ends_after_a_stable_uptime_and_backs_off_meanwhile() {
        let limits = Limits {
            max_restarts: 2,
            first_backoff: Duration::from_secs(1),
            max_backoff: Duration::from_secs(3),
            stable_uptime: Duration::from_secs(600),
            ..Limits::default()
        };
        let mut r = Restarts::default();
        assert_eq!(r.count(&limits), (Duration::from_secs(1), false));
        assert_eq!(r.count(&limits), (Duration::from_secs(2), false));
        // Up for less than the stable uptime: the streak goes on, and the third is one too many.
        r.note_uptime(Duration::from_secs(599), &limits);
        assert_eq!(r.count(&limits), (Duration::from_secs(3), true));
        // Up long enough: the streak starts again, the total stays.
        r.note_uptime(Duration::from_secs(600), &limits);
        assert_eq!(r.count(&limits), (Duration::from_secs(1), false));
        assert_eq!(
            r,
            Restarts {
                total: 4,
                streak: 1
            }
        );
    }

    #[tokio::test]
    async fn a_child_that_never_reports_ready_is_killed_at_the_ready_timeout() {
        let _scripts = SCRIPTS.lock().await;
        let dir = tempfile::tempdir().unwrap();
        let pid_file = dir.path().join("pid");
        script(
            dir.path(),
            "opg-replay",
            &format!("echo $$ > {}\nexec sleep 1000", pid_file.display()),
        );
        let limits = Limits {
            ready_timeout: Duration::from_millis(1500),
            ..Limits::default()
        };
        let plan = fake_plan(dir.path(), dir.path(), limits);
        let begun = Instant::now();
        let e = start_child(plan, Role::Replay, dir.path().to_path_buf())
            .await
            .err()
            .expect("no ready line, no start");
        assert!(e.to_string().contains("printed no ready line"), "{e}");
        assert!(begun.elapsed() < Duration::from_secs(10));
        let pid: i32 = std::fs::read_to_string(&pid_file)
            .unwrap()
            .trim()
            .parse()
            .unwrap();
        // Killed and reaped: the pid is gone (a zombie would still answer signal 0).
        let alive = nix::sys::signal::kill(nix::unistd::Pid::from_raw(pid), None).is_ok();
        assert!(!alive, "the silent child {pid} still runs");
    }

    #[tokio::test]
    async fn restarts_go_on_while_another_process_is_slow_to_start() {
        let _scripts = SCRIPTS.lock().await;
        let dir = tempfile::tempdir().unwrap();
        let starts = dir.path().join("actor-starts");
        for name in ["opg-replay", "opg-learner"] {
            script(dir.path(), name, "echo '{\"ready\":true}'\nexec sleep 1000");
        }
        // The evaluator fails its first start at once and then never gets ready; the actor is
        // ready, then exits at once, every time.
        let tried = dir.path().join("evaluator-tried");
        script(
            dir.path(),
            "opg-actor",
            &format!(
                "case \"$*\" in *--evaluator*)\n\
                 [ -e {tried} ] && exec sleep 1000\ntouch {tried}; exit 1;;\nesac\n\
                 echo start >> {}\necho '{{\"ready\":true}}'\nexit 1",
                starts.display(),
                tried = tried.display(),
            ),
        );
        let limits = Limits {
            max_restarts: 1000,
            first_backoff: Duration::from_millis(10),
            max_backoff: Duration::from_millis(50),
            ready_timeout: Duration::from_secs(60),
            stop_timeout: Duration::from_secs(5),
            ..Limits::default()
        };
        let plan = fake_plan(dir.path(), dir.path(), limits);
        let mut config = Config::from_toml_str("", "test").unwrap();
        config.eval.every_iterations = 1; // an evaluator in the plan
        let shutdown = Arc::new(AtomicBool::new(false));
        let stop = shutdown.clone();
        let supervised = tokio::spawn({
            let plan = plan.clone();
            async move { supervise(&plan, &config, stop).await }
        });
        // The evaluator's restart waits for its ready line all this time, and the actor goes
        // on being restarted meanwhile (about one restart per 1.5 s: three looks apart).
        tokio::time::sleep(Duration::from_secs(10)).await;
        shutdown.store(true, Ordering::Relaxed);
        let outcome = supervised.await.unwrap().unwrap();
        let actor_starts = std::fs::read_to_string(&starts).unwrap().lines().count();
        assert!(
            actor_starts >= 4,
            "{actor_starts} actor starts in 10 s: {:?}",
            outcome.restarts
        );
    }

    #[test]
    fn children_get_a_passive_openmp_wait_unless_the_environment_sets_one() {
        let plan = fake_plan(Path::new("bin"), Path::new("run"), Limits::default());
        let set_by_user = std::env::var_os(OMP_WAIT_POLICY);
        for role in [Role::Replay, Role::Learner, Role::Actor(0), Role::Evaluator] {
            let command = plan.command(role);
            let value = command
                .as_std()
                .get_envs()
                .find(|(k, _)| *k == OMP_WAIT_POLICY)
                .and_then(|(_, v)| v);
            match &set_by_user {
                // The child inherits the user's value untouched.
                Some(_) => assert_eq!(value, None, "{}", role.name()),
                None => assert_eq!(value, Some("PASSIVE".as_ref()), "{}", role.name()),
            }
        }
    }
}
