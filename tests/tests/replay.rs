//! The replay service as separate processes: serving batches and priorities, rejecting bad
//! messages by reason, and surviving SIGKILL under load with its snapshot, its writers and its
//! iceoryx2 resources.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use opg_common::config::Config;
use opg_common::metrics::http_get;
use opg_common::wire::{self, fixtures};
use opg_integration_tests::binary;
use opg_replay::client::{ReplayAdder, ReplaySampler, SampleResult};
use serde_json::Value;

/// A config with its own iceoryx2 namespace, written where the service can read it.
fn isolated_config(dir: &Path, tag: &str, extra: &str) -> (Config, PathBuf) {
    let text = format!(
        "[ipc]\nnamespace = \"t{}{tag}\"\n[replay]\nmin_size_to_sample = 8\nsamples_per_insert = 0.0\ncapacity_items = 5000\n{extra}",
        std::process::id()
    );
    let path = dir.join(format!("{tag}.toml"));
    std::fs::write(&path, &text).unwrap();
    (Config::from_toml_str(&text, "test").unwrap(), path)
}

/// A running `opg-replay serve`, killed (SIGKILL) if the test ends without stopping it.
struct Replay {
    child: Child,
    ready: Value,
    lines: std::sync::mpsc::Receiver<String>,
}

impl Replay {
    fn start(config: &Path, run_dir: &Path) -> Replay {
        let mut child = Command::new(binary("opg-replay"))
            .args([
                "--config",
                config.to_str().unwrap(),
                "serve",
                "--run-dir",
                run_dir.to_str().unwrap(),
            ])
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .unwrap();
        let stdout = child.stdout.take().unwrap();
        let (tx, lines) = std::sync::mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(stdout).lines().map_while(Result::ok) {
                let _ = tx.send(line);
            }
        });
        let line = lines
            .recv_timeout(Duration::from_secs(30))
            .expect("replay printed its ready line");
        let ready: Value = serde_json::from_str(&line).unwrap();
        assert_eq!(ready["ready"], true);
        Replay {
            child,
            ready,
            lines,
        }
    }

    fn metrics(&self) -> String {
        http_get(
            self.ready["metrics_addr"]
                .as_str()
                .unwrap()
                .parse()
                .unwrap(),
            "/metrics",
        )
        .unwrap()
    }

    fn metric(&self, series: &str) -> f64 {
        self.metrics()
            .lines()
            .find(|l| l.starts_with(series) && l[series.len()..].starts_with(' '))
            .and_then(|l| l.split_whitespace().last()?.parse().ok())
            .unwrap_or(f64::NAN)
    }

    /// SIGTERM, then the summary line.
    fn stop(mut self) -> Value {
        Command::new("kill")
            .args(["-TERM", &self.child.id().to_string()])
            .status()
            .unwrap();
        let status = self.child.wait().unwrap();
        assert!(status.success(), "replay exited with {status}");
        let mut summary = Value::Null;
        while let Ok(line) = self.lines.recv_timeout(Duration::from_secs(5)) {
            summary = serde_json::from_str(&line).unwrap_or(Value::Null);
        }
        summary
    }

    fn sigkill(mut self) {
        self.child.kill().unwrap();
        self.child.wait().unwrap();
    }
}

impl Drop for Replay {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// Removes the namespace's shared-memory files when the test ends (declare it first).
struct ShmCleanup(opg_common::config::IpcConfig);

impl Drop for ShmCleanup {
    fn drop(&mut self) {
        opg_common::ipc::remove_namespace_files(&self.0);
    }
}

fn wait_for(what: &str, timeout: Duration, mut done: impl FnMut() -> bool) {
    let start = Instant::now();
    while !done() {
        assert!(start.elapsed() < timeout, "timed out waiting for {what}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

#[test]
fn serves_batches_takes_priorities_and_counts_rejects() {
    let dir = tempfile::tempdir().unwrap();
    let (config, path) = isolated_config(dir.path(), "serve", "");
    let _shm = ShmCleanup(config.ipc.clone());
    let replay = Replay::start(&path, &dir.path().join("run"));
    let mut adder = ReplayAdder::connect(&config, "test-actor", Duration::from_secs(20)).unwrap();
    for i in 0..40 {
        adder
            .add(&fixtures::transition(64, i, i % 10 == 9))
            .unwrap();
    }
    // Garbage on the transitions stream is refused and counted, and the service carries on.
    adder.add_encoded(b"definitely not a transition").unwrap();
    let mut truncated = wire::encode_transition(&fixtures::transition(64, 1, false)).unwrap();
    truncated.truncate(100);
    adder.add_encoded(&truncated).unwrap();
    wait_for("40 inserts", Duration::from_secs(20), || {
        replay.metric("opg_replay_inserts_total") == 40.0
    });
    wait_for("2 rejects", Duration::from_secs(10), || {
        replay.metric("opg_replay_rejects_total{reason=\"bad_magic\"}") == 1.0
            && replay.metric("opg_replay_rejects_total{reason=\"truncated\"}") == 1.0
    });

    let mut sampler = ReplaySampler::connect(&config, 7).unwrap();
    let batch = match sampler
        .sample(16, Some(wire::PrimitiveKind::Grasp), Duration::from_secs(2))
        .unwrap()
    {
        SampleResult::Batch(b) => b,
        other => panic!("{other:?}"),
    };
    assert_eq!(batch.items.len(), 16);
    for item in &batch.items {
        let t = wire::decode_transition(&item.message).unwrap();
        assert_eq!(t.meta.action.primitive, wire::PrimitiveKind::Grasp);
        assert!(t.meta.sent_at_ns > 0, "the adder stamps the publish time");
        assert!(item.weight > 0.0 && item.weight <= 1.0);
    }
    let updates: Vec<(u64, f64)> = batch.items.iter().map(|it| (it.key, 3.0)).collect();
    sampler.update_priorities(&updates).unwrap();
    wait_for("priority updates", Duration::from_secs(10), || {
        replay.metric("opg_replay_priority_updates_total{outcome=\"applied\"}") == 16.0
    });
    assert_eq!(replay.metric("opg_replay_items"), 40.0);
    let summary = replay.stop();
    assert_eq!(summary["items"], 40);
    assert!(
        dir.path().join("run/replay.snapshot").exists(),
        "final snapshot at shutdown"
    );
}

#[test]
fn sampling_waits_for_the_minimum_size() {
    let dir = tempfile::tempdir().unwrap();
    let (config, path) = isolated_config(dir.path(), "minsize", "max_message_bytes = 4096\n");
    let _shm = ShmCleanup(config.ipc.clone());
    let replay = Replay::start(&path, &dir.path().join("run"));
    let mut adder = ReplayAdder::connect(&config, "test-actor", Duration::from_secs(20)).unwrap();
    for i in 0..3 {
        adder.add(&fixtures::transition(32, i, false)).unwrap();
    }
    let mut sampler = ReplaySampler::connect(&config, 1).unwrap();
    // Larger than replay.max_message_bytes: refused as oversized before any decoding.
    adder.add_encoded(&vec![0u8; 5000]).unwrap();
    wait_for("the oversized reject", Duration::from_secs(10), || {
        replay.metric("opg_replay_rejects_total{reason=\"oversized\"}") == 1.0
    });
    match sampler.sample(4, None, Duration::from_millis(300)).unwrap() {
        SampleResult::NotReady(status) => assert_eq!(
            status,
            opg_common::replay_protocol::BatchStatus::NotEnoughData
        ),
        other => panic!("{other:?}"),
    }
    for i in 3..8 {
        adder.add(&fixtures::transition(32, i, false)).unwrap();
    }
    assert!(matches!(
        sampler.sample(4, None, Duration::from_secs(5)).unwrap(),
        SampleResult::Batch(_)
    ));
    drop(replay);
}

#[test]
fn sigkill_under_load_then_restart_restores_the_snapshot_and_writers_reconnect() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let (config, path) = isolated_config(dir.path(), "kill", "snapshot_interval_s = 1\n");
    let _shm = ShmCleanup(config.ipc.clone());
    let replay = Replay::start(&path, &run);
    // Two writers keep publishing through the kill and the restart.
    let stop = Arc::new(AtomicBool::new(false));
    let delivered = Arc::new(AtomicU64::new(0));
    let writers: Vec<_> = (0..2)
        .map(|w| {
            let (config, stop, delivered) = (config.clone(), stop.clone(), delivered.clone());
            std::thread::spawn(move || {
                let mut adder =
                    ReplayAdder::connect(&config, &format!("writer-{w}"), Duration::from_secs(60))
                        .unwrap();
                let mut i = 0u64;
                while !stop.load(Ordering::Relaxed) {
                    adder
                        .add(&fixtures::transition(64, w * 1_000_000 + i, false))
                        .unwrap();
                    delivered.fetch_add(1, Ordering::Relaxed);
                    i += 1;
                    std::thread::sleep(Duration::from_millis(2));
                }
            })
        })
        .collect();
    let snapshot = run.join("replay.snapshot");
    wait_for(
        "a periodic snapshot with items",
        Duration::from_secs(30),
        || {
            std::fs::read(&snapshot).is_ok_and(|b| {
                b.len() > 16 && u64::from_le_bytes(b[8..16].try_into().unwrap()) > 50
            })
        },
    );
    let snapshotted =
        u64::from_le_bytes(std::fs::read(&snapshot).unwrap()[8..16].try_into().unwrap());
    replay.sigkill();
    assert!(
        opg_common::ipc::dead_nodes(&config.ipc).unwrap() >= 1,
        "the killed service left a dead node"
    );
    let before_restart = delivered.load(Ordering::Relaxed);
    std::thread::sleep(Duration::from_millis(300));

    let replay = Replay::start(&path, &run);
    let restored = replay.ready["restored"].as_u64().unwrap();
    assert!(
        restored >= snapshotted,
        "restored {restored} < snapshotted {snapshotted}"
    );
    assert!(
        replay.ready["cleaned_nodes"].as_u64().unwrap() >= 1,
        "{:?}",
        replay.ready
    );
    assert_eq!(
        opg_common::ipc::dead_nodes(&config.ipc).unwrap(),
        0,
        "stale resources were cleaned"
    );
    // The writers carry on into the new service.
    wait_for("writers to reconnect", Duration::from_secs(30), || {
        delivered.load(Ordering::Relaxed) > before_restart + 50
            && replay.metric("opg_replay_inserts_total") > 50.0
    });
    stop.store(true, Ordering::Relaxed);
    for w in writers {
        w.join().unwrap();
    }
    let summary = replay.stop();
    assert!(
        summary["items"].as_u64().unwrap() >= restored + 50,
        "{summary}"
    );
}

#[test]
fn a_corrupt_snapshot_is_set_aside_and_the_service_starts_empty() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    std::fs::create_dir_all(&run).unwrap();
    std::fs::write(run.join("replay.snapshot"), b"OPGS this is not a snapshot").unwrap();
    let (config, path) = isolated_config(dir.path(), "corrupt", "");
    let _shm = ShmCleanup(config.ipc.clone());
    let replay = Replay::start(&path, &run);
    assert_eq!(replay.ready["restored"], 0);
    let set_aside: Vec<_> = std::fs::read_dir(&run)
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .filter(|n| n.starts_with("replay.snapshot.corrupt-"))
        .collect();
    assert_eq!(
        set_aside.len(),
        1,
        "the bad file is kept aside for inspection"
    );
    // And it works.
    let mut adder = ReplayAdder::connect(&config, "test-actor", Duration::from_secs(20)).unwrap();
    adder.add(&fixtures::transition(32, 1, false)).unwrap();
    wait_for("an insert", Duration::from_secs(10), || {
        replay.metric("opg_replay_inserts_total") == 1.0
    });
    assert_eq!(replay.stop()["items"], 1);
}
