//! What CI runs: every fuzz target briefly, in worker processes of the `opg-fuzz` binary under
//! the capping allocator, failing on any panic, over-allocation, abort or hang; and every kept
//! crash input once more.

use std::path::{Path, PathBuf};
use std::process::Command;

fn opg_fuzz() -> Command {
    Command::new(env!("CARGO_BIN_EXE_opg-fuzz"))
}

fn kept_crashes() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("crashes")
}

fn output_of(mut command: Command) -> (bool, String) {
    let out = command.output().expect("opg-fuzz runs");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    (out.status.success(), text)
}

#[test]
fn every_target_runs_briefly_without_a_crash() {
    // A fresh crash folder holding the kept inputs, so they seed this run too and whatever it
    // finds is written beside the build, not into the source tree.
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("fuzz-briefly");
    let _ = std::fs::remove_dir_all(&dir);
    for entry in std::fs::read_dir(kept_crashes()).unwrap().flatten() {
        if entry.path().is_dir() {
            let to = dir.join(entry.file_name());
            std::fs::create_dir_all(&to).unwrap();
            for file in std::fs::read_dir(entry.path()).unwrap().flatten() {
                std::fs::copy(file.path(), to.join(file.file_name())).unwrap();
            }
        }
    }
    let mut run = opg_fuzz();
    run.args(["run", "--seconds", "2", "--execs", "20000", "--seed", "19"])
        .arg("--crash-dir")
        .arg(&dir);
    let (ok, text) = output_of(run);
    println!("{text}");
    assert!(
        ok,
        "a fuzz target crashed; inputs in {}:\n{text}",
        dir.display()
    );
    let mut list = opg_fuzz();
    list.arg("list");
    let (_, names) = output_of(list);
    for name in names.lines().filter_map(|l| l.split_whitespace().next()) {
        assert!(
            text.lines().any(|l| l.starts_with(&format!("{name} "))),
            "target {name} did not report:\n{text}"
        );
    }
}

#[test]
fn kept_crash_inputs_no_longer_crash() {
    let mut replay = opg_fuzz();
    replay.arg("replay").arg("--crash-dir").arg(kept_crashes());
    let (ok, text) = output_of(replay);
    println!("{text}");
    assert!(ok, "a kept crash input crashes again:\n{text}");
    assert!(!text.contains("0 kept crash inputs"), "{text}");
}
