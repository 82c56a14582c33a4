//! Heightmap-grid geometry shared by the scripted players (the heuristic and the planner):
//! rectangles turned along a rotation's direction, heights over cells, centroids. Directions
//! are (rows, cols) with θ measured from +col towards +row, as the primitives' rotations.

use opg_sim::heightmap::Heightmap;
use opg_sim::rotation_angle;

/// Grid geometry of one state.
pub(crate) struct Grid<'s> {
    pub(crate) side: usize,
    pub(crate) resolution: f32,
    pub(crate) height: &'s [f32],
    pub(crate) ids: &'s [u16],
    /// The action space's rotations (`sim.rotations`).
    pub(crate) rotations: usize,
}

impl<'s> Grid<'s> {
    /// The geometry of heightmap `hm` with `rotations` action rotations.
    pub(crate) fn of(hm: &'s Heightmap, rotations: usize) -> Self {
        Grid {
            side: hm.size,
            resolution: hm.resolution,
            height: &hm.height,
            ids: &hm.ids,
            rotations,
        }
    }

    /// Cells within the rectangle centred at (row, col) (fractional cells), `along` cells
    /// long along direction (dr, dc) and `across` cells wide.
    pub(crate) fn rectangle(
        &self,
        centre: (f32, f32),
        dir: (f32, f32),
        along: f32,
        across: f32,
    ) -> Vec<usize> {
        // Half the diagonal: a turned rectangle's corners reach that far.
        let reach = (along.hypot(across) / 2.0).ceil() as i64 + 1;
        let (r0, c0) = (centre.0.round() as i64, centre.1.round() as i64);
        let mut cells = Vec::new();
        for r in r0 - reach..=r0 + reach {
            for c in c0 - reach..=c0 + reach {
                if r < 0 || c < 0 || r >= self.side as i64 || c >= self.side as i64 {
                    continue;
                }
                let (dr, dc) = (r as f32 - centre.0, c as f32 - centre.1);
                let a = dr * dir.0 + dc * dir.1;
                let b = -dr * dir.1 + dc * dir.0;
                if a.abs() <= along / 2.0 && b.abs() <= across / 2.0 {
                    cells.push(r as usize * self.side + c as usize);
                }
            }
        }
        cells
    }

    pub(crate) fn max_height(&self, cells: &[usize]) -> f32 {
        cells.iter().map(|&k| self.height[k]).fold(0.0, f32::max)
    }

    /// Cells whose top point is object `id`.
    pub(crate) fn cells_of(&self, id: u16) -> Vec<usize> {
        (0..self.side * self.side)
            .filter(|&k| self.ids[k] == id)
            .collect()
    }

    /// The median height of `cells`.
    pub(crate) fn median_height(&self, cells: &[usize]) -> f32 {
        let mut h: Vec<f32> = cells.iter().map(|&k| self.height[k]).collect();
        h.sort_by(f32::total_cmp);
        h.get(h.len() / 2).copied().unwrap_or(0.0)
    }

    /// Whether (row, col) lies at least `margin` cells inside the grid.
    pub(crate) fn inside(&self, (r, c): (f32, f32), margin: f32) -> bool {
        let hi = self.side as f32 - 1.0 - margin;
        r >= margin && c >= margin && r <= hi && c <= hi
    }

    /// Direction (rows, cols) of rotation index `k` (θ from +col towards +row).
    pub(crate) fn direction(&self, k: usize) -> (f32, f32) {
        let th = rotation_angle(k, self.rotations);
        (th.sin(), th.cos())
    }

    /// The rotation index nearest the direction (dr, dc).
    pub(crate) fn rotation_towards(&self, dr: f32, dc: f32) -> usize {
        let step = std::f32::consts::TAU / self.rotations as f32;
        ((dr.atan2(dc).rem_euclid(std::f32::consts::TAU) / step).round() as usize) % self.rotations
    }
}

pub(crate) fn centroid(cells: &[usize], side: usize) -> (f32, f32) {
    let n = cells.len().max(1) as f32;
    let (sr, sc) = cells.iter().fold((0.0, 0.0), |(r, c), &k| {
        (r + (k / side) as f32, c + (k % side) as f32)
    });
    (sr / n, sc / n)
}
