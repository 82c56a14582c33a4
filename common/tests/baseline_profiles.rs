//! The profiles of the paper's Table I rows (issue #21): `configs/gti.toml` is GTI's method
//! with none of OPG's training aids and `configs/gti-amodal.toml` differs from it in the mask
//! alone; the other rows' profiles are the embedded default with exactly the keys their row
//! names changed; a wrong GTI or GE-Grasp constant is refused by name.

use std::path::PathBuf;

use opg_common::config::{
    ActionTypeRule, AmodalMode, ExploreAction, HiddenTarget, MethodFamily, TeacherChoice,
};
use opg_common::Config;

fn profile(name: &str) -> Config {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(format!("../configs/{name}"));
    Config::from_file(&path).unwrap_or_else(|e| panic!("{e:#}"))
}

fn gti() -> Config {
    profile("gti.toml")
}

/// Each `(key, value)` of `section`, alone in a profile, is refused with the key's full name.
fn refused_by_name(section: &str, cases: &[(&str, &str)]) {
    for (key, value) in cases {
        let text = format!("[{section}]\n{key} = {value}\n");
        let err = Config::from_toml_str(&text, "p.toml")
            .unwrap_err()
            .to_string();
        assert!(err.contains(&format!("{section}.{key}")), "{key}: {err}");
    }
}

#[test]
fn the_gti_amodal_profile_is_gti_on_the_amodal_mask() {
    let mut expected = gti();
    expected.run.name = "gti-amodal".into();
    expected.method.amodal = AmodalMode::Oracle;
    assert_eq!(profile("gti-amodal.toml"), expected);
}

#[test]
fn the_gti_profile_is_gtis_method_without_opgs_training_aids() {
    let c = gti();
    let m = &c.method;
    assert_eq!(m.family, MethodFamily::Gti);
    assert_eq!(m.amodal, AmodalMode::Visible);
    assert_eq!(m.hidden_target, HiddenTarget::Explore);
    assert_eq!((m.gamma, m.grasp_gamma), (0.5, 0.5));
    assert!(!m.grasp_inside_mask && !m.repeat_guard && !m.push_must_meet && !m.grasp_must_clear);
    assert_eq!((m.push_near_mask_cells, m.grasp_when_actions_left), (0, 0));
    // GTI's exploration: grasp with probability 0.5 · 0.998^t + 0.05 (0.55 at t = 0, 0.118
    // at t = 1000, its 0.05 floor later).
    assert_eq!(m.explore_action, ExploreAction::Grasp);
    let s = &c.schedule;
    assert_eq!(s.epsilon_greedy_iterations, 1000);
    let gti_epsilon = |t: f32| 0.5 * 0.998f32.powf(t) + 0.05;
    assert!(
        (s.epsilon[0] - gti_epsilon(0.0)).abs() < 1e-3,
        "{:?}",
        s.epsilon
    );
    assert!(
        (s.epsilon[1] - gti_epsilon(1000.0)).abs() < 1e-3,
        "{:?}",
        s.epsilon
    );
    assert_eq!(s.coordinator_epsilon, 0.05);
    let a = &c.actor;
    assert_eq!(a.teacher, TeacherChoice::None);
    assert_eq!((a.counterfactual_grasps, a.grasp_exploration), (0, 0.0));
    assert!(a.relabel_other_grasps);
    assert!(!c.network.mask_to_heads);
    assert_eq!(c.learner.target_network_every, 0);
    // The same scenes, trunk and learner as OPG's CPU runs.
    let d = Config::embedded_default();
    assert_eq!(c.schedule.curriculum, d.schedule.curriculum);
    assert_eq!(c.network.trunk, d.network.trunk);
    assert_eq!(c.learner.batch_size, d.learner.batch_size);
    assert_eq!(m.gti, d.method.gti, "GTI's constants are the defaults");
}

#[test]
fn a_wrong_gti_constant_is_refused_by_name() {
    refused_by_name(
        "method.gti",
        &[
            ("margin_px", "0"),
            ("explorer_dip", "1.0"),
            ("occupied_band_m", "[0.3, 0.02]"),
            ("reward_push_margin", "-0.5"),
        ],
    );
    let err = Config::from_toml_str("[method]\nfamily = \"vpg\"\n", "f.toml").unwrap_err();
    assert!(err.to_string().contains("method.family"), "{err}");
    let text = "[method]\nfamily = \"gti\"\n[eval]\ntest_time_learning_rate = 0.01\n";
    let err = Config::from_toml_str(text, "t.toml").unwrap_err();
    assert!(
        err.to_string().contains("eval.test_time_learning_rate"),
        "{err}"
    );
}

#[test]
fn the_no_coordinator_profile_changes_the_action_type_alone() {
    let mut expected = Config::embedded_default();
    expected.method.action_type = ActionTypeRule::HigherQ;
    assert_eq!(profile("opg-no-coordinator.toml"), expected);
}

#[test]
fn the_without_teacher_profile_turns_off_the_training_aids_alone() {
    let mut expected = Config::embedded_default();
    expected.actor.teacher = TeacherChoice::None;
    expected.actor.teacher_share = 0.0;
    expected.actor.counterfactual_grasps = 0;
    expected.learner.coordinator_counterfactuals = false;
    assert_eq!(profile("opg-without-teacher.toml"), expected);
}

#[test]
fn a_wrong_ge_grasp_constant_is_refused_by_name() {
    refused_by_name(
        "method.ge_grasp",
        &[
            ("window_m", "0.0"),
            ("grasp_samples", "0"),
            ("evaluator_pool", "3"),
            ("data_objects", "[30, 10]"),
            ("data_random_action", "1.5"),
            ("train_validation_share", "0.5"),
            ("grasp_mask_m", "[0.1, -0.02]"),
        ],
    );
}
