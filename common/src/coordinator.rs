//! The coordinator's domain-knowledge features (ARCHITECTURE §5), computed once here so the actor
//! that decides and the transition it records agree exactly.
//!
//! With the target's full (amodal) mask in heightmap space:
//! - m_b: the strip of cells outside the mask within `strip_px` cells (Euclidean) of it;
//! - t_b = |m_b|, t_m = |mask|;
//! - o_b: the cells of m_b occupied by other objects (higher than `occupied_height_m` above
//!   the table — outside the target's mask, any height is another object);
//! - a_b = o_b / t_b, a_n = o_b / t_m (0 when the denominator is 0).

use serde::{Deserialize, Serialize};

use crate::config::{GtiConfig, MethodConfig, MethodFamily};

/// The coordinator's inputs (q_p, q_g, o, a_b, a_n, f_c) at the state (ARCHITECTURE §5).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct CoordinatorFeatures {
    /// Best push Q.
    pub best_push_q: f32,
    /// Best grasp Q.
    pub best_grasp_q: f32,
    /// Occlusion ratio o.
    pub occlusion: f32,
    /// a_b = o_b / t_b.
    pub boundary_occupancy: f32,
    /// a_n = o_b / t_m.
    pub boundary_to_mask: f32,
    /// f_c: grasp failures so far on this target.
    pub grasp_failures: u32,
}

/// The geometry behind a_b and a_n.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct StripCounts {
    /// t_m: cells of the mask.
    pub mask: usize,
    /// t_b: cells of the strip.
    pub strip: usize,
    /// o_b: strip cells occupied by other objects.
    pub occupied: usize,
}

/// Marks the strip m_b: cells outside `mask` within `strip_px` cells of a mask cell.
pub fn boundary_strip(mask: &[bool], side: usize, strip_px: usize) -> Vec<bool> {
    assert_eq!(mask.len(), side * side, "mask is not side × side");
    let r = strip_px as isize;
    // Offsets of the disk, then stamped around every mask cell that touches the outside
    // (interior cells add nothing a boundary cell does not).
    let disk: Vec<(isize, isize)> = (-r..=r)
        .flat_map(|dy| (-r..=r).map(move |dx| (dy, dx)))
        .filter(|(dy, dx)| dy * dy + dx * dx <= r * r)
        .collect();
    let s = side as isize;
    let inside =
        |y: isize, x: isize| y >= 0 && x >= 0 && y < s && x < s && mask[(y * s + x) as usize];
    let mut strip = vec![false; side * side];
    for y in 0..s {
        for x in 0..s {
            if !mask[(y * s + x) as usize] {
                continue;
            }
            let on_boundary =
                !(inside(y - 1, x) && inside(y + 1, x) && inside(y, x - 1) && inside(y, x + 1));
            if !on_boundary {
                continue;
            }
            for &(dy, dx) in &disk {
                let (yy, xx) = (y + dy, x + dx);
                if yy >= 0 && xx >= 0 && yy < s && xx < s && !mask[(yy * s + xx) as usize] {
                    strip[(yy * s + xx) as usize] = true;
                }
            }
        }
    }
    strip
}

/// Counts t_m, t_b and o_b.
pub fn strip_counts(
    mask: &[bool],
    heights_m: &[f32],
    side: usize,
    strip_px: usize,
    occupied_height_m: f32,
) -> StripCounts {
    assert_eq!(heights_m.len(), side * side, "heights are not side × side");
    let strip = boundary_strip(mask, side, strip_px);
    StripCounts {
        mask: mask.iter().filter(|&&m| m).count(),
        strip: strip.iter().filter(|&&s| s).count(),
        occupied: strip
            .iter()
            .zip(heights_m)
            .filter(|(&s, &h)| s && h > occupied_height_m)
            .count(),
    }
}

fn ratio(a: usize, b: usize) -> f32 {
    if b == 0 {
        0.0
    } else {
        a as f32 / b as f32
    }
}

/// The coordinator's input vector (q_p, q_g, o, a_b, a_n, f_c).
#[allow(clippy::too_many_arguments)] // the paper's six features plus the strip parameters
pub fn coordinator_features(
    amodal_mask: &[bool],
    heights_m: &[f32],
    side: usize,
    occlusion: f32,
    best_push_q: f32,
    best_grasp_q: f32,
    grasp_failures: u32,
    strip_px: usize,
    occupied_height_m: f32,
) -> CoordinatorFeatures {
    let c = strip_counts(amodal_mask, heights_m, side, strip_px, occupied_height_m);
    CoordinatorFeatures {
        best_push_q,
        best_grasp_q,
        occlusion,
        boundary_occupancy: ratio(c.occupied, c.strip),
        boundary_to_mask: ratio(c.occupied, c.mask),
        grasp_failures,
    }
}

/// GTI's five coordinator inputs in OPG's record: the best push and grasp Q, the target's
/// margin occupancy ratio and its occupied margin per mask cell measured GTI's way
/// ([`crate::gti::margin_occupancy`]), and the grasp failures. The occlusion input is held at
/// 0 (GTI has none), so the same network reads GTI's five inputs.
pub fn gti_coordinator_features(
    mask: &[bool],
    heights_m: &[f32],
    side: usize,
    (best_push_q, best_grasp_q): (f32, f32),
    grasp_failures: u32,
    g: &GtiConfig,
) -> CoordinatorFeatures {
    let margin = crate::gti::margin_occupancy(mask, heights_m, side, g);
    CoordinatorFeatures {
        best_push_q,
        best_grasp_q,
        occlusion: 0.0,
        boundary_occupancy: margin.ratio,
        boundary_to_mask: margin.per_mask_cell,
        grasp_failures,
    }
}

/// The coordinator's inputs under `m.family`: [`coordinator_features`] with `m`'s strip
/// (OPG), or [`gti_coordinator_features`] (GTI), on the perceived `mask`.
pub fn features_for(
    m: &MethodConfig,
    mask: &[bool],
    heights_m: &[f32],
    side: usize,
    occlusion: f32,
    best_qs: (f32, f32),
    grasp_failures: u32,
) -> CoordinatorFeatures {
    match m.family {
        MethodFamily::Opg => coordinator_features(
            mask,
            heights_m,
            side,
            occlusion,
            best_qs.0,
            best_qs.1,
            grasp_failures,
            m.boundary_strip_px,
            m.occupied_height_m,
        ),
        MethodFamily::Gti => {
            gti_coordinator_features(mask, heights_m, side, best_qs, grasp_failures, &m.gti)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn strip_of_a_single_cell_is_the_lattice_disk() {
        // Gauss circle problem: 317 lattice points lie within radius 10; minus the cell itself.
        let side = 41;
        let mut mask = vec![false; side * side];
        mask[20 * side + 20] = true;
        let strip = boundary_strip(&mask, side, 10);
        assert_eq!(strip.iter().filter(|&&s| s).count(), 316);
        assert!(
            !strip[20 * side + 20],
            "the mask itself is not in its strip"
        );
        assert!(strip[20 * side + 30] && !strip[20 * side + 31]);
        assert!(
            strip[26 * side + 28] && !strip[27 * side + 28],
            "6² + 8² = 100 in, 7² + 8² out"
        );
    }

    #[test]
    fn features_by_hand_on_a_synthetic_mask() {
        // One target cell at (20, 20); other objects fill every column from 26 on.
        let side = 41;
        let mut mask = vec![false; side * side];
        mask[20 * side + 20] = true;
        let heights: Vec<f32> = (0..side * side)
            .map(|k| if k % side >= 26 { 0.03 } else { 0.0 })
            .collect();
        // Strip cells with dx ≥ 6: for dx = 6..10, |dy| ≤ 8, 7, 6, 4, 0 → 17 + 15 + 13 + 9 + 1.
        let c = strip_counts(&mask, &heights, side, 10, 0.005);
        assert_eq!(
            c,
            StripCounts {
                mask: 1,
                strip: 316,
                occupied: 55
            }
        );
        let f = coordinator_features(&mask, &heights, side, 0.4, 0.2, 0.7, 2, 10, 0.005);
        assert!((f.boundary_occupancy - 55.0 / 316.0).abs() < 1e-6);
        assert_eq!(f.boundary_to_mask, 55.0);
        assert_eq!(
            (f.occlusion, f.best_push_q, f.best_grasp_q, f.grasp_failures),
            (0.4, 0.2, 0.7, 2)
        );
    }

    #[test]
    fn a_square_mask_has_a_four_neighbour_strip_at_width_one() {
        let side = 12;
        let mut mask = vec![false; side * side];
        for y in 4..8 {
            for x in 4..8 {
                mask[y * side + x] = true;
            }
        }
        let heights = vec![0.0; side * side];
        let c = strip_counts(&mask, &heights, side, 1, 0.005);
        assert_eq!(
            c,
            StripCounts {
                mask: 16,
                strip: 16,
                occupied: 0
            }
        );
        // No mask, no strip: the ratios are 0, not NaN.
        let f = coordinator_features(
            &vec![false; side * side],
            &heights,
            side,
            1.0,
            0.0,
            0.0,
            0,
            10,
            0.005,
        );
        assert_eq!((f.boundary_occupancy, f.boundary_to_mask), (0.0, 0.0));
    }

    #[test]
    fn gti_features_hold_occlusion_at_zero_and_measure_the_margin_its_way() {
        let side = 41;
        let mut mask = vec![false; side * side];
        mask[20 * side + 20] = true;
        // 1 cm everywhere off the target: occupied for OPG (> 5 mm), free for GTI (< 2 cm).
        let heights = vec![0.01; side * side];
        let gti = MethodConfig {
            family: MethodFamily::Gti,
            ..MethodConfig::default()
        };
        let f = features_for(&gti, &mask, &heights, side, 0.7, (0.2, 0.6), 3);
        assert_eq!(
            (f.best_push_q, f.best_grasp_q, f.occlusion, f.grasp_failures),
            (0.2, 0.6, 0.0, 3)
        );
        assert_eq!((f.boundary_occupancy, f.boundary_to_mask), (0.0, 0.0));
        let opg = features_for(
            &MethodConfig::default(),
            &mask,
            &heights,
            side,
            0.7,
            (0.2, 0.6),
            3,
        );
        assert_eq!((opg.occlusion, opg.boundary_occupancy), (0.7, 1.0));
        assert_eq!(
            opg.boundary_to_mask, 316.0,
            "every strip cell of the lattice disk"
        );
    }
}
