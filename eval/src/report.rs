//! What a run writes: `results.json` (every figure and every trial; identical for a seed
//! whatever the worker count, so no timings in it), `report.md` (the figures laid out like the
//! paper's Table I, its figures beside them) and `success.png` / `attempts.png` (per suite,
//! and per group where a suite has several); and `opg-eval compare`'s table across runs.

use std::path::Path;

use plotters::coord::ranged1d::SegmentedCoord;
use plotters::coord::types::{RangedCoordf64, RangedCoordusize};
use plotters::prelude::*;
use serde::{Deserialize, Serialize};

use crate::runner::PlayedTrial;

/// `results.json` format.
pub const RESULTS_FORMAT: &str = "opg-eval/1";

/// The version of the suites and the primitives they are played with. Any change to a suite's
/// scenes or to the simulator's primitives bumps it, since the same seed then means other
/// trials; results of different versions are not comparable. Files written before it existed
/// read as 1. Version 2: grasps and pushes that behave physically (issue #16).
pub const SUITE_VERSION: u32 = 2;

/// Success and attempts over a set of trials.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Figures {
    /// Trials.
    pub trials: usize,
    /// Share of trials that retrieved the target.
    pub success_rate: f64,
    /// Standard error of `success_rate`: √(p(1 − p)/n).
    pub success_stderr: f64,
    /// Grasp + push attempts per trial, all trials.
    pub mean_attempts: f64,
    /// Sample standard deviation of the attempts per trial.
    pub std_attempts: f64,
}

impl Figures {
    /// The figures of `trials`.
    pub fn of<'a>(trials: impl IntoIterator<Item = &'a PlayedTrial>) -> Self {
        let (mut n, mut successes, mut sum, mut sum_sq) = (0usize, 0usize, 0f64, 0f64);
        for t in trials {
            n += 1;
            successes += t.record.success as usize;
            let a = t.record.attempts() as f64;
            sum += a;
            sum_sq += a * a;
        }
        let nf = n.max(1) as f64;
        let p = successes as f64 / nf;
        let mean = sum / nf;
        let var = if n > 1 {
            ((sum_sq - nf * mean * mean) / (nf - 1.0)).max(0.0)
        } else {
            0.0
        };
        Figures {
            trials: n,
            success_rate: round6(p),
            success_stderr: round6((p * (1.0 - p) / nf).sqrt()),
            mean_attempts: round6(mean),
            std_attempts: round6(var.sqrt()),
        }
    }
}

/// Six decimals: enough for any trial count, and no float noise in the file.
fn round6(x: f64) -> f64 {
    (x * 1e6).round() / 1e6
}

/// One group of a suite (a band, a preset, a case file).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GroupResult {
    /// Its name.
    pub group: String,
    /// Its figures.
    #[serde(flatten)]
    pub figures: Figures,
}

/// One suite.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SuiteResult {
    /// Its name.
    pub suite: String,
    /// Actions at most per trial.
    pub max_actions: u32,
    /// Failed actions in a row that end a trial.
    pub max_consecutive_failures: u32,
    /// Trials per group.
    pub trials_per_group: u32,
    /// Over every trial.
    #[serde(flatten)]
    pub figures: Figures,
    /// Per group, in suite order (one `all` group for the random suites).
    pub groups: Vec<GroupResult>,
    /// Every trial.
    pub records: Vec<serde_json::Value>,
}

impl SuiteResult {
    /// The result of one suite's played trials (in spec order).
    pub fn new(
        suite: &str,
        limits: opg_play::evaluate::TrialLimits,
        trials_per_group: u32,
        played: &[PlayedTrial],
    ) -> Self {
        let mut order: Vec<&str> = Vec::new();
        for p in played {
            if !order.contains(&p.group.as_str()) {
                order.push(&p.group);
            }
        }
        let groups = order
            .iter()
            .map(|g| GroupResult {
                group: g.to_string(),
                figures: Figures::of(played.iter().filter(|p| p.group == *g)),
            })
            .collect();
        SuiteResult {
            suite: suite.to_string(),
            max_actions: limits.max_actions,
            max_consecutive_failures: limits.max_consecutive_failures,
            trials_per_group,
            figures: Figures::of(played),
            groups,
            records: played
                .iter()
                .map(|p| serde_json::to_value(p).expect("a played trial serialises"))
                .collect(),
        }
    }
}

/// `results.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Results {
    /// [`RESULTS_FORMAT`].
    pub format: String,
    /// The method.
    pub method: String,
    /// The checkpoint, for learned methods.
    pub checkpoint: Option<serde_json::Value>,
    /// The mask the policy perceived (`method.amodal`).
    pub amodal: String,
    /// The seed.
    pub seed: u64,
    /// [`SUITE_VERSION`] of the build that wrote it.
    #[serde(default = "first_suite_version")]
    pub suite_version: u32,
    /// Every suite, in command-line order.
    pub suites: Vec<SuiteResult>,
}

/// The (group, index) of a suite's failed trials in record order, at most `max`.
pub fn failed_trials(suite: &SuiteResult, max: usize) -> Vec<(String, u32)> {
    suite
        .records
        .iter()
        .filter(|r| r["success"] == serde_json::Value::Bool(false))
        .filter_map(|r| {
            Some((
                r["group"].as_str()?.to_string(),
                r["index"].as_u64()? as u32,
            ))
        })
        .take(max)
        .collect()
}

fn first_suite_version() -> u32 {
    1
}

/// A result directory's results file.
pub const RESULTS_FILE: &str = "results.json";
/// The same file compressed (`zstd -19 results.json`), which [`read_results`] reads in its
/// place: a results.json of every suite is about 1 MB and 45 KB so, which is how `models/`
/// keeps Table I's result directories under its 10 MB.
pub const COMPRESSED_RESULTS_FILE: &str = "results.json.zst";
/// A compressed results file that inflates beyond this is refused (the largest written today
/// is about 1 MB).
const MAX_RESULTS_BYTES: u64 = 256 << 20;

/// Writes `results.json` atomically.
pub fn write_results(out: &Path, results: &Results) -> anyhow::Result<()> {
    use anyhow::Context;
    let path = out.join(RESULTS_FILE);
    let tmp = out.join(".results.json.tmp");
    let text = serde_json::to_string_pretty(results)? + "\n";
    std::fs::write(&tmp, text).with_context(|| format!("writing {}", tmp.display()))?;
    std::fs::rename(&tmp, &path).with_context(|| format!("writing {}", path.display()))
}

/// Whether `dir` already holds results, plain or compressed.
pub fn holds_results(dir: &Path) -> bool {
    dir.join(RESULTS_FILE).exists() || dir.join(COMPRESSED_RESULTS_FILE).exists()
}

/// Reads the results of a result directory: its `results.json`, or its
/// [`COMPRESSED_RESULTS_FILE`] when that is the one it holds (never both: they could differ).
pub fn read_results(dir: &Path) -> anyhow::Result<Results> {
    use anyhow::Context;
    let plain = dir.join(RESULTS_FILE);
    let packed = dir.join(COMPRESSED_RESULTS_FILE);
    let (path, bytes) = match (plain.exists(), packed.exists()) {
        (true, true) => anyhow::bail!(
            "{} holds both {RESULTS_FILE} and {COMPRESSED_RESULTS_FILE}; keep one",
            dir.display()
        ),
        (false, true) => {
            let bytes = inflate(&packed)?;
            (packed, bytes)
        }
        _ => {
            let bytes =
                std::fs::read(&plain).with_context(|| format!("reading {}", plain.display()))?;
            (plain, bytes)
        }
    };
    let results: Results = serde_json::from_slice(&bytes)
        .with_context(|| format!("{}: not an opg-eval results file", path.display()))?;
    anyhow::ensure!(
        results.format == RESULTS_FORMAT,
        "{}: format {:?}, this build reads {RESULTS_FORMAT:?}",
        path.display(),
        results.format
    );
    Ok(results)
}

/// The bytes of the zstd file `path`, at most [`MAX_RESULTS_BYTES`] of them.
fn inflate(path: &Path) -> anyhow::Result<Vec<u8>> {
    use anyhow::Context;
    use std::io::Read;
    let file = std::fs::File::open(path).with_context(|| format!("reading {}", path.display()))?;
    let decoder = zstd::stream::read::Decoder::new(file)
        .with_context(|| format!("reading {}", path.display()))?;
    let mut bytes = Vec::new();
    decoder
        .take(MAX_RESULTS_BYTES + 1)
        .read_to_end(&mut bytes)
        .with_context(|| format!("{}: not a zstd-compressed results file", path.display()))?;
    anyhow::ensure!(
        bytes.len() as u64 <= MAX_RESULTS_BYTES,
        "{}: inflates beyond {} MiB; not a results file",
        path.display(),
        MAX_RESULTS_BYTES >> 20
    );
    Ok(bytes)
}

/// `opg-eval merge`: one method's runs on disjoint suites as one run's results, suites in the
/// order given, so that a method evaluated in two sittings (say the random suites, then the
/// occlusion and challenging ones) is one Table I row. Refused unless every part is the same
/// method, mask, seed, suite version and checkpoint (its folder aside: a checkpoint copied into
/// `models/` is the same checkpoint), and no suite is in two parts.
pub fn merge(parts: &[(String, Results)]) -> Result<Results, String> {
    let Some(((first_dir, first), rest)) = parts.split_first() else {
        return Err("nothing to merge".into());
    };
    let without_dir = |c: &Option<serde_json::Value>| {
        let mut c = c.clone();
        if let Some(serde_json::Value::Object(m)) = c.as_mut() {
            m.remove("dir");
        }
        c
    };
    let mut merged = first.clone();
    for (dir, part) in rest {
        let differs = |what: &str, a: &dyn std::fmt::Debug, b: &dyn std::fmt::Debug| {
            format!("{dir} is not the same run as {first_dir}: its {what} is {b:?}, not {a:?}")
        };
        if part.method != first.method {
            return Err(differs("method", &first.method, &part.method));
        }
        if part.amodal != first.amodal {
            return Err(differs("target mask", &first.amodal, &part.amodal));
        }
        if part.seed != first.seed {
            return Err(differs("seed", &first.seed, &part.seed));
        }
        if part.suite_version != first.suite_version {
            return Err(differs(
                "suite version",
                &first.suite_version,
                &part.suite_version,
            ));
        }
        if without_dir(&part.checkpoint) != without_dir(&first.checkpoint) {
            return Err(differs(
                "checkpoint",
                &first.checkpoint.as_ref().map(ToString::to_string),
                &part.checkpoint.as_ref().map(ToString::to_string),
            ));
        }
        for s in &part.suites {
            if merged.suites.iter().any(|m| m.suite == s.suite) {
                return Err(format!(
                    "suite {} is in {dir} and in an earlier part; merge disjoint suites only",
                    s.suite
                ));
            }
            merged.suites.push(s.clone());
        }
    }
    Ok(merged)
}

/// The paper's Table I (OPG-Policy, simulation, random test), as printed: success (%) on
/// 15 / 30 / 30-hard objects and their average, then attempts likewise, per method.
#[rustfmt::skip] // a table, one method a row
pub const PAPER_TABLE_I: [(&str, [f64; 4], [f64; 4]); 5] = [
    ("GTI",                       [88.0, 73.0, 33.0, 64.66], [2.02, 3.03, 4.26, 3.10]),
    ("GTI-amodal",                [71.0, 53.0, 27.0, 50.33], [2.40, 3.13, 4.51, 3.34]),
    ("GE-Grasp",                  [97.0, 81.0, 57.0, 78.33], [1.66, 2.59, 3.98, 2.74]),
    ("OPG-Policy-no-coordinator", [96.0, 77.0, 58.0, 77.00], [1.85, 2.47, 3.71, 2.67]),
    ("OPG-Policy",                [96.0, 84.0, 68.0, 82.66], [1.79, 2.38, 3.69, 2.61]),
];
/// The paper's challenging cases, OPG-Policy: mean success (%) and attempts.
pub const PAPER_CHALLENGING: (f64, f64) = (99.0, 4.19);

const RANDOM_SUITES: [&str; 3] = ["random-15", "random-30", "random-30-hard"];

fn cell(r: Option<&SuiteResult>, f: impl Fn(&Figures) -> String) -> String {
    r.map_or_else(|| "–".to_string(), |r| f(&r.figures))
}

fn pct(f: &Figures) -> String {
    format!(
        "{:.0} ± {:.0}",
        100.0 * f.success_rate,
        100.0 * f.success_stderr
    )
}

fn att(f: &Figures) -> String {
    format!("{:.2}", f.mean_attempts)
}

/// One Table I row of a results file: success on the three random suites and their average,
/// attempts likewise.
fn table_row(label: &str, r: &Results) -> String {
    let find = |name: &str| r.suites.iter().find(|s| s.suite == name);
    let suites: Vec<Option<&SuiteResult>> = RANDOM_SUITES.iter().map(|s| find(s)).collect();
    let avg = |f: &dyn Fn(&Figures) -> f64| -> String {
        if suites.iter().all(Option::is_some) {
            format!(
                "{:.2}",
                suites.iter().flatten().map(|s| f(&s.figures)).sum::<f64>() / 3.0
            )
        } else {
            "–".into()
        }
    };
    let mut row = format!("| {label} |");
    for s in &suites {
        row += &format!(" {} |", cell(*s, pct));
    }
    row += &format!(" {} |", avg(&|f| 100.0 * f.success_rate));
    for s in &suites {
        row += &format!(" {} |", cell(*s, att));
    }
    row += &format!(" {} |", avg(&|f| f.mean_attempts));
    row
}

const TABLE_HEAD: &str = "| method | success 15 (%) | 30 | 30 hard | average | attempts 15 | 30 | 30 hard | average |\n|---|---|---|---|---|---|---|---|---|\n";

fn paper_rows() -> String {
    let mut s = String::new();
    for (name, success, attempts) in PAPER_TABLE_I {
        s += &format!(
            "| paper: {name} | {:.0} | {:.0} | {:.0} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} |\n",
            success[0],
            success[1],
            success[2],
            success[3],
            attempts[0],
            attempts[1],
            attempts[2],
            attempts[3]
        );
    }
    s
}

/// `report.md` for one run; `provenance` says how it was made (its wall time and workers, or
/// the parts it was merged from).
pub fn report_markdown(r: &Results, provenance: &str) -> String {
    let mut md = format!("# opg-eval: {}\n\n", r.method);
    md += &format!(
        "Seed {}, target mask `{}`; {provenance}.\n",
        r.seed, r.amodal
    );
    if let Some(c) = r
        .checkpoint
        .as_ref()
        .filter(|c| c.get("training").is_some())
    {
        let t = &c["training"];
        md += &format!(
            "GE-Grasp evaluators `{}`: {} updates on {} labelled states ({} push and {} grasp \
             candidates).\n",
            c["dir"].as_str().unwrap_or("?"),
            t["updates"],
            t["states"],
            t["push"]["train"].as_u64().unwrap_or(0) + t["push"]["held_out"].as_u64().unwrap_or(0),
            t["grasp"]["train"].as_u64().unwrap_or(0)
                + t["grasp"]["held_out"].as_u64().unwrap_or(0),
        );
    } else if let Some(c) = &r.checkpoint {
        md += &format!(
            "Checkpoint `{}`: {} updates, global iteration {}, T_g {:.3}, coordinator {}; \
             trained with the `{}` mask.\n",
            c["dir"].as_str().unwrap_or("?"),
            c["updates"],
            c["global_iteration"],
            c["t_g"].as_f64().unwrap_or(f64::NAN),
            if c["coordinator_ready"] == true {
                "ready"
            } else {
                "not ready"
            },
            c["trained_amodal"].as_str().unwrap_or("unknown"),
        );
    }
    md += "\n## Random scenes (laid out like the paper's Table I)\n\n";
    md += "Success ± its standard error; attempts are grasps + pushes per trial. The paper's rows are its V-REP \
           simulation figures (Table I), for reference, not the same scenes.\n\n";
    md += TABLE_HEAD;
    md += &(table_row(&format!("**{}** (this run)", r.method), r) + "\n");
    md += &paper_rows();
    md += "\n## Every suite\n\n| suite | group | trials | success (%) | attempts (mean ± std) |\n|---|---|---|---|---|\n";
    for s in &r.suites {
        let line = |group: &str, f: &Figures| {
            format!(
                "| {} | {group} | {} | {} | {:.2} ± {:.2} |\n",
                s.suite,
                f.trials,
                pct(f),
                f.mean_attempts,
                f.std_attempts
            )
        };
        md += &line("all", &s.figures);
        if s.groups.len() > 1 {
            for g in &s.groups {
                md += &line(&g.group, &g.figures);
            }
        }
    }
    if r.suites.iter().any(|s| s.suite == "challenging") {
        md += &format!(
            "\nThe paper's challenging cases (OPG-Policy): {:.0} % success, {:.2} attempts on average \
             (its cases; ours are GTI's presets with blocks dropped on the target).\n",
            PAPER_CHALLENGING.0, PAPER_CHALLENGING.1
        );
    }
    md += "\nPlots: `success.png`, `attempts.png`.\n";
    md
}

/// `opg-eval compare`: one Table I row per results directory, then every suite and group,
/// then each later directory paired with the first on the trials they share.
pub fn compare_table(runs: &[(String, Results)]) -> String {
    let mut out = String::new();
    let versions: std::collections::BTreeSet<u32> =
        runs.iter().map(|r| r.1.suite_version).collect();
    if versions.len() > 1 {
        out += &format!(
            "Warning: these runs were played on different suite versions ({}); the same seed \
             means other scenes or other physics, so their rows are not comparable.\n\n",
            runs.iter()
                .map(|(d, r)| format!("{d}: {}", r.suite_version))
                .collect::<Vec<_>>()
                .join(", ")
        );
    }
    out += TABLE_HEAD;
    for (dir, r) in runs {
        out += &(table_row(&format!("{} ({dir})", r.method), r) + "\n");
    }
    out += &paper_rows();
    let keys = crate::compare_chart::compared_keys(runs);
    out += "\n| suite | group |";
    for (dir, r) in runs {
        out += &format!(" {} ({dir}) |", r.method);
    }
    out += "\n|---|---|";
    out += &"---|".repeat(runs.len());
    out += "\n";
    for (suite, group) in &keys {
        out += &format!("| {suite} | {group} |");
        for (_, r) in runs {
            out += &match crate::compare_chart::figures_at(r, suite, group) {
                Some(f) => format!(" {} % · {:.2} |", pct(f), f.mean_attempts),
                None => " – |".into(),
            };
        }
        out += "\n";
    }
    out + &crate::paired::table(runs, &keys)
}

/// A horizontal bar chart's frame on `root`: x from 0 to `x_max`, one segment per label
/// (`labels[i]` names segment i, counted from the bottom), in a `label_width`-pixel margin.
pub(crate) fn bar_frame<'a, 'b>(
    root: &'a DrawingArea<BitMapBackend<'b>, plotters::coord::Shift>,
    caption: &str,
    x_max: f64,
    labels: &[String],
    label_width: u32,
) -> Result<
    ChartContext<
        'a,
        BitMapBackend<'b>,
        Cartesian2d<RangedCoordf64, SegmentedCoord<RangedCoordusize>>,
    >,
    String,
> {
    let mut chart = ChartBuilder::on(root)
        .caption(caption, ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(30)
        .y_label_area_size(label_width)
        .build_cartesian_2d(0.0..x_max, (0..labels.len()).into_segmented())
        .map_err(|x| x.to_string())?;
    chart
        .configure_mesh()
        .disable_y_mesh()
        .y_labels(2 * labels.len() + 1)
        .y_label_formatter(&|y| match y {
            SegmentValue::CenterOf(i) => labels.get(*i).cloned().unwrap_or_default(),
            _ => String::new(),
        })
        .label_style(("sans-serif", 13))
        .draw()
        .map_err(|x| x.to_string())?;
    Ok(chart)
}

/// Draws `success.png` and `attempts.png`: one bar per suite and group.
pub fn draw_plots(out: &Path, r: &Results) -> Result<(), String> {
    crate::curve::register_chart_font();
    let mut bars: Vec<(String, &Figures)> = Vec::new();
    for s in &r.suites {
        bars.push((s.suite.clone(), &s.figures));
        if s.groups.len() > 1 {
            for g in &s.groups {
                bars.push((format!("  {}", g.group), &g.figures));
            }
        }
    }
    let max_attempts = bars
        .iter()
        .map(|b| b.1.mean_attempts + b.1.std_attempts)
        .fold(1.0, f64::max)
        .ceil();
    for (file, title, y_max, value) in [
        (
            "success.png",
            "success rate (%)",
            100.0,
            (|f: &Figures| 100.0 * f.success_rate) as fn(&Figures) -> f64,
        ),
        (
            "attempts.png",
            "attempts per trial",
            max_attempts,
            |f: &Figures| f.mean_attempts,
        ),
    ] {
        let path = out.join(file);
        let height = 120 + 26 * bars.len() as u32;
        let root = BitMapBackend::new(&path, (900, height)).into_drawing_area();
        let e = |e: &dyn std::fmt::Display| format!("{}: {e}", path.display());
        root.fill(&WHITE).map_err(|x| e(&x))?;
        // The first bar on top: bar i sits in segment n − 1 − i.
        let n = bars.len();
        let labels: Vec<String> = bars.iter().rev().map(|b| b.0.clone()).collect();
        let caption = format!("{}: {title}", r.method);
        let mut chart = bar_frame(&root, &caption, y_max, &labels, 260).map_err(|x| e(&x))?;
        chart
            .draw_series(bars.iter().enumerate().map(|(i, (name, f))| {
                let color = if name.starts_with(' ') {
                    BLUE.mix(0.5)
                } else {
                    BLUE.mix(0.9)
                };
                let mut bar = Rectangle::new(
                    [
                        (0.0, SegmentValue::Exact(n - 1 - i)),
                        (value(f), SegmentValue::Exact(n - i)),
                    ],
                    color.filled(),
                );
                bar.set_margin(3, 3, 0, 0);
                bar
            }))
            .map_err(|x| e(&x))?;
        chart
            .draw_series(bars.iter().enumerate().map(|(i, (_, f))| {
                Text::new(
                    format!("  {:.2}", value(f)),
                    (value(f), SegmentValue::CenterOf(n - 1 - i)),
                    ("sans-serif", 12).into_font(),
                )
            }))
            .map_err(|x| e(&x))?;
        root.present().map_err(|x| e(&x))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use opg_play::evaluate::{TrialEnd, TrialRecord};

    fn played(group: &str, success: bool, attempts: u32) -> PlayedTrial {
        PlayedTrial {
            group: group.into(),
            index: 0,
            seed: 0,
            scene_seed: 0,
            target: 0,
            record: TrialRecord {
                success,
                end: if success {
                    TrialEnd::Retrieved
                } else {
                    TrialEnd::ActionLimit
                },
                grasps: attempts,
                pushes: 0,
                initial_occlusion: 0.0,
                actions: vec![],
            },
        }
    }

    #[test]
    fn a_compressed_results_file_reads_as_the_plain_one_and_bad_ones_are_named() {
        let limits = opg_play::evaluate::TrialLimits {
            max_actions: 5,
            max_consecutive_failures: 5,
        };
        let results = Results {
            format: RESULTS_FORMAT.into(),
            method: "heuristic".into(),
            checkpoint: None,
            amodal: "oracle".into(),
            seed: 3,
            suite_version: SUITE_VERSION,
            suites: vec![SuiteResult::new(
                "random-15",
                limits,
                2,
                &[played("all", true, 1), played("all", false, 5)],
            )],
        };
        let plain = tempfile::tempdir().unwrap();
        write_results(plain.path(), &results).unwrap();
        let text = std::fs::read(plain.path().join(RESULTS_FILE)).unwrap();
        let packed = tempfile::tempdir().unwrap();
        let zst = packed.path().join(COMPRESSED_RESULTS_FILE);
        std::fs::write(&zst, zstd::bulk::compress(&text, 19).unwrap()).unwrap();
        assert!(holds_results(packed.path()));
        assert_eq!(read_results(packed.path()).unwrap(), results);
        assert_eq!(read_results(plain.path()).unwrap(), results);

        // Both files: refused, whichever is right.
        std::fs::copy(&zst, plain.path().join(COMPRESSED_RESULTS_FILE)).unwrap();
        let err = format!("{:#}", read_results(plain.path()).unwrap_err());
        assert!(err.contains("holds both"), "{err}");
        // Not zstd, or zstd of something else: the file is named.
        std::fs::write(&zst, b"{\"format\": 1}").unwrap();
        let err = format!("{:#}", read_results(packed.path()).unwrap_err());
        assert!(
            err.contains("results.json.zst") && err.contains("zstd"),
            "{err}"
        );
        std::fs::write(&zst, zstd::bulk::compress(b"[1, 2]", 3).unwrap()).unwrap();
        let err = format!("{:#}", read_results(packed.path()).unwrap_err());
        assert!(err.contains("not an opg-eval results file"), "{err}");
        // Neither: the plain file's name, as before.
        let empty = tempfile::tempdir().unwrap();
        assert!(!holds_results(empty.path()));
        let err = format!("{:#}", read_results(empty.path()).unwrap_err());
        assert!(err.contains("results.json"), "{err}");
    }

    #[test]
    fn merging_joins_one_runs_suites_and_refuses_anything_else() {
        let limits = opg_play::evaluate::TrialLimits {
            max_actions: 5,
            max_consecutive_failures: 5,
        };
        let run = |dir: &str, suites: &[&str]| Results {
            format: RESULTS_FORMAT.into(),
            method: "opg".into(),
            checkpoint: Some(serde_json::json!({"dir": dir, "updates": 7})),
            amodal: "learned".into(),
            seed: 0,
            suite_version: SUITE_VERSION,
            suites: suites
                .iter()
                .map(|s| SuiteResult::new(s, limits, 1, &[played("all", true, 1)]))
                .collect(),
        };
        let random = run("models/x/ckpt", &["random-15", "random-30"]);
        // The same checkpoint evaluated from the run folder it was copied from.
        let hard = run("runs/x/ckpt", &["occlusion"]);
        let parts = [("A".to_string(), random.clone()), ("B".into(), hard)];
        let merged = merge(&parts).unwrap();
        let names: Vec<&str> = merged.suites.iter().map(|s| s.suite.as_str()).collect();
        assert_eq!(names, ["random-15", "random-30", "occlusion"]);
        assert_eq!(
            merged.checkpoint, random.checkpoint,
            "the first part's folder is kept"
        );

        let refused = |change: &dyn Fn(&mut Results), needle: &str| {
            let mut other = run("runs/x/ckpt", &["challenging"]);
            change(&mut other);
            let err = merge(&[("A".to_string(), random.clone()), ("B".into(), other)]).unwrap_err();
            assert!(err.contains(needle) && err.contains('B'), "{err}");
        };
        refused(&|r| r.method = "gti".into(), "method");
        refused(&|r| r.amodal = "oracle".into(), "target mask");
        refused(&|r| r.seed = 7000, "seed");
        refused(&|r| r.suite_version = 1, "suite version");
        refused(
            &|r| r.checkpoint = Some(serde_json::json!({"dir": "models/x/ckpt", "updates": 8})),
            "checkpoint",
        );
        refused(
            &|r| r.suites[0].suite = "random-30".into(),
            "suite random-30",
        );
        assert!(merge(&[]).is_err());
    }

    #[test]
    fn figures_are_the_textbook_ones() {
        let t = [
            played("a", true, 1),
            played("a", false, 5),
            played("b", true, 3),
            played("b", true, 3),
        ];
        let f = Figures::of(&t);
        assert_eq!(f.trials, 4);
        assert_eq!(f.success_rate, 0.75);
        assert_eq!(f.success_stderr, round6((0.75f64 * 0.25 / 4.0).sqrt()));
        assert_eq!(f.mean_attempts, 3.0);
        // Sample std of 1, 5, 3, 3: √(8/3).
        assert_eq!(f.std_attempts, round6((8.0f64 / 3.0).sqrt()));
        let limits = opg_play::evaluate::TrialLimits {
            max_actions: 5,
            max_consecutive_failures: 5,
        };
        let s = SuiteResult::new("x", limits, 2, &t);
        assert_eq!(s.groups.len(), 2);
        assert_eq!(s.groups[0].group, "a");
        assert_eq!(s.groups[1].figures.success_rate, 1.0);
    }
}
