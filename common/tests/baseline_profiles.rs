//! The profiles of the paper's Table I rows other than GTI (issue #21): each is the embedded
//! default profile with exactly the keys its row names changed; GE-Grasp's constants are
//! refused by name when wrong.

use std::path::PathBuf;

use opg_common::config::{ActionTypeRule, TeacherChoice};
use opg_common::Config;

fn profile(name: &str) -> Config {
    let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join(format!("../configs/{name}"));
    Config::from_file(&path).unwrap_or_else(|e| panic!("{e:#}"))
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
    for (key, value) in [
        ("window_m", "0.0"),
        ("grasp_samples", "0"),
        ("evaluator_pool", "3"),
        ("data_objects", "[30, 10]"),
        ("data_random_action", "1.5"),
        ("train_validation_share", "0.5"),
        ("grasp_mask_m", "[0.1, -0.02]"),
    ] {
        let text = format!("[method.ge_grasp]\n{key} = {value}\n");
        let err = Config::from_toml_str(&text, "g.toml")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains(&format!("method.ge_grasp.{key}")),
            "{key}: {err}"
        );
    }
}
