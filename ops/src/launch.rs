//! The `opg-launch` command line: checks the request (bad input exits 2 and touches nothing),
//! writes the resolved config into the run directory, cleans stale iceoryx2 resources and hands
//! over to the [`crate::supervisor`].

use std::path::PathBuf;

/// `--max-duration`'s parser, shared by every binary that takes a time budget.
pub use opg_common::cli::parse_duration;
use opg_common::cli::{ConfigArgs, EXIT_BAD_INPUT};
use opg_common::config::Config;
use opg_ipc::shutdown::shutdown_on_signals;

use crate::supervisor::{supervise, HostPlan, Limits, Plan};

/// The Prometheus scrape configuration written into each run directory.
pub const PROMETHEUS_YML: &str = include_str!("../monitoring/prometheus.yml");
/// The alert rules written beside it.
pub const ALERTS_YML: &str = include_str!("../monitoring/alerts.yml");

/// `opg-launch`: train OPG-Policy with N local actors.
#[derive(Debug, clap::Parser)]
#[command(
    name = "opg-launch",
    version,
    about = "Start replay, learner and N actors, supervise them, show progress"
)]
pub struct LaunchArgs {
    /// Configuration flags shared by every binary.
    #[command(flatten)]
    pub config: ConfigArgs,
    /// Number of actor processes on this host (0 only on a learner host with --listen).
    #[arg(long, default_value_t = 2, value_parser = clap::value_parser!(u32).range(0..=256))]
    pub actors: u32,
    /// This host's part: `learner` (replay, learner, evaluator and the actors; the default)
    /// or `actors` (only actors, sending to the learner host given by --connect).
    #[arg(long, value_enum, default_value_t = HostRole::Learner)]
    pub role: HostRole,
    /// Learner host: also accept actor hosts on this endpoint (TLS; loopback unless told
    /// otherwise: `--listen quic/0.0.0.0:7447` for every interface).
    #[arg(long, value_name = "ENDPOINT", num_args = 0..=1,
          default_missing_value = opg_ipc::bridge_protocol::DEFAULT_LISTEN)]
    pub listen: Option<String>,
    /// Actor host: the learner host's endpoint, e.g. `quic/10.0.0.1:7447`.
    #[arg(long, value_name = "ENDPOINT")]
    pub connect: Option<String>,
    /// Folder with this host's certificate files for the link between hosts (`ca.pem`,
    /// `host.pem`, `host.key`; ops/tls/make-certs.sh makes them).
    #[arg(long, value_name = "DIR")]
    pub tls_dir: Option<PathBuf>,
    /// Actor host: its name in the run (default: the machine's host name). A host that comes
    /// back under the same name keeps its actor ids.
    #[arg(long)]
    pub host: Option<String>,
    /// Run directory (logs, checkpoints, snapshots, curves). Default: runs/<run name>.
    #[arg(long)]
    pub run_dir: Option<PathBuf>,
    /// Continue the run in --run-dir from its last checkpoint and snapshot.
    #[arg(long)]
    pub resume: bool,
    /// Stop after this many global iterations.
    #[arg(long)]
    pub max_iterations: Option<u64>,
    /// Stop in order (final checkpoint, replay snapshot) once the launch has run this long,
    /// e.g. `2h`, `45m`, `1h30m`, `90s`; counted from this launch's start (a resumed run's
    /// earlier time does not count).
    #[arg(long, value_parser = parse_duration)]
    pub max_duration: Option<std::time::Duration>,
    /// Restarts allowed per process before the launch gives up.
    #[arg(long, default_value_t = 5)]
    pub max_restarts: u32,
}

/// A host's part in the run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum HostRole {
    /// Replay, the learner, the evaluator and actors (and, with --listen, a bridge).
    Learner,
    /// Actors and a bridge to the learner host.
    Actors,
}

/// The host plan the flags ask for, or why they do not make one.
fn host_plan(args: &LaunchArgs) -> Result<HostPlan, String> {
    let tls = |flag: &str| -> Result<PathBuf, String> {
        let dir = args
            .tls_dir
            .clone()
            .ok_or_else(|| format!("{flag} needs --tls-dir (links between hosts are TLS)"))?;
        opg_ipc::bridge_protocol::check_tls_dir(&dir)?;
        std::path::absolute(&dir).map_err(|e| format!("--tls-dir {}: {e}", dir.display()))
    };
    let endpoint = |flag: &str, e: &str| -> Result<(), String> {
        opg_ipc::bridge_protocol::check_endpoint(e).map_err(|why| format!("{flag}: {why}"))
    };
    match args.role {
        HostRole::Learner => {
            if args.connect.is_some() || args.host.is_some() {
                return Err("--connect and --host are for --role actors".into());
            }
            match &args.listen {
                None => {
                    if args.actors == 0 {
                        return Err("--actors 0: a run without --listen needs local actors".into());
                    }
                    if args.tls_dir.is_some() {
                        return Err("--tls-dir is for --listen or --role actors".into());
                    }
                    Ok(HostPlan::Single)
                }
                Some(listen) => {
                    endpoint("--listen", listen)?;
                    Ok(HostPlan::Learner {
                        listen: listen.clone(),
                        tls_dir: tls("--listen")?,
                    })
                }
            }
        }
        HostRole::Actors => {
            if args.listen.is_some() || args.resume || args.max_iterations.is_some() {
                return Err(
                    "--role actors takes neither --listen, --resume nor --max-iterations (the learner host keeps the run's state and counts; stop an actor host with Ctrl-C or --max-duration)"
                        .into(),
                );
            }
            if args.actors == 0 {
                return Err("--role actors needs --actors 1 or more".into());
            }
            let connect = args
                .connect
                .clone()
                .ok_or("--role actors needs --connect <learner host endpoint>")?;
            endpoint("--connect", &connect)?;
            let host = args.host.clone().unwrap_or_else(machine_name);
            if !opg_ipc::bridge_protocol::valid_host_name(&host) {
                return Err(format!(
                    "--host `{host}`: a host name is 1 to 63 letters, digits, `.`, `_` or `-`"
                ));
            }
            Ok(HostPlan::Actors {
                connect,
                tls_dir: tls("--role actors")?,
                host,
            })
        }
    }
}

/// The machine's host name, fit for a host name in the run.
fn machine_name() -> String {
    let raw = std::fs::read_to_string("/proc/sys/kernel/hostname").unwrap_or_default();
    let name: String = raw
        .trim()
        .chars()
        .filter(|c| c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-'))
        .take(63)
        .collect();
    if name.is_empty() {
        "host".into()
    } else {
        name
    }
}

/// Runs the launch; returns the exit code (0 after an orderly stop, 2 for bad input, 1 when a
/// process kept failing or the launch could not start).
pub fn run(args: &LaunchArgs) -> i32 {
    // The run directory comes from the flag or the run name of the given (or embedded) config.
    let given = args.config.load_or_exit("opg-launch");
    let hosts = match host_plan(args) {
        Ok(h) => h,
        Err(e) => return bad_input(&e),
    };
    let default_dir = match &hosts {
        HostPlan::Actors { host, .. } => format!("{}-actors-{host}", given.run.name),
        _ => given.run.name.clone(),
    };
    let run_dir = args
        .run_dir
        .clone()
        .unwrap_or_else(|| PathBuf::from("runs").join(default_dir));
    let saved_config = run_dir.join("config.toml");
    let learner_latest = run_dir.join("learner").join("checkpoints").join("latest");
    // A resumed run keeps its own config unless --config says otherwise.
    let config = if args.resume && args.config.config.is_none() && saved_config.is_file() {
        match Config::from_file(&saved_config) {
            Ok(c) => c,
            Err(e) => return bad_input(&format!("{e}")),
        }
    } else {
        given
    };
    let actor_host = matches!(hosts, HostPlan::Actors { .. });
    if args.resume && !learner_latest.is_file() {
        return bad_input(&format!(
            "--resume: {} holds no learner checkpoint to continue",
            run_dir.display()
        ));
    }
    if !actor_host && !args.resume && learner_latest.is_file() {
        return bad_input(&format!(
            "{} already holds a run; continue it with --resume or choose another --run-dir",
            run_dir.display()
        ));
    }
    // Every iceoryx2 service of the run admits this many actors (their limits follow it).
    if args.actors as usize > config.replay.max_publishers {
        return bad_input(&format!(
            "--actors {}: the configuration allows at most {} actors (replay.max_publishers); \
             raise replay.max_publishers to run more",
            args.actors, config.replay.max_publishers
        ));
    }
    // Each run its own iceoryx2 namespace unless the config names one; saved in the run's
    // config.toml, so a resume (from anywhere) meets its own run's services.
    let mut config = config;
    if config.ipc.namespace.is_none() {
        config.ipc.namespace = Some(opg_common::config::namespace_for_run_dir(&run_dir));
    }
    match opg_ipc::services::live_nodes(&config.ipc) {
        Ok(live) if !live.is_empty() => return bad_input(&namespace_in_use(&config, &live)),
        Ok(_) => {}
        Err(e) => {
            eprintln!("opg-launch: reading the iceoryx2 nodes of the namespace: {e}");
            return 1;
        }
    }
    // Actors and the evaluator load the amodal module themselves; a missing file is caught
    // here, and the path is saved absolute so a resume from elsewhere finds it.
    if config.method.amodal == opg_common::config::AmodalMode::Learned {
        let given = std::path::Path::new(&config.method.amodal_checkpoint);
        match std::fs::canonicalize(given) {
            Ok(p) if p.is_file() => config.method.amodal_checkpoint = p.display().to_string(),
            Ok(p) => {
                return bad_input(&format!(
                    "method.amodal_checkpoint: {} is not a file",
                    p.display()
                ))
            }
            Err(e) => {
                return bad_input(&format!(
                    "method.amodal_checkpoint: {}: {e}",
                    given.display()
                ))
            }
        }
    }
    match launch(args, &config, &run_dir, hosts) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("opg-launch: {e:#}");
            1
        }
    }
}

/// Why a launch onto a namespace with live nodes is refused: the namespace, the processes
/// holding it and the run directory each was started on (from its command line, where
/// readable), and how to choose another.
fn namespace_in_use(config: &Config, live: &[opg_ipc::services::LiveNode]) -> String {
    let holders: Vec<String> = live
        .iter()
        .map(|n| match n.pid {
            Some(pid) => match run_dir_of(pid) {
                Some(dir) => format!("{} (pid {pid}, --run-dir {dir})", n.name),
                None => format!("{} (pid {pid})", n.name),
            },
            None => n.name.clone(),
        })
        .collect();
    format!(
        "ipc.namespace \"{}\" is in use by {} live process(es) of another run: {}; stop that \
         run, or give this one a namespace of its own (leave ipc.namespace unset and opg-launch \
         derives one from --run-dir)",
        config.ipc.namespace(),
        live.len(),
        holders.join(", ")
    )
}

/// The `--run-dir` argument of process `pid`, read from `/proc/<pid>/cmdline`.
fn run_dir_of(pid: u32) -> Option<String> {
    let cmdline = std::fs::read(format!("/proc/{pid}/cmdline")).ok()?;
    let mut args = cmdline.split(|&b| b == 0);
    args.by_ref().find(|a| *a == b"--run-dir")?;
    args.next().map(|a| String::from_utf8_lossy(a).into_owned())
}

fn bad_input(message: &str) -> i32 {
    eprintln!("opg-launch: {message}");
    EXIT_BAD_INPUT
}

fn launch(
    args: &LaunchArgs,
    config: &Config,
    run_dir: &std::path::Path,
    hosts: HostPlan,
) -> anyhow::Result<i32> {
    use anyhow::Context;
    std::fs::create_dir_all(run_dir).with_context(|| format!("creating {}", run_dir.display()))?;
    let config_file = run_dir.join("config.toml");
    std::fs::write(&config_file, config.to_toml_string())
        .with_context(|| format!("writing {}", config_file.display()))?;
    // Monitoring beside the targets file the supervisor keeps current (see ops/monitoring).
    for (name, text) in [
        ("prometheus.yml", PROMETHEUS_YML),
        ("alerts.yml", ALERTS_YML),
    ] {
        std::fs::write(run_dir.join(name), text)
            .with_context(|| format!("writing {name} into {}", run_dir.display()))?;
    }
    let cleaned = opg_ipc::services::cleanup_stale(&config.ipc)?;
    if cleaned > 0 {
        eprintln!("opg-launch: removed iceoryx2 resources of {cleaned} crashed process(es)");
    }
    let bin_dir = std::env::current_exe()
        .context("locating opg-launch")?
        .parent()
        .context("binary folder")?
        .to_path_buf();
    let plan = Plan {
        bin_dir,
        run_dir: run_dir.to_path_buf(),
        config_file,
        actors: args.actors,
        max_iterations: args.max_iterations,
        max_duration: args.max_duration,
        limits: Limits {
            max_restarts: args.max_restarts,
            ..Limits::default()
        },
        hosts: hosts.clone(),
        actor_id_base: 0,
    };
    let layout = match &hosts {
        HostPlan::Single => format!("1 replay, 1 learner, {} actor(s)", args.actors),
        HostPlan::Learner { listen, .. } => format!(
            "1 replay, 1 learner, {} local actor(s), actor hosts on {listen}",
            args.actors
        ),
        HostPlan::Actors { connect, host, .. } => {
            format!(
                "actor host {host}: {} actor(s) for the learner host at {connect}",
                args.actors
            )
        }
    };
    eprintln!(
        "opg-launch: run `{}` (seed {}) in {}, namespace {}: {layout}{}{}{}",
        config.run.name,
        config.run.seed,
        run_dir.display(),
        config.ipc.namespace(),
        if args.resume { ", resuming" } else { "" },
        args.max_iterations
            .map(|k| format!(", until iteration {k}"))
            .unwrap_or_default(),
        args.max_duration
            .map(|d| format!(", for at most {}", human_duration(d)))
            .unwrap_or_default(),
    );
    let shutdown = shutdown_on_signals();
    let runtime = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .context("tokio runtime")?;
    let outcome = runtime.block_on(supervise(&plan, config, shutdown))?;
    // The run's own namespace ends with it: what iceoryx2 keeps in /dev/shm after the last
    // node (a management file per namespace) would otherwise pile up, one per run.
    if opg_ipc::services::live_nodes(&config.ipc).is_ok_and(|live| live.is_empty()) {
        opg_ipc::services::remove_namespace_files(&config.ipc);
    }
    let summary = serde_json::json!({
        "reason": outcome.reason,
        "iteration": outcome.progress.iteration,
        "updates": outcome.progress.updates,
        "replay_items": outcome.progress.replay_items,
        "attempts_retrieved": outcome.progress.retrieved,
        "attempts_failed": outcome.progress.failed,
        "learner": outcome.learner_summary,
        "replay": outcome.replay_summary,
        "bridge": outcome.bridge_summary,
        "restarts": outcome.restarts.iter().map(|(n, r)| (n.clone(), *r)).collect::<std::collections::BTreeMap<_, _>>(),
    });
    println!("{summary}");
    let gave_up = outcome.reason.contains("exceeded");
    Ok(if gave_up { 1 } else { 0 })
}

/// `1h30m`, `45m`, `90s`: a duration as `--max-duration` writes it.
pub fn human_duration(d: std::time::Duration) -> String {
    let s = d.as_secs();
    let (h, m, s) = (s / 3600, (s / 60) % 60, s % 60);
    let mut out = String::new();
    for (n, unit) in [(h, "h"), (m, "m"), (s, "s")] {
        if n > 0 {
            out.push_str(&format!("{n}{unit}"));
        }
    }
    if out.is_empty() {
        "0s".into()
    } else {
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::Duration;

    #[test]
    fn durations_read_and_print_in_hours_minutes_and_seconds() {
        for (text, secs) in [
            ("2h", 7200),
            ("45m", 2700),
            ("1h30m", 5400),
            ("90s", 90),
            ("1h2m3s", 3723),
        ] {
            let d = parse_duration(text).unwrap();
            assert_eq!(d, Duration::from_secs(secs), "{text}");
        }
        assert_eq!(human_duration(Duration::from_secs(5400)), "1h30m");
        assert_eq!(human_duration(Duration::from_secs(90)), "1m30s");
        for bad in [
            "",
            "2",
            "h",
            "2x",
            "30m1h",
            "1h1h",
            "0s",
            "-5m",
            "1.5h",
            "99999999999999999999h",
        ] {
            let e = parse_duration(bad).unwrap_err();
            assert!(e.contains("not a duration"), "{bad}: {e}");
        }
    }
}
