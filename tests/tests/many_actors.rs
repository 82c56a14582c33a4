//! A run's iceoryx2 limits follow `replay.max_publishers`: 32 actors on one host start and
//! train on the smoke profile (iceoryx2's defaults admit about 18), and a launch asking for
//! more actors than the key allows is refused, naming it. A test file of its own: 32 actor
//! processes (about 8 GB together) should not share the machine with the other launch tests.

use std::io::Read;
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use opg_integration_tests::{binary, kill_if_running};
use serde_json::Value;

fn smoke_toml() -> String {
    let manifest = std::env::var_os("CARGO_MANIFEST_DIR").expect("run through cargo");
    std::fs::read_to_string(PathBuf::from(manifest).join("../configs/smoke.toml")).unwrap()
}

#[test]
fn thirty_two_actors_start_on_one_host_and_more_than_the_key_allows_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("smoke.toml");
    std::fs::write(&config, smoke_toml()).unwrap();

    // One more than the embedded default allows: refused before anything starts.
    let refused = Command::new(binary("opg-launch"))
        .arg("--config")
        .arg(&config)
        .args(["--actors", "65", "--run-dir"])
        .arg(dir.path().join("refused"))
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&refused.stderr);
    assert_eq!(refused.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains("--actors 65") && stderr.contains("replay.max_publishers"),
        "{stderr}"
    );
    assert!(
        !dir.path().join("refused").exists(),
        "a refused launch touches nothing"
    );

    let run_dir = dir.path().join("run");
    let log = dir.path().join("launch.log");
    let mut launch = Command::new(binary("opg-launch"))
        .arg("--config")
        .arg(&config)
        .args(["--actors", "32", "--run-dir"])
        .arg(&run_dir)
        .stdout(Stdio::piped())
        .stderr(std::fs::File::create(&log).unwrap())
        .spawn()
        .unwrap();
    let read_log = || std::fs::read_to_string(&log).unwrap_or_default();
    // Replay, the learner, 32 actors and the evaluator report ready; then training goes on.
    let start = Instant::now();
    let all_ready = |text: &str| text.matches(" ready, metrics at").count() == 35;
    let trained = |text: &str| {
        text.lines()
            .rev()
            .find(|l| l.contains(" updates ("))
            .and_then(|l| {
                l.split(" · ")
                    .find(|f| f.ends_with(")") && f.contains(" updates ("))
            })
            .and_then(|f| f.split(' ').next()?.parse::<u64>().ok())
            .is_some_and(|updates| updates >= 5)
    };
    loop {
        let text = read_log();
        if all_ready(&text) && trained(&text) {
            break;
        }
        assert!(
            start.elapsed() < Duration::from_secs(400) && launch.try_wait().unwrap().is_none(),
            "32 actors did not all start and train; log:\n{text}"
        );
        std::thread::sleep(Duration::from_millis(500));
    }
    let _ = Command::new("kill")
        .args(["-INT", &launch.id().to_string()])
        .status();
    let deadline = Instant::now() + Duration::from_secs(180);
    let status = loop {
        if let Some(s) = launch.try_wait().unwrap() {
            break s;
        }
        if Instant::now() > deadline {
            kill_if_running(&mut launch);
            panic!("the 32-actor launch did not stop; log:\n{}", read_log());
        }
        std::thread::sleep(Duration::from_millis(200));
    };
    let mut out = String::new();
    launch
        .stdout
        .take()
        .unwrap()
        .read_to_string(&mut out)
        .unwrap();
    let summary: Value = out
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .next_back()
        .unwrap_or_else(|| panic!("no summary; log:\n{}", read_log()));
    assert!(status.success(), "{status}: {summary}");
    assert!(summary["replay_items"].as_f64() > Some(0.0), "{summary}");
    let restarts = summary["restarts"].as_object().unwrap();
    assert!(
        restarts.values().all(|r| r == 0),
        "no process needed a restart: {summary}"
    );
}
