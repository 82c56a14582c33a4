//! Visible and amodal masks of an object, in camera and heightmap space, and its occlusion.
//!
//! The visible mask is where the object is the first surface hit; the amodal (full) mask is the
//! object rendered alone in the same pose (ARCHITECTURE §4). Occlusion ratio o = 1 − |visible| /
//! |amodal|, measured in the camera image. Because the alone-render rasterises exactly the same
//! triangles, amodal ⊇ visible holds pixel for pixel, and so for heightmap cells too.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::camera::{Camera, CameraFrame};
use crate::error::SimError;
use crate::heightmap::{Heightmap, HeightmapProjector};
use crate::world::Simulator;

/// A binary mask over an image or the heightmap grid, row-major.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Mask {
    /// Width (columns).
    pub width: usize,
    /// Height (rows).
    pub height: usize,
    /// One flag per pixel.
    pub bits: Vec<bool>,
}

impl Mask {
    /// The pixels of a `width` × `height` id image (row-major) that hold `id`.
    pub fn of_id(width: usize, height: usize, ids: &[u16], id: u16) -> Self {
        debug_assert_eq!(ids.len(), width * height);
        Mask {
            width,
            height,
            bits: ids.iter().map(|&i| i == id).collect(),
        }
    }

    /// Number of set pixels.
    pub fn count(&self) -> usize {
        self.bits.iter().filter(|&&b| b).count()
    }

    /// Whether every set pixel of `other` is set here.
    pub fn contains(&self, other: &Mask) -> bool {
        self.bits.len() == other.bits.len()
            && self.bits.iter().zip(&other.bits).all(|(&a, &b)| a || !b)
    }
}

/// Occlusion ratio from visible and amodal pixel counts; 1.0 when the object is out of view.
pub fn occlusion_ratio(visible: usize, amodal: usize) -> f32 {
    if amodal == 0 {
        1.0
    } else {
        1.0 - visible.min(amodal) as f32 / amodal as f32
    }
}

/// Every mask of one object, with its occlusion.
#[derive(Debug, Clone)]
pub struct ObjectMasks {
    /// Object index.
    pub index: usize,
    /// Camera pixels where the object is the first surface.
    pub visible_camera: Mask,
    /// Camera pixels the object covers when rendered alone.
    pub amodal_camera: Mask,
    /// Heightmap cells whose top point belongs to the object.
    pub visible_heightmap: Mask,
    /// Heightmap cells covered by the object rendered alone.
    pub amodal_heightmap: Mask,
    /// o = 1 − |visible| / |amodal| in the camera image.
    pub occlusion_ratio: f32,
}

/// Occlusion counts of one object.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct OcclusionStats {
    /// Object index.
    pub index: usize,
    /// Visible camera pixels.
    pub visible_pixels: usize,
    /// Amodal camera pixels.
    pub amodal_pixels: usize,
    /// o = 1 − visible / amodal.
    pub occlusion_ratio: f32,
}

/// Computes all masks of object `index` from the frame and heightmap of the current scene.
pub fn object_masks(
    sim: &Simulator,
    camera: &Camera,
    projector: &HeightmapProjector,
    frame: &CameraFrame,
    heightmap: &Heightmap,
    index: usize,
) -> Result<ObjectMasks, SimError> {
    sim.pose(index)?; // in the scene
    let id = index as u16;
    let alone = camera.render_alone(sim, index);
    let (w, h) = (frame.width, frame.height);
    let visible_camera = Mask::of_id(w, h, &frame.ids, id);
    let amodal_camera = Mask::of_id(w, h, &alone.ids, id);
    let n = projector.size();
    let visible_heightmap = Mask::of_id(n, n, &heightmap.ids, id);
    let amodal_heightmap = Mask {
        width: n,
        height: n,
        bits: projector.cells_of(camera, &alone, |i| alone.ids[i] == id),
    };
    let occlusion_ratio = occlusion_ratio(visible_camera.count(), amodal_camera.count());
    Ok(ObjectMasks {
        index,
        visible_camera,
        amodal_camera,
        visible_heightmap,
        amodal_heightmap,
        occlusion_ratio,
    })
}

/// Occlusion statistics of every object in the scene (one alone-render each).
pub fn occlusion_stats(
    sim: &Simulator,
    camera: &Camera,
    frame: &CameraFrame,
) -> Vec<OcclusionStats> {
    let mut visible = vec![0usize; sim.objects().len()];
    for &id in &frame.ids {
        if let Some(v) = visible.get_mut(id as usize) {
            *v += 1;
        }
    }
    sim.in_scene()
        .map(|i| {
            let alone = camera.render_alone(sim, i);
            let amodal = alone.ids.iter().filter(|&&k| k == i as u16).count();
            OcclusionStats {
                index: i,
                visible_pixels: visible[i],
                amodal_pixels: amodal,
                occlusion_ratio: occlusion_ratio(visible[i], amodal),
            }
        })
        .collect()
}

/// How a target is chosen.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TargetSelection {
    /// Uniformly among objects that are at least partly visible, from a seed.
    Random(u64),
    /// The object with the highest occlusion ratio that is still partly visible.
    MostOccluded,
    /// This object index.
    Index(usize),
}

/// Picks a target among the objects of the scene.
pub fn select_target(
    sim: &Simulator,
    camera: &Camera,
    frame: &CameraFrame,
    selection: TargetSelection,
) -> Result<usize, SimError> {
    if let TargetSelection::Index(i) = selection {
        sim.pose(i)?;
        return Ok(i);
    }
    // A target the camera cannot see at all cannot be asked for; prefer visible candidates.
    let stats: Vec<OcclusionStats> = occlusion_stats(sim, camera, frame)
        .into_iter()
        .filter(|s| s.visible_pixels > 0)
        .collect();
    if stats.is_empty() {
        return Err(SimError::Scene("no object is visible to the camera".into()));
    }
    Ok(match selection {
        TargetSelection::Random(seed) => {
            stats[ChaCha8Rng::seed_from_u64(seed).random_range(0..stats.len())].index
        }
        TargetSelection::MostOccluded => {
            stats
                .iter()
                .max_by(|a, b| {
                    a.occlusion_ratio
                        .total_cmp(&b.occlusion_ratio)
                        .then(b.index.cmp(&a.index))
                })
                .expect("non-empty")
                .index
        }
        TargetSelection::Index(_) => unreachable!("handled above"),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn occlusion_ratio_maths() {
        assert_eq!(occlusion_ratio(50, 100), 0.5);
        assert_eq!(occlusion_ratio(100, 100), 0.0);
        assert_eq!(occlusion_ratio(0, 100), 1.0);
        assert_eq!(occlusion_ratio(0, 0), 1.0);
        let a = Mask {
            width: 2,
            height: 1,
            bits: vec![true, true],
        };
        let v = Mask {
            width: 2,
            height: 1,
            bits: vec![false, true],
        };
        assert!(a.contains(&v) && !v.contains(&a));
    }
}
