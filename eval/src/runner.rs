//! Trials spread over worker threads. Each worker has its own copy of the method (networks
//! included) and takes the next trial from a shared counter; each trial is a pure function of
//! its spec, so the records, put back in spec order, do not depend on the worker count.
//! libtorch runs one thread per operation (set by the caller) for the same reason: a
//! convolution split over more threads may sum in another order and move an argmax.

use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::mpsc;

use opg_common::Config;
use opg_play::evaluate::TrialRecord;
use opg_sim::Perception;
use serde::Serialize;

use crate::method::Worker;
use crate::suite::TrialSpec;

/// A played trial with the spec facts the report keeps.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PlayedTrial {
    /// Group within the suite.
    pub group: String,
    /// Index within the group.
    pub index: u32,
    /// The trial's seed.
    pub seed: u64,
    /// The seed of the scene actually used.
    pub scene_seed: u64,
    /// The target's object index.
    pub target: usize,
    /// What happened.
    #[serde(flatten)]
    pub record: TrialRecord,
}

/// Plays every spec on `workers` threads, each with a worker from `make_worker`; `progress`
/// is called on the calling thread after each trial. The first error stops the run.
pub fn run_trials(
    config: &Config,
    specs: &[TrialSpec],
    workers: usize,
    make_worker: &(dyn Fn() -> anyhow::Result<Worker> + Sync),
    mut progress: impl FnMut(&PlayedTrial),
) -> anyhow::Result<Vec<PlayedTrial>> {
    let next = AtomicUsize::new(0);
    let stop = AtomicBool::new(false);
    let (tx, rx) = mpsc::channel::<(usize, anyhow::Result<PlayedTrial>)>();
    let mut out: Vec<Option<PlayedTrial>> = vec![None; specs.len()];
    std::thread::scope(|scope| -> anyhow::Result<()> {
        for _ in 0..workers.clamp(1, specs.len().max(1)) {
            let tx = tx.clone();
            let (next, stop) = (&next, &stop);
            scope.spawn(move || {
                let worker = match make_worker() {
                    Ok(w) => w,
                    Err(e) => {
                        stop.store(true, Ordering::Relaxed);
                        let _ = tx.send((usize::MAX, Err(e)));
                        return;
                    }
                };
                let perception = Perception::new(&config.sim);
                while !stop.load(Ordering::Relaxed) {
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    let Some(spec) = specs.get(i) else { break };
                    let played = play_one(config, &perception, &worker, spec);
                    if played.is_err() {
                        stop.store(true, Ordering::Relaxed);
                    }
                    if tx.send((i, played)).is_err() {
                        break;
                    }
                }
            });
        }
        drop(tx);
        for (i, played) in rx {
            let played = played.map_err(|e| {
                stop.store(true, Ordering::Relaxed);
                match specs.get(i) {
                    Some(s) => e.context(format!("trial {} of group {}", s.index, s.group)),
                    None => e,
                }
            })?;
            progress(&played);
            out[i] = Some(played);
        }
        Ok(())
    })?;
    out.into_iter()
        .enumerate()
        .map(|(i, p)| p.ok_or_else(|| anyhow::anyhow!("trial {i} was not played")))
        .collect()
}

fn play_one(
    config: &Config,
    perception: &Perception,
    worker: &Worker,
    spec: &TrialSpec,
) -> anyhow::Result<PlayedTrial> {
    let built = spec.build(config, perception)?;
    let target = built.scene.target;
    let record = worker.play(config, perception, built.scene, spec.limits)?;
    Ok(PlayedTrial {
        group: spec.group.clone(),
        index: spec.index,
        seed: spec.seed,
        scene_seed: built.scene_seed,
        target,
        record,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::method::Method;
    use crate::suite::{trials, SuiteKind};

    #[test]
    fn records_do_not_depend_on_the_worker_count() {
        let config = Config::default();
        let specs = trials(&SuiteKind::Random15, 4, 11, &config).unwrap();
        let make = || Worker::new(Method::Heuristic, &config, None);
        let one = run_trials(&config, &specs, 1, &make, |_| {}).unwrap();
        let mut seen = 0;
        let three = run_trials(&config, &specs, 3, &make, |_| seen += 1).unwrap();
        assert_eq!(seen, 4);
        assert_eq!(one, three);
        let indices: Vec<u32> = three.iter().map(|p| p.index).collect();
        assert_eq!(indices, [0, 1, 2, 3], "spec order");
        assert!(one.iter().all(|p| p.record.attempts() >= 1));
    }
}
