//! The learner's update and its persistence, where RL bugs hide: rewards and T_g reaching the
//! targets, terminal masking, the configured learning rate, overfitting a fixed batch, and
//! checkpoints that resume exactly.

mod support;
use support::at;

use std::path::Path;

use opg_common::action::Primitive;
use opg_common::config::{Config, MethodFamily, OptimizerKind};
use opg_common::transition::OutcomeFacts;
use opg_ipc::learner_protocol::ActionReport;
use opg_ipc::wire::fixtures;
use opg_learner::checkpoint::{self, Counters};
use opg_learner::progress::Progress;
use opg_learner::trainer::{StepReport, Trainer, TrainingItem};
use tch::Device;

/// Heightmap side for these tests: small, so updates are quick.
const SIDE: u16 = 64;

fn item(seed: u64, terminal: bool) -> TrainingItem {
    let t = fixtures::transition(SIDE, seed, terminal);
    TrainingItem {
        key: seed,
        weight: 1.0,
        meta: t.meta,
        state: t.state,
        next_state: t.next_state,
    }
}

/// A trainer for `config` on the tests' `SIDE × SIDE` heightmaps (the fixtures' size).
fn trainer(config: &Config, seed: i64) -> Trainer {
    let mut config = config.clone();
    let w = &config.sim.workspace;
    config.sim.heightmap.resolution = (w.x[1] - w.x[0]) / f32::from(SIDE);
    assert_eq!(config.sim.heightmap_side(), usize::from(SIDE));
    tch::manual_seed(seed);
    Trainer::new(&config, Device::Cpu)
}

#[test]
fn rewards_use_the_current_t_g_and_terminal_items_have_no_future_term() {
    let mut config = Config::default();
    config.learner.target_network_every = 0; // the paper's plain recorded max
    let mut t = trainer(&config, 1);
    // Fixture pushes: occlusion 0.6 → 0.4 (a 0.2 drop).
    let mut push = item(0, false);
    let grasp_hit = item(1, true); // terminal grasp: target grasped
    let mut grasp_inside = item(3, false);
    grasp_inside.meta.outcome = OutcomeFacts::Grasp {
        target_grasped: false,
        inside_amodal: true,
        gti: Default::default(),
    };
    let mut grasp_miss = item(5, false);
    grasp_miss.meta.outcome = OutcomeFacts::Grasp {
        target_grasped: false,
        inside_amodal: false,
        gti: Default::default(),
    };
    let mut items = vec![push.clone(), grasp_hit, grasp_inside, grasp_miss];
    for i in &mut items {
        i.meta.next_best_push_q = 0.2;
        i.meta.next_best_grasp_q = 0.6;
    }
    // T_g 0.5: the push's next grasp Q 0.6 exceeds it → 1.
    let r: StepReport = t.step(&items, 0.5);
    assert_eq!(r.rewards, vec![1.0, 1.0, 0.25, 0.0]);
    // Push: γ = 0.5, max over both heads of Q(s′) = 0.6. Grasps: grasp_gamma = 0, their own
    // reward (the grasped target has no future term in any case).
    assert_eq!(r.targets, vec![1.3, 1.0, 0.25, 0.0]);
    let mut paper = config.clone();
    paper.method.grasp_gamma = 0.5;
    let r = trainer(&paper, 1).step(&items, 0.5);
    assert_eq!(
        r.targets,
        vec![1.3, 1.0, 0.55, 0.3],
        "one γ for both primitives"
    );
    // T_g 0.7: the push only revealed (0.2 ≥ 0.1) → 0.5.
    push.meta.next_best_push_q = 0.2;
    push.meta.next_best_grasp_q = 0.6;
    let r = t.step(&[push], 0.7);
    assert_eq!(r.rewards, vec![0.5]);
    assert_eq!(r.targets, vec![0.8]);
}

#[test]
fn gti_rewards_and_its_future_term_reach_the_targets() {
    let mut config = Config::default();
    config.learner.target_network_every = 0;
    config.method.family = MethodFamily::Gti;
    config.method.grasp_gamma = 0.5;
    let mut t = trainer(&config, 1);
    // Fixture push (seed 0): the target's margin occupancy 0.5 → 0.3, freed by more than 0.1.
    let mut moved = item(0, false);
    moved.meta.outcome.gti_mut().changed_cells = 301;
    let mut still = moved.clone();
    still.meta.outcome.gti_mut().changed_cells = 300;
    // Fixture grasp (seed 5): its cell on the target's hull, not the target lifted.
    let mut oriented = item(5, false);
    oriented.meta.outcome.gti_mut().changed_cells = 1000;
    let mut items = vec![moved, still, oriented];
    for i in &mut items {
        i.meta.next_best_push_q = 0.2;
        i.meta.next_best_grasp_q = 0.6;
    }
    let r = t.step(&items, 0.5);
    assert_eq!(r.rewards, vec![0.5, 0.5, 0.5]);
    // γ = 0.5 times max Q(s′) = 0.6 where more than 300 cells changed; nothing where not.
    assert_eq!(r.targets, vec![0.8, 0.5, 0.8]);
}

#[test]
fn gtis_coordinator_learns_from_target_oriented_grasps_only() {
    let on_hull = item(5, false);
    assert!(!on_hull.meta.explored && on_hull.meta.outcome.gti().cells_on_target == 1);
    let mut off_hull = on_hull.clone();
    off_hull.meta.outcome.gti_mut().cells_on_target = 0;
    let mut relabelled = on_hull.clone();
    relabelled.meta.relabelled = true;
    let items = [on_hull, off_hull, relabelled];
    let mut config = Config::default();
    assert_eq!(
        trainer(&config, 1).step(&items, 0.5).coordinator_examples,
        2
    );
    config.method.family = MethodFamily::Gti;
    assert_eq!(
        trainer(&config, 1).step(&items, 0.5).coordinator_examples,
        1
    );
}

#[test]
fn priorities_are_the_absolute_td_errors() {
    let config = Config::default();
    let mut t = trainer(&config, 2);
    let items: Vec<_> = (0..4).map(|s| item(s, s == 3)).collect();
    let r = t.step(&items, 0.5);
    for ((key, p), (i, (q, y))) in r
        .priorities
        .iter()
        .zip(items.iter().zip(r.q.iter().zip(&r.targets)))
    {
        assert_eq!(*key, i.key);
        assert!((p - (q - y).abs() as f64).abs() < 1e-6);
    }
}

#[test]
fn the_configured_learning_rate_reaches_the_optimiser() {
    let mut config = Config::default();
    config.learner.optimizer = OptimizerKind::Sgd;
    config.learner.learning_rate = 0.0123;
    config.learner.momentum = 0.0;
    config.learner.weight_decay = 0.0;
    let mut t = trainer(&config, 3);
    assert_eq!(t.dqn_optimizer().settings().learning_rate, 0.0123);
    assert_eq!(t.dqn_optimizer().settings().kind, OptimizerKind::Sgd);
    let bias = t
        .policy()
        .dqn_vars()
        .variables()
        .remove("grasp_head.conv3.bias")
        .expect("grasp head output bias");
    let before = bias.copy();
    // Grasps: their gradient reaches the grasp head's output bias.
    t.step(&[item(1, false), item(3, false)], 0.5);
    let grad = bias.grad();
    let moved = (&bias - &before).double_value(&[0]);
    let expected = -0.0123 * grad.double_value(&[0]);
    assert!(
        grad.double_value(&[0]).abs() > 1e-6,
        "no gradient reached the bias"
    );
    assert!(
        (moved - expected).abs() < 1e-7,
        "moved {moved}, −lr·grad {expected}"
    );
}

#[test]
fn a_fixed_small_batch_is_overfit() {
    let mut config = Config::default();
    config.learner.optimizer = OptimizerKind::Adam;
    config.learner.learning_rate = 1e-3;
    config.learner.weight_decay = 0.0;
    let mut t = trainer(&config, 4);
    let items: Vec<_> = (0..4).map(|s| item(s, s == 1)).collect();
    let first = t.step(&items, 0.5).loss;
    let mut last = first;
    for _ in 0..150 {
        last = t.step(&items, 0.5).loss;
    }
    assert!(
        first >= 10.0 * last,
        "loss fell from {first} to {last}, less than 10×"
    );
}

#[test]
fn the_coordinator_trains_on_grasps_only() {
    // Without counterfactual examples first (the paper's; the default takes them).
    let mut config = Config::default();
    config.learner.coordinator_counterfactuals = false;
    let mut t = trainer(&config, 5);
    let pushes: Vec<_> = [0, 2, 4].iter().map(|&s| item(s, false)).collect();
    assert!(pushes
        .iter()
        .all(|i| i.meta.action.primitive == Primitive::Push));
    assert_eq!(t.step(&pushes, 0.5).coordinator_loss, None);
    let grasps = [item(1, true), item(3, false)];
    assert!(t.step(&grasps, 0.5).coordinator_loss.is_some());
    // Item 3's grasp was placed by exploration (the fixture marks every third seed): its
    // outcome says nothing about the argmax grasp the features describe.
    let explored = item(3, false);
    assert!(explored.meta.explored);
    assert_eq!(t.step(&[explored], 0.5).coordinator_loss, None);
    // The policy's own argmax grasp tried on a clone: an example only when configured.
    let mut clone_argmax = item(7, false);
    clone_argmax.meta.counterfactual = true;
    (clone_argmax.meta.teacher, clone_argmax.meta.student_best) = (None, None);
    assert_eq!(clone_argmax.meta.action.primitive, Primitive::Grasp);
    assert!(!clone_argmax.meta.explored);
    let report = t.step(std::slice::from_ref(&clone_argmax), 0.5);
    assert_eq!(
        (report.coordinator_loss, report.coordinator_examples),
        (None, 0)
    );
    let mut with = config.clone();
    with.learner.coordinator_counterfactuals = true;
    let report = trainer(&with, 5).step(std::slice::from_ref(&clone_argmax), 0.5);
    assert!(report.coordinator_loss.is_some());
    assert_eq!(report.coordinator_examples, 1);

    // Balanced: with 1 success in 10 grasps so far, a success weighs (9 + 1) / (1 + 1) = 5.
    let success = item(1, true);
    let mut plain = trainer(&config, 5);
    let mut balanced = trainer(&config, 5);
    balanced.balance_coordinator(1, 10);
    let a = plain.step(std::slice::from_ref(&success), 0.5);
    let b = balanced.step(std::slice::from_ref(&success), 0.5);
    let (a, b) = (a.coordinator_loss.unwrap(), b.coordinator_loss.unwrap());
    assert!((b - 5.0 * a).abs() < 1e-5 * b, "loss {b} is not 5 × {a}");
}

fn report(sequence: u64, push_q: f32) -> ActionReport {
    ActionReport {
        actor_id: 0,
        incarnation: 42,
        sequence,
        primitive: Primitive::Push,
        next_best_grasp_q: push_q,
    }
}

#[test]
fn resume_continues_counters_t_g_and_training_exactly() {
    let dir = tempfile::tempdir().unwrap();
    let config = Config::default();
    let batch_a: Vec<_> = (0..4).map(|s| item(s, false)).collect();
    let batch_b: Vec<_> = (4..8).map(|s| item(s, s == 5)).collect();

    let mut original = trainer(&config, 6);
    let mut progress = Progress::new(&config.method);
    progress.apply(&report(1, 0.9)).unwrap();
    progress.apply(&report(2, 0.1)).unwrap();
    original.step(&batch_a, progress.t_g());
    let counters = Counters {
        updates: 1,
        weights_version: 3,
        coordinator_positives: 2,
        coordinator_examples: 5,
    };
    let saved = checkpoint::save(dir.path(), &original, &progress, counters, 7, 3).unwrap();
    assert!(saved.ends_with("ckpt-0000000001"));

    let mut resumed = trainer(&config, 99); // other initial weights: all must come back
    let at = checkpoint::resolve(dir.path()).unwrap();
    assert_eq!(at, saved);
    let (p2, c2, state) = checkpoint::load(&at, &mut resumed, &config.method).unwrap();
    assert_eq!(c2, counters);
    assert_eq!(p2, progress, "global iteration, cursors and T_g");
    assert_eq!(p2.global_iteration(), 2);
    assert_eq!(state.seed, 7);
    // The same next update from both: identical parameters (optimiser state included).
    original.step(&batch_b, progress.t_g());
    resumed.step(&batch_b, p2.t_g());
    for ((n, a), (_, b)) in original
        .policy()
        .named_tensors()
        .iter()
        .zip(resumed.policy().named_tensors().iter())
    {
        let d = (a - b).abs().max().double_value(&[]);
        assert!(d < 1e-6, "{n} differs by {d} after resuming");
    }
    // A report the checkpoint had counted is not counted twice.
    let mut p3 = p2.clone();
    assert_eq!(p3.apply(&report(2, 0.1)), Ok(0));
}

/// Loads `checkpoint` into a fresh trainer for `config`; the error it must give.
fn load_error(checkpoint: &Path, config: &Config) -> String {
    let mut t = trainer(config, 9);
    checkpoint::load(checkpoint, &mut t, &config.method)
        .unwrap_err()
        .to_string()
}

#[test]
fn broken_or_mismatched_checkpoints_are_named() {
    let dir = tempfile::tempdir().unwrap();
    let config = Config::default();
    let t = trainer(&config, 8);
    let progress = Progress::new(&config.method);
    let saved = checkpoint::save(dir.path(), &t, &progress, Counters::default(), 0, 3).unwrap();

    // Another network.
    let mut other = config.clone();
    other.network.head_channels = 32;
    let e = load_error(&saved, &other);
    assert!(
        e.contains("head_channels: 64") && e.contains("head_channels: 32"),
        "{e}"
    );

    // Another optimiser.
    let mut sgd = config.clone();
    sgd.learner.optimizer = OptimizerKind::Sgd;
    let e = load_error(&saved, &sgd);
    assert!(
        e.contains("optimizer Adam in the checkpoint, Sgd configured"),
        "{e}"
    );

    // Written without a target network, loaded by a learner that has one.
    let mut plain = config.clone();
    plain.learner.target_network_every = 0;
    let other_dir = tempfile::tempdir().unwrap();
    let t5 = trainer(&plain, 9);
    let no_target =
        checkpoint::save(other_dir.path(), &t5, &progress, Counters::default(), 0, 3).unwrap();
    let e = load_error(&no_target, &config);
    assert!(e.contains("lists no target.safetensors"), "{e}");

    // A truncated weights file.
    let policy = saved.join("policy.safetensors");
    let bytes = std::fs::read(&policy).unwrap();
    std::fs::write(&policy, &bytes[..bytes.len() - 100]).unwrap();
    let e = load_error(&saved, &config);
    assert!(
        e.contains("policy.safetensors") && e.contains("truncated"),
        "{e}"
    );

    // Nothing there at all.
    let e = checkpoint::resolve(&dir.path().join("nowhere"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("no checkpoint here"), "{e}");
}

#[test]
fn only_the_newest_checkpoints_are_kept() {
    let dir = tempfile::tempdir().unwrap();
    let config = Config::default();
    let t = trainer(&config, 10);
    let progress = Progress::new(&config.method);
    for updates in 1..=4 {
        checkpoint::save(dir.path(), &t, &progress, at(updates), 0, 2).unwrap();
    }
    assert_eq!(
        checkpoint_names(dir.path()),
        ["ckpt-0000000003", "ckpt-0000000004", "latest"]
    );
}

/// The entries of a run's checkpoints folder, sorted.
fn checkpoint_names(run: &Path) -> Vec<String> {
    let mut names: Vec<String> = std::fs::read_dir(checkpoint::checkpoints_dir(run))
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    names.sort();
    names
}

fn latest_name(run: &Path) -> String {
    std::fs::read_to_string(checkpoint::checkpoints_dir(run).join("latest")).unwrap()
}

#[test]
fn a_second_save_at_one_update_count_never_removes_what_latest_names() {
    let dir = tempfile::tempdir().unwrap();
    let config = Config::default();
    let t = trainer(&config, 12);
    let mut progress = Progress::new(&config.method);
    let first = checkpoint::save(dir.path(), &t, &progress, at(5), 0, 3).unwrap();
    // More action reports counted, no update: the final checkpoint after a periodic one.
    progress.apply(&report(1, 0.9)).unwrap();
    let second = checkpoint::save(dir.path(), &t, &progress, at(5), 0, 3).unwrap();
    assert!(first.ends_with("ckpt-0000000005") && second.ends_with("ckpt-0000000005.1"));
    assert!(
        first.join("state.json").is_file(),
        "the first is still whole"
    );
    assert_eq!(latest_name(dir.path()), "ckpt-0000000005.1");
    let (newest, passed_over) = checkpoint::newest_valid(dir.path()).unwrap();
    assert_eq!((newest, passed_over.len()), (second, 0));
    // Names still sort by update count: 6 comes after both.
    let third = checkpoint::save(dir.path(), &t, &progress, at(6), 0, 2).unwrap();
    assert_eq!(
        checkpoint_names(dir.path()),
        ["ckpt-0000000005.1", "ckpt-0000000006", "latest"]
    );
    assert!(third.ends_with("ckpt-0000000006"));
}

#[test]
fn resume_falls_back_to_the_newest_checkpoint_that_reads_back_whole() {
    let dir = tempfile::tempdir().unwrap();
    let config = Config::default();
    let t = trainer(&config, 13);
    let progress = Progress::new(&config.method);
    for updates in 1..=3 {
        checkpoint::save(dir.path(), &t, &progress, at(updates), 0, 3).unwrap();
    }
    let root = checkpoint::checkpoints_dir(dir.path());
    // The newest damaged (a torn weights file): the one before it.
    let policy = root.join("ckpt-0000000003/policy.safetensors");
    let bytes = std::fs::read(&policy).unwrap();
    std::fs::write(&policy, &bytes[..bytes.len() / 2]).unwrap();
    let (dir2, passed_over) = checkpoint::newest_valid(dir.path()).unwrap();
    assert!(dir2.ends_with("ckpt-0000000002"), "{}", dir2.display());
    assert_eq!(passed_over.len(), 1);
    assert!(
        passed_over[0].to_string().contains("ckpt-0000000003"),
        "{}",
        passed_over[0]
    );
    // `latest` dangling (its folder gone): the newest whole one, and why.
    std::fs::remove_dir_all(root.join("ckpt-0000000002")).unwrap();
    std::fs::write(root.join("latest"), "ckpt-0000000002").unwrap();
    let (dir1, passed_over) = checkpoint::newest_valid(dir.path()).unwrap();
    assert!(dir1.ends_with("ckpt-0000000001"), "{}", dir1.display());
    assert_eq!(passed_over.len(), 2, "{passed_over:?}");
    // A folder asked for by name is checked, with no fallback.
    let e = checkpoint::newest_valid(&root.join("ckpt-0000000003")).unwrap_err();
    assert!(e.to_string().contains("truncated"), "{e}");
    // Nothing whole at all: every reason named.
    std::fs::remove_dir_all(root.join("ckpt-0000000001")).unwrap();
    let e = checkpoint::newest_valid(dir.path())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("no checkpoint reads back whole") && e.contains("ckpt-0000000003"),
        "{e}"
    );
}

#[test]
fn temporary_files_a_crashed_save_left_are_removed_by_the_next_save() {
    let dir = tempfile::tempdir().unwrap();
    let config = Config::default();
    let t = trainer(&config, 14);
    let progress = Progress::new(&config.method);
    checkpoint::save(dir.path(), &t, &progress, at(1), 0, 3).unwrap();
    let root = checkpoint::checkpoints_dir(dir.path());
    // What a crash mid-save leaves behind.
    let crashed = root.join(".ckpt-0000000007.tmp-4242");
    std::fs::create_dir_all(&crashed).unwrap();
    std::fs::write(crashed.join("policy.safetensors"), b"half").unwrap();
    std::fs::write(root.join(".latest.tmp-4242"), b"ckpt-00").unwrap();
    let (newest, _) = checkpoint::newest_valid(dir.path()).unwrap();
    assert!(
        newest.ends_with("ckpt-0000000001"),
        "a leftover is never a candidate"
    );
    checkpoint::save(dir.path(), &t, &progress, at(2), 0, 3).unwrap();
    assert!(!crashed.exists() && !root.join(".latest.tmp-4242").exists());
    assert_eq!(latest_name(dir.path()), "ckpt-0000000002");
}

#[test]
fn recompute_takes_max_q_of_the_next_state_from_the_learners_network() {
    use opg_common::config::NextQSource;
    use opg_policy::input::states_tensor;
    let mut config = Config::default();
    config.learner.next_q = NextQSource::Recompute;
    config.learner.target_network_every = 0;
    let mut t = trainer(&config, 11);
    let push = item(0, false);
    let next = states_tensor(
        &[push.next_state.as_ref().unwrap()],
        config.network.depth_scale_m,
        Device::Cpu,
    );
    let (best_push, best_grasp) =
        t.policy()
            .dqn()
            .best_q(&next, 16, config.method.grasp_inside_mask)[0];
    // T_g far above any Q: the push earns the reveal reward (0.6 → 0.4) only.
    let r = t.step(&[push, item(1, true)], 10.0);
    assert_eq!(r.rewards, vec![0.5, 1.0]);
    // The bootstrapped value is clamped to [0, 2] (max reward 1 / (1 − γ)).
    let expected = 0.5 + 0.5 * best_push.max(best_grasp).clamp(0.0, 2.0);
    assert!(
        (r.targets[0] - expected).abs() < 1e-5,
        "{} vs {expected}",
        r.targets[0]
    );
    assert_eq!(
        r.targets[1], 1.0,
        "terminal: no future term, nothing recomputed"
    );
}

#[test]
fn double_q_values_the_actors_argmax_with_the_target_network_which_lags() {
    use opg_policy::input::states_tensor;
    use opg_policy::net::head_index;
    let mut config = Config::default();
    config.learner.target_network_every = 3;
    let mut t = trainer(&config, 12);
    let tensors = |p: &opg_policy::Policy| p.named_tensors();
    let same = |t: &Trainer| {
        let (a, b) = (tensors(t.policy()), tensors(t.target().unwrap()));
        a.iter().all(|(n, x)| x.equal(&b[n]))
    };
    assert!(same(&t), "the target network starts as a copy");

    // A push with the actor's next-state argmax at grasp head, rotation 5, pixel (7, 9).
    let mut push = item(0, false);
    push.meta.next_argmax.primitive = Primitive::Grasp;
    push.meta.next_argmax.rotation = 5;
    push.meta.next_argmax.row = 7;
    push.meta.next_argmax.col = 9;
    let next = states_tensor(
        &[push.next_state.as_ref().unwrap()],
        config.network.depth_scale_m,
        Device::Cpu,
    );
    let value_at_argmax = |t: &Trainer| {
        let maps = tch::no_grad(|| t.target().unwrap().dqn().q_maps(&next, &[5], false));
        maps.double_value(&[0, head_index(Primitive::Grasp), 7, 9]) as f32
    };
    // T_g far above the recorded grasp Q: the reveal reward (0.6 → 0.4) only.
    let r = t.step(&[push.clone(), item(1, true)], 10.0);
    let expected = 0.5 + 0.5 * value_at_argmax(&t).clamp(0.0, 2.0);
    assert!(
        (r.targets[0] - expected).abs() < 1e-5,
        "{} vs {expected}",
        r.targets[0]
    );
    assert_eq!(r.targets[1], 1.0, "terminal: no future term");
    // Not the recorded plain max.
    assert_ne!(r.targets[0], 0.5 + 0.5 * 0.6);

    // The target lags: still the initial copy after two updates, synced at the third.
    assert!(!same(&t), "the online network moved, the target did not");
    t.step(&[push.clone()], 10.0);
    assert!(!same(&t));
    t.step(&[push], 10.0);
    assert!(same(&t), "synced after target_network_every updates");
}

#[test]
fn each_grasp_also_trains_its_twin_turned_half_a_turn() {
    use opg_common::action::Action;
    use opg_learner::trainer::training_rows;
    let action = |primitive, rotation, row, col| Action {
        primitive,
        rotation,
        row,
        col,
    };
    let executed = [
        action(Primitive::Push, 3, 10, 11),
        action(Primitive::Grasp, 3, 20, 21),
        action(Primitive::Grasp, 12, 30, 31),
    ];
    let (rows, source) = training_rows(&executed, 16, true);
    assert_eq!(
        &rows[..3],
        &executed,
        "the executed actions come first, in order"
    );
    assert_eq!(
        &rows[3..],
        &[
            action(Primitive::Grasp, 11, 20, 21),
            action(Primitive::Grasp, 4, 30, 31), // 12 + 8 wraps to 4
        ]
    );
    assert_eq!(
        source,
        vec![0, 1, 2, 1, 2],
        "a twin takes its grasp's target and weight"
    );
    let (rows, source) = training_rows(&executed, 16, false);
    assert_eq!((rows.as_slice(), source), (&executed[..], vec![0, 1, 2]));
    assert_eq!(
        training_rows(&executed[1..2], 8, true).0[1].rotation,
        7,
        "R/2 of 8 rotations"
    );
}

#[test]
fn outside_negatives_lie_outside_the_mask_near_the_grasp_and_repeat_for_a_seed() {
    use opg_learner::trainer::outside_mask_cells;
    let side = 40usize;
    let mut mask = vec![0u8; side * side];
    for r in 15..25 {
        for c in 15..25 {
            mask[r * side + c] = 1;
        }
    }
    let cells = outside_mask_cells(&mask, side, (20, 20), 6, 7);
    assert_eq!(cells.len(), 6);
    for &(r, c) in &cells {
        assert_eq!(
            mask[r as usize * side + c as usize],
            0,
            "({r}, {c}) is in the mask"
        );
        assert!((r as i64 - 20).abs() <= 12 && (c as i64 - 20).abs() <= 12);
    }
    assert_eq!(cells, outside_mask_cells(&mask, side, (20, 20), 6, 7));
    assert_ne!(cells, outside_mask_cells(&mask, side, (20, 20), 6, 8));
    // A grasp in a mask that fills its whole window gets none; k = 0 gets none.
    assert!(outside_mask_cells(&vec![1u8; side * side], side, (20, 20), 4, 1).is_empty());
    assert!(outside_mask_cells(&mask, side, (20, 20), 0, 1).is_empty());
}

/// Q of `trainer`'s network at `actions` of `item`'s state (eval mode, whole map).
fn q_at(
    trainer: &Trainer,
    item: &TrainingItem,
    actions: &[opg_common::action::Action],
) -> Vec<f32> {
    let x = opg_policy::input::states_tensor(&[&item.state], 0.1, Device::Cpu);
    actions
        .iter()
        .map(|a| {
            let q = tch::no_grad(|| {
                trainer
                    .policy()
                    .dqn()
                    .q_at_cells(&x, &[vec![*a]], false, false)
            });
            q.double_value(&[0]) as f32
        })
        .collect()
}

#[test]
fn a_rewarded_demonstration_is_ranked_above_the_students_own_choice() {
    let config = Config::default(); // λ = 1, margin 0.2
    assert_eq!(config.network.depth_scale_m, 0.1);
    // Fixture seed 11: the planner's grasp; terminal, so it took the target.
    let demo = item(11, true);
    let student = demo
        .meta
        .student_best
        .expect("a demonstration carries the student's choice");
    assert_ne!(student, demo.meta.action);
    assert_eq!(demo.meta.action.primitive, Primitive::Grasp);

    // Only rewarded demonstrations whose student chose otherwise get a margin term.
    let mut t = trainer(&config, 5);
    assert_eq!(t.step(std::slice::from_ref(&demo), 0.5).margin_rows, 1);
    let mut failed = item(11, false);
    assert!(matches!(
        failed.meta.outcome,
        OutcomeFacts::Grasp {
            target_grasped: false,
            ..
        }
    ));
    assert_eq!(
        t.step(&[failed.clone()], 0.5).margin_rows,
        0,
        "a failed demonstration: TD only"
    );
    failed.meta.teacher = None;
    assert_eq!(t.step(&[failed], 0.5).margin_rows, 0);
    let mut agreed = demo.clone();
    agreed.meta.student_best = Some(agreed.meta.action);
    assert_eq!(
        t.step(&[agreed], 0.5).margin_rows,
        0,
        "nothing to rank when they agree"
    );
    let mut off = config.clone();
    off.learner.teacher_margin_weight = 0.0;
    assert_eq!(
        trainer(&off, 5)
            .step(std::slice::from_ref(&demo), 0.5)
            .margin_rows,
        0
    );

    // Trained on the demonstration, the gap opens to the margin with the loss on, and the
    // margin term is what opens it: without it the student's cell follows the teacher's.
    let gap_after = |config: &Config| {
        let mut t = trainer(config, 5);
        let mut last = None;
        for _ in 0..150 {
            last = t.step(std::slice::from_ref(&demo), 0.5).margin_loss;
        }
        let q = q_at(&t, &demo, &[demo.meta.action, student]);
        (q[0] - q[1], last)
    };
    let (gap, last_margin_loss) = gap_after(&config);
    let (gap_without, none) = gap_after(&off);
    assert!(none.is_none());
    assert!(gap >= 0.15, "Q(teacher) − Q(student) = {gap}");
    assert!(
        gap > gap_without + 0.05,
        "with the margin {gap}, without {gap_without}"
    );
    assert!(last_margin_loss.expect("a margin row") < 0.05);
}
