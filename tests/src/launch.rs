//! `opg-launch` as a child of a test: started with a config and a run directory, watched
//! through the endpoints it lists and its log, stopped as a terminal would.

use std::collections::HashMap;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Child, Command};
use std::time::{Duration, Instant};

use opg_ipc::metrics::http_get;
use serde_json::Value;

use crate::{binary, kill_if_running, spawn_logged};

/// An `opg-launch` child of the test; killed (SIGKILL) when dropped.
#[derive(Debug)]
pub struct Launch {
    /// The launcher process.
    pub child: Child,
    /// Its stderr log.
    pub log: PathBuf,
}

impl Launch {
    /// Starts `opg-launch --config CONFIG --run-dir RUN_DIR EXTRA…` as a terminal would.
    pub fn start(config: &Path, run_dir: &Path, extra: &[&str]) -> Launch {
        Launch::start_with(&[], config, run_dir, extra)
    }

    /// [`Launch::start`] through `prefix` (e.g. `ip netns exec NS`, which execs the launcher
    /// in place, so the child is still the launcher).
    pub fn start_with(prefix: &[String], config: &Path, run_dir: &Path, extra: &[&str]) -> Launch {
        use std::os::unix::process::CommandExt;
        let log = run_dir.with_extension(format!("launch{}.log", extra.len()));
        let launcher = binary("opg-launch");
        let mut command = match prefix.split_first() {
            Some((program, args)) => {
                let mut c = Command::new(program);
                c.args(args).arg(&launcher);
                c
            }
            None => Command::new(&launcher),
        };
        let child = spawn_logged(
            command
                .arg("--config")
                .arg(config)
                .arg("--run-dir")
                .arg(run_dir)
                .args(extra)
                // As a terminal runs it: the launcher leads its own foreground process group.
                .process_group(0),
            &log,
        );
        Launch { child, log }
    }

    /// SIGKILL to the launcher and every child it started, at once: a host that vanishes.
    pub fn kill_with_children(&mut self) {
        let children = Command::new("pgrep")
            .args(["-P", &self.child.id().to_string()])
            .output()
            .map(|o| String::from_utf8_lossy(&o.stdout).into_owned())
            .unwrap_or_default();
        let mut pids: Vec<String> = children.split_whitespace().map(String::from).collect();
        pids.push(self.child.id().to_string());
        let _ = Command::new("kill").arg("-KILL").args(&pids).status();
        let _ = self.child.wait();
    }

    /// Starts a launch and waits up to 120 s until `count` processes (`what`) have written their
    /// endpoints; the launch and those endpoints' addresses by process name.
    pub fn start_until_up(
        config: &Path,
        run_dir: &Path,
        extra: &[&str],
        what: &str,
        count: usize,
    ) -> (Launch, HashMap<String, String>) {
        let launch = Launch::start(config, run_dir, extra);
        wait_for(what, &launch, Duration::from_secs(120), || {
            endpoints(run_dir).len() == count
        });
        let addresses = endpoints(run_dir).into_iter().collect();
        (launch, addresses)
    }

    /// The launch's log so far.
    pub fn log(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }

    /// Waits for exit; returns the status and the summary line.
    pub fn finish(mut self, timeout: Duration) -> (std::process::ExitStatus, Value) {
        let start = Instant::now();
        let status = loop {
            if let Some(s) = self.child.try_wait().unwrap() {
                break s;
            }
            assert!(
                start.elapsed() < timeout,
                "launch did not end; log:\n{}",
                self.log()
            );
            std::thread::sleep(Duration::from_millis(100));
        };
        let mut out = String::new();
        self.child
            .stdout
            .take()
            .unwrap()
            .read_to_string(&mut out)
            .unwrap();
        let summary = out
            .lines()
            .filter_map(|l| serde_json::from_str::<Value>(l).ok())
            .next_back()
            .unwrap_or_else(|| panic!("no summary; log:\n{}", self.log()));
        (status, summary)
    }

    /// What Ctrl-C in a terminal does: SIGINT to every process of the foreground group.
    pub fn ctrl_c(&self) {
        let group = format!("-{}", self.child.id());
        Command::new("kill")
            .args(["-INT", "--", &group])
            .status()
            .unwrap();
    }

    /// Sends signal `sig` (as `kill` names it, e.g. `-TERM`) to the launcher alone.
    pub fn signal(&self, sig: &str) {
        Command::new("kill")
            .args([sig, &self.child.id().to_string()])
            .status()
            .unwrap();
    }
}

impl Drop for Launch {
    fn drop(&mut self) {
        kill_if_running(&mut self.child);
    }
}

/// The endpoints the launcher wrote, by process name.
pub fn endpoints(run_dir: &Path) -> Vec<(String, String)> {
    let Ok(text) = std::fs::read_to_string(run_dir.join("prometheus-targets.json")) else {
        return Vec::new();
    };
    let v: Value = serde_json::from_str(&text).unwrap_or(Value::Null);
    v.as_array()
        .map(|a| {
            a.iter()
                .map(|t| {
                    (
                        t["labels"]["process"].as_str().unwrap_or("").to_string(),
                        t["targets"][0].as_str().unwrap_or("").to_string(),
                    )
                })
                .collect()
        })
        .unwrap_or_default()
}

/// The sum of every series of metric `name` at endpoint `addr` (NaN when it does not answer).
pub fn metric(addr: &str, name: &str) -> f64 {
    let Ok(text) = http_get(addr.parse().unwrap(), "/metrics") else {
        return f64::NAN;
    };
    text.lines()
        .filter(|l| l.starts_with(name) && l[name.len()..].starts_with([' ', '{']))
        .filter_map(|l| l.split_whitespace().last()?.parse::<f64>().ok())
        .sum()
}

/// Waits until `done`, at most `timeout`; past it, panics with `what` and the launch's log.
pub fn wait_for(what: &str, launch: &Launch, timeout: Duration, mut done: impl FnMut() -> bool) {
    let start = Instant::now();
    while !done() {
        assert!(
            start.elapsed() < timeout,
            "timed out waiting for {what}; launch log:\n{}",
            launch.log()
        );
        std::thread::sleep(Duration::from_millis(200));
    }
}
