//! Where the default profile departs from the paper's method (OPG-Policy), as one list.
//!
//! Each departure is one config key: its value in the default profile and the paper's value.
//! `configs/paper.toml` sets every key of [`DEPARTURES`] to the paper's value, and the
//! README's departures table shows the same keys and defaults; tests in `common/tests` hold
//! the embedded default profile, `configs/paper.toml` and the README to this list.
//!
//! Not listed: what the paper leaves open (batch size, optimiser and learning rate, the initial
//! T_g, ε's values, the replay sampler) and departures that no key turns off (the bootstrap
//! clamp in [`crate::rewards`], the greedy action type of the ε-greedy stage). Two of the
//! paper's settings need files this repository does not ship, so no profile can state them:
//! ImageNet weights for the DenseNet (`network.pretrained`) and a trained amodal module for the
//! mask the policy sees (`method.amodal = "learned"` with `method.amodal_checkpoint`).
//!
//! Values are TOML literals and compare with what [`value_at`] reads out of a [`Config`]:
//! the config as `--print-config` prints it ([`Config::to_toml_string`], floats at the f32
//! precision the schema keeps), walked along the dotted key.

use std::fmt;

use crate::config::Config;

/// One key whose default is not the paper's.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Departure {
    /// The dotted TOML key, e.g. `learner.target_network_every`.
    pub key: &'static str,
    /// Its value in the default profile, a TOML literal.
    pub default: &'static str,
    /// The paper's value, a TOML literal.
    pub paper: &'static str,
    /// Why the default departs, in one line (the measurements are beside the key in
    /// `common/src/config.rs`).
    pub reason: &'static str,
}

impl Departure {
    /// The default profile's value.
    pub fn default_value(&self) -> toml::Value {
        literal(self.default)
    }

    /// The paper's value.
    pub fn paper_value(&self) -> toml::Value {
        literal(self.paper)
    }

    /// The value `profile` gives this key.
    pub fn value_in(&self, profile: Profile) -> toml::Value {
        match profile {
            Profile::Default => self.default_value(),
            Profile::Paper => self.paper_value(),
        }
    }
}

/// Every departure of the default profile from the paper, in the README table's order.
pub const DEPARTURES: &[Departure] = &[
    Departure {
        key: "network.trunk",
        default: r#""light""#,
        paper: r#""densenet121""#,
        reason: "a small trunk that trains from scratch on a CPU; DenseNet-121 takes seconds per \
                 16-rotation inference and per update on the 2-core machine",
    },
    Departure {
        key: "learner.target_network_every",
        default: "100",
        paper: "0",
        reason: "a lagging target network values s′ at the actor's argmax (double Q); the plain \
                 max sat on spikes, and a failed grasp bootstrapped to more than a success",
    },
    Departure {
        key: "actor.grasp_exploration",
        default: "0.3",
        paper: "0.0",
        reason: "that share of training grasps goes to a random cell of the target's amodal \
                 mask; argmax grasps alone rarely touch a target covering 1–2 % of the workspace",
    },
    Departure {
        key: "learner.coordinator_min_positives",
        default: "20",
        paper: "0",
        reason: "the coordinator is asked only once it has trained on this many successful \
                 grasps; one that had seen only failures pushed forever",
    },
    Departure {
        key: "learner.coordinator_balanced",
        default: "true",
        paper: "false",
        reason: "successes weigh failures / successes in the coordinator's cross-entropy; \
                 unbalanced, it said push everywhere",
    },
    Departure {
        key: "method.action_type",
        default: r#""coordinator_or_t_g""#,
        paper: r#""coordinator""#,
        reason: "grasp when the coordinator or best grasp Q > T_g says so; the coordinator alone \
                 pushed five times without grasping in 29 of 100 trials",
    },
    Departure {
        key: "schedule.coordinator_epsilon",
        default: "0.1",
        paper: "0.0",
        reason: "a random action type this often in the coordinator stage (training only), so \
                 the coordinator keeps seeing grasps",
    },
    Departure {
        key: "method.grasp_inside_mask",
        default: "true",
        paper: "false",
        reason: "the best grasp is taken over the target's amodal-mask cells only; over the \
                 whole map half the argmax grasps landed off the target",
    },
    Departure {
        key: "method.repeat_guard",
        default: "true",
        paper: "false",
        reason: "an action after which the height map did not change is not chosen again (nor \
                 any within `repeat_guard_cells` = 5 cells) until the scene changes; a frozen \
                 greedy policy repeated it until the trial ended",
    },
    Departure {
        key: "method.push_near_mask_cells",
        default: "20",
        paper: "0",
        reason: "the push argmax is taken over cells within 20 cells (4 cm) of the target's \
                 perceived mask; anywhere, half the pushes moved nothing near the target",
    },
    Departure {
        key: "method.push_must_meet",
        default: "true",
        paper: "false",
        reason: "only pushes whose path in the height map meets something 1 cm higher than \
                 where the fingertip starts; the others move nothing",
    },
    Departure {
        key: "method.grasp_must_clear",
        default: "true",
        paper: "false",
        reason: "only grasps whose open fingers, lowered to their depth, stay clear of the \
                 height map (4 mm allowed; GE-Grasp's candidate test); a finger on a \
                 neighbour closes the pads above the target",
    },
    Departure {
        key: "method.grasp_when_actions_left",
        default: "1",
        paper: "0",
        reason: "an evaluation trial's last action grasps when the target is perceived, for \
                 every method (the heuristic too): a push there cannot be followed by the \
                 grasp it enables",
    },
    Departure {
        key: "method.grasp_gamma",
        default: "0.0",
        paper: "0.5",
        reason: "a grasp's TD target is its own reward; with the paper's single γ a failed \
                 grasp's target equalled a success's",
    },
    Departure {
        key: "learner.grasp_outside_negatives",
        default: "4",
        paper: "0",
        reason: "cells just outside the target's mask are trained towards 0 with each grasp; \
                 with grasps kept inside the mask nothing else trains the map there",
    },
    Departure {
        key: "learner.grasp_twins",
        default: "true",
        paper: "false",
        reason: "each grasp also trains rotation k + 8, the same parallel-jaw grasp turned 180°; \
                 the rotation is most of what the grasp head learns",
    },
    Departure {
        key: "network.light_decoder",
        default: "true",
        paper: "false",
        reason: "light trunk only (no effect under densenet121): heads at stride 8 through a \
                 skip; at stride 16 every Q maximum sat on a 3.2 cm grid",
    },
    Departure {
        key: "network.mask_to_heads",
        default: "true",
        paper: "false",
        reason: "the mask plane, pooled to the trunk's stride, also joins the heads' input; \
                 through the narrow light trunk the grasp head picked other blocks",
    },
    Departure {
        key: "network.normalisation",
        default: "\"affine\"",
        paper: "\"batch\"",
        reason: "a learnt scale and shift per channel and no statistics, so a crop gives the \
                 whole map's values and gradients and a policy acts as it trained",
    },
    Departure {
        key: "learner.loss_crop",
        default: "true",
        paper: "false",
        reason: "each training row runs the network on a crop around the cells it trains, \
                 not the whole map: the same loss and gradients for a fraction of the work",
    },
    Departure {
        key: "actor.counterfactual_grasps",
        default: "8",
        paper: "0",
        reason: "each state also tries 8 grasps on clones of the scene, sent as exact labels: \
                 the grasp head otherwise learns from one executed grasp per action",
    },
    Departure {
        key: "learner.coordinator_counterfactuals",
        default: "true",
        paper: "false",
        reason: "the coordinator also learns from the counterfactual grasp at the policy's own \
                 best grasp where it pushed: otherwise it sees a grasp's outcome only where it \
                 chose to grasp",
    },
    Departure {
        key: "actor.teacher_share",
        default: "0.5",
        paper: "0.0",
        reason: "the privileged planner (actor.teacher) plays that share of early training \
                 episodes, decaying to 0 at actor.teacher_until; the learner adds a DQfD margin \
                 loss on its rewarded actions",
    },
    Departure {
        key: "schedule.curriculum",
        default: "[{ until = 1000, obstacles = [3, 3] }, { until = 3000, obstacles = [3, 8] }, \
                  { until = 5000, obstacles = [13, 23] }]",
        paper: "[{ until = 1000, obstacles = [3, 3] }, { until = 3000, obstacles = [3, 8] }, \
                { until = 5000, obstacles = [13, 13] }]",
        reason: "the last stage grows to 23 obstacles, so that training reaches the suites' \
                 30-object scenes",
    },
    Departure {
        key: "schedule.obstacles_after",
        default: "23",
        paper: "18",
        reason: "after the curriculum, scenes as dense as the suites' 30-object ones",
    },
    Departure {
        key: "schedule.bury.share",
        default: "0.25",
        paper: "0.0",
        reason: "from iteration 3000 a quarter of the scenes get two blocks dropped onto the \
                 target, as the challenging presets and the occlusion bands test",
    },
];

/// Which side of a departure a config is checked against.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Profile {
    /// The default profile (`configs/default.toml`, [`Config::default`]).
    Default,
    /// The paper's method (`configs/paper.toml`).
    Paper,
}

/// A departure key whose value is not the one a profile gives it.
#[derive(Debug, Clone, PartialEq)]
pub struct Mismatch {
    /// The dotted key.
    pub key: &'static str,
    /// The profile's value.
    pub expected: toml::Value,
    /// The config's value; `None` when the key does not resolve in the config.
    pub found: Option<toml::Value>,
}

impl fmt::Display for Mismatch {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match &self.found {
            Some(found) => write!(f, "{} = {found}, expected {}", self.key, self.expected),
            None => write!(f, "{} is not a key of the config", self.key),
        }
    }
}

/// The value at a dotted key of `config`, as `--print-config` prints it; `None` when the path
/// does not resolve (or names an unset optional field).
pub fn value_at(config: &Config, key: &str) -> Option<toml::Value> {
    let printed: toml::Table = config
        .to_toml_string()
        .parse()
        .expect("the printed config parses as TOML");
    let mut segments = key.split('.');
    let mut value = printed.get(segments.next()?)?;
    for segment in segments {
        value = value.as_table()?.get(segment)?;
    }
    Some(value.clone())
}

/// Every departure key where `config` does not hold `profile`'s value, in list order.
pub fn mismatches(config: &Config, profile: Profile) -> Vec<Mismatch> {
    DEPARTURES
        .iter()
        .filter_map(|d| {
            let expected = d.value_in(profile);
            let found = value_at(config, d.key);
            (found.as_ref() != Some(&expected)).then_some(Mismatch {
                key: d.key,
                expected,
                found,
            })
        })
        .collect()
}

/// A TOML literal of the list as a value. The list is constant; a test parses every literal.
fn literal(text: &str) -> toml::Value {
    let mut doc: toml::Table = format!("v = {text}")
        .parse()
        .unwrap_or_else(|e| panic!("departure literal {text:?} is not TOML: {e}"));
    doc.remove("v").expect("the literal's key")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_literal_parses_and_the_two_sides_differ() {
        for d in DEPARTURES {
            assert_ne!(d.default_value(), d.paper_value(), "{}", d.key);
            assert_eq!(
                std::mem::discriminant(&d.default_value()),
                std::mem::discriminant(&d.paper_value()),
                "{}: default and paper literals of different TOML types",
                d.key
            );
            assert!(
                !d.reason.is_empty() && !d.reason.contains('\n'),
                "{}",
                d.key
            );
        }
    }

    #[test]
    fn keys_are_unique() {
        let mut keys: Vec<_> = DEPARTURES.iter().map(|d| d.key).collect();
        keys.sort_unstable();
        keys.dedup();
        assert_eq!(keys.len(), DEPARTURES.len());
    }

    #[test]
    fn value_at_walks_nested_tables_and_misses_unknown_keys() {
        let c = Config::default();
        assert_eq!(
            value_at(&c, "sim.camera.width"),
            Some(toml::Value::Integer(640))
        );
        assert_eq!(
            value_at(&c, "actor.grasp_exploration"),
            Some(toml::Value::Float(0.3))
        );
        assert_eq!(value_at(&c, "learner.no_such_key"), None);
        assert_eq!(value_at(&c, "learner.batch_size.deeper"), None);
        assert_eq!(value_at(&c, ""), None);
    }

    #[test]
    fn a_mismatch_names_the_key_and_both_values() {
        let mut c = Config::default();
        c.learner.target_network_every = 7;
        let wrong = mismatches(&c, Profile::Default);
        assert_eq!(wrong.len(), 1, "{wrong:?}");
        assert_eq!(
            wrong[0].to_string(),
            "learner.target_network_every = 7, expected 100"
        );
    }
}
