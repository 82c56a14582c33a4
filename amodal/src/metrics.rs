//! Mask metrics: amodal IoU, IoU of the invisible part, and their means by occlusion band.
//!
//! The invisible part of a mask is what it covers beyond the target's visible mask. Its IoU
//! is undefined for an unoccluded target (both parts empty); such samples count towards the
//! amodal IoU only.

use serde::Serialize;

/// Intersection over union of two masks of equal length; `None` when both are empty.
pub fn iou(a: &[bool], b: &[bool]) -> Option<f64> {
    assert_eq!(a.len(), b.len(), "masks of different sizes");
    let (mut inter, mut union) = (0usize, 0usize);
    for (&x, &y) in a.iter().zip(b) {
        inter += (x && y) as usize;
        union += (x || y) as usize;
    }
    (union > 0).then(|| inter as f64 / union as f64)
}

/// IoU of the parts of `predicted` and `truth` outside `visible`; `None` when both are empty.
pub fn invisible_iou(predicted: &[bool], truth: &[bool], visible: &[bool]) -> Option<f64> {
    let hidden =
        |m: &[bool]| -> Vec<bool> { m.iter().zip(visible).map(|(&x, &v)| x && !v).collect() };
    iou(&hidden(predicted), &hidden(truth))
}

/// The occlusion bands reported (the four, then the rest up to the dataset's 0.9).
pub const BANDS: [(f32, f32); 5] = [(0.0, 0.2), (0.2, 0.4), (0.4, 0.6), (0.6, 0.8), (0.8, 1.0)];

/// The band of an occlusion ratio: `[lo, hi)`, the last band closed.
pub fn band_of(occlusion: f32) -> usize {
    BANDS
        .iter()
        .position(|&(lo, hi)| occlusion >= lo && occlusion < hi)
        .unwrap_or(BANDS.len() - 1)
}

/// Means over a set of samples.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct IouSummary {
    /// Samples.
    pub samples: usize,
    /// Mean amodal IoU over all samples.
    pub amodal_iou: f64,
    /// Samples with a defined invisible-part IoU (occluded ones).
    pub occluded_samples: usize,
    /// Mean invisible-part IoU over those.
    pub invisible_iou: f64,
}

/// Accumulates per-sample IoUs overall and by band.
#[derive(Debug, Clone, Default)]
pub struct IouTable {
    sums: [(usize, f64, usize, f64); BANDS.len()],
}

impl IouTable {
    /// Adds one sample: its occlusion, the prediction, the truth and the visible mask.
    pub fn add(&mut self, occlusion: f32, predicted: &[bool], truth: &[bool], visible: &[bool]) {
        let s = &mut self.sums[band_of(occlusion)];
        s.0 += 1;
        s.1 += iou(predicted, truth).unwrap_or(1.0);
        if let Some(v) = invisible_iou(predicted, truth, visible) {
            s.2 += 1;
            s.3 += v;
        }
    }

    fn summary(parts: &[(usize, f64, usize, f64)]) -> IouSummary {
        let (n, a, m, v) = parts.iter().fold((0, 0.0, 0, 0.0), |t, p| {
            (t.0 + p.0, t.1 + p.1, t.2 + p.2, t.3 + p.3)
        });
        let mean = |sum: f64, count: usize| if count == 0 { 0.0 } else { sum / count as f64 };
        IouSummary {
            samples: n,
            amodal_iou: mean(a, n),
            occluded_samples: m,
            invisible_iou: mean(v, m),
        }
    }

    /// Over every sample.
    pub fn overall(&self) -> IouSummary {
        Self::summary(&self.sums)
    }

    /// Over the samples of band `b` of [`BANDS`].
    pub fn band(&self, b: usize) -> IouSummary {
        Self::summary(&self.sums[b..=b])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn mask(n: usize, on: &[usize]) -> Vec<bool> {
        (0..n).map(|i| on.contains(&i)).collect()
    }

    #[test]
    fn iou_on_hand_made_masks() {
        let a = mask(10, &[0, 1, 2, 3]);
        let b = mask(10, &[2, 3, 4, 5, 6, 7]);
        assert_eq!(iou(&a, &b), Some(2.0 / 8.0));
        assert_eq!(iou(&a, &a), Some(1.0));
        assert_eq!(iou(&a, &mask(10, &[8])), Some(0.0));
        assert_eq!(iou(&mask(10, &[]), &mask(10, &[])), None);
    }

    #[test]
    fn the_invisible_part_is_scored_beyond_the_visible_mask() {
        let visible = mask(12, &[0, 1, 2]);
        let truth = mask(12, &[0, 1, 2, 3, 4, 5]);
        // A prediction of the visible mask alone has no invisible part: IoU 0.
        assert_eq!(invisible_iou(&visible, &truth, &visible), Some(0.0));
        // Two of the three hidden cells and one wrong one: 2 / 4.
        let guess = mask(12, &[0, 1, 2, 3, 4, 9]);
        assert_eq!(invisible_iou(&guess, &truth, &visible), Some(0.5));
        // An unoccluded target predicted exactly has no invisible part at all.
        assert_eq!(invisible_iou(&visible, &visible, &visible), None);
    }

    #[test]
    fn the_table_bands_by_occlusion_and_skips_undefined_invisible_parts() {
        assert_eq!(band_of(0.0), 0);
        assert_eq!(band_of(0.2), 1);
        assert_eq!(band_of(0.59), 2);
        assert_eq!(band_of(0.9), 4);
        let visible = mask(8, &[0, 1]);
        let truth = mask(8, &[0, 1, 2, 3]);
        let mut t = IouTable::default();
        t.add(0.5, &visible, &truth, &visible); // amodal 0.5, invisible 0
        t.add(0.5, &truth, &truth, &visible); // 1, 1
        t.add(0.0, &visible, &visible, &visible); // 1, undefined
        let band = t.band(2);
        assert_eq!((band.samples, band.amodal_iou), (2, 0.75));
        assert_eq!((band.occluded_samples, band.invisible_iou), (2, 0.5));
        let all = t.overall();
        assert_eq!(all.samples, 3);
        assert!((all.amodal_iou - 2.5 / 3.0).abs() < 1e-12);
        assert_eq!((all.occluded_samples, all.invisible_iou), (2, 0.5));
        assert_eq!(t.band(3), IouSummary::default());
    }
}
