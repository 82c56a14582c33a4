//! `opg-launch` end to end on the smoke profile: two actors train with replay and the learner,
//! an actor killed with SIGKILL is restarted while training goes on, SIGINT stops everything
//! with a final checkpoint, and `--resume` continues from its iteration.

use std::collections::HashMap;
use std::io::Read;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

use opg_integration_tests::binary;
use opg_integration_tests::launch::{endpoints, metric, wait_for, Launch};
use opg_ipc::metrics::http_get;
use serde_json::Value;

fn smoke_config(dir: &Path, tag: &str) -> PathBuf {
    let manifest = std::env::var_os("CARGO_MANIFEST_DIR").expect("run through cargo");
    let smoke =
        std::fs::read_to_string(PathBuf::from(manifest).join("../configs/smoke.toml")).unwrap();
    let path = dir.join(format!("{tag}.toml"));
    std::fs::write(
        &path,
        format!(
            "{smoke}\n[ipc]\nnamespace = \"l{}{tag}\"\n",
            std::process::id()
        ),
    )
    .unwrap();
    path
}

/// The process group of `pid` (field 5 of `/proc/<pid>/stat`, after the parenthesised name).
fn process_group(pid: u32) -> u32 {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap();
    let after_name = &stat[stat.rfind(')').unwrap() + 2..];
    after_name.split(' ').nth(2).unwrap().parse().unwrap()
}

fn pid_of(pattern: &str) -> Option<u32> {
    let o = Command::new("pgrep")
        .args(["-f", "--", pattern])
        .output()
        .ok()?;
    String::from_utf8_lossy(&o.stdout)
        .lines()
        .next()?
        .trim()
        .parse()
        .ok()
}

/// `--max-duration` ends a resumed run in order when its clock runs out, with a final
/// checkpoint, past iteration `reached`.
fn stops_at_its_time_limit(config: &Path, run_dir: &Path, reached: u64) {
    let timed = Launch::start(
        config,
        run_dir,
        &["--actors", "1", "--resume", "--max-duration", "15s"],
    );
    let (status, summary) = timed.finish(Duration::from_secs(180));
    assert!(status.success(), "{status}: {summary}");
    assert_eq!(summary["reason"], "reached the 15s time limit");
    let iteration = summary["learner"]["global_iteration"].as_u64().unwrap();
    assert!(iteration >= reached, "{summary}");
    assert!(summary["learner"]["checkpoint"].is_string(), "{summary}");
}

#[test]
fn smoke_launch_trains_survives_a_killed_actor_and_resumes() {
    let dir = tempfile::tempdir().unwrap();
    let config = smoke_config(dir.path(), "smoke");
    let run_dir = dir.path().join("run");
    let processes = "five processes up (replay, learner, two actors, evaluator)";
    let (launch, eps) = Launch::start_until_up(&config, &run_dir, &["--actors", "2"], processes, 5);
    let (learner, replay, actor1) = (&eps["learner"], &eps["replay"], &eps["actor-1"]);
    wait_for(
        "transitions in replay, learner updates, a newer weight version at an actor",
        &launch,
        Duration::from_secs(120),
        || {
            metric(replay, "opg_replay_items") >= 8.0
                && metric(learner, "opg_learner_updates_total") >= 5.0
                && metric(actor1, "opg_actor_weights_version") >= 2.0
        },
    );
    let before = metric(learner, "opg_learner_global_iteration");
    assert!(before > 0.0);
    prometheus_reads_the_run(&run_dir, dir.path(), &launch);

    // SIGKILL actor 0: the launcher restarts it and training goes on.
    let pattern = format!(
        "opg-actor --config {} --actor-id 0",
        run_dir.join("config.toml").display()
    );
    let pid = pid_of(&pattern).expect("actor 0 runs");
    Command::new("kill")
        .args(["-KILL", &pid.to_string()])
        .status()
        .unwrap();
    wait_for(
        "actor-0 restarted",
        &launch,
        Duration::from_secs(60),
        || launch.log().contains("actor-0 restarted"),
    );
    wait_for(
        "the iteration to advance after the restart",
        &launch,
        Duration::from_secs(60),
        || metric(learner, "opg_learner_global_iteration") > before + 5.0,
    );
    assert_ne!(pid_of(&pattern), Some(pid), "a new actor 0 process");

    let summary = ctrl_c_stops_in_order(launch, &run_dir, &pattern);
    assert_eq!(summary["restarts"]["actor-0"], 1);
    let stopped_at = summary["learner"]["global_iteration"].as_u64().unwrap();
    assert!(stopped_at as f64 > before);
    assert!(run_dir.join("learner/checkpoints/latest").is_file());

    // A second launch without --resume refuses to overwrite the run.
    let o = Command::new(binary("opg-launch"))
        .arg("--config")
        .arg(&config)
        .arg("--run-dir")
        .arg(&run_dir)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));

    // --resume continues from that iteration.
    let target = stopped_at + 10;
    let resumed = Launch::start(
        &config,
        &run_dir,
        &[
            "--actors",
            "1",
            "--resume",
            "--max-iterations",
            &target.to_string(),
        ],
    );
    let (status, summary) = resumed.finish(Duration::from_secs(180));
    assert!(status.success(), "{status}: {summary}");
    assert_eq!(summary["reason"], format!("reached {target} iterations"));
    assert!(summary["learner"]["global_iteration"].as_u64().unwrap() >= target);
    assert!(
        summary["learner"]["updates"].as_u64().unwrap()
            > summary["learner"]["updates_this_run"].as_u64().unwrap(),
        "the resumed learner continued its update count: {summary}"
    );

    stops_at_its_time_limit(&config, &run_dir, target);
    // The learning curve: the untrained point first, as CSV and PNG.
    let csv = std::fs::read_to_string(run_dir.join("curve.csv")).unwrap();
    let rows: Vec<&str> = csv.lines().collect();
    assert!(
        rows[0].starts_with("global_iteration,weights_version"),
        "{csv}"
    );
    assert!(rows.len() >= 2, "{csv}");
    let first: Vec<&str> = rows[1].split(',').collect();
    assert_eq!(
        (first[1], first[2]),
        ("1", "0"),
        "the first point evaluates the untrained weights (version 1, no update): {csv}"
    );
    let png = std::fs::read(run_dir.join("curve.png")).unwrap();
    assert_eq!(&png[1..4], b"PNG");

    // A launcher killed outright leaves no orphans: its children notice and stop.
    // The stopped run's endpoints go first, so that only the new run's count.
    let _ = std::fs::remove_file(run_dir.join("prometheus-targets.json"));
    let extra = ["--actors", "1", "--resume"];
    let (killed, _) = Launch::start_until_up(&config, &run_dir, &extra, "the resumed run up", 4);
    killed.signal("-KILL");
    let children = format!("--config {}", run_dir.join("config.toml").display());
    wait_for(
        "the children to stop after the launcher was killed",
        &killed,
        Duration::from_secs(90),
        || pid_of(&children).is_none(),
    );
}

/// Ctrl-C: the children lead groups of their own, so only the launcher gets the SIGINT and
/// stops them in order: actors, then the learner (final checkpoint), then replay (snapshot).
/// Returns the launch's summary.
fn ctrl_c_stops_in_order(launch: Launch, run_dir: &Path, actor_pattern: &str) -> Value {
    let actor = pid_of(actor_pattern).expect("actor 0 runs");
    assert_ne!(process_group(actor), process_group(launch.child.id()));
    launch.ctrl_c();
    let log_file = launch.log.clone();
    let (status, summary) = launch.finish(Duration::from_secs(120));
    assert!(status.success(), "{status}: {summary}");
    assert_eq!(summary["reason"], "signal");
    let log = std::fs::read_to_string(log_file).unwrap();
    let stopped = |name: &str| {
        log.find(&format!("opg-launch: {name} stopped (exit status: 0)"))
            .unwrap_or_else(|| panic!("{name} did not stop cleanly; log:\n{log}"))
    };
    let learner_stopped = stopped("learner");
    for name in ["actor-0", "actor-1", "evaluator"] {
        assert!(
            stopped(name) < learner_stopped,
            "{name} after the learner:\n{log}"
        );
    }
    assert!(
        learner_stopped < stopped("replay"),
        "replay before the learner:\n{log}"
    );
    assert!(summary["learner"]["checkpoint"].is_string(), "{summary}");
    assert!(
        summary["replay"]["snapshot_bytes"].as_u64() > Some(0),
        "{summary}"
    );
    assert!(run_dir.join("replay/replay.snapshot").is_file());
    // What an operator runs after a crash: both read back whole, and say what they hold.
    let check = |bin: &str, dir: &str| {
        let o = Command::new(binary(bin))
            .arg("--config")
            .arg(run_dir.join("config.toml"))
            .args(["check", "--run-dir"])
            .arg(run_dir.join(dir))
            .output()
            .unwrap();
        let report: Value = serde_json::from_slice(&o.stdout).unwrap_or(Value::Null);
        (o.status.success(), report)
    };
    let (ok, learner) = check("opg-learner", "learner");
    assert!(
        ok && learner["unreadable"] == serde_json::json!([]),
        "{learner}"
    );
    assert_eq!(
        learner["latest"],
        summary["learner"]["checkpoint"]
            .as_str()
            .unwrap()
            .rsplit('/')
            .next()
            .unwrap()
    );
    let (ok, replay) = check("opg-replay", "replay");
    assert!(
        ok && replay["items"] == summary["replay"]["items"],
        "{replay} vs {summary}"
    );
    assert!(
        !check("opg-learner", "nothing-here").0,
        "no checkpoints is a failed check"
    );
    summary
}

/// A real Prometheus (Debian's package; `scripts/test.sh` installs it) on the run's own
/// scrape configuration reads an actor, a replay and a learner metric back, and has loaded the
/// alert rules.
fn prometheus_reads_the_run(run_dir: &Path, scratch: &Path, launch: &Launch) {
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let addr = format!("127.0.0.1:{port}");
    let mut prometheus = Command::new("prometheus")
        .arg(format!(
            "--config.file={}",
            run_dir.join("prometheus.yml").display()
        ))
        .arg(format!(
            "--storage.tsdb.path={}",
            scratch.join("prometheus").display()
        ))
        .arg(format!("--web.listen-address={addr}"))
        .stdout(Stdio::null())
        .stderr(std::fs::File::create(scratch.join("prometheus.log")).unwrap())
        .spawn()
        .expect("prometheus runs (Debian package `prometheus`; scripts/test.sh installs it)");
    let query = |q: &str| -> Vec<Value> {
        get_body(&addr, &format!("/api/v1/query?query={q}"))
            .and_then(|body| serde_json::from_str::<Value>(&body).ok())
            .and_then(|v| v["data"]["result"].as_array().cloned())
            .unwrap_or_default()
    };
    wait_for(
        "Prometheus to scrape actor, replay and learner",
        launch,
        Duration::from_secs(90),
        || {
            let actors = query("opg_actor_actions_total");
            let replay = query("opg_replay_items");
            let learner = query("opg_learner_updates_total");
            actors.len() == 2
                && !replay.is_empty()
                && !learner.is_empty()
                && actors.iter().all(|r| r["metric"]["job"] == "opg-actor")
        },
    );
    let rules = get_body(&addr, "/api/v1/rules").unwrap_or_default();
    for alert in [
        "OpgProcessDown",
        "OpgLearnerNoUpdates",
        "OpgReplayNotGrowing",
    ] {
        assert!(rules.contains(alert), "rule {alert} not loaded: {rules}");
    }
    let _ = prometheus.kill();
    let _ = prometheus.wait();
}

/// The body of an HTTP/1.0 GET (1.0: no chunked encoding to undo).
fn get_body(addr: &str, path: &str) -> Option<String> {
    use std::io::Write;
    let mut s = std::net::TcpStream::connect(addr).ok()?;
    s.set_read_timeout(Some(Duration::from_secs(10))).ok()?;
    write!(s, "GET {path} HTTP/1.0\r\nHost: {addr}\r\n\r\n").ok()?;
    let mut out = String::new();
    s.read_to_string(&mut out).ok()?;
    let (head, body) = out.split_once("\r\n\r\n")?;
    head.starts_with("HTTP/1.0 200")
        .then(|| body.to_string())
        .or_else(|| head.starts_with("HTTP/1.1 200").then(|| body.to_string()))
}

#[test]
fn a_teacher_plays_its_share_of_episodes_and_the_learner_sees_them_flagged() {
    let dir = tempfile::tempdir().unwrap();
    let base = smoke_config(dir.path(), "teach");
    let config = dir.path().join("teacher.toml");
    let text = std::fs::read_to_string(&base).unwrap();
    // The smoke profile turns the default profile's teacher off; here it plays half the
    // episodes (the default teacher, the planner).
    let text = text.replace("teacher_share = 0.0", "teacher_share = 0.5");
    assert!(text.contains("teacher_share = 0.5"), "{text}");
    std::fs::write(&config, text).unwrap();
    let run_dir = dir.path().join("run");
    let processes = "four processes up (replay, learner, one actor, evaluator)";
    let (launch, eps) = Launch::start_until_up(&config, &run_dir, &["--actors", "1"], processes, 4);
    let (learner, actor) = (&eps["learner"], &eps["actor-0"]);
    wait_for(
        "the learner training on planner demonstrations and on the policy's own actions",
        &launch,
        Duration::from_secs(180),
        || {
            metric(learner, "opg_learner_demonstrations_total") >= 4.0
                && metric(learner, "opg_learner_updates_total") * 4.0
                    > metric(learner, "opg_learner_demonstrations_total") + 4.0
        },
    );
    assert_eq!(
        metric(
            learner,
            "opg_learner_demonstrations_total{teacher=\"heuristic\"}"
        ),
        0.0,
        "only the configured teacher"
    );
    assert!(metric(actor, "opg_actor_actions_total") >= 4.0);
    launch.signal("-INT");
    let (status, summary) = launch.finish(Duration::from_secs(120));
    assert!(status.success(), "{status}: {summary}");
}

/// The smoke profile as a user runs it: no namespace configured.
fn plain_smoke_config(dir: &Path) -> PathBuf {
    let manifest = std::env::var_os("CARGO_MANIFEST_DIR").expect("run through cargo");
    let path = dir.join("plain-smoke.toml");
    std::fs::copy(PathBuf::from(manifest).join("../configs/smoke.toml"), &path).unwrap();
    path
}

/// The namespace a launch wrote into its run's config.toml.
fn run_namespace(run_dir: &Path) -> String {
    let text = std::fs::read_to_string(run_dir.join("config.toml")).unwrap();
    let config: toml::Table = text.parse().unwrap();
    config["ipc"]["namespace"].as_str().unwrap().to_string()
}

#[test]
fn two_runs_side_by_side_keep_to_their_own_namespaces() {
    let dir = tempfile::tempdir().unwrap();
    let config = plain_smoke_config(dir.path());
    let processes = "four processes up (replay, learner, one actor, evaluator)";
    let (a_dir, b_dir) = (dir.path().join("run-a"), dir.path().join("run-b"));
    let (a, a_eps) = Launch::start_until_up(&config, &a_dir, &["--actors", "1"], processes, 4);
    let (b, b_eps) = Launch::start_until_up(&config, &b_dir, &["--actors", "1"], processes, 4);
    let (a_ns, b_ns) = (run_namespace(&a_dir), run_namespace(&b_dir));
    assert!(
        a_ns.starts_with("opg-run-a-") && b_ns.starts_with("opg-run-b-"),
        "{a_ns} {b_ns}"
    );
    for (launch, eps) in [(&a, &a_eps), (&b, &b_eps)] {
        wait_for(
            "both runs training",
            launch,
            Duration::from_secs(180),
            || {
                metric(&eps["actor-0"], "opg_actor_actions_total") >= 10.0
                    && metric(&eps["learner"], "opg_learner_updates_total") >= 3.0
            },
        );
    }
    // Each run's replay and learner have seen its own actor's actions and no more: read
    // replay and learner first, the actor (whose count only grows) last. One in flight may
    // count on the receiving side first; the other run's tens of actions would show.
    for (name, eps) in [("run a", &a_eps), ("run b", &b_eps)] {
        let inserted = metric(&eps["replay"], "opg_replay_inserts_total");
        let reported = metric(&eps["learner"], "opg_learner_global_iteration");
        let acted = metric(&eps["actor-0"], "opg_actor_actions_total");
        assert!(
            inserted <= acted + 1.0 && reported <= acted + 1.0,
            "{name}: replay holds {inserted} inserts and the learner {reported} actions, \
             but its actor acted {acted} times"
        );
    }
    corrupted_weights_are_skipped(&a_dir, &a, &a_eps, &b_eps);
    // A third launch onto run a's namespace is refused, naming it and who holds it.
    let onto_a = dir.path().join("onto-a.toml");
    let smoke = std::fs::read_to_string(&config).unwrap();
    std::fs::write(&onto_a, format!("{smoke}\n[ipc]\nnamespace = \"{a_ns}\"\n")).unwrap();
    let c_dir = dir.path().join("run-c");
    let refused = Command::new(binary("opg-launch"))
        .arg("--config")
        .arg(&onto_a)
        .arg("--run-dir")
        .arg(&c_dir)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&refused.stderr);
    assert_eq!(refused.status.code(), Some(2), "{err}");
    assert!(
        err.contains(&a_ns) && err.contains("opg-replay") && err.contains("run-a"),
        "{err}"
    );
    assert!(!c_dir.exists(), "a refused launch touches nothing");
    for launch in [a, b] {
        launch.signal("-INT");
        let (status, summary) = launch.finish(Duration::from_secs(120));
        assert!(status.success(), "{status}: {summary}");
    }
    // Each run's shared-memory files went with it.
    let left: Vec<String> = std::fs::read_dir("/dev/shm")
        .unwrap()
        .filter_map(|e| e.ok()?.file_name().into_string().ok())
        .filter(|n| n.contains(&a_ns) || n.contains(&b_ns))
        .collect();
    assert!(left.is_empty(), "{left:?}");
}

/// Corrupted weights published on run a's weights service (as a faulty process would) are
/// skipped and counted by its actor and its evaluator, and run a keeps training on the
/// learner's next broadcasts; run b, on its own namespace, sees none of them.
fn corrupted_weights_are_skipped(
    a_dir: &Path,
    a: &Launch,
    a_eps: &HashMap<String, String>,
    b_eps: &HashMap<String, String>,
) {
    let config = opg_common::config::Config::from_file(&a_dir.join("config.toml")).unwrap();
    let names = opg_ipc::services::ServiceNames::new(config.ipc.namespace());
    let node = opg_ipc::services::node(&config.ipc, "corrupter").unwrap();
    let writer = opg_ipc::services::open_stream(
        &node,
        &names.weights,
        opg_ipc::broadcast::latest_value_qos(&config),
    )
    .unwrap()
    .publisher_builder()
    .initial_max_slice_len(64)
    .create()
    .unwrap();
    let skipped = |addr: &str, process: &str| {
        let name = format!("opg_{process}_rejected_broadcasts_total");
        labelled_metric(addr, &name, r#"message="weights""#)
    };
    let actor_skipped = || skipped(&a_eps["actor-0"], "actor");
    let eval_skipped = || skipped(&a_eps["evaluator"], "eval");
    let (updates, version) = (
        metric(&a_eps["learner"], "opg_learner_updates_total"),
        metric(&a_eps["actor-0"], "opg_actor_weights_version"),
    );
    // The learner broadcasts every few updates and a listener keeps the newest message only:
    // the corrupted one goes out again and again until both have read one.
    wait_for(
        "run a's actor and evaluator skipping corrupted weights",
        a,
        Duration::from_secs(120),
        || {
            opg_ipc::services::update_connections(&writer);
            opg_ipc::services::publish(&writer, b"corrupted weights").unwrap();
            actor_skipped() >= 1.0 && eval_skipped() >= 1.0
        },
    );
    drop((writer, node));
    wait_for("run a training on", a, Duration::from_secs(120), || {
        metric(&a_eps["learner"], "opg_learner_updates_total") >= updates + 5.0
            && metric(&a_eps["actor-0"], "opg_actor_weights_version") > version
    });
    assert_eq!(
        skipped(&b_eps["actor-0"], "actor"),
        0.0,
        "run b saw run a's traffic"
    );
}

/// The sum of the series of `name` whose labels include `label` (e.g. `message="weights"`).
fn labelled_metric(addr: &str, name: &str, label: &str) -> f64 {
    let Ok(text) = http_get(addr.parse().unwrap(), "/metrics") else {
        return f64::NAN;
    };
    text.lines()
        .filter(|l| l.starts_with(name) && l[name.len()..].starts_with('{') && l.contains(label))
        .filter_map(|l| l.split_whitespace().last()?.parse::<f64>().ok())
        .sum()
}

#[test]
fn an_evaluator_out_of_restarts_leaves_the_run_training() {
    let dir = tempfile::tempdir().unwrap();
    let config = smoke_config(dir.path(), "noeval");
    let run_dir = dir.path().join("run");
    // A curve.csv whose middle row is garbage: the evaluator refuses it at every start.
    std::fs::create_dir_all(&run_dir).unwrap();
    std::fs::write(
        run_dir.join("curve.csv"),
        "header\nnot,a,row\n1,2,3,4,5,6,7,8\n",
    )
    .unwrap();
    let launch = Launch::start(&config, &run_dir, &["--actors", "1", "--max-restarts", "1"]);
    wait_for(
        "the evaluator given up on",
        &launch,
        Duration::from_secs(120),
        || {
            launch
                .log()
                .contains("evaluator exceeded 1 restarts; the run goes on without it")
        },
    );
    let learner = wait_endpoint(&run_dir, "learner", &launch);
    let before = metric(&learner, "opg_learner_updates_total");
    wait_for(
        "training going on",
        &launch,
        Duration::from_secs(120),
        || metric(&learner, "opg_learner_updates_total") >= before + 5.0,
    );
    launch.signal("-INT");
    let (status, summary) = launch.finish(Duration::from_secs(120));
    assert!(status.success(), "{status}: {summary}");
    assert_eq!(summary["restarts"]["evaluator"], 2, "{summary}");
}

/// The metrics address of `process` once the launch has written it.
fn wait_endpoint(run_dir: &Path, process: &str, launch: &Launch) -> String {
    let mut found = None;
    wait_for(
        &format!("{process}'s endpoint"),
        launch,
        Duration::from_secs(120),
        || {
            found = endpoints(run_dir)
                .into_iter()
                .find(|(n, _)| n == process)
                .map(|(_, a)| a);
            found.is_some()
        },
    );
    found.expect("waited for it")
}
