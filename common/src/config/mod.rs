//! The configuration: one TOML document, one module per section, each section's struct with
//! its defaults (the one place a default is written; `configs/default.toml` is checked against
//! them by a test and embedded in every binary) and its own rules. `--config FILE` replaces the
//! embedded profile, and fields a file leaves out take their defaults.
//!
//! Loading reports **every** mistake of a file at once: the document is parsed as TOML (a
//! syntax error stops there), then each section is read on its own (a misspelt key or a wrong
//! type is a problem of that section, and the others are still read), then every section's
//! rules are checked. The error lists each problem with the field it concerns.

use serde::{Deserialize, Serialize};

use crate::error::{ConfigError, Problem};

mod actor;
mod bridge;
mod eval;
mod ge_grasp;
mod gti;
mod ipc;
mod learner;
mod method;
mod network;
mod planner;
mod replay;
mod run;
mod schedule;
mod sim;

pub use actor::{ActorConfig, TeacherChoice};
pub use bridge::{BridgeConfig, MAX_BRIDGE_BATCH_BYTES};
pub use eval::EvalConfig;
pub use ge_grasp::GeGraspConfig;
pub use gti::GtiConfig;
pub use ipc::{namespace_for_run_dir, IpcConfig, STANDALONE_NAMESPACE};
pub use learner::{LearnerConfig, NextQSource, OptimizerKind, MAX_SAMPLE_HOLD_MS};
pub use method::{
    ActionTypeRule, AmodalMode, ExploreAction, HiddenTarget, MethodConfig, MethodFamily,
};
pub use network::{NetworkConfig, Normalisation, TrunkKind};
pub use planner::PlannerConfig;
pub use replay::{ReplayConfig, SamplerKind};
pub use run::RunConfig;
pub use schedule::{BuryConfig, CurriculumStage, ScheduleConfig};
pub use sim::{
    CameraConfig, DropConfig, GraspConfig, HeightmapConfig, PhysicsConfig, PushConfig,
    SettleConfig, SimConfig, WorkspaceConfig,
};

/// Largest config file read, bytes: the shipped profiles are about 12 KB, and a wrong path
/// must not load a huge file.
pub const MAX_CONFIG_BYTES: u64 = 1 << 20;

/// The embedded default profile (`configs/default.toml`).
pub const DEFAULT_CONFIG_TOML: &str = include_str!("../../../configs/default.toml");

/// The whole configuration of an OPG run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    /// Run identity and reproducibility.
    pub run: RunConfig,
    /// The clutter simulator (ARCHITECTURE §4).
    pub sim: SimConfig,
    /// The method's constants (ARCHITECTURE §5, paper §III): one visible block.
    pub method: MethodConfig,
    /// The Q-networks and the coordinator.
    pub network: NetworkConfig,
    /// The training schedule (stage, ε, curriculum, target selection).
    pub schedule: ScheduleConfig,
    /// The learner process.
    pub learner: LearnerConfig,
    /// The actor processes.
    pub actor: ActorConfig,
    /// The learning-curve evaluator.
    pub eval: EvalConfig,
    /// The privileged search policy (`opg-eval --policy planner`, and the training teacher).
    pub planner: PlannerConfig,
    /// Local inter-process communication (iceoryx2).
    pub ipc: IpcConfig,
    /// The replay service (ARCHITECTURE §2).
    pub replay: ReplayConfig,
    /// The cross-host link (ARCHITECTURE §8).
    pub bridge: BridgeConfig,
}

/// Reads one section's table into `slot`, or records why it cannot be read, naming the key
/// (a type error names the field itself; an unknown key names the table it is in).
fn read_section<T: serde::de::DeserializeOwned>(
    slot: &mut T,
    section: &str,
    value: toml::Value,
    v: &mut Validator,
) {
    match serde_path_to_error::deserialize::<_, T>(value) {
        Ok(parsed) => *slot = parsed,
        Err(e) => {
            let path = e.path().to_string();
            let field = if path.is_empty() || path == "." {
                section.to_string()
            } else {
                format!("{section}.{path}")
            };
            v.fail(&field, e.inner().message());
        }
    }
}

impl Config {
    /// The embedded default profile, parsed and validated.
    pub fn embedded_default() -> Self {
        Self::from_toml_str(DEFAULT_CONFIG_TOML, "configs/default.toml (embedded)")
            .expect("the embedded default config is valid (checked by a test)")
    }

    /// Parses and validates a TOML document; `origin` names it in errors. Every problem of
    /// the document is reported at once (module docs).
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, ConfigError> {
        let table: toml::Table = text
            .parse()
            .map_err(|e: toml::de::Error| ConfigError::Parse {
                origin: origin.to_string(),
                message: e.to_string(),
            })?;
        let mut config = Config::default();
        let mut v = Validator::default();
        let mut table = table;
        for (old, new) in MOVED_KEYS {
            let (section, key) = old.split_once('.').expect("a dotted key");
            let held = table.get_mut(section).and_then(|t| t.as_table_mut());
            if held.and_then(|t| t.remove(key)).is_some() {
                v.fail(old, &format!("has moved to `{new}`"));
            }
        }
        for (section, value) in table {
            let v = &mut v;
            match section.as_str() {
                "run" => read_section(&mut config.run, &section, value, v),
                "sim" => read_section(&mut config.sim, &section, value, v),
                "method" => read_section(&mut config.method, &section, value, v),
                "network" => read_section(&mut config.network, &section, value, v),
                "schedule" => read_section(&mut config.schedule, &section, value, v),
                "learner" => read_section(&mut config.learner, &section, value, v),
                "actor" => read_section(&mut config.actor, &section, value, v),
                "eval" => read_section(&mut config.eval, &section, value, v),
                "planner" => read_section(&mut config.planner, &section, value, v),
                "ipc" => read_section(&mut config.ipc, &section, value, v),
                "replay" => read_section(&mut config.replay, &section, value, v),
                "bridge" => read_section(&mut config.bridge, &section, value, v),
                _ => v.fail(
                    &section,
                    &format!("is not a section; the sections are {}", SECTIONS.join(", ")),
                ),
            }
        }
        // A section that could not be read keeps its defaults, which break no rule.
        config.check(&mut v);
        v.finish(origin)?;
        Ok(config)
    }

    /// Reads, parses and validates a TOML file (at most [`MAX_CONFIG_BYTES`]).
    pub fn from_file(path: &std::path::Path) -> Result<Self, ConfigError> {
        let read_err = |source| ConfigError::Read {
            path: path.display().to_string(),
            source,
        };
        let bytes = crate::files::read_bounded(path, MAX_CONFIG_BYTES).map_err(|e| match e {
            crate::files::BoundedReadError::Io(e) => read_err(e),
            too_large => read_err(std::io::Error::new(
                std::io::ErrorKind::InvalidData,
                format!("{too_large}: not a config file"),
            )),
        })?;
        let text = String::from_utf8(bytes)
            .map_err(|e| read_err(std::io::Error::new(std::io::ErrorKind::InvalidData, e)))?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

    /// The configuration as TOML, as `--print-config` shows it.
    pub fn to_toml_string(&self) -> String {
        let mut value = toml::Value::try_from(self).expect("the config schema serialises to TOML");
        shortest_f32_floats(&mut value);
        toml::to_string_pretty(&value).expect("a TOML value prints")
    }

    /// Checks every rule serde cannot express, in every section; the error lists each
    /// broken rule with its field.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let mut v = Validator::default();
        self.check(&mut v);
        v.finish("")
    }

    fn check(&self, v: &mut Validator) {
        self.run.validate(v);
        self.sim.validate(v);
        self.method.validate(v);
        self.network.validate(v);
        self.schedule.validate(v);
        self.learner.validate(v);
        self.actor.validate(v);
        self.eval.validate(v);
        self.planner.validate(v);
        self.ipc.validate(v);
        self.replay.validate(v);
        self.bridge.validate(v);
        if self.method.family == MethodFamily::Gti && self.eval.test_time_learning_rate > 0.0 {
            v.fail(
                "eval.test_time_learning_rate",
                "must be 0 under method.family = \"gti\": test-time learning forms OPG's targets",
            );
        }
    }
}

/// Keys that moved between sections: (old, new). A file with an old key is refused with the new
/// place named, rather than as an unknown key.
const MOVED_KEYS: [(&str, &str); 1] = [
    // The simulator owns the action space; the networks read the count from it.
    ("network.rotations", "sim.rotations"),
];

/// The sections of a configuration file, as `[section]` names them.
const SECTIONS: [&str; 12] = [
    "run", "sim", "method", "network", "schedule", "learner", "actor", "eval", "planner", "ipc",
    "replay", "bridge",
];

/// Collects every broken rule (the first per field: a value that is not finite need not also
/// be reported out of range).
#[derive(Debug, Default)]
pub(crate) struct Validator {
    problems: Vec<Problem>,
}

impl Validator {
    pub(crate) fn fail(&mut self, field: &str, rule: &str) {
        if self.problems.iter().all(|p| p.field != field) {
            self.problems.push(Problem {
                field: field.to_string(),
                rule: rule.to_string(),
            });
        }
    }
    pub(crate) fn finite(&mut self, field: &str, values: &[f32]) {
        if values.iter().any(|x| !x.is_finite()) {
            self.fail(field, "must be finite");
        }
    }
    pub(crate) fn positive(&mut self, field: &str, value: f32) {
        if !(value.is_finite() && value > 0.0) {
            self.fail(field, "must be a finite number > 0");
        }
    }
    pub(crate) fn non_negative(&mut self, field: &str, value: f32) {
        if !(value.is_finite() && value >= 0.0) {
            self.fail(field, "must be a finite number >= 0");
        }
    }
    /// A libtorch device: `auto`, `cpu`, `cuda` or `cuda:N` (resolved later against what
    /// libtorch sees).
    pub(crate) fn device(&mut self, field: &str, value: &str) {
        let valid = matches!(value, "auto" | "cpu" | "cuda")
            || value
                .strip_prefix("cuda:")
                .is_some_and(|n| !n.is_empty() && n.parse::<u16>().is_ok());
        if !valid {
            self.fail(field, "must be auto, cpu, cuda or cuda:N");
        }
    }
    /// An IP address and port to listen on (`example` shows one).
    pub(crate) fn socket_address(&mut self, field: &str, value: &str, example: &str) {
        if value.parse::<std::net::SocketAddr>().is_err() {
            self.fail(
                field,
                &format!("must be an IP address and port, e.g. {example}"),
            );
        }
    }
    /// Number rules on keys of one section, read by name from its serialised form: each key is
    /// written once, as a file spells it.
    pub(crate) fn numbers(&mut self, section: &'static str, value: &impl Serialize) -> Numbers<'_> {
        let table = toml::Table::try_from(value).expect("a config section serialises to a table");
        Numbers {
            validator: self,
            section,
            table,
        }
    }
    fn finish(self, origin: &str) -> Result<(), ConfigError> {
        if self.problems.is_empty() {
            Ok(())
        } else {
            Err(ConfigError::Invalid {
                origin: origin.to_string(),
                problems: self.problems,
            })
        }
    }
}

/// See [`Validator::numbers`].
pub(crate) struct Numbers<'v> {
    validator: &'v mut Validator,
    section: &'static str,
    table: toml::Table,
}

impl Numbers<'_> {
    /// Each key must be a finite number > 0.
    pub(crate) fn positive(&mut self, keys: &[&str]) -> &mut Self {
        self.each(keys, |x| x > 0.0, "must be a finite number > 0")
    }
    /// Each key must be a finite number >= 0.
    pub(crate) fn non_negative(&mut self, keys: &[&str]) -> &mut Self {
        self.each(keys, |x| x >= 0.0, "must be a finite number >= 0")
    }
    fn each(&mut self, keys: &[&str], holds: fn(f64) -> bool, rule: &str) -> &mut Self {
        for key in keys {
            let value = match self.table.get(*key) {
                Some(toml::Value::Float(x)) => *x,
                Some(toml::Value::Integer(i)) => *i as f64,
                other => panic!("{}.{key} is not a number key: {other:?}", self.section),
            };
            if !(value.is_finite() && holds(value)) {
                self.validator
                    .fail(&format!("{}.{key}", self.section), rule);
            }
        }
        self
    }
}

/// Every float of the schema is an `f32`; serde widens it to `f64` (618.62 would print as
/// 618.6199951171875). Re-reading each through `f32`'s shortest decimal form prints what the
/// user wrote.
fn shortest_f32_floats(value: &mut toml::Value) {
    match value {
        toml::Value::Float(x) => {
            // Only a value that is exactly an f32 (an f32 field, widened) is printed as that
            // f32's shortest decimal. An f64 field keeps its own: narrowed, 1e53 became inf
            // and a printed config no longer read back (found by fuzzing, opg-fuzz config).
            let narrow = *x as f32;
            if narrow.is_finite() && f64::from(narrow) == *x {
                *x = narrow
                    .to_string()
                    .parse()
                    .expect("an f32 prints as a parseable decimal");
            }
        }
        toml::Value::Array(items) => items.iter_mut().for_each(shortest_f32_floats),
        toml::Value::Table(table) => table.iter_mut().for_each(|(_, v)| shortest_f32_floats(v)),
        _ => {}
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn embedded_default_mirrors_the_code_defaults() {
        let parsed = Config::from_toml_str(DEFAULT_CONFIG_TOML, "default.toml").unwrap();
        assert_eq!(parsed, Config::default());
    }

    #[test]
    fn a_config_file_past_the_size_limit_is_refused_before_it_is_read() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("big.toml");
        std::fs::write(&path, vec![b'#'; MAX_CONFIG_BYTES as usize + 1]).unwrap();
        let e = Config::from_file(&path).unwrap_err().to_string();
        assert!(e.contains("more than the 1048576-byte limit"), "{e}");
        std::fs::write(&path, "[run]\nseed = 7\n").unwrap();
        assert_eq!(Config::from_file(&path).unwrap().run.seed, 7);
    }

    #[test]
    fn printed_f64_fields_keep_their_value_beyond_f32_range_and_precision() {
        // Found by fuzzing: every float was printed through f32, so 1e53 came back as inf.
        let text = "[learner]\ncoordinator_learning_rate = 1e53\nlearning_rate = 1.000000001e-4\n";
        let c = Config::from_toml_str(text, "f64.toml").unwrap();
        let printed = c.to_toml_string();
        let again = Config::from_toml_str(&printed, "printed").unwrap();
        assert_eq!(again.learner.coordinator_learning_rate, 1e53);
        assert_eq!(again.learner.learning_rate, 1.000000001e-4);
        assert_eq!(again.to_toml_string(), printed);
    }

    #[test]
    fn print_config_round_trips() {
        let c = Config::default();
        let printed = c.to_toml_string();
        let again = Config::from_toml_str(&printed, "printed").unwrap();
        assert_eq!(again, c);
        assert!(printed.contains("fx = 618.62\n"), "{printed}");
    }

    #[test]
    fn unknown_field_is_named() {
        let err = Config::from_toml_str("[sim.camera]\nfocal = 3.0\n", "bad.toml").unwrap_err();
        let msg = err.to_string();
        assert!(msg.contains("bad.toml") && msg.contains("focal"), "{msg}");
    }

    #[test]
    fn broken_rule_names_field_and_rule() {
        let err = Config::from_toml_str("[sim.camera]\nfx = -1.0\n", "bad.toml").unwrap_err();
        match &err {
            ConfigError::Invalid { problems, origin } => {
                assert_eq!(problems.len(), 1, "{problems:?}");
                assert_eq!(problems[0].field, "sim.camera.fx");
                assert!(problems[0].rule.contains("> 0"));
                assert_eq!(origin, "bad.toml");
            }
            other => panic!("unexpected {other:?}"),
        }
        // Keys checked by name (Validator::numbers): zero, negative and non-finite values.
        let text = "[sim.push]\nspeed = 0.0\n[sim.grasp]\nhold_seconds = -0.1\nlift_speed = nan\n";
        let fields = match Config::from_toml_str(text, "n.toml").unwrap_err() {
            ConfigError::Invalid { problems, .. } => problems.into_iter().map(|p| p.field),
            other => panic!("unexpected {other:?}"),
        };
        let expected = [
            "sim.push.speed",
            "sim.grasp.lift_speed",
            "sim.grasp.hold_seconds",
        ];
        assert_eq!(fields.collect::<Vec<_>>(), expected);
        let err =
            Config::from_toml_str("[sim.workspace]\nx = [0.1, -0.1]\n", "w.toml").unwrap_err();
        assert!(err.to_string().contains("sim.workspace.x"), "{err}");
        for bad in ["-0.01", "2.0", "nan"] {
            let text = format!("[eval]\ntest_time_learning_rate = {bad}\n");
            let err = Config::from_toml_str(&text, "e.toml").unwrap_err();
            assert!(
                err.to_string().contains("eval.test_time_learning_rate"),
                "{bad}: {err}"
            );
        }
        for bad in ["0.0", "1.0", "nan"] {
            let text = format!("[method]\ncoordinator_grasp_probability = {bad}\n");
            let err = Config::from_toml_str(&text, "m.toml").unwrap_err();
            assert!(
                err.to_string()
                    .contains("method.coordinator_grasp_probability"),
                "{bad}: {err}"
            );
        }
        for (key, bad) in [
            ("repeat_guard_cells", "33"),
            ("push_near_mask_cells", "113"),
            ("push_meet_height_m", "0.0"),
            ("push_meet_height_m", "0.2"),
            ("push_meet_height_m", "nan"),
            ("grasp_clear_tolerance_m", "-0.001"),
            ("grasp_clear_tolerance_m", "0.06"),
            ("grasp_when_actions_left", "101"),
        ] {
            let text = format!("[method]\n{key} = {bad}\n");
            let err = Config::from_toml_str(&text, "m.toml").unwrap_err();
            assert!(err.to_string().contains(&format!("method.{key}")), "{err}");
        }
        let err =
            Config::from_toml_str("[method]\naction_type = \"pushy\"\n", "m.toml").unwrap_err();
        assert!(err.to_string().contains("action_type"), "{err}");
        let c = Config::from_toml_str("[method]\naction_type = \"t_g\"\n", "m.toml").unwrap();
        assert_eq!(c.method.action_type, ActionTypeRule::TG);
        let err = Config::from_toml_str("[method]\namodal = \"learned\"\n", "m.toml").unwrap_err();
        assert!(
            err.to_string().contains("method.amodal_checkpoint"),
            "{err}"
        );
        let err = Config::from_toml_str("[method]\namodal = \"guessed\"\n", "m.toml").unwrap_err();
        assert!(err.to_string().contains("amodal"), "{err}");
        let text = "[method]\namodal = \"learned\"\namodal_checkpoint = \"a.safetensors\"\n";
        let c = Config::from_toml_str(text, "m.toml").unwrap();
        assert_eq!(c.method.amodal, AmodalMode::Learned);
        let text = "[method]\npush_reward_relative = true\n";
        let err = Config::from_toml_str(text, "m.toml").unwrap_err();
        assert!(
            err.to_string().contains("method.push_reward_relative"),
            "{err}"
        );
        let text = "[method]\npush_reward_checked = true\npush_reward_relative = true\n";
        let c = Config::from_toml_str(text, "m.toml").unwrap();
        assert!(c.method.push_reward_relative);
    }

    #[test]
    fn partial_file_takes_defaults_for_the_rest() {
        let c = Config::from_toml_str("[run]\nseed = 7\n", "partial.toml").unwrap();
        assert_eq!(c.run.seed, 7);
        assert_eq!(c.sim, SimConfig::default());
    }

    #[test]
    fn wrong_type_names_the_key() {
        let err = Config::from_toml_str("[sim.camera]\nwidth = \"wide\"\n", "t.toml").unwrap_err();
        assert!(matches!(err, ConfigError::Invalid { .. }), "{err:?}");
        assert!(err.to_string().contains("width"), "{err}");
        let err = Config::from_toml_str("[sim\nx = 1\n", "t.toml").unwrap_err();
        assert!(
            matches!(err, ConfigError::Parse { .. }),
            "not TOML: {err:?}"
        );
    }

    #[test]
    fn every_mistake_of_a_file_is_reported_at_once() {
        // A misspelt key, a value out of range and a wrong type, in three sections.
        let text =
            "[learner]\nbatch_sise = 8\n\n[replay]\nalpha = 2.0\n\n[eval]\ntrials = \"many\"\n";
        let err = Config::from_toml_str(text, "three.toml").unwrap_err();
        let ConfigError::Invalid { problems, .. } = &err else {
            panic!("unexpected {err:?}");
        };
        let mut fields: Vec<&str> = problems.iter().map(|p| p.field.as_str()).collect();
        fields.sort_unstable();
        assert_eq!(
            fields,
            ["eval.trials", "learner.batch_sise", "replay.alpha"],
            "{err}"
        );
        let text = err.to_string();
        for named in ["batch_sise", "trials", "replay.alpha", "3 problems"] {
            assert!(text.contains(named), "{named} in {text}");
        }
    }

    #[test]
    fn a_moved_key_names_its_new_place() {
        let err = Config::from_toml_str("[network]\nrotations = 8\n", "old.toml").unwrap_err();
        assert!(err.to_string().contains("sim.rotations"), "{err}");
        let c = Config::from_toml_str("[sim]\nrotations = 8\n", "new.toml").unwrap();
        assert_eq!(c.sim.action_space().rotations, 8);
        let err = Config::from_toml_str("[sim]\nrotations = 6\n", "six.toml").unwrap_err();
        assert!(err.to_string().contains("sim.rotations"), "{err}");
    }

    #[test]
    fn an_unknown_section_is_named_with_the_known_ones() {
        let err = Config::from_toml_str("[simulator]\nx = 1\n", "s.toml").unwrap_err();
        let text = err.to_string();
        assert!(
            text.contains("simulator") && text.contains("replay"),
            "{text}"
        );
    }
}
