//! What the simulator measured around one action, for its transition's reward facts: always
//! from the simulator's exact masks, never from what the policy perceives (rewards are the
//! environment's signal). GTI's facts read the exact mask of the kind the policy perceives:
//! the visible one under `method.amodal = "visible"` (GTI as published), the amodal one
//! otherwise (GTI-amodal).

use opg_common::config::{AmodalMode, Config};
use opg_common::transition::{GtiFacts, Measured};
use opg_sim::{Action, ObjectMasks, Primitive};

/// The state or next state of an action: the target's exact masks and the heights (m).
pub type Measuring<'a> = (&'a ObjectMasks, &'a [f32]);

/// The facts of `action` taken at `before`; `after` is the next state while the target is in
/// the scene.
pub fn measured(
    config: &Config,
    action: Action,
    target_grasped: bool,
    before: Measuring<'_>,
    after: Option<Measuring<'_>>,
) -> Measured {
    let side = config.sim.heightmap_side();
    let (truth, heights) = before;
    let gti_mask = |m: &ObjectMasks| -> Vec<bool> {
        match config.method.amodal {
            AmodalMode::Visible => m.visible_heightmap.bits.clone(),
            AmodalMode::Oracle | AmodalMode::Learned => m.amodal_heightmap.bits.clone(),
        }
    };
    let mask_before = gti_mask(truth);
    let mask_after = after.map(|(m, h)| (gti_mask(m), h));
    let gti = GtiFacts::measure(
        action.primitive == Primitive::Grasp,
        action.cell(),
        action.rotation_index(),
        config.sim.rotations,
        config.sim.push_length_cells(),
        (mask_before.as_slice(), heights),
        mask_after.as_ref().map(|(m, h)| (m.as_slice(), *h)),
        side,
        &config.method.gti,
    );
    Measured {
        target_grasped,
        inside_amodal: truth.amodal_heightmap.bits[action.flat_cell(side)],
        occlusion_before: truth.occlusion_ratio,
        // A target pushed out of view counts as fully occluded.
        occlusion_after: after.map_or(1.0, |(m, _)| m.occlusion_ratio),
        gti,
    }
}
