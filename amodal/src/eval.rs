//! Evaluation (`opg-amodal eval`): a checkpoint's amodal masks on every sample of a dataset,
//! scored on the whole camera frame against the exact amodal mask — amodal IoU and IoU of the
//! invisible part, overall and by occlusion band — beside the visible mask used as the
//! prediction (the baseline the module must beat). Writes `eval.json` and `examples.png`.

use std::path::Path;

use image::{Rgb, RgbImage};
use serde::Serialize;

use opg_policy::amodal::{AmodalNet, Window};

use crate::dataset::{Dataset, Sample};
use crate::error::AmodalError;
use crate::metrics::{band_of, IouSummary, IouTable, BANDS};

/// One row of the table.
#[derive(Debug, Clone, Serialize)]
pub struct BandRow {
    /// `lo-hi` of the occlusion ratio.
    pub band: String,
    /// The figures.
    #[serde(flatten)]
    pub summary: IouSummary,
}

/// A method's figures.
#[derive(Debug, Clone, Serialize)]
pub struct MethodFigures {
    /// Over every sample.
    pub overall: IouSummary,
    /// By occlusion band.
    pub bands: Vec<BandRow>,
}

impl MethodFigures {
    fn from_table(t: &IouTable) -> Self {
        MethodFigures {
            overall: t.overall(),
            bands: BANDS
                .iter()
                .enumerate()
                .map(|(b, (lo, hi))| BandRow {
                    band: format!("{lo:.1}-{hi:.1}"),
                    summary: t.band(b),
                })
                .collect(),
        }
    }
}

/// What `eval.json` holds.
#[derive(Debug, Clone, Serialize)]
pub struct EvalReport {
    /// Samples scored.
    pub samples: usize,
    /// The learned module.
    pub model: MethodFigures,
    /// The visible mask as the prediction.
    pub visible_baseline: MethodFigures,
}

/// Examples drawn per band in the PNG grid.
const EXAMPLES_PER_BAND: usize = 2;
/// Samples per forward pass.
const BATCH: usize = 32;

/// Scores `net` on every sample of `dataset`; writes `eval.json` and `examples.png` to `out`.
pub fn evaluate(
    net: &AmodalNet,
    dataset: &Dataset,
    out: &Path,
    progress: impl Fn(usize, usize),
) -> Result<EvalReport, AmodalError> {
    std::fs::create_dir_all(out).map_err(|source| AmodalError::Io {
        path: out.to_path_buf(),
        source,
    })?;
    let (mut model, mut baseline) = (IouTable::default(), IouTable::default());
    let mut examples: Vec<(usize, Sample, Window, Vec<bool>)> = Vec::new();
    let mut shown = [0usize; BANDS.len()];
    let total = dataset.manifest.scenes.len();
    let mut samples = 0;
    for scene in 0..total {
        let record = dataset.load_scene(scene)?;
        let batch: Vec<Sample> = (0..record.targets.len())
            .filter_map(|k| record.sample(k))
            .collect();
        for chunk in batch.chunks(BATCH) {
            let targets: Vec<_> = chunk.iter().map(|s| (s.frame(), &s.visible[..])).collect();
            let predictions = net
                .predict_frame_masks(&targets)
                .map_err(|e| AmodalError::Torch(e.to_string()))?;
            for (s, prediction) in chunk.iter().zip(predictions) {
                // A stored target always has visible pixels (generate keeps only those).
                let Some(prediction) = prediction else {
                    continue;
                };
                let (w, predicted) = (prediction.window, prediction.mask);
                model.add(s.occlusion, &predicted, &s.amodal, &s.visible);
                baseline.add(s.occlusion, &s.visible, &s.amodal, &s.visible);
                samples += 1;
                let b = band_of(s.occlusion);
                if shown[b] < EXAMPLES_PER_BAND {
                    shown[b] += 1;
                    examples.push((b, s.clone(), w, predicted));
                }
            }
        }
        progress(scene + 1, total);
    }
    let report = EvalReport {
        samples,
        model: MethodFigures::from_table(&model),
        visible_baseline: MethodFigures::from_table(&baseline),
    };
    let json =
        serde_json::to_vec_pretty(&report).map_err(|e| AmodalError::Encode(e.to_string()))?;
    crate::dataset::write_atomic(&out.join("eval.json"), &json)?;
    examples.sort_by_key(|e| e.0);
    write_examples(&out.join("examples.png"), &examples)?;
    Ok(report)
}

/// One row per example: the window's colour with the visible mask tinted, the prediction and
/// the truth (white; the visible part grey).
fn write_examples(
    path: &Path,
    examples: &[(usize, Sample, Window, Vec<bool>)],
) -> Result<(), AmodalError> {
    let Some(tile) = examples.iter().map(|e| e.2.side).max() else {
        return Ok(());
    };
    let gap = 4;
    let mut img = RgbImage::from_pixel(
        3 * tile as u32 + 2 * gap,
        (examples.len() * (tile + gap as usize)) as u32,
        Rgb([40, 40, 40]),
    );
    for (row, (_, s, w, predicted)) in examples.iter().enumerate() {
        let y0 = (row * (tile + gap as usize)) as u32;
        for dy in 0..w.side {
            for dx in 0..w.side {
                let i = (w.y0 + dy) * s.width + w.x0 + dx;
                let c = &s.rgb[3 * i..3 * i + 3];
                let colour = if s.visible[i] {
                    Rgb([c[0] / 2 + 127, c[1] / 2, c[2] / 2])
                } else {
                    Rgb([c[0], c[1], c[2]])
                };
                let mask = |m: &[bool]| match (m[i], s.visible[i]) {
                    (true, true) => Rgb([150, 150, 150]),
                    (true, false) => Rgb([255, 255, 255]),
                    _ => Rgb([0, 0, 0]),
                };
                let (x, y) = (dx as u32, y0 + dy as u32);
                img.put_pixel(x, y, colour);
                img.put_pixel(x + tile as u32 + gap, y, mask(predicted));
                img.put_pixel(x + 2 * (tile as u32 + gap), y, mask(&s.amodal));
            }
        }
    }
    img.save(path).map_err(|e| AmodalError::Io {
        path: path.to_path_buf(),
        source: std::io::Error::other(e.to_string()),
    })
}
