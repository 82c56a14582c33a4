//! # opg-integration-tests
//!
//! Tests that run the OPG binaries as separate processes, the way a user or `opg-launch` does.
//! The binaries are found beside the test executable in the cargo target directory, so
//! `scripts/test.sh` builds them (`cargo build --workspace --bins`) before running the tests.
//!
//! # Layout
//! - [`binary`]: locating a built binary.
//! - [`spawn_logged`], [`kill_if_running`]: a binary run as a child process of the test.
//! - [`SmallDisk`]: a tiny tmpfs, for what a full disk does to a run.
//! - [`launch`]: `opg-launch` as a child of a test.

pub mod launch;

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

/// A tmpfs of a few KiB mounted on a fresh folder for the test's life: a disk that fills.
/// Mounting needs root, which the tests have where CI runs them (this project's machine);
/// elsewhere the mount fails, and the test says why.
#[derive(Debug)]
pub struct SmallDisk {
    dir: tempfile::TempDir,
}

impl SmallDisk {
    /// Mounts a tmpfs of `kib` KiB.
    pub fn mount(kib: u32) -> SmallDisk {
        let dir = tempfile::tempdir().expect("a folder to mount on");
        let status = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={kib}k"), "tmpfs"])
            .arg(dir.path())
            .status()
            .expect("mount runs");
        assert!(
            status.success(),
            "mounting a {kib} KiB tmpfs failed: the full-disk tests need root"
        );
        SmallDisk { dir }
    }

    /// Where it is mounted.
    pub fn path(&self) -> &Path {
        self.dir.path()
    }
}

impl Drop for SmallDisk {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(self.dir.path()).status();
    }
}
