//! The comparison people look at first (`opg-eval compare DIR... --charts OUT`): one chart per
//! metric — `compare-success.png` and `compare-attempts.png` — with one bar per method for
//! every suite and group the runs played, and standard-error whiskers: √(p(1 − p)/n) on the
//! success rate, s/√n on the mean attempts.

use std::path::{Path, PathBuf};

use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, Pos, VPos};

use crate::report::{Figures, Results};

/// The (suite, group) rows of a comparison, in the order the runs first played them: each
/// suite's `all`, then its groups when it has more than one.
pub fn compared_keys(runs: &[(String, Results)]) -> Vec<(String, String)> {
    let mut keys: Vec<(String, String)> = Vec::new();
    for (_, r) in runs {
        for s in &r.suites {
            let groups = s
                .groups
                .iter()
                .filter(|_| s.groups.len() > 1)
                .map(|g| g.group.clone());
            for g in std::iter::once("all".to_string()).chain(groups) {
                let k = (s.suite.clone(), g);
                if !keys.contains(&k) {
                    keys.push(k);
                }
            }
        }
    }
    keys
}

/// A run's figures on one (suite, group) row, if it played it.
pub fn figures_at<'a>(r: &'a Results, suite: &str, group: &str) -> Option<&'a Figures> {
    let s = r.suites.iter().find(|s| s.suite == suite)?;
    if group == "all" {
        Some(&s.figures)
    } else {
        s.groups
            .iter()
            .find(|g| g.group == group)
            .map(|g| &g.figures)
    }
}

/// A metric: its file, its axis title, its value and its standard error.
struct Metric {
    file: &'static str,
    title: &'static str,
    value: fn(&Figures) -> f64,
    stderr: fn(&Figures) -> f64,
    /// A bar's value as its label.
    label: fn(f64) -> String,
}

/// One colour per method, in the order the runs are given: a qualitative palette (Tableau 10)
/// whose ten hues stay apart side by side — plotters' `Palette99` puts two yellows at 2 and 8,
/// and Table I has nine rows. Past ten methods the hues repeat.
const METHOD_COLOURS: [RGBColor; 10] = [
    RGBColor(0x4e, 0x79, 0xa7),
    RGBColor(0xf2, 0x8e, 0x2b),
    RGBColor(0xe1, 0x57, 0x59),
    RGBColor(0x76, 0xb7, 0xb2),
    RGBColor(0x59, 0xa1, 0x4f),
    RGBColor(0xed, 0xc9, 0x48),
    RGBColor(0xb0, 0x7a, 0xa1),
    RGBColor(0xff, 0x9d, 0xa7),
    RGBColor(0x9c, 0x75, 0x5f),
    RGBColor(0xba, 0xb0, 0xac),
];

const METRICS: [Metric; 2] = [
    Metric {
        file: "compare-success.png",
        title: "success rate (%), ± one standard error",
        value: |f| 100.0 * f.success_rate,
        stderr: |f| 100.0 * f.success_stderr,
        label: |v| format!(" {v:.0}"),
    },
    Metric {
        file: "compare-attempts.png",
        title: "attempts per trial, ± one standard error",
        value: |f| f.mean_attempts,
        stderr: |f| f.std_attempts / (f.trials.max(1) as f64).sqrt(),
        label: |v| format!(" {v:.2}"),
    },
];

/// Draws both charts into `out` (which must exist); the files written.
pub fn draw_comparison(out: &Path, runs: &[(String, Results)]) -> Result<Vec<PathBuf>, String> {
    crate::curve::register_chart_font();
    let keys = compared_keys(runs);
    let names: Vec<String> = runs
        .iter()
        .map(|(dir, r)| format!("{} ({})", r.method, short_dir(dir)))
        .collect();
    // Segments top to bottom: per row, one per run and a spacer; then empty ones at the
    // bottom for the legend, which would otherwise cover the last rows' bars.
    let per_row = runs.len() + 1;
    let legend_segments = runs.len() + 2;
    let segments = keys.len() * per_row + legend_segments;
    let mut written = Vec::new();
    for metric in &METRICS {
        let path = out.join(metric.file);
        let e = |x: &dyn std::fmt::Display| format!("{}: {x}", path.display());
        let x_max = if metric.file == "compare-success.png" {
            100.0
        } else {
            runs.iter()
                .flat_map(|(_, r)| keys.iter().filter_map(|(s, g)| figures_at(r, s, g)))
                .map(|f| (metric.value)(f) + (metric.stderr)(f))
                .fold(1.0, f64::max)
                .ceil()
        };
        let height = 140 + 18 * segments as u32 + 20 * runs.len() as u32;
        let root = BitMapBackend::new(&path, (1000, height)).into_drawing_area();
        root.fill(&WHITE).map_err(|x| e(&x))?;
        // Row k's run j sits in segment (number of segments − 1 − (k · per_row + j)), the
        // first row on top; the row's label goes beside its first bar.
        let segment = |k: usize, j: usize| segments - 1 - (k * per_row + j);
        let labels: Vec<String> = (0..segments)
            .map(|s| {
                let from_top = segments - 1 - s;
                let (k, j) = (from_top / per_row, from_top % per_row);
                if j == 0 && k < keys.len() {
                    let (suite, group) = &keys[k];
                    if group == "all" {
                        suite.clone()
                    } else {
                        format!("{suite} · {group}")
                    }
                } else {
                    String::new()
                }
            })
            .collect();
        let mut chart = crate::report::bar_frame(&root, metric.title, x_max, &labels, 240)
            .map_err(|x| e(&x))?;
        for (j, ((_, r), name)) in runs.iter().zip(&names).enumerate() {
            let color = METHOD_COLOURS[j % METHOD_COLOURS.len()].mix(0.9);
            let bars: Vec<(usize, f64, f64)> = keys
                .iter()
                .enumerate()
                .filter_map(|(k, (s, g))| {
                    figures_at(r, s, g).map(|f| (k, (metric.value)(f), (metric.stderr)(f)))
                })
                .collect();
            chart
                .draw_series(bars.iter().map(|&(k, v, _)| {
                    let mut bar = Rectangle::new(
                        [
                            (0.0, SegmentValue::Exact(segment(k, j))),
                            (v, SegmentValue::Exact(segment(k, j) + 1)),
                        ],
                        color.filled(),
                    );
                    bar.set_margin(2, 2, 0, 0);
                    bar
                }))
                .map_err(|x| e(&x))?
                .label(name.clone())
                .legend(move |(x, y)| {
                    Rectangle::new([(x, y - 5), (x + 12, y + 5)], color.filled())
                });
            chart
                .draw_series(bars.iter().map(|&(k, v, se)| {
                    let y = SegmentValue::CenterOf(segment(k, j));
                    PathElement::new(
                        vec![((v - se).max(0.0), y.clone()), (v + se, y)],
                        BLACK.stroke_width(2),
                    )
                }))
                .map_err(|x| e(&x))?;
            // The value at the bar's root, so that a 0 reads as played and failed, not absent.
            chart
                .draw_series(bars.iter().map(|&(k, v, _)| {
                    Text::new(
                        (metric.label)(v),
                        (0.0, SegmentValue::CenterOf(segment(k, j))),
                        ("sans-serif", 11)
                            .into_font()
                            .color(&BLACK)
                            .pos(Pos::new(HPos::Left, VPos::Center)),
                    )
                }))
                .map_err(|x| e(&x))?;
        }
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::LowerRight)
            .background_style(WHITE.mix(0.9))
            .border_style(BLACK)
            .label_font(("sans-serif", 13))
            .draw()
            .map_err(|x| e(&x))?;
        root.present().map_err(|x| e(&x))?;
        written.push(path.clone());
    }
    Ok(written)
}

/// A run's name in the legend: its directory's last two parts, an `eval` folder skipped, so
/// that `models/<name>/eval/<results>` reads `<name>/<results>`.
fn short_dir(dir: &str) -> String {
    let parts: Vec<String> = Path::new(dir)
        .components()
        .map(|c| c.as_os_str().to_string_lossy().into_owned())
        .filter(|c| c != "eval" && c != "." && c != "/")
        .collect();
    parts[parts.len().saturating_sub(2)..].join("/")
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::report::{GroupResult, SuiteResult};

    fn figures(p: f64, n: usize) -> Figures {
        Figures {
            trials: n,
            success_rate: p,
            success_stderr: (p * (1.0 - p) / n as f64).sqrt(),
            mean_attempts: 2.0,
            std_attempts: 1.0,
        }
    }

    fn suite(name: &str, groups: &[&str]) -> SuiteResult {
        SuiteResult {
            suite: name.into(),
            max_actions: 5,
            max_consecutive_failures: 5,
            trials_per_group: 10,
            figures: figures(0.5, 10 * groups.len().max(1)),
            groups: groups
                .iter()
                .map(|g| GroupResult {
                    group: (*g).into(),
                    figures: figures(0.4, 10),
                })
                .collect(),
            records: vec![],
        }
    }

    fn results(method: &str, suites: Vec<SuiteResult>) -> Results {
        Results {
            format: crate::report::RESULTS_FORMAT.into(),
            method: method.into(),
            checkpoint: None,
            amodal: "oracle".into(),
            seed: 0,
            suite_version: crate::report::SUITE_VERSION,
            suites,
        }
    }

    #[test]
    fn rows_cover_every_suite_and_group_once_and_both_charts_are_pngs() {
        let runs = vec![
            (
                "runs/a".to_string(),
                results(
                    "opg",
                    vec![
                        suite("random-15", &["all"]),
                        suite("occlusion", &["o1", "o2"]),
                    ],
                ),
            ),
            (
                "runs/b".to_string(),
                results(
                    "gti",
                    vec![suite("random-15", &["all"]), suite("random-30", &["all"])],
                ),
            ),
        ];
        let keys = compared_keys(&runs);
        let k = |s: &str, g: &str| (s.to_string(), g.to_string());
        assert_eq!(
            keys,
            vec![
                k("random-15", "all"),
                k("occlusion", "all"),
                k("occlusion", "o1"),
                k("occlusion", "o2"),
                k("random-30", "all")
            ]
        );
        assert!(figures_at(&runs[1].1, "occlusion", "all").is_none());
        assert_eq!(
            figures_at(&runs[0].1, "occlusion", "o2")
                .unwrap()
                .success_rate,
            0.4
        );
        assert_eq!(
            short_dir("models/recipe-90m-v1/eval/table-i-s0"),
            "recipe-90m-v1/table-i-s0"
        );
        assert_eq!(short_dir("runs/a"), "runs/a");
        assert_eq!(short_dir("a"), "a");
        let dir = tempfile::tempdir().unwrap();
        let files = draw_comparison(dir.path(), &runs).unwrap();
        assert_eq!(files.len(), 2);
        for f in files {
            let bytes = std::fs::read(&f).unwrap();
            assert_eq!(&bytes[1..4], b"PNG", "{}", f.display());
        }
    }
}
