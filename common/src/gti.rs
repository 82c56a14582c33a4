//! GTI's measurements on heightmaps (Yang et al., RA-L 2020, "A deep learning approach to
//! grasping the invisible"), which its rewards, its "scene changed" rule and its coordinator's
//! features read (`method.family = "gti"`, constants in `[method.gti]`). Written from the
//! paper and the behaviour of its public code:
//!
//! - **Convex hull of the target's mask**: the hull of every mask cell's four edge midpoints; a
//!   cell belongs when its centre lies inside or on it (scikit-image's `convex_hull_image`).
//! - **Target-oriented**: a grasp whose cell lies in the hull; a push whose line, walked cell
//!   by cell along its major axis from the start to the end 10 cm away, has more than
//!   `line_cells_on_target` cells in the hull.
//! - **Margin occupancy**: the margin is the cells within L1 distance `margin_px` of the mask
//!   (GTI dilates it with the 4-neighbour cross that many times), less the mask; a margin cell
//!   is occupied when its height lies in `occupied_band_m`. The ratio is occupied / margin
//!   cells; the norm occupied / mask cells. A push is effective when the ratio falls by more
//!   than `margin_drop`.
//! - **Changed cells**: cells whose height moved by an amount in `change_band_m`; with no more
//!   than `change_cells` of them the scene did not change and the TD target has no future
//!   term.
//!
//! Grids are row-major `side × side`; cells are (row, col), col along +x, row along +y, and a
//! rotation k turns θ = k · 360°/R from +x towards +y, as the simulator's primitives do.

use crate::config::GtiConfig;

/// A cell (row, col).
pub type Cell = (usize, usize);

/// GTI's facts about one action, measured on the simulator's exact mask of the kind the
/// policy perceives (visible under `method.amodal = "visible"`, else amodal).
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
pub struct GtiFacts {
    /// A grasp: 1 when its cell lies in the hull of the target's mask, else 0. A push: the
    /// cells of its line in that hull.
    pub cells_on_target: u32,
    /// Margin occupancy ratio of the target at the state (1 when its mask is empty).
    pub margin_before: f32,
    /// The same at the next state (equal to `margin_before` when there is none).
    pub margin_after: f32,
    /// Cells whose height changed between the state and the next state (0 when there is no
    /// next state: such a transition is terminal and has no future term anyway).
    pub changed_cells: u32,
}

impl GtiFacts {
    /// The facts of an action at `start` turned by `rotation` of `rotations`: `mask` and
    /// `heights` at the state, `next` the same at the next state when there is one.
    #[allow(clippy::too_many_arguments)] // the two states' grids and the action
    pub fn measure(
        grasp: bool,
        start: Cell,
        rotation: usize,
        rotations: usize,
        push_length_cells: f64,
        (mask, heights): (&[bool], &[f32]),
        next: Option<(&[bool], &[f32])>,
        side: usize,
        g: &GtiConfig,
    ) -> GtiFacts {
        let hull = convex_hull(mask, side);
        let cells_on_target = if grasp {
            u32::from(hull[start.0 * side + start.1])
        } else {
            let end = push_end(start, rotation, rotations, push_length_cells);
            line_cells_in(&hull, side, start, end)
        };
        let margin_before = margin_occupancy(mask, heights, side, g).ratio;
        let (margin_after, changed_cells) = match next {
            Some((next_mask, next_heights)) => (
                margin_occupancy(next_mask, next_heights, side, g).ratio,
                changed_cells(heights, next_heights, g.change_band_m),
            ),
            None => (margin_before, 0),
        };
        GtiFacts {
            cells_on_target,
            margin_before,
            margin_after,
            changed_cells,
        }
    }
}

/// The convex hull of `mask`'s cells, as a mask (module docs); empty for an empty mask.
pub fn convex_hull(mask: &[bool], side: usize) -> Vec<bool> {
    assert_eq!(mask.len(), side * side, "mask is not side × side");
    let mut hull = vec![false; side * side];
    // The hull's vertices are among each row's and each column's outermost cells.
    let mut points: Vec<(f64, f64)> = Vec::new();
    let mut col_range = vec![(usize::MAX, 0usize); side];
    let (mut r_lo, mut r_hi, mut c_lo, mut c_hi) = (usize::MAX, 0, usize::MAX, 0);
    for r in 0..side {
        let row = &mask[r * side..(r + 1) * side];
        let (Some(first), Some(last)) = (row.iter().position(|&m| m), row.iter().rposition(|&m| m))
        else {
            continue;
        };
        for c in [first, last] {
            points.push((r as f64, c as f64));
        }
        for (c, &m) in row.iter().enumerate() {
            if m {
                let range = &mut col_range[c];
                *range = (range.0.min(r), range.1.max(r));
            }
        }
        (r_lo, r_hi) = (r_lo.min(r), r_hi.max(r));
        (c_lo, c_hi) = (c_lo.min(first), c_hi.max(last));
    }
    if points.is_empty() {
        return hull;
    }
    for (c, &(lo, hi)) in col_range.iter().enumerate() {
        if lo != usize::MAX {
            points.push((lo as f64, c as f64));
            points.push((hi as f64, c as f64));
        }
    }
    let corners: Vec<(f64, f64)> = points
        .iter()
        .flat_map(|&(r, c)| [(r - 0.5, c), (r + 0.5, c), (r, c - 0.5), (r, c + 0.5)])
        .collect();
    let polygon = hull_polygon(corners);
    const TOLERANCE: f64 = 1e-9;
    for r in r_lo..=r_hi {
        for c in c_lo..=c_hi {
            let p = (r as f64, c as f64);
            let inside = (0..polygon.len()).all(|i| {
                let a = polygon[i];
                let b = polygon[(i + 1) % polygon.len()];
                cross(a, b, p) >= -TOLERANCE
            });
            hull[r * side + c] = inside;
        }
    }
    hull
}

/// (b − a) × (p − a): positive when p lies left of a → b.
fn cross(a: (f64, f64), b: (f64, f64), p: (f64, f64)) -> f64 {
    (b.0 - a.0) * (p.1 - a.1) - (b.1 - a.1) * (p.0 - a.0)
}

/// The convex hull of `points`, counter-clockwise in the (row, col) plane with cross ≥ 0
/// inside (Andrew's monotone chain; collinear points dropped).
fn hull_polygon(mut points: Vec<(f64, f64)>) -> Vec<(f64, f64)> {
    points.sort_by(|a, b| a.partial_cmp(b).expect("finite coordinates"));
    points.dedup();
    if points.len() < 3 {
        return points;
    }
    let mut lower: Vec<(f64, f64)> = Vec::new();
    for &p in &points {
        while lower.len() >= 2 && cross(lower[lower.len() - 2], lower[lower.len() - 1], p) <= 0.0 {
            lower.pop();
        }
        lower.push(p);
    }
    let mut upper: Vec<(f64, f64)> = Vec::new();
    for &p in points.iter().rev() {
        while upper.len() >= 2 && cross(upper[upper.len() - 2], upper[upper.len() - 1], p) <= 0.0 {
            upper.pop();
        }
        upper.push(p);
    }
    lower.pop();
    upper.pop();
    lower.extend(upper);
    lower
}

/// Where a push from `start` at `rotation` of `rotations` ends, `length_cells` along its
/// direction (not clipped to the map), as (row, col).
pub fn push_end(start: Cell, rotation: usize, rotations: usize, length_cells: f64) -> (f64, f64) {
    let theta = rotation as f64 * std::f64::consts::TAU / rotations as f64;
    (
        start.0 as f64 + theta.sin() * length_cells,
        start.1 as f64 + theta.cos() * length_cells,
    )
}

/// The cells of `hull` on the line from `start` to `end`, walked as GTI does: one cell per
/// integer step of the major axis between the truncated ends, the other coordinate truncated
/// from the line through them. Cells off the map count nothing.
pub fn line_cells_in(hull: &[bool], side: usize, start: Cell, end: (f64, f64)) -> u32 {
    let (y1, x1) = (start.0 as f64, start.1 as f64);
    let (y2, x2) = end;
    let at = |y: i64, x: i64| -> u32 {
        let inside = y >= 0 && x >= 0 && (y as usize) < side && (x as usize) < side;
        u32::from(inside && hull[y as usize * side + x as usize])
    };
    let span = |a: f64, b: f64| {
        let (a, b) = (a as i64, b as i64);
        a.min(b)..=a.max(b)
    };
    if (x2 - x1).abs() > (y2 - y1).abs() {
        let k = (y2 - y1) / (x2 - x1);
        let b = y1 - k * x1;
        span(x1, x2).map(|x| at((k * x as f64 + b) as i64, x)).sum()
    } else if y2 != y1 {
        let k = (x2 - x1) / (y2 - y1);
        let b = x1 - k * y1;
        span(y1, y2).map(|y| at(y, (k * y as f64 + b) as i64)).sum()
    } else {
        at(start.0 as i64, start.1 as i64)
    }
}

/// A target's margin occupancy (module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Margin {
    /// Occupied margin cells / margin cells (1 for an empty mask: nothing of it is free).
    pub ratio: f32,
    /// Occupied margin cells / mask cells (0 for an empty mask).
    pub per_mask_cell: f32,
}

/// The margin occupancy of `mask` on `heights` (m), `side × side`.
pub fn margin_occupancy(mask: &[bool], heights: &[f32], side: usize, g: &GtiConfig) -> Margin {
    assert_eq!(mask.len(), side * side, "mask is not side × side");
    assert_eq!(heights.len(), side * side, "heights are not side × side");
    let mask_cells = mask.iter().filter(|&&m| m).count();
    if mask_cells == 0 {
        return Margin {
            ratio: 1.0,
            per_mask_cell: 0.0,
        };
    }
    let margin = l1_ring(mask, side, g.margin_px as usize);
    let [low, high] = g.occupied_band_m;
    let (mut cells, mut occupied) = (0usize, 0usize);
    for (i, &m) in margin.iter().enumerate() {
        if m {
            cells += 1;
            occupied += usize::from((low..=high).contains(&heights[i]));
        }
    }
    Margin {
        ratio: if cells == 0 {
            1.0
        } else {
            occupied as f32 / cells as f32
        },
        per_mask_cell: occupied as f32 / mask_cells as f32,
    }
}

/// The cells outside `mask` within L1 distance `width` of it: a breadth-first search over
/// 4-neighbours, which on an open grid reaches exactly the L1 ball.
fn l1_ring(mask: &[bool], side: usize, width: usize) -> Vec<bool> {
    let mut distance = vec![u32::MAX; side * side];
    let mut frontier: Vec<usize> = (0..mask.len()).filter(|&i| mask[i]).collect();
    for &i in &frontier {
        distance[i] = 0;
    }
    for d in 1..=width as u32 {
        let mut next = Vec::new();
        for &i in &frontier {
            let (r, c) = (i / side, i % side);
            let mut reach = |n: usize| {
                if distance[n] == u32::MAX {
                    distance[n] = d;
                    next.push(n);
                }
            };
            if r > 0 {
                reach(i - side);
            }
            if r + 1 < side {
                reach(i + side);
            }
            if c > 0 {
                reach(i - 1);
            }
            if c + 1 < side {
                reach(i + 1);
            }
        }
        frontier = next;
    }
    distance.iter().map(|&d| d != u32::MAX && d > 0).collect()
}

/// Cells whose height moved by an amount in `band` (m) between `before` and `after`.
pub fn changed_cells(before: &[f32], after: &[f32], band: [f32; 2]) -> u32 {
    assert_eq!(before.len(), after.len(), "heightmaps differ in size");
    let [low, high] = band;
    before
        .iter()
        .zip(after)
        .filter(|(a, b)| (low..=high).contains(&(*a - *b).abs()))
        .count() as u32
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid(side: usize, cells: &[Cell]) -> Vec<bool> {
        let mut m = vec![false; side * side];
        for &(r, c) in cells {
            m[r * side + c] = true;
        }
        m
    }

    fn count(m: &[bool]) -> usize {
        m.iter().filter(|&&b| b).count()
    }

    #[test]
    fn the_hull_fills_an_l_shape_to_its_triangle_and_keeps_a_rectangle() {
        let side = 12;
        // An L: column 2 rows 2..=8 and row 8 columns 2..=8.
        let mut cells: Vec<Cell> = (2..=8).map(|r| (r, 2)).collect();
        cells.extend((3..=8).map(|c| (8, c)));
        let hull = convex_hull(&grid(side, &cells), side);
        // The hull of the edge midpoints: the triangle (1.5, 2), (8, 8.5), ... holds every cell
        // (r, c) with c − 2 ≤ r − 2 in the square, the diagonal included.
        for r in 0..side {
            for c in 0..side {
                let expected = (2..=8).contains(&r) && (2..=8).contains(&c) && c <= r;
                assert_eq!(hull[r * side + c], expected, "cell ({r}, {c})");
            }
        }
        let rect: Vec<Cell> = (3..6).flat_map(|r| (4..9).map(move |c| (r, c))).collect();
        assert_eq!(convex_hull(&grid(side, &rect), side), grid(side, &rect));
        assert_eq!(count(&convex_hull(&grid(side, &[(5, 5)]), side)), 1);
        assert_eq!(count(&convex_hull(&vec![false; side * side], side)), 0);
        // Two cells far apart: the segment between them.
        let two = convex_hull(&grid(side, &[(1, 1), (1, 9)]), side);
        assert_eq!(count(&two), 9);
        assert!(two[side + 5] && !two[2 * side + 5]);
    }

    #[test]
    fn a_push_line_counts_the_hull_cells_it_crosses() {
        let side = 64;
        // A 10 × 10 block at rows 20..30, columns 30..40.
        let block: Vec<Cell> = (20..30)
            .flat_map(|r| (30..40).map(move |c| (r, c)))
            .collect();
        let hull = convex_hull(&grid(side, &block), side);
        // Rotation 0 is +x (columns): from (25, 20) a 50-cell push crosses all 10 columns.
        let end = push_end((25, 20), 0, 16, 50.0);
        assert!((end.0 - 25.0).abs() < 1e-9 && (end.1 - 70.0).abs() < 1e-9);
        assert_eq!(line_cells_in(&hull, side, (25, 20), end), 10);
        // Rotation 4 is +y (rows): from (5, 35) down through the block's 10 rows.
        let end = push_end((5, 35), 4, 16, 50.0);
        assert!((end.0 - 55.0).abs() < 1e-9 && (end.1 - 35.0).abs() < 1e-9);
        assert_eq!(line_cells_in(&hull, side, (5, 35), end), 10);
        // Rotation 8 is −x: from (25, 20) away from the block.
        assert_eq!(
            line_cells_in(&hull, side, (25, 20), push_end((25, 20), 8, 16, 50.0)),
            0
        );
        // Diagonal (rotation 2, 45°) from (15, 25) into a tall block (rows 10..=50, columns
        // 30..=39): one cell per column. (Which row a column's cell falls in can move by one
        // with the last bit of sin 45° against cos 45°, as in GTI's own arithmetic; the tall
        // block holds both.)
        let tall: Vec<Cell> = (10..=50)
            .flat_map(|r| (30..40).map(move |c| (r, c)))
            .collect();
        let tall_hull = convex_hull(&grid(side, &tall), side);
        let end = push_end((15, 25), 2, 16, 50.0);
        assert_eq!(line_cells_in(&tall_hull, side, (15, 25), end), 10);
        // A line leaving the map counts only the cells on it.
        let edge: Vec<Cell> = (0..4).flat_map(|r| (60..64).map(move |c| (r, c))).collect();
        let hull = convex_hull(&grid(side, &edge), side);
        let end = push_end((2, 40), 0, 16, 50.0);
        assert_eq!(line_cells_in(&hull, side, (2, 40), end), 4);
    }

    #[test]
    fn margin_occupancy_by_hand() {
        let side = 41;
        let g = GtiConfig {
            margin_px: 2,
            ..GtiConfig::default()
        };
        let mask = grid(side, &[(20, 20)]);
        // The L1 ring of width 2 around one cell: 4 + 8 = 12 cells.
        assert_eq!(count(&l1_ring(&mask, side, 2)), 12);
        assert_eq!(
            count(&l1_ring(&mask, side, 10)),
            220,
            "2·10·11 cells within L1 10"
        );
        // Heights: 5 cm right of column 20, and a 50 cm spike (outside the band) at (18, 20).
        let mut heights: Vec<f32> = (0..side * side)
            .map(|i| if i % side > 20 { 0.05 } else { 0.0 })
            .collect();
        heights[18 * side + 20] = 0.5;
        // Ring cells with column > 20: (19,21), (20,21), (21,21), (20,22) → 4 of 12.
        let m = margin_occupancy(&mask, &heights, side, &g);
        assert!((m.ratio - 4.0 / 12.0).abs() < 1e-6, "{m:?}");
        assert!((m.per_mask_cell - 4.0).abs() < 1e-6);
        let empty = margin_occupancy(&vec![false; side * side], &heights, side, &g);
        assert_eq!((empty.ratio, empty.per_mask_cell), (1.0, 0.0));
        // The ring stops at the map's edge.
        assert_eq!(count(&l1_ring(&grid(side, &[(0, 0)]), side, 2)), 5);
    }

    #[test]
    fn changed_cells_count_only_moves_inside_the_band() {
        let before = [0.0, 0.0, 0.1, 0.5, 0.03];
        let after = [0.0, 0.019, 0.0, 0.0, 0.06];
        // |Δ| = 0, 0.019, 0.1, 0.5, 0.03: the 0.1 and the 0.03 count.
        assert_eq!(changed_cells(&before, &after, [0.02, 0.3]), 2);
    }

    #[test]
    fn measured_facts_of_a_grasp_and_a_push() {
        let side = 64;
        let g = GtiConfig::default();
        let block: Vec<Cell> = (20..30)
            .flat_map(|r| (30..40).map(move |c| (r, c)))
            .collect();
        let mask = grid(side, &block);
        let heights: Vec<f32> = mask.iter().map(|&m| if m { 0.04 } else { 0.0 }).collect();
        let grasp = GtiFacts::measure(
            true,
            (25, 35),
            3,
            16,
            50.0,
            (mask.as_slice(), heights.as_slice()),
            None,
            side,
            &g,
        );
        assert_eq!(grasp.cells_on_target, 1);
        assert_eq!(
            (grasp.margin_after, grasp.changed_cells),
            (grasp.margin_before, 0)
        );
        // The margin is free: ratio 0. After the push a neighbour fills it and the block moved.
        assert_eq!(grasp.margin_before, 0.0);
        let mut next_heights = heights.clone();
        for c in 41..50 {
            for r in 15..35 {
                next_heights[r * side + c] = 0.05;
            }
        }
        let push = GtiFacts::measure(
            false,
            (25, 20),
            0,
            16,
            50.0,
            (mask.as_slice(), heights.as_slice()),
            Some((mask.as_slice(), next_heights.as_slice())),
            side,
            &g,
        );
        assert_eq!(push.cells_on_target, 10);
        assert!(push.margin_after > 0.1, "{push:?}");
        assert_eq!(push.changed_cells, 9 * 20);
    }
}
