//! A target hidden from the camera (GTI's exploration presets) is a trial like any other: it
//! builds, the masks that cannot see it give an empty view, and the scripted baseline and
//! GTI's explorer act on that empty view.

use opg_common::config::{AmodalMode, HiddenTarget, MethodFamily};
use opg_common::schedule::Stage;
use opg_common::Config;
use opg_eval::suite::{trials, BuiltTrial, SuiteKind};
use opg_play::decide::DecisionContext;
use opg_play::evaluate::DqnPlayer;
use opg_play::evaluate::{play, TrialLimits};
use opg_play::explorer::Explorer;
use opg_play::heuristic::Heuristic;
use opg_play::target_mask::MaskSource;
use opg_policy::input::states_tensor;
use opg_policy::restrict::Restrictions;
use opg_policy::Policy;
use opg_sim::{Perception, Primitive};

const EXPLORATION_00: &str = include_str!("../../data/gti/preset/exploration-00.txt");

/// Trial `index` of `cases:` on a directory holding exploration-00 alone.
fn exploration_00(config: &Config, perception: &Perception, index: u32) -> BuiltTrial {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("exploration-00.txt"), EXPLORATION_00).unwrap();
    let specs = trials(&SuiteKind::Cases(dir.path().into()), index + 1, 0, config).unwrap();
    assert_eq!(specs.len() as u32, index + 1);
    specs[index as usize].build(config, perception).unwrap()
}

#[test]
fn a_hidden_target_builds_at_occlusion_one_and_the_visible_mask_shows_nothing() {
    let config = Config::default();
    let perception = Perception::new(&config.sim);
    let built = exploration_00(&config, &perception, 0);
    let scene = &built.scene;
    assert_eq!(scene.initial_occlusion, 1.0);
    let obs = perception.observe(&scene.sim);
    let truth = perception.masks(&scene.sim, &obs, scene.target).unwrap();
    assert_eq!(truth.visible_camera.count(), 0);
    let view = MaskSource::Visible.view(&perception, &obs, &truth).unwrap();
    assert!(!view.sees_target());
    assert!(view.amodal_heightmap.iter().all(|&a| !a));
    assert_eq!((view.amodal_pixels, view.occlusion_ratio), (0, 0.0));
    let oracle = MaskSource::Oracle.view(&perception, &obs, &truth).unwrap();
    assert!(
        oracle.sees_target(),
        "the oracle keeps the exact amodal mask"
    );
}

#[test]
fn the_heuristic_explores_for_a_hidden_target_on_an_empty_mask() {
    let config = Config::default();
    let perception = Perception::new(&config.sim);
    let limits = TrialLimits {
        max_actions: 3,
        max_consecutive_failures: 5,
    };
    // Trial 0 (the file as written) and a jittered one.
    for index in [0, 1] {
        let built = exploration_00(&config, &perception, index);
        let masks = MaskSource::Visible;
        let record = play(
            &config,
            &perception,
            built.scene,
            limits,
            &mut Heuristic::new(&masks),
        )
        .unwrap();
        assert!(!record.actions.is_empty(), "{record:?}");
        assert_eq!(
            record.actions[0].primitive,
            Primitive::Push,
            "nothing to grasp at first: {record:?}"
        );
    }
}

#[test]
fn gtis_explorer_chooses_the_first_push_for_a_hidden_target() {
    let mut config = Config::default();
    config.method.family = MethodFamily::Gti;
    config.method.amodal = AmodalMode::Visible;
    config.method.hidden_target = HiddenTarget::Explore;
    let perception = Perception::new(&config.sim);
    let built = exploration_00(&config, &perception, 0);
    tch::manual_seed(3);
    let policy = Policy::new(&config.network, config.sim.action_space(), tch::Device::Cpu);
    // The explorer's first choice on this untrained policy's maps at the trial's first state.
    let sim = &built.scene.sim;
    let obs = perception.observe(sim);
    let truth = perception.masks(sim, &obs, built.scene.target).unwrap();
    let view = MaskSource::Visible.view(&perception, &obs, &truth).unwrap();
    let depth_scale = config.network.depth_scale_m;
    let x = states_tensor(
        &[&view.wire_heightmaps(&obs)],
        depth_scale,
        tch::Device::Cpu,
    );
    let q = policy.dqn().restricted_maps(&x, &Restrictions::of(&config));
    let g = &config.method.gti;
    let expected =
        Explorer::new(config.sim.heightmap_side(), g).choose(&q, &obs.heightmap.height, g);
    let argmax = opg_policy::net::best_action(&q, Primitive::Push);
    let context = DecisionContext::new(&config.method, Stage::Coordinator, false, 0.0, 0.5);
    let masks = MaskSource::Visible;
    let limits = TrialLimits {
        max_actions: 1,
        max_consecutive_failures: 5,
    };
    let mut player = DqnPlayer::new(&config, &policy, &masks, context);
    let record = play(&config, &perception, built.scene, limits, &mut player).unwrap();
    let first = &record.actions[0];
    let played = (first.primitive, first.row, first.col, first.rotation);
    let a = expected.action;
    let (row, col) = a.cell();
    assert_eq!(played, (Primitive::Push, row, col, a.rotation_index()));
    assert_ne!(
        (a.row, a.col, a.rotation),
        (argmax.action.row, argmax.action.col, argmax.action.rotation),
        "the prior and the memory move the push off the push head's argmax"
    );
}
