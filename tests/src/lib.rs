//! # opg-integration-tests
//!
//! Tests that run the OPG binaries as separate processes, the way a user or `opg-launch` does.
//! The binaries are found beside the test executable in the cargo target directory, so
//! `scripts/test.sh` builds them (`cargo build --workspace --bins`) before running the tests.
//!
//! # Layout
//! - [`binary`]: locating a built binary.
//! - [`spawn_logged`], [`kill_if_running`]: a binary run as a child process of the test.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

/// Path of a workspace binary built in the same profile as the running test.
pub fn binary(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    // target/<profile>/deps/<test> → target/<profile>/<name>
    let dir = exe
        .parent()
        .and_then(|d| d.parent())
        .expect("target/<profile>");
    let path = dir.join(name);
    assert!(
        path.exists(),
        "{} is not built; run `cargo build --workspace --bins` in the same profile first (scripts/test.sh does)",
        path.display()
    );
    path
}

/// The repository's `data/` folder. Read at run time (cargo sets the variable when it runs
/// tests) so a test binary never carries the path of the checkout that compiled it.
pub fn data_dir() -> PathBuf {
    let manifest = std::env::var_os("CARGO_MANIFEST_DIR").expect("run the tests through cargo");
    PathBuf::from(manifest).join("../data")
}

/// Spawns `command` with its stdout piped to the test and its stderr written to the file `log`.
pub fn spawn_logged(command: &mut Command, log: &Path) -> Child {
    command
        .stdout(Stdio::piped())
        .stderr(std::fs::File::create(log).expect("log file"))
        .spawn()
        .expect("binary runs")
}

/// Kills `child` (SIGKILL) and reaps it, unless it has already exited: for a test's `Drop`.
pub fn kill_if_running(child: &mut Child) {
    if let Ok(None) = child.try_wait() {
        let _ = child.kill();
        let _ = child.wait();
    }
}
