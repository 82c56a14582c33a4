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

/// The repository's `models/`.
fn models_dir() -> PathBuf {
    let manifest = std::env::var_os("CARGO_MANIFEST_DIR").expect("run the tests through cargo");
    PathBuf::from(manifest).join("../models")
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
    let models = models_dir();
    let total: u64 = walk(&models)
        .iter()
        .map(|f| f.metadata().unwrap().len())
        .sum();
    assert!(
        total <= 10_000_000,
        "models/ holds {total} bytes, over 10 MB"
    );
    replays_first_trial(
        SHIPPED,
        "opg",
        Mask::Learned,
        "learned-s0",
        "random-15",
        "0",
    );
}

/// The mask a replayed checkpoint perceives.
#[derive(Clone, Copy)]
enum Mask {
    /// What its configuration says (visible for GTI and OPG-visible).
    Configured,
    /// The learned amodal network's prediction (`models/amodal-v1`), as the amodal rows are
    /// deployed.
    Learned,
}

/// The first recorded trial of `suite` at `seed` in `models/<model>/eval/<eval>` (plain or
/// compressed), played again by `--policy <policy>` on `models/<model>`, action for action.
fn replays_first_trial(model: &str, policy: &str, mask: Mask, eval: &str, suite: &str, seed: &str) {
    let models = models_dir();
    let dir = models.join(model);
    let out = tempfile::tempdir().unwrap();
    let mut eval_cmd = Command::new(binary("opg-eval"));
    eval_cmd
        .args(["--policy", policy, "--checkpoint"])
        .arg(&dir)
        .args(["--suite", suite, "--trials", "1", "--seed", seed]);
    if let Mask::Learned = mask {
        eval_cmd
            .args(["--amodal", "learned", "--amodal-checkpoint"])
            .arg(models.join(AMODAL));
    }
    let status = eval_cmd
        .args(["--workers", "1", "--out"])
        .arg(out.path())
        .status()
        .expect("opg-eval runs");
    assert!(status.success(), "{model}: opg-eval exited with {status}");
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
    use Mask::{Configured, Learned};
    let s7000 = |model, policy, mask| {
        replays_first_trial(model, policy, mask, "eval-s7000", "random-15", "7000")
    };
    s7000("gti-90m-v1", "gti", Configured);
    s7000("gti-90m-v2", "gti", Configured);
    s7000("gti-amodal-90m-v1", "gti-amodal", Learned);
    s7000("ge-grasp-90m-v1", "ge-grasp", Configured);
    s7000("opg-no-coordinator-90m-v1", "opg-no-coordinator", Learned);
    s7000("opg-paper-90m-v1", "opg", Learned);
    // #18's teacher-window run keeps its evaluations under the recipe runs' names.
    replays_first_trial(
        "recipe-teacher9k-90m-v1",
        "opg",
        Learned,
        "learned-s7000",
        "random-15",
        "7000",
    );
    replays_first_trial(
        "opg-visible-90m-v1",
        "opg-visible",
        Configured,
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
