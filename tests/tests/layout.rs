//! The crate layout's dependency rules (docs/ARCHITECTURE.md §3), checked on the real
//! dependency graph with `cargo tree`: the simulator links neither libtorch nor any IPC, the
//! evaluation harness and the amodal module link no IPC and not the learner, and the shared
//! vocabulary links none of the heavy crates.

use std::process::Command;

/// Every package in `package`'s dependency tree (all edge kinds, as `cargo tree -p` prints
/// them), one name per line.
fn tree(package: &str) -> Vec<String> {
    let out = Command::new(env!("CARGO"))
        .args([
            "tree",
            "--offline",
            "--locked",
            "--prefix",
            "none",
            "--format",
            "{p}",
            "-p",
            package,
        ])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("cargo runs");
    assert!(
        out.status.success(),
        "cargo tree -p {package}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .filter_map(|l| l.split_whitespace().next())
        .map(str::to_string)
        .collect()
}

fn assert_free_of(package: &str, forbidden: &[&str]) {
    let names = tree(package);
    assert!(
        names.iter().any(|n| n == package),
        "the tree of {package} names it: {names:?}"
    );
    for bad in forbidden {
        assert!(
            !names.iter().any(|n| n == bad),
            "{package} must not depend on {bad} (docs/ARCHITECTURE.md §3)"
        );
    }
}

#[test]
fn the_simulator_links_neither_libtorch_nor_any_ipc() {
    assert_free_of(
        "opg-sim",
        &["tch", "iceoryx2", "opg-ipc", "tokio", "prometheus"],
    );
}

#[test]
fn evaluation_and_the_amodal_module_link_no_ipc_and_not_the_learner() {
    for package in ["opg-eval", "opg-amodal", "opg-play", "opg-ge-grasp"] {
        assert_free_of(
            package,
            &["iceoryx2", "opg-ipc", "opg-learner", "opg-replay"],
        );
    }
}

#[test]
fn the_shared_vocabulary_and_the_networks_stay_light() {
    assert_free_of(
        "opg-common",
        &["tch", "rapier3d", "iceoryx2", "tokio", "prometheus", "zstd"],
    );
    assert_free_of("opg-policy", &["rapier3d", "iceoryx2", "opg-ipc"]);
    assert_free_of("opg-ipc", &["rapier3d", "opg-sim"]);
}

#[test]
fn zenoh_stays_in_the_bridge_and_the_bridge_links_neither_libtorch_nor_the_simulator() {
    assert_free_of("opg-bridge", &["tch", "rapier3d", "opg-sim", "opg-policy"]);
    for package in [
        "opg-ipc",
        "opg-replay",
        "opg-learner",
        "opg-actor",
        "opg-ops",
    ] {
        assert_free_of(package, &["zenoh"]);
    }
}
