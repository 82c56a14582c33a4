//! A target hidden from the camera (GTI's exploration presets) is a trial like any other: it
//! builds, the masks that cannot see it give an empty view, and the scripted baseline acts on
//! that empty view.

use opg_common::Config;
use opg_eval::suite::{trials, BuiltTrial, SuiteKind};
use opg_play::evaluate::{play, TrialLimits};
use opg_play::heuristic::Heuristic;
use opg_play::target_mask::MaskSource;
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
