//! Point cloud → orthographic heightmap over the workspace (ARCHITECTURE §4).
//!
//! The camera frame is back-projected to a point cloud and binned onto the grid:
//! cell (row, col) = (⌊(y − y_min)/res⌋, ⌊(x − x_min)/res⌋); the highest point in a cell wins
//! and gives the cell its colour and object id; heights are relative to the table; cells no
//! point falls in are empty (height 0, colour black).

use opg_common::config::{HeightmapConfig, WorkspaceConfig};

use crate::camera::{Camera, CameraFrame, NO_OBJECT};
use crate::error::SimError;

/// A heightmap with colour and the object id of each cell's top point.
#[derive(Debug, Clone)]
pub struct Heightmap {
    /// Cells per side (224 at the defaults).
    pub size: usize,
    /// Cell size, m.
    pub resolution: f32,
    /// World x of column 0's left edge and y of row 0's top edge.
    pub origin: [f32; 2],
    /// Height above the table of each cell's top point, m; 0 for empty cells.
    pub height: Vec<f32>,
    /// Colour of each cell's top point; black for empty cells.
    pub color: Vec<[u8; 3]>,
    /// Object index of each cell's top point, or [`NO_OBJECT`] (table or empty).
    pub ids: Vec<u16>,
    /// Whether any point fell in the cell.
    pub filled: Vec<bool>,
}

/// Projects camera frames onto the heightmap grid.
#[derive(Debug, Clone)]
pub struct HeightmapProjector {
    size: usize,
    resolution: f32,
    x: [f32; 2],
    y: [f32; 2],
    z: [f32; 2],
}

impl HeightmapProjector {
    /// A projector for the workspace and grid of the configuration.
    pub fn new(workspace: &WorkspaceConfig, heightmap: &HeightmapConfig) -> Self {
        let size = ((workspace.x[1] - workspace.x[0]) / heightmap.resolution).round() as usize;
        HeightmapProjector {
            size,
            resolution: heightmap.resolution,
            x: workspace.x,
            y: workspace.y,
            z: workspace.z,
        }
    }

    /// Cells per side.
    pub fn size(&self) -> usize {
        self.size
    }

    /// The cell a world point falls in, if it is inside the workspace.
    #[inline]
    pub fn cell_of(&self, x: f32, y: f32) -> Option<(usize, usize)> {
        if x < self.x[0] || y < self.y[0] {
            return None;
        }
        let col = ((x - self.x[0]) / self.resolution) as usize;
        let row = ((y - self.y[0]) / self.resolution) as usize;
        (row < self.size && col < self.size).then_some((row, col))
    }

    /// The world (x, y) of a cell's centre.
    pub fn cell_center(&self, row: usize, col: usize) -> Result<(f32, f32), SimError> {
        if row >= self.size || col >= self.size {
            return Err(SimError::PixelOutOfRange {
                row,
                col,
                size: self.size,
            });
        }
        Ok((
            self.x[0] + (col as f32 + 0.5) * self.resolution,
            self.y[0] + (row as f32 + 0.5) * self.resolution,
        ))
    }

    /// Back-projects a frame and bins it into a heightmap.
    pub fn project(&self, camera: &Camera, frame: &CameraFrame) -> Heightmap {
        let n = self.size * self.size;
        let mut hm = Heightmap {
            size: self.size,
            resolution: self.resolution,
            origin: [self.x[0], self.y[0]],
            height: vec![0.0; n],
            color: vec![[0; 3]; n],
            ids: vec![NO_OBJECT; n],
            filled: vec![false; n],
        };
        for (i, &d) in frame.depth.iter().enumerate() {
            if d <= 0.0 {
                continue;
            }
            let p = camera.back_project(i, d);
            if p.z < self.z[0] - 0.01 || p.z > self.z[1] {
                continue;
            }
            let Some((row, col)) = self.cell_of(p.x, p.y) else {
                continue;
            };
            let k = row * self.size + col;
            let h = (p.z - self.z[0]).max(0.0);
            if !hm.filled[k] || h > hm.height[k] {
                hm.filled[k] = true;
                hm.height[k] = h;
                hm.color[k] = frame.rgb[i];
                hm.ids[k] = frame.ids[i];
            }
        }
        hm
    }

    /// The cells covered by the points of the frame's pixels for which `keep` holds (used for
    /// masks: a target rendered alone, or the target's visible pixels).
    pub fn cells_of(
        &self,
        camera: &Camera,
        frame: &CameraFrame,
        keep: impl Fn(usize) -> bool,
    ) -> Vec<bool> {
        let mut cells = vec![false; self.size * self.size];
        for (i, &d) in frame.depth.iter().enumerate() {
            if d <= 0.0 || !keep(i) {
                continue;
            }
            let p = camera.back_project(i, d);
            if let Some((row, col)) = self.cell_of(p.x, p.y) {
                cells[row * self.size + col] = true;
            }
        }
        cells
    }
}

impl Heightmap {
    /// Height at a cell, m above the table.
    pub fn height_at(&self, row: usize, col: usize) -> f32 {
        self.height[row * self.size + col]
    }

    /// Highest cell within `radius` cells of (row, col), m above the table.
    pub fn max_height_near(&self, row: usize, col: usize, radius: usize) -> f32 {
        let (r0, r1) = (
            row.saturating_sub(radius),
            (row + radius).min(self.size - 1),
        );
        let (c0, c1) = (
            col.saturating_sub(radius),
            (col + radius).min(self.size - 1),
        );
        let mut best = 0f32;
        for r in r0..=r1 {
            for c in c0..=c1 {
                best = best.max(self.height[r * self.size + c]);
            }
        }
        best
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cells_follow_the_design_convention() {
        let p = HeightmapProjector::new(&WorkspaceConfig::default(), &HeightmapConfig::default());
        assert_eq!(p.size(), 224);
        // (row, col) = (⌊(y − y_min)/res⌋, ⌊(x − x_min)/res⌋)
        assert_eq!(p.cell_of(-0.724, -0.224), Some((0, 0)));
        assert_eq!(p.cell_of(-0.7235, -0.2205), Some((1, 0)));
        assert_eq!(p.cell_of(-0.5, 0.0), Some((112, 111)));
        assert_eq!(p.cell_of(-0.2761, 0.2239), Some((223, 223)));
        assert_eq!(p.cell_of(-0.2759, 0.0), None);
        assert_eq!(p.cell_of(-0.8, 0.0), None);
        let (x, y) = p.cell_center(112, 111).unwrap();
        assert!(
            (x + 0.501).abs() < 1e-6 && (y - 0.001).abs() < 1e-6,
            "({x}, {y})"
        );
        assert!(p.cell_center(224, 0).is_err());
    }
}
