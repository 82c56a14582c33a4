//! The learning curve (paper Fig. 3): one row per evaluation point in `curve.csv`, redrawn into
//! `curve.png` (success rate and attempts per trial against global iterations) after each.

use std::io::Write;
use std::path::Path;

use plotters::prelude::*;

use opg_common::config::Config;
use opg_play::evaluate::{Protocol, TrialTarget};

/// The random-15 protocol as configured.
pub fn protocol(config: &Config) -> Protocol {
    let e = &config.eval;
    Protocol {
        objects: e.objects,
        target: TrialTarget::Random,
        max_actions: e.max_actions,
        max_consecutive_failures: e.max_consecutive_failures,
        trials: e.trials,
        seed: e.seed,
    }
}

/// DejaVu Sans (see `assets/fonts/LICENSE`): the chart's text without any system font.
const FONT: &[u8] = include_bytes!("../assets/fonts/DejaVuSans.ttf");

/// One evaluation point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CurvePoint {
    /// Global iteration of the weights evaluated.
    pub global_iteration: u64,
    /// Their version.
    pub weights_version: u64,
    /// Learner updates behind them.
    pub updates: u64,
    /// Trials.
    pub trials: u32,
    /// Success rate in [0, 1].
    pub success_rate: f64,
    /// Mean attempts per trial.
    pub mean_attempts: f64,
    /// Mean attempts over successful trials (NaN when none).
    pub mean_attempts_successful: f64,
    /// Seconds the evaluation took.
    pub seconds: f64,
}

const HEADER: &str = "global_iteration,weights_version,updates,trials,success_rate,mean_attempts,mean_attempts_successful,eval_seconds";

/// Appends a point to `curve.csv` (writing the header first if the file is new). A last
/// line a crash cut short is cut off first, so the new row starts on a line of its own.
pub fn append(csv: &Path, p: &CurvePoint) -> std::io::Result<()> {
    drop_torn_tail(csv)?;
    let new = std::fs::metadata(csv).map_or(true, |m| m.len() == 0);
    let mut f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(csv)?;
    if new {
        writeln!(f, "{HEADER}")?;
    }
    writeln!(
        f,
        "{},{},{},{},{:.4},{:.3},{:.3},{:.1}",
        p.global_iteration,
        p.weights_version,
        p.updates,
        p.trials,
        p.success_rate,
        p.mean_attempts,
        p.mean_attempts_successful,
        p.seconds
    )?;
    f.sync_all()
}

/// Reads `curve.csv` back; rows that do not parse are reported by line.
pub fn read(csv: &Path) -> Result<Vec<CurvePoint>, String> {
    let text = std::fs::read_to_string(csv).map_err(|e| format!("{}: {e}", csv.display()))?;
    // Rows end in a newline; text after the last one is a row a crash cut short.
    let whole = &text[..text.rfind('\n').map_or(0, |i| i + 1)];
    if whole.len() < text.len() {
        tracing::warn!("{}: ignoring a last line cut short", csv.display());
    }
    let mut out = Vec::new();
    for (n, line) in whole.lines().enumerate().skip(1) {
        let f: Vec<&str> = line.split(',').collect();
        let bad = || format!("{}:{}: not a curve row: {line}", csv.display(), n + 1);
        if f.len() != 8 {
            return Err(bad());
        }
        let num = |i: usize| f[i].parse::<f64>().map_err(|_| bad());
        out.push(CurvePoint {
            global_iteration: num(0)? as u64,
            weights_version: num(1)? as u64,
            updates: num(2)? as u64,
            trials: num(3)? as u32,
            success_rate: num(4)?,
            mean_attempts: num(5)?,
            mean_attempts_successful: num(6)?,
            seconds: num(7)?,
        });
    }
    Ok(out)
}

/// Cuts `csv` back to its last newline when its last line is unfinished (a crash mid-append).
fn drop_torn_tail(csv: &Path) -> std::io::Result<()> {
    let Ok(bytes) = std::fs::read(csv) else {
        return Ok(()); // no file yet
    };
    if bytes.is_empty() || bytes.ends_with(b"\n") {
        return Ok(());
    }
    let keep = bytes.iter().rposition(|&b| b == b'\n').map_or(0, |i| i + 1);
    std::fs::OpenOptions::new()
        .write(true)
        .open(csv)?
        .set_len(keep as u64)
}

/// Makes the embedded DejaVu Sans plotters' "sans-serif" (charts need no system font).
pub fn register_chart_font() {
    let _ = plotters::style::register_font("sans-serif", FontStyle::Normal, FONT);
}

/// Draws the curve: success rate (%) and mean attempts against global iterations.
pub fn draw(points: &[CurvePoint], png: &Path, title: &str) -> Result<(), String> {
    register_chart_font();
    let root = BitMapBackend::new(png, (1000, 420)).into_drawing_area();
    let err = |e: &dyn std::fmt::Display| format!("drawing {}: {e}", png.display());
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let (left, right) = root.split_horizontally(500);
    let max_x = points
        .iter()
        .map(|p| p.global_iteration)
        .max()
        .unwrap_or(1)
        .max(1) as f64;
    let max_attempts = points
        .iter()
        .map(|p| p.mean_attempts)
        .fold(1.0f64, f64::max)
        .ceil();
    for (area, is_success) in [(left, true), (right, false)] {
        let (caption, y_max, y_label) = if is_success {
            (format!("{title}: success rate"), 100.0, "success (%)")
        } else {
            (
                format!("{title}: attempts per trial"),
                max_attempts,
                "attempts",
            )
        };
        let mut chart = ChartBuilder::on(&area)
            .caption(caption, ("sans-serif", 18))
            .margin(12)
            .x_label_area_size(36)
            .y_label_area_size(48)
            .build_cartesian_2d(0.0..max_x, 0.0..y_max)
            .map_err(|e| err(&e))?;
        chart
            .configure_mesh()
            .x_desc("global iteration")
            .y_desc(y_label)
            .label_style(("sans-serif", 12))
            .draw()
            .map_err(|e| err(&e))?;
        let series: Vec<(f64, f64)> = points
            .iter()
            .map(|p| {
                let y = if is_success {
                    100.0 * p.success_rate
                } else {
                    p.mean_attempts
                };
                (p.global_iteration as f64, y)
            })
            .collect();
        let color = if is_success { BLUE } else { RED };
        chart
            .draw_series(LineSeries::new(series.clone(), color.stroke_width(2)))
            .map_err(|e| err(&e))?;
        chart
            .draw_series(series.iter().map(|&xy| Circle::new(xy, 3, color.filled())))
            .map_err(|e| err(&e))?;
    }
    root.present().map_err(|e| err(&e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_round_trip_and_the_chart_is_a_png() {
        let dir = tempfile::tempdir().unwrap();
        let csv = dir.path().join("curve.csv");
        let p = |i, s| CurvePoint {
            global_iteration: i,
            weights_version: i / 10,
            updates: i,
            trials: 20,
            success_rate: s,
            mean_attempts: 4.5,
            mean_attempts_successful: f64::NAN,
            seconds: 12.0,
        };
        append(&csv, &p(0, 0.05)).unwrap();
        append(&csv, &p(500, 0.35)).unwrap();
        let back = read(&csv).unwrap();
        assert_eq!(back.len(), 2);
        assert_eq!(back[1].global_iteration, 500);
        assert!((back[1].success_rate - 0.35).abs() < 1e-9);
        assert!(back[0].mean_attempts_successful.is_nan());
        let png = dir.path().join("curve.png");
        draw(&back, &png, "random-15").unwrap();
        let bytes = std::fs::read(&png).unwrap();
        assert_eq!(&bytes[1..4], b"PNG");
        std::fs::write(&csv, "header\n1,2,x\n").unwrap();
        assert!(read(&csv).unwrap_err().contains(":2:"));
    }

    #[test]
    fn a_last_row_cut_short_is_ignored_and_the_next_append_replaces_it() {
        let dir = tempfile::tempdir().unwrap();
        let csv = dir.path().join("curve.csv");
        let p = |i| CurvePoint {
            global_iteration: i,
            weights_version: 1,
            updates: i,
            trials: 20,
            success_rate: 0.5,
            mean_attempts: 2.0,
            mean_attempts_successful: 1.5,
            seconds: 3.0,
        };
        append(&csv, &p(500)).unwrap();
        // A crash in the middle of the next append.
        let mut f = std::fs::OpenOptions::new().append(true).open(&csv).unwrap();
        f.write_all(b"1000,2,10").unwrap();
        drop(f);
        let back = read(&csv).unwrap();
        assert_eq!(
            back.iter().map(|p| p.global_iteration).collect::<Vec<_>>(),
            [500]
        );
        append(&csv, &p(1500)).unwrap();
        let back = read(&csv).unwrap();
        assert_eq!(
            back.iter().map(|p| p.global_iteration).collect::<Vec<_>>(),
            [500, 1500]
        );
        // A file cut inside its header starts over with one.
        std::fs::write(&csv, "global_iter").unwrap();
        append(&csv, &p(2000)).unwrap();
        assert_eq!(read(&csv).unwrap().len(), 1);
    }
}
