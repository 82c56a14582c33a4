//! The replay service and the learner as separate processes: serving batches and priorities,
//! rejecting bad messages by reason, surviving SIGKILL under load with its snapshot, its writers
//! and its iceoryx2 resources; and the learner training from it, broadcasting weights and
//! control, and resuming from its checkpoint.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::Receiver;
use std::sync::Arc;
use std::time::{Duration, Instant};

use opg_common::config::Config;
use opg_integration_tests::{binary, kill_if_running, spawn_logged, SmallDisk};
use opg_ipc::metrics::http_get;
use opg_ipc::wire::{self, fixtures};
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

/// The lines `child` prints to its (piped) stdout, read on a thread of their own.
fn stdout_lines(child: &mut Child) -> Receiver<String> {
    let stdout = child.stdout.take().unwrap();
    let (tx, lines) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            let _ = tx.send(line);
        }
    });
    lines
}

/// A running `opg-replay serve`, killed (SIGKILL) if the test ends without stopping it.
struct Replay {
    child: Child,
    ready: Value,
    lines: Receiver<String>,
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
        let lines = stdout_lines(&mut child);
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

    fn signal(&mut self, sig: &str) {
        Command::new("kill")
            .args([sig, &self.child.id().to_string()])
            .status()
            .unwrap();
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
        kill_if_running(&mut self.child);
    }
}

/// Removes the namespace's shared-memory files when the test ends (declare it first).
struct ShmCleanup(opg_common::config::IpcConfig);

impl Drop for ShmCleanup {
    fn drop(&mut self) {
        opg_ipc::services::remove_namespace_files(&self.0);
    }
}

/// A service on a namespace of its own (`tag`, with `extra` config) and its run folder in `dir`,
/// an adder connected to it, and the namespace's cleanup, dropped after the service.
fn serve(dir: &Path, tag: &str, extra: &str) -> (Config, ShmCleanup, Replay, ReplayAdder) {
    let (config, path) = isolated_config(dir, tag, extra);
    let shm = ShmCleanup(config.ipc.clone());
    let replay = Replay::start(&path, &dir.join("run"));
    let adder = ReplayAdder::connect(&config, "test-actor", Duration::from_secs(20)).unwrap();
    (config, shm, replay, adder)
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
    let (config, _shm, replay, mut adder) = serve(dir.path(), "serve", "");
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
        .sample(
            16,
            Some(opg_common::action::Primitive::Grasp),
            Duration::from_secs(2),
        )
        .unwrap()
    {
        SampleResult::Batch(b) => b,
        other => panic!("{other:?}"),
    };
    assert_eq!(batch.items.len(), 16);
    for item in &batch.items {
        let t = wire::decode_transition(&item.message).unwrap();
        assert_eq!(
            t.meta.action.primitive,
            opg_common::action::Primitive::Grasp
        );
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
fn held_requests_are_capped_and_a_hung_replay_does_not_hold_the_learner() {
    let dir = tempfile::tempdir().unwrap();
    let (config, _shm, mut replay, _adder) = serve(dir.path(), "flood", "");
    // An empty store holds every request for its full timeout: a flood of them fills the
    // queue (4 per sampler of replay.max_samplers = 2), and the rest are refused, counted.
    let names = opg_ipc::services::ServiceNames::new(config.ipc.namespace());
    let node = opg_ipc::services::node(&config.ipc, "flooder").unwrap();
    let qos = opg_replay::service::learner_qos(&config);
    let stream = opg_ipc::services::open_stream(&node, &names.sample_requests, qos).unwrap();
    let publisher = stream
        .publisher_builder()
        .initial_max_slice_len(256)
        .create()
        .unwrap();
    let ready = opg_ipc::services::notifier(
        &node,
        &names.learner_ready,
        opg_ipc::services::EventQos::for_run(&config),
    )
    .unwrap();
    wait_for("replay subscribed", Duration::from_secs(10), || {
        opg_ipc::services::update_connections(&publisher);
        let probe = opg_ipc::replay_protocol::SampleRequest {
            sampler_id: 9,
            request_id: 0,
            batch_size: 1,
            primitive: None,
            timeout_ms: 60_000,
        };
        opg_ipc::services::publish(&publisher, &probe.encode()).unwrap() > 0
    });
    for request_id in 1..20 {
        let request = opg_ipc::replay_protocol::SampleRequest {
            sampler_id: 9,
            request_id,
            batch_size: 1,
            primitive: None,
            timeout_ms: 60_000,
        };
        opg_ipc::services::publish(&publisher, &request.encode()).unwrap();
    }
    let _ = ready.notify();
    wait_for("12 of 20 requests refused", Duration::from_secs(10), || {
        replay.metric("opg_replay_rejects_total{reason=\"queue_full\"}") == 12.0
    });

    // Replay stops reading (SIGSTOP): priority updates fill its buffer, and then a send fails
    // within a second instead of blocking the learner for good.
    // (iceoryx2 ports stay on the thread that made them: the sampler lives on its own.) Until
    // replay has taken one of its updates, the sampler's publisher may not yet be connected
    // (a send then reaches nobody and never blocks): it sends a probe until told to stop.
    let (done, waited) = std::sync::mpsc::channel();
    let (go, stopped) = std::sync::mpsc::channel::<()>();
    std::thread::spawn(move || {
        let mut sampler = ReplaySampler::connect(&config, 1).unwrap();
        while stopped.recv_timeout(Duration::from_millis(100)).is_err() {
            sampler.update_priorities(&[(u64::MAX - 1, 1.0)]).unwrap();
        }
        let _ = stopped.recv();
        let outcome = (0..1000).find_map(|key| sampler.update_priorities(&[(key, 1.0)]).err());
        let _ = done.send(outcome.map(|e| e.to_string()));
    });
    wait_for("replay to take the probe", Duration::from_secs(30), || {
        replay.metric("opg_replay_priority_updates_total{outcome=\"stale\"}") >= 1.0
    });
    go.send(()).unwrap(); // the probes stop
    replay.signal("-STOP");
    let state = || {
        let stat = std::fs::read_to_string(format!("/proc/{}/stat", replay.child.id())).unwrap();
        stat[stat.rfind(')').unwrap() + 2..].chars().next()
    };
    wait_for("replay stopped", Duration::from_secs(10), || {
        state() == Some('T')
    });
    go.send(()).unwrap(); // the updates begin
    let outcome = waited.recv_timeout(Duration::from_secs(60));
    replay.signal("-CONT");
    let error = outcome
        .expect("update_priorities blocked on a stopped replay")
        .expect("1000 updates taken by a stopped replay");
    assert!(error.contains("did not take"), "{error}");
    replay.stop();
}

#[test]
fn sampling_waits_for_the_minimum_size() {
    let dir = tempfile::tempdir().unwrap();
    let (config, _shm, replay, mut adder) =
        serve(dir.path(), "minsize", "max_message_bytes = 4096\n");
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
        SampleResult::NotReady(status) => {
            assert_eq!(status, opg_ipc::replay_protocol::BatchStatus::NotEnoughData)
        }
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
        opg_ipc::services::dead_nodes(&config.ipc).unwrap() >= 1,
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
        opg_ipc::services::dead_nodes(&config.ipc).unwrap(),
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
    let (_, _shm, replay, mut adder) = serve(dir.path(), "corrupt", "");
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
    adder.add(&fixtures::transition(32, 1, false)).unwrap();
    wait_for("an insert", Duration::from_secs(10), || {
        replay.metric("opg_replay_inserts_total") == 1.0
    });
    assert_eq!(replay.stop()["items"], 1);
}

/// The `.tmp` files and folders under `dir` (what an interrupted write leaves).
fn temporaries(dir: &Path) -> Vec<String> {
    std::fs::read_dir(dir)
        .map(|entries| {
            entries
                .filter_map(|e| e.ok()?.file_name().into_string().ok())
                .filter(|n| n.contains(".tmp"))
                .collect()
        })
        .unwrap_or_default()
}

#[test]
fn on_full_disks_snapshots_and_checkpoints_fail_counted_and_training_goes_on() {
    // Replay's run folder holds about 40 transitions; a checkpoint (1.2 MB) never fits the
    // learner's.
    let (replay_disk, learner_disk) = (SmallDisk::mount(128), SmallDisk::mount(512));
    let dir = tempfile::tempdir().unwrap();
    let (config, path) = isolated_config(
        dir.path(),
        "full",
        "snapshot_interval_s = 1\n[learner]\nbatch_size = 4\ncheckpoint_every = 2\nsample_hold_ms = 200\n",
    );
    let _cleanup = ShmCleanup(config.ipc.clone());
    let replay = Replay::start(&path, replay_disk.path());
    let mut adder = ReplayAdder::connect(&config, "test-writer", Duration::from_secs(10)).unwrap();
    for seed in 0..200 {
        adder
            .add(&fixtures::transition(224, seed, seed % 4 == 3))
            .unwrap();
    }
    wait_for("a failed snapshot", Duration::from_secs(30), || {
        replay.metric("opg_replay_snapshot_failures_total") >= 1.0
    });
    let (learner, ready) = Learner::start(&path, learner_disk.path(), &[]);
    let learner_metric = |name: &str| {
        let addr = ready["metrics_addr"].as_str().unwrap().parse().unwrap();
        let text = http_get(addr, "/metrics").unwrap_or_default();
        text.lines()
            .find(|l| l.starts_with(name) && l[name.len()..].starts_with(' '))
            .and_then(|l| l.split_whitespace().last()?.parse::<f64>().ok())
            .unwrap_or(f64::NAN)
    };
    wait_for("two failed checkpoints", Duration::from_secs(120), || {
        learner_metric("opg_learner_checkpoint_failures_total") >= 2.0
    });
    let updates = learner_metric("opg_learner_updates_total");
    wait_for(
        "updates after the failures",
        Duration::from_secs(60),
        || learner_metric("opg_learner_updates_total") >= updates + 3.0,
    );
    // Both went on: more inserts after the failed snapshots, and nothing half-written left.
    let inserts = replay.metric("opg_replay_inserts_total");
    for seed in 200..210 {
        adder.add(&fixtures::transition(224, seed, false)).unwrap();
    }
    wait_for(
        "inserts after the failures",
        Duration::from_secs(30),
        || replay.metric("opg_replay_inserts_total") >= inserts + 10.0,
    );
    assert_eq!(temporaries(replay_disk.path()), Vec::<String>::new());
    let checkpoints = learner_disk.path().join("checkpoints");
    assert_eq!(temporaries(&checkpoints), Vec::<String>::new());
    drop(learner);
    drop(replay);
}

#[test]
fn a_snapshot_too_large_for_the_disk_fails_and_leaves_the_old_one_and_no_temporary_file() {
    use opg_replay::snapshot::{self, RestoreOutcome, SnapshotItems};
    let disk = SmallDisk::mount(64);
    let items = |count: u64| -> SnapshotItems {
        (0..count)
            .map(|k| {
                let bytes = wire::encode_transition(&fixtures::transition(16, k, false)).unwrap();
                (k, 1.0, Arc::from(bytes))
            })
            .collect()
    };
    snapshot::write(disk.path(), &items(4), 4, 0).unwrap();
    // Incompressible messages of twice the disk: the write runs out of space part way.
    let large: SnapshotItems = (0..40)
        .map(|k| (k, 1.0, Arc::from(vec![7u8; 4096])))
        .collect();
    let e = snapshot::write(disk.path(), &large, 44, 0).unwrap_err();
    assert!(e.to_string().contains("No space left"), "{e}");
    assert_eq!(temporaries(disk.path()), Vec::<String>::new());
    let mut store = opg_replay::store::ReplayStore::new(&Default::default());
    match snapshot::restore(disk.path(), &mut store, 1 << 20) {
        RestoreOutcome::Restored(counts) => assert_eq!((store.len(), counts.inserts), (4, 4)),
        other => panic!("{other:?}"),
    }
}

/// Runs `opg-learner train` until it exits; returns its ready line, its summary line and
/// whatever it logged (for failure messages).
struct Learner {
    child: Child,
    lines: Receiver<String>,
    log: PathBuf,
}

impl Learner {
    fn start(config: &Path, run_dir: &Path, extra: &[&str]) -> (Learner, Value) {
        let log = run_dir.with_extension(format!("log{}", extra.len()));
        let mut child = spawn_logged(
            Command::new(binary("opg-learner"))
                .args(["--config", config.to_str().unwrap(), "train", "--run-dir"])
                .arg(run_dir)
                .args(extra),
            &log,
        );
        let lines = stdout_lines(&mut child);
        let learner = Learner { child, lines, log };
        let ready = learner.next_line("its ready line", Duration::from_secs(60));
        assert_eq!(ready["ready"], true);
        (learner, ready)
    }

    fn next_line(&self, what: &str, timeout: Duration) -> Value {
        match self.lines.recv_timeout(timeout) {
            Ok(line) => serde_json::from_str(&line).unwrap(),
            Err(_) => panic!(
                "learner printed no {what}; its log:\n{}",
                std::fs::read_to_string(&self.log).unwrap_or_default()
            ),
        }
    }

    fn finish(mut self) -> Value {
        let summary = self.next_line("summary", Duration::from_secs(120));
        let status = self.child.wait().unwrap();
        assert!(status.success(), "learner exited with {status}");
        summary
    }
}

impl Drop for Learner {
    fn drop(&mut self) {
        kill_if_running(&mut self.child);
    }
}

#[test]
fn learner_trains_from_replay_broadcasts_weights_and_resumes() {
    use opg_common::action::Primitive;
    use opg_common::schedule::Stage;
    use opg_ipc::broadcast::{ActionReporter, PolicyListener};
    use opg_ipc::learner_protocol::ActionReport;

    let dir = tempfile::tempdir().unwrap();
    let (config, path) = isolated_config(
        dir.path(),
        "learn",
        "[learner]\ndevice = \"cpu\"\nbatch_size = 4\nbroadcast_every = 2\ncheckpoint_every = 0\nsample_hold_ms = 200\n",
    );
    let _cleanup = ShmCleanup(config.ipc.clone());
    let replay = Replay::start(&path, &dir.path().join("replay"));
    let run_dir = dir.path().join("learner");
    let (learner, ready) = Learner::start(&path, &run_dir, &["--max-updates", "6"]);
    assert_eq!(ready["resumed_updates"], 0);
    assert_eq!(ready["device"], "Cpu");

    // Ten actions: pushes (odd) whose next best grasp Q is 0.8, grasps (even). Replay is still
    // empty, so the learner only counts them while it waits for data.
    let reporter = ActionReporter::connect(&config, "test-actor").unwrap();
    for sequence in 1..=10u64 {
        let push = sequence % 2 == 1;
        reporter
            .report(&ActionReport {
                actor_id: 3,
                incarnation: 77,
                sequence,
                primitive: if push {
                    Primitive::Push
                } else {
                    Primitive::Grasp
                },
                next_best_grasp_q: if push { 0.8 } else { 0.1 },
            })
            .unwrap();
    }
    // T_g after five pushes towards 0.8 from 0.5: 0.8 − 0.3 · 0.95⁵.
    let t_g = 0.8 - 0.3 * 0.95f64.powi(5);

    // A late subscriber: the first weights (version 1) and the control record at once.
    let rejected = opg_ipc::broadcast::rejected_broadcasts(
        &prometheus::Registry::new(),
        "opg_test_rejected_broadcasts_total",
    );
    let mut listener = PolicyListener::connect(&config, "late-actor", rejected).unwrap();
    let mut weights = None;
    let mut control = None;
    wait_for(
        "the first weights and a control record at 10 actions",
        Duration::from_secs(30),
        || {
            if let Some(w) = listener.latest_weights().unwrap() {
                weights = Some(w);
            }
            if let Some(c) = listener.latest_control().unwrap() {
                control = Some(c);
            }
            weights.is_some() && control.is_some_and(|c| c.global_iteration == 10)
        },
    );
    let first = weights.take().unwrap();
    assert_eq!((first.version, first.updates), (1, 0));
    let c = control.unwrap();
    assert_eq!(c.stage, Stage::EpsilonGreedy);
    assert!(
        (c.epsilon - 0.496).abs() < 1e-6,
        "ε at 10 of 1000: {}",
        c.epsilon
    );
    assert_eq!((c.obstacles, c.target_candidates), (3, 7));
    assert!(!c.coordinator_ready, "no successful grasp trained on yet");
    assert!((c.t_g as f64 - t_g).abs() < 1e-5, "T_g {} vs {t_g}", c.t_g);

    // Now data: the learner trains its six updates, broadcasting every two.
    let mut adder = ReplayAdder::connect(&config, "test-writer", Duration::from_secs(10)).unwrap();
    for seed in 0..16 {
        adder
            .add(&fixtures::transition(224, seed, seed % 4 == 3))
            .unwrap();
    }
    let mut newest = first.version;
    let summary = loop {
        if let Ok(Some(w)) = listener.latest_weights() {
            newest = newest.max(w.version);
        }
        if let Ok(line) = learner.lines.recv_timeout(Duration::from_millis(20)) {
            break serde_json::from_str::<Value>(&line).unwrap();
        }
    };
    drop(learner);
    assert_eq!(summary["updates"], 6);
    assert_eq!(summary["global_iteration"], 10);
    // Version 1 at start, one per two updates (2, 3, 4), one final (5).
    assert_eq!(summary["weights_version"], 5);
    assert!(
        newest >= 2,
        "no broadcast after training reached the listener"
    );
    assert!((summary["t_g"].as_f64().unwrap() - t_g).abs() < 1e-5);
    // Six updates of four items: 24 priorities, each applied to a stored item.
    wait_for("24 applied priorities", Duration::from_secs(10), || {
        replay.metric("opg_replay_priority_updates_total{outcome=\"applied\"}") >= 24.0
    });

    // Resume: counters, versions and T_g continue; three more updates.
    let (learner, ready) = Learner::start(
        &path,
        &run_dir,
        &["--resume", run_dir.to_str().unwrap(), "--max-updates", "9"],
    );
    assert_eq!(ready["resumed_updates"], 6);
    let summary = learner.finish();
    assert_eq!(summary["updates"], 9);
    assert_eq!(summary["updates_this_run"], 3);
    assert_eq!(summary["global_iteration"], 10);
    assert!((summary["t_g"].as_f64().unwrap() - t_g).abs() < 1e-5);
    // 5 before; 6 on start, 7 at update 8, 8 final.
    assert_eq!(summary["weights_version"], 8);
    let _ = replay.stop();
}
