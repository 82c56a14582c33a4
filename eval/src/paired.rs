//! Two methods compared on the same trials. Played on one seed and one suite version, trial
//! (group, index) of a suite is the same scene for every method, so the difference in success
//! can be taken trial by trial: its standard error is that of the per-trial differences, which
//! is smaller than the two runs' standard errors combined whenever the methods tend to fail the
//! same scenes. "Beats the heuristic by two standard errors" (issue #18) means this one.

use std::collections::BTreeMap;

use crate::report::{Results, SuiteResult};

/// The difference in success of a run over a baseline on the trials both played.
#[derive(Debug, Clone, PartialEq)]
pub struct PairedDifference {
    /// Trials both played.
    pub trials: usize,
    /// Trials the run retrieved and the baseline did not.
    pub wins: usize,
    /// Trials the baseline retrieved and the run did not.
    pub losses: usize,
    /// Mean of (run's success − baseline's success), 0 or 1 each, over those trials.
    pub mean: f64,
    /// Standard error of `mean`: the sample standard deviation of the per-trial differences
    /// over √n.
    pub stderr: f64,
}

impl PairedDifference {
    /// The difference in standard errors; ±∞ when every shared trial differs the same way
    /// (or 0 when none differs).
    pub fn z(&self) -> f64 {
        if self.stderr > 0.0 {
            self.mean / self.stderr
        } else if self.mean == 0.0 {
            0.0
        } else {
            f64::INFINITY.copysign(self.mean)
        }
    }
}

/// One trial's key and what is compared: (group, index) → (scene seed, success).
type Trials = BTreeMap<(String, u64), (u64, bool)>;

fn trials_of(suite: &SuiteResult, group: Option<&str>) -> Result<Trials, String> {
    let mut out = Trials::new();
    for (i, r) in suite.records.iter().enumerate() {
        let field = |name: &str| {
            r.get(name)
                .ok_or_else(|| format!("{}: trial record {i} has no {name:?}", suite.suite))
        };
        let g = field("group")?
            .as_str()
            .ok_or_else(|| format!("{}: trial record {i}: group is not a string", suite.suite))?;
        if group.is_some_and(|want| want != g) {
            continue;
        }
        let number = |name: &str| {
            field(name)?.as_u64().ok_or_else(|| {
                format!(
                    "{}: trial record {i}: {name} is not a whole number",
                    suite.suite
                )
            })
        };
        let success = field("success")?
            .as_bool()
            .ok_or_else(|| format!("{}: trial record {i}: success is not a bool", suite.suite))?;
        let key = (g.to_string(), number("index")?);
        if out
            .insert(key.clone(), (number("scene_seed")?, success))
            .is_some()
        {
            return Err(format!(
                "{}: trial {} #{} recorded twice",
                suite.suite, key.0, key.1
            ));
        }
    }
    Ok(out)
}

/// The paired difference of `run` over `baseline` in one suite, over all its trials or one
/// group's. An error says why the two are not the same trials (a scene seed that differs) or
/// share none.
pub fn difference(
    run: &SuiteResult,
    baseline: &SuiteResult,
    group: Option<&str>,
) -> Result<PairedDifference, String> {
    let (a, b) = (trials_of(run, group)?, trials_of(baseline, group)?);
    let mut diffs: Vec<f64> = Vec::new();
    let (mut wins, mut losses) = (0, 0);
    for (key, (scene, ok)) in &a {
        let Some((base_scene, base_ok)) = b.get(key) else {
            continue;
        };
        if scene != base_scene {
            return Err(format!(
                "{}: trial {} #{} is scene {scene} in one run and {base_scene} in the other: \
                 not the same trials",
                run.suite, key.0, key.1
            ));
        }
        wins += (*ok && !base_ok) as usize;
        losses += (!ok && *base_ok) as usize;
        diffs.push(*ok as u8 as f64 - *base_ok as u8 as f64);
    }
    let n = diffs.len();
    if n == 0 {
        return Err(format!("{}: no trial played by both", run.suite));
    }
    let mean = diffs.iter().sum::<f64>() / n as f64;
    let var = if n > 1 {
        diffs.iter().map(|d| (d - mean).powi(2)).sum::<f64>() / (n - 1) as f64
    } else {
        0.0
    };
    Ok(PairedDifference {
        trials: n,
        wins,
        losses,
        mean,
        stderr: (var / n as f64).sqrt(),
    })
}

/// Why two runs cannot be paired at all, if they cannot.
fn unpairable(run: &Results, baseline: &Results) -> Option<String> {
    if run.seed != baseline.seed {
        Some(format!("seeds {} and {}", run.seed, baseline.seed))
    } else if run.suite_version != baseline.suite_version {
        Some(format!(
            "suite versions {} and {}",
            run.suite_version, baseline.suite_version
        ))
    } else {
        None
    }
}

/// `opg-eval compare`'s paired section: every later run against the first, per suite and
/// group (`keys`, in table order), in points of success with the standard error.
pub fn table(runs: &[(String, Results)], keys: &[(String, String)]) -> String {
    let Some(((base_dir, base), others)) = runs.split_first() else {
        return String::new();
    };
    if others.is_empty() {
        return String::new();
    }
    let mut out = format!(
        "\nPaired with {} ({base_dir}), trial by trial: Δ = the run's success − its success, in \
         points; SE of the per-trial differences; wins / losses = trials only one of the two \
         retrieved.\n\n| suite | group | run | Δ success | SE | Δ / SE | wins / losses | trials |\n\
         |---|---|---|---|---|---|---|---|\n",
        base.method
    );
    for (dir, run) in others {
        let label = format!("{} ({dir})", run.method);
        if let Some(why) = unpairable(run, base) {
            out += &format!("| – | – | {label} | not the same trials: {why} | | | | |\n");
            continue;
        }
        for (suite, group) in keys {
            let (Some(a), Some(b)) = (suite_of(run, suite), suite_of(base, suite)) else {
                continue;
            };
            let g = (group != "all").then_some(group.as_str());
            out += &match difference(a, b, g) {
                Ok(d) => format!(
                    "| {suite} | {group} | {label} | {:+.1} | {:.1} | {} | {} / {} | {} |\n",
                    100.0 * d.mean,
                    100.0 * d.stderr,
                    format_z(d.z()),
                    d.wins,
                    d.losses,
                    d.trials
                ),
                Err(e) => format!("| {suite} | {group} | {label} | {e} | | | | |\n"),
            };
        }
    }
    out
}

fn suite_of<'a>(r: &'a Results, name: &str) -> Option<&'a SuiteResult> {
    r.suites.iter().find(|s| s.suite == name)
}

fn format_z(z: f64) -> String {
    if z.is_infinite() {
        if z > 0.0 { "+∞" } else { "−∞" }.to_string()
    } else {
        format!("{z:+.1}")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::Figures;
    use serde_json::json;

    fn suite(trials: &[(&str, u64, u64, bool)]) -> SuiteResult {
        SuiteResult {
            suite: "random-30".into(),
            max_actions: 10,
            max_consecutive_failures: 5,
            trials_per_group: trials.len() as u32,
            figures: Figures {
                trials: trials.len(),
                success_rate: 0.0,
                success_stderr: 0.0,
                mean_attempts: 0.0,
                std_attempts: 0.0,
            },
            groups: vec![],
            records: trials
                .iter()
                .map(|(g, index, scene, ok)| {
                    json!({"group": g, "index": index, "scene_seed": scene, "success": ok})
                })
                .collect(),
        }
    }

    #[test]
    fn the_paired_error_is_that_of_the_per_trial_differences() {
        // 100 trials: the run wins 4, the baseline wins none; the rest agree.
        let run: Vec<_> = (0..100).map(|i| ("all", i, 1000 + i, true)).collect();
        let base: Vec<_> = (0..100).map(|i| ("all", i, 1000 + i, i >= 4)).collect();
        let d = difference(&suite(&run), &suite(&base), None).unwrap();
        assert_eq!((d.trials, d.wins, d.losses), (100, 4, 0));
        assert!((d.mean - 0.04).abs() < 1e-12);
        // Differences: four 1s and 96 0s; sample variance (4·0.96² + 96·0.04²)/99.
        let var = (4.0 * 0.96f64.powi(2) + 96.0 * 0.04f64.powi(2)) / 99.0;
        assert!((d.stderr - (var / 100.0).sqrt()).abs() < 1e-12);
        assert!((d.z() - 2.0310).abs() < 1e-3, "z = {}", d.z());
        // Swapped, the same size the other way.
        let back = difference(&suite(&base), &suite(&run), None).unwrap();
        assert_eq!((back.wins, back.losses), (0, 4));
        assert!((back.z() + d.z()).abs() < 1e-12);
    }

    #[test]
    fn wins_and_losses_that_cancel_give_no_difference_and_a_nonzero_error() {
        let run = [("all", 0, 7, true), ("all", 1, 8, false)];
        let base = [("all", 0, 7, false), ("all", 1, 8, true)];
        let d = difference(&suite(&run), &suite(&base), None).unwrap();
        assert_eq!(d.mean, 0.0);
        assert!(d.stderr > 0.0);
        assert_eq!(d.z(), 0.0);
    }

    #[test]
    fn only_shared_trials_of_the_asked_group_are_paired() {
        let run = [
            ("low", 0, 1, true),
            ("low", 1, 2, true),
            ("high", 0, 3, false),
        ];
        let base = [
            ("low", 0, 1, false),
            ("high", 0, 3, true),
            ("high", 1, 4, true),
        ];
        let low = difference(&suite(&run), &suite(&base), Some("low")).unwrap();
        assert_eq!((low.trials, low.wins, low.losses), (1, 1, 0));
        assert_eq!(low.z(), f64::INFINITY);
        let all = difference(&suite(&run), &suite(&base), None).unwrap();
        assert_eq!((all.trials, all.wins, all.losses), (2, 1, 1));
    }

    #[test]
    fn other_scenes_under_the_same_key_are_refused() {
        let run = [("all", 0, 1, true)];
        let base = [("all", 0, 2, true)];
        let e = difference(&suite(&run), &suite(&base), None).unwrap_err();
        assert!(e.contains("not the same trials"), "{e}");
        let e = difference(&suite(&run), &suite(&[("all", 5, 1, true)]), None).unwrap_err();
        assert!(e.contains("no trial played by both"), "{e}");
        let mut broken = suite(&run);
        broken.records[0]["success"] = json!("yes");
        let e = difference(&broken, &suite(&run), None).unwrap_err();
        assert!(e.contains("success is not a bool"), "{e}");
    }
}
