//! The crash matrix of a checkpoint save: at every step (each file's create and sync, the
//! folder's rename, `latest`'s write and rename, the final directory sync, pruning) an injected
//! crash (a panic, which skips every cleanup the way a killed process does) or an injected
//! error (a full disk's), at each occurrence of the step; after each, what `latest` names and
//! what a resume picks read back whole, and are the old checkpoint or the new one. An error
//! leaves no temporary file; after a crash the next save goes through and removes them.

mod support;
use support::at;

use std::path::Path;

use opg_common::config::Config;
use opg_learner::checkpoint;
use opg_learner::progress::Progress;
use opg_learner::trainer::Trainer;
use tch::Device;

/// Every fault point of a save, and how often one save reaches it (at most).
const STEPS: [(&str, usize); 6] = [
    ("checkpoint::create_file", 5), // policy, optimizer, target, state.json, latest
    ("checkpoint::sync_file", 5),
    ("checkpoint::rename_folder", 1),
    ("checkpoint::rename_latest", 1),
    ("checkpoint::sync_root", 1),
    ("checkpoint::prune", 1),
];

/// The update count of what `latest` names and of what a resume would pick, each verified.
fn saved_updates(run: &Path) -> (u64, u64) {
    let latest = checkpoint::resolve(run).expect("latest names a folder");
    checkpoint::verify(&latest).expect("what latest names reads back whole");
    let (resumed, passed_over) = checkpoint::newest_valid(run).expect("a checkpoint to resume");
    assert!(passed_over.is_empty(), "{passed_over:?}");
    let updates = |dir: &Path| checkpoint::read_state(dir).unwrap().updates;
    (updates(&latest), updates(&resumed))
}

fn temporaries(run: &Path) -> Vec<String> {
    std::fs::read_dir(checkpoint::checkpoints_dir(run))
        .unwrap()
        .filter_map(|e| e.ok()?.file_name().into_string().ok())
        .filter(|n| n.contains(".tmp-"))
        .collect()
}

#[test]
fn every_crash_or_error_while_saving_a_checkpoint_leaves_the_old_or_the_new() {
    let scenario = fail::FailScenario::setup();
    let config = Config::default();
    tch::manual_seed(3);
    let trainer = Trainer::new(&config, Device::Cpu);
    let progress = Progress::new(&config.method);
    let save = |run: &Path, updates| checkpoint::save(run, &trainer, &progress, at(updates), 0, 3);
    let mut reached_steps = std::collections::BTreeSet::new();
    for (step, reached) in STEPS {
        for skip in 0..reached {
            // Pruning has no error path: only a crash there.
            let faults: &[(&str, &str)] = if step == "checkpoint::prune" {
                &[("crash", "panic")]
            } else {
                &[("crash", "panic"), ("error", "return")]
            };
            for &(fault, action) in faults {
                let case = format!("{step} (occurrence {}), {fault}", skip + 1);
                let dir = tempfile::tempdir().unwrap();
                save(dir.path(), 1).unwrap();
                fail::cfg(step, &format!("{skip}*off->{action}")).unwrap();
                let outcome =
                    std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| save(dir.path(), 2)));
                fail::remove(step);
                let (latest, resumed) = saved_updates(dir.path());
                assert!(latest == 1 || latest == 2, "{case}: latest names {latest}");
                assert!(
                    resumed >= latest,
                    "{case}: resume picks {resumed}, latest {latest}"
                );
                match outcome {
                    // The step is reached fewer times than `skip` + 1 in this save.
                    Ok(Ok(_)) => assert_eq!((latest, resumed), (2, 2), "{case}"),
                    Ok(Err(_)) => {
                        reached_steps.insert(step);
                        assert_eq!(temporaries(dir.path()), Vec::<String>::new(), "{case}");
                        // Past the rename of `latest`, the new one is in place.
                        let expected = if step == "checkpoint::sync_root" {
                            2
                        } else {
                            1
                        };
                        assert_eq!(latest, expected, "{case}");
                    }
                    Err(_) => {
                        reached_steps.insert(step);
                        save(dir.path(), 3).unwrap();
                        assert_eq!(saved_updates(dir.path()), (3, 3), "{case}");
                        assert_eq!(temporaries(dir.path()), Vec::<String>::new(), "{case}");
                    }
                }
            }
        }
    }
    // Every point is where the save passes (a renamed point would make its cases no-ops).
    assert_eq!(reached_steps.len(), STEPS.len(), "{reached_steps:?}");
    scenario.teardown();
}
