//! The policy shipped in `models/` plays as its recorded evaluation says: one random-15 trial
//! at seed 0 with the amodal network it is deployed with (`models/amodal-v1`), action for
//! action as the first trial of the recorded 100 (`models/<name>/eval/learned-s0`),
//! from the files a fresh clone has; so does each baseline checkpoint of the paper's Table I
//! (issue #21) with its own recorded evaluation.

use std::path::PathBuf;
use std::process::Command;

use opg_integration_tests::binary;
use serde_json::Value;

/// The shipped policy's folder under `models/` (the README's Table I row names it).
const SHIPPED: &str = "recipe-90m-v1";
/// The amodal network it is evaluated with, under `models/`.
const AMODAL: &str = "amodal-v1/amodal.safetensors";

fn model_dir() -> PathBuf {
    let manifest = std::env::var_os("CARGO_MANIFEST_DIR").expect("run the tests through cargo");
    PathBuf::from(manifest).join("../models").join(SHIPPED)
}

/// A result directory's results (its results.json, or the zstd-compressed results.json.zst
/// that `models/` keeps), as JSON.
fn read_results(dir: &std::path::Path) -> Value {
    let results = opg_eval::report::read_results(dir)
        .unwrap_or_else(|e| panic!("reading {}: {e:#}", dir.display()));
    serde_json::to_value(results).expect("results serialise")
}

/// The first trial of the suite `name` in an opg-eval results.json.
fn first_trial(results: &Value, name: &str) -> Value {
    let suite = results["suites"]
        .as_array()
        .expect("suites")
        .iter()
        .find(|s| s["suite"] == name)
        .unwrap_or_else(|| panic!("no {name} in the results"));
    suite["records"][0].clone()
}

#[test]
fn the_shipped_policy_plays_its_first_recorded_trial_again() {
    let model = model_dir();
    let models = model.parent().expect("models/");
    let total: u64 = walk(models)
        .iter()
        .map(|f| f.metadata().unwrap().len())
        .sum();
    assert!(
        total <= 10_000_000,
        "models/ holds {total} bytes, over 10 MB"
    );
    let out = tempfile::tempdir().unwrap();
    let status = Command::new(binary("opg-eval"))
        .args(["--policy", "opg", "--checkpoint"])
        .arg(&model)
        .args(["--suite", "random-15", "--trials", "1", "--seed", "0"])
        .args(["--amodal", "learned", "--amodal-checkpoint"])
        .arg(models.join(AMODAL))
        .args(["--workers", "1", "--out"])
        .arg(out.path())
        .status()
        .expect("opg-eval runs");
    assert!(status.success(), "opg-eval exited with {status}");
    let played = first_trial(&read_results(out.path()), "random-15");
    let recorded = first_trial(&read_results(&model.join("eval/learned-s0")), "random-15");
    for field in ["scene_seed", "actions", "end"] {
        assert_eq!(
            played[field], recorded[field],
            "trial 0's {field} differs from the recorded evaluation"
        );
    }
}

/// The first recorded trial of `suite` at `seed` in `models/<model>/eval/<eval>` (plain or
/// compressed),
/// played again by `--policy <policy>` on `models/<model>`.
fn replays_first_trial(model: &str, policy: &str, eval: &str, suite: &str, seed: &str) {
    let dir = model_dir().parent().expect("models/").join(model);
    let out = tempfile::tempdir().unwrap();
    let status = Command::new(binary("opg-eval"))
        .args(["--policy", policy, "--checkpoint"])
        .arg(&dir)
        .args(["--suite", suite, "--trials", "1", "--seed", seed])
        .args(["--workers", "1", "--out"])
        .arg(out.path())
        .status()
        .expect("opg-eval runs");
    assert!(status.success(), "opg-eval exited with {status}");
    let played = first_trial(&read_results(out.path()), suite);
    let recorded = first_trial(&read_results(&dir.join("eval").join(eval)), suite);
    for field in ["scene_seed", "actions", "end"] {
        assert_eq!(
            played[field], recorded[field],
            "{model}: trial 0's {field} differs from the recorded evaluation"
        );
    }
}

#[test]
fn the_baseline_checkpoints_play_their_first_recorded_trials_again() {
    replays_first_trial("gti-90m-v1", "gti", "eval-s7000", "random-15", "7000");
    replays_first_trial("gti-90m-v2", "gti", "eval-s7000", "random-15", "7000");
    replays_first_trial(
        "ge-grasp-90m-v1",
        "ge-grasp",
        "eval-s7000",
        "random-15",
        "7000",
    );
    replays_first_trial(
        "opg-visible-90m-v1",
        "opg-visible",
        "visible-s0",
        "random-15",
        "0",
    );
}

/// Every file under `dir`.
fn walk(dir: &std::path::Path) -> Vec<std::fs::DirEntry> {
    let mut files = Vec::new();
    for entry in std::fs::read_dir(dir).unwrap_or_else(|e| panic!("{}: {e}", dir.display())) {
        let entry = entry.unwrap();
        if entry.file_type().unwrap().is_dir() {
            files.extend(walk(&entry.path()));
        } else {
            files.push(entry);
        }
    }
    files
}
