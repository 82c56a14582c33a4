//! One observation of the scene: the camera frame and its heightmap, made by a [`Perception`]
//! that holds the calibrated camera and the heightmap projector.

use opg_common::config::SimConfig;

use crate::camera::{Camera, CameraFrame};
use crate::error::SimError;
use crate::heightmap::{Heightmap, HeightmapProjector};
use crate::masks::{object_masks, ObjectMasks};
use crate::world::Simulator;

/// The sensor side of the simulator.
#[derive(Debug, Clone)]
pub struct Perception {
    /// The RGB-D camera.
    pub camera: Camera,
    /// Point cloud → heightmap.
    pub projector: HeightmapProjector,
}

/// A camera frame with its heightmap.
#[derive(Debug, Clone)]
pub struct Observation {
    /// RGB-D and object ids.
    pub frame: CameraFrame,
    /// Colour, height and ids over the workspace grid.
    pub heightmap: Heightmap,
}

impl Perception {
    /// Camera and projector from the configuration.
    pub fn new(config: &SimConfig) -> Self {
        Perception {
            camera: Camera::new(&config.camera),
            projector: HeightmapProjector::new(&config.workspace, &config.heightmap),
        }
    }

    /// Renders the scene and projects it onto the heightmap.
    pub fn observe(&self, sim: &Simulator) -> Observation {
        let frame = self.camera.render(sim);
        let heightmap = self.projector.project(&self.camera, &frame);
        Observation { frame, heightmap }
    }

    /// All masks of one object in this observation.
    pub fn masks(
        &self,
        sim: &Simulator,
        obs: &Observation,
        index: usize,
    ) -> Result<ObjectMasks, SimError> {
        object_masks(
            sim,
            &self.camera,
            &self.projector,
            &obs.frame,
            &obs.heightmap,
            index,
        )
    }
}

impl Observation {
    /// The heightmap planes as the wire carries them, with one object's heightmap masks as
    /// the amodal (A) and visible planes (empty masks when `masks` is `None`).
    pub fn wire_heightmaps(
        &self,
        masks: Option<&ObjectMasks>,
    ) -> opg_common::transition::Heightmaps {
        let none = vec![false; self.heightmap.size * self.heightmap.size];
        let (amodal, visible) = masks.map_or((&none, &none), |m| {
            (&m.amodal_heightmap.bits, &m.visible_heightmap.bits)
        });
        self.wire_heightmaps_with(amodal, visible)
    }

    /// The heightmap planes as the wire carries them, with the given A (amodal) and visible
    /// planes, one flag per heightmap cell.
    pub fn wire_heightmaps_with(
        &self,
        amodal: &[bool],
        visible: &[bool],
    ) -> opg_common::transition::Heightmaps {
        let hm = &self.heightmap;
        let color: Vec<u8> = hm.color.iter().flatten().copied().collect();
        opg_common::transition::Heightmaps::from_parts(
            hm.size as u16,
            color,
            &hm.height,
            amodal,
            visible,
        )
    }
}
