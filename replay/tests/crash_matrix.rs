//! The crash matrix of a snapshot write: at every step (create, halfway through the items,
//! sync, rename, directory sync) an injected crash (a panic, which skips every cleanup the way
//! a killed process does) or an injected error (a full disk's), and after each, a restore finds
//! the old snapshot or the new one, never neither and never a mix; an error leaves no
//! temporary file. (A real full disk: tests/tests/replay.rs.)

use std::path::Path;
use std::sync::Arc;

use opg_common::config::ReplayConfig;
use opg_ipc::wire::{decode_meta, encode_transition, fixtures};
use opg_replay::snapshot::{self, RestoreOutcome, SnapshotItems};
use opg_replay::store::ReplayStore;

/// Every step of a snapshot write that has a fault point.
const STEPS: [&str; 5] = [
    "snapshot::create",
    "snapshot::write_items",
    "snapshot::sync",
    "snapshot::rename",
    "snapshot::sync_dir",
];

fn items(count: u64, first_key: u64) -> SnapshotItems {
    (0..count)
        .map(|i| {
            let bytes = encode_transition(&fixtures::transition(16, first_key + i, false)).unwrap();
            (first_key + i, 1.0, Arc::from(bytes))
        })
        .collect()
}

/// What a restore of `dir` finds: (items, inserts), or None when nothing was restored.
fn restored(dir: &Path) -> Option<(usize, u64)> {
    let mut store = ReplayStore::new(&ReplayConfig::default());
    match snapshot::restore(dir, &mut store, 64 << 20) {
        RestoreOutcome::Restored(counts) => {
            for item in store.iter() {
                decode_meta(&item.message).expect("restored items decode");
            }
            Some((store.len(), counts.inserts))
        }
        RestoreOutcome::Missing => None,
        RestoreOutcome::SetAside { error, .. } => panic!("a torn snapshot: {error}"),
    }
}

fn leftovers(dir: &Path) -> Vec<String> {
    std::fs::read_dir(dir)
        .unwrap()
        .filter_map(|e| e.ok()?.file_name().into_string().ok())
        .filter(|n| n.contains(".tmp"))
        .collect()
}

#[test]
fn every_crash_or_error_while_writing_a_snapshot_restores_the_old_or_the_new() {
    let scenario = fail::FailScenario::setup();
    let (old, new) = (items(6, 0), items(10, 6));
    for step in STEPS {
        for (fault, action) in [("crash", "panic"), ("error", "return")] {
            let dir = tempfile::tempdir().unwrap();
            snapshot::write(dir.path(), &old, 6, 0).unwrap();
            fail::cfg(step, action).unwrap();
            let outcome = std::panic::catch_unwind(|| snapshot::write(dir.path(), &new, 16, 0));
            fail::remove(step);
            let found = restored(dir.path()).unwrap_or_else(|| panic!("{step} {fault}: nothing"));
            let case = format!("{step}, {fault}");
            match outcome {
                Ok(Ok(_)) => panic!("{case}: the fault point was not reached"),
                Ok(Err(e)) => {
                    // An error is reported before the rename took effect, or after it
                    // (the directory sync): then the new snapshot is in place.
                    let expected = if step == "snapshot::sync_dir" {
                        (10, 16)
                    } else {
                        (6, 6)
                    };
                    assert_eq!(found, expected, "{case}: {e}");
                    assert_eq!(leftovers(dir.path()), Vec::<String>::new(), "{case}");
                }
                Err(_) => {
                    assert!(found == (6, 6) || found == (10, 16), "{case}: {found:?}");
                    // Restore removed what the crash left; the next write goes through.
                    assert_eq!(leftovers(dir.path()), Vec::<String>::new(), "{case}");
                    snapshot::write(dir.path(), &new, 16, 0).unwrap();
                    assert_eq!(restored(dir.path()), Some((10, 16)), "{case}");
                }
            }
        }
    }
    scenario.teardown();
}
