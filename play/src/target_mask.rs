//! The target mask the policy perceives (`method.amodal`, ARCHITECTURE §6): the simulator's exact
//! amodal mask (oracle), the amodal module's prediction (learned), or the visible mask alone
//! (the ablation). It becomes the A heightmap plane the DQNs read, the mask the coordinator's
//! features and the in-mask grasp rules use, and the occlusion ratio the coordinator sees.
//!
//! Rewards do not go through here: they are the environment's signal and read the
//! simulator's exact [`ObjectMasks`] whatever the mode.
//!
//! A learned mask is predicted over the camera frame. Its pixels are carried to the heightmap
//! as the oracle's are, as points back-projected from the camera: a visible target pixel at its
//! measured depth, a hidden one — whose measured depth is the occluder above it — where its ray
//! crosses the height of the target's visible top (the median height of its visible points).
//! Seen from 0.65 m, taking the occluder's depth instead would shift a hidden cell by up to
//! 5 cells towards the image centre per 3 cm of occluder.
//!
//! A target the camera cannot see at all (GTI's exploration presets hide it under a pile) has
//! an empty visible mask. The oracle still gives its exact amodal mask (occlusion 1). `learned`
//! gives an empty mask without running the network, which has no visible part to centre its
//! window on, and occlusion 1: the module sees that it sees nothing, as the oracle's ratio
//! says. `visible` gives an empty mask and occlusion 0, as it always reports. A policy acts on
//! an empty mask by pushing ([`crate::decide::choose`]).

use std::path::Path;

use opg_common::config::{AmodalMode, MethodConfig};
use opg_policy::amodal::{AmodalNet, FrameView};
use tch::Device;

use opg_sim::masks::occlusion_ratio;
use opg_sim::{ObjectMasks, Observation, Perception, SimError};

/// Where the perceived mask comes from, with the loaded network for `learned`.
#[derive(Debug)]
pub enum MaskSource {
    /// The simulator's exact amodal mask.
    Oracle,
    /// The amodal module's prediction.
    Learned(Box<AmodalNet>),
    /// The visible mask.
    Visible,
}

/// What the policy perceives of its target in one observation.
#[derive(Debug, Clone)]
pub struct TargetView {
    /// Heightmap cells of the perceived amodal mask (the A plane).
    pub amodal_heightmap: Vec<bool>,
    /// Heightmap cells whose top point is the target (the visible plane).
    pub visible_heightmap: Vec<bool>,
    /// Camera pixels of the perceived amodal mask.
    pub amodal_pixels: usize,
    /// The occlusion ratio the coordinator sees: 1 − visible / perceived amodal pixels in the
    /// camera image (0 under `visible`; 1 under `learned` when nothing is visible).
    pub occlusion_ratio: f32,
}

impl MaskSource {
    /// The source `method` asks for; `learned` loads `method.amodal_checkpoint` onto `device`.
    pub fn from_config(method: &MethodConfig, device: Device) -> anyhow::Result<Self> {
        Ok(match method.amodal {
            AmodalMode::Oracle => MaskSource::Oracle,
            AmodalMode::Visible => MaskSource::Visible,
            AmodalMode::Learned => {
                let path = Path::new(&method.amodal_checkpoint);
                let net = AmodalNet::load_file(path, device).map_err(|e| {
                    anyhow::Error::new(e)
                        .context("method.amodal_checkpoint: loading the amodal module")
                })?;
                MaskSource::Learned(Box::new(net))
            }
        })
    }

    /// The mode's name, as the config spells it.
    pub fn mode(&self) -> AmodalMode {
        match self {
            MaskSource::Oracle => AmodalMode::Oracle,
            MaskSource::Learned(_) => AmodalMode::Learned,
            MaskSource::Visible => AmodalMode::Visible,
        }
    }

    /// The perceived view of the target whose exact masks in `obs` are `truth`.
    pub fn view(
        &self,
        perception: &Perception,
        obs: &Observation,
        truth: &ObjectMasks,
    ) -> Result<TargetView, SimError> {
        let visible_heightmap = truth.visible_heightmap.bits.clone();
        Ok(match self {
            MaskSource::Oracle => TargetView {
                amodal_heightmap: truth.amodal_heightmap.bits.clone(),
                visible_heightmap,
                amodal_pixels: truth.amodal_camera.count(),
                occlusion_ratio: truth.occlusion_ratio,
            },
            MaskSource::Visible => TargetView {
                amodal_heightmap: visible_heightmap.clone(),
                visible_heightmap,
                amodal_pixels: truth.visible_camera.count(),
                occlusion_ratio: 0.0,
            },
            // Nothing visible: nothing to centre the network's window on (module docs).
            MaskSource::Learned(_) if truth.visible_camera.count() == 0 => TargetView {
                amodal_heightmap: vec![false; visible_heightmap.len()],
                visible_heightmap,
                amodal_pixels: 0,
                occlusion_ratio: 1.0,
            },
            MaskSource::Learned(net) => {
                let frame = &obs.frame;
                let view = FrameView {
                    width: frame.width,
                    height: frame.height,
                    rgb: frame.rgb.as_flattened(),
                    depth_m: &frame.depth,
                };
                let visible = &truth.visible_camera.bits;
                let predicted = net
                    .predict_frame_masks(&[(view, visible)])
                    .map_err(|e| SimError::Amodal(e.to_string()))?
                    .pop()
                    .flatten()
                    .map_or_else(|| visible.clone(), |p| p.mask);
                let amodal_pixels = predicted.iter().filter(|&&p| p).count();
                let mut cells = project_camera_mask(perception, obs, &predicted, visible);
                // The amodal mask holds the visible one by definition, on the grid too.
                for (c, &v) in cells.iter_mut().zip(&visible_heightmap) {
                    *c |= v;
                }
                TargetView {
                    amodal_heightmap: cells,
                    visible_heightmap,
                    amodal_pixels,
                    occlusion_ratio: occlusion_ratio(truth.visible_camera.count(), amodal_pixels),
                }
            }
        })
    }
}

impl TargetView {
    /// Whether the perceived mask (the A plane) holds any cell: false for a hidden target under
    /// `learned` or `visible`.
    pub fn sees_target(&self) -> bool {
        self.amodal_heightmap.iter().any(|&a| a)
    }

    /// The wire heightmaps of `obs` with this view's A and visible planes.
    pub fn wire_heightmaps(&self, obs: &Observation) -> opg_common::transition::Heightmaps {
        obs.wire_heightmaps_with(&self.amodal_heightmap, &self.visible_heightmap)
    }
}

/// The heightmap cells of a camera-frame mask of the target whose visible pixels are
/// `visible`: visible pixels at their measured depth, the rest at the target's visible top
/// height (module docs). Without a visible point to take a height from, every pixel goes at
/// its measured depth.
pub fn project_camera_mask(
    perception: &Perception,
    obs: &Observation,
    mask: &[bool],
    visible: &[bool],
) -> Vec<bool> {
    let (camera, projector) = (&perception.camera, &perception.projector);
    let frame = &obs.frame;
    let mut heights: Vec<f32> = visible
        .iter()
        .zip(&frame.depth)
        .enumerate()
        .filter(|(_, (&v, &d))| v && d > 0.0)
        .map(|(i, (_, &d))| camera.back_project(i, d).z)
        .collect();
    heights.sort_by(f32::total_cmp);
    let top = heights.get(heights.len() / 2).copied();
    let n = projector.size();
    let mut cells = vec![false; n * n];
    for (i, _) in mask.iter().enumerate().filter(|(_, &m)| m) {
        let d = frame.depth[i];
        let point = match top {
            Some(z) if !visible[i] => camera.ray_at_height(i, z),
            _ => (d > 0.0).then(|| camera.back_project(i, d)),
        };
        if let Some((row, col)) = point.and_then(|p| projector.cell_of(p.x, p.y)) {
            cells[row * n + col] = true;
        }
    }
    cells
}

#[cfg(test)]
mod tests {
    use super::*;
    use opg_common::config::Config;
    use opg_sim::Simulator;

    fn iou(a: &[bool], b: &[bool]) -> f64 {
        let both = a.iter().zip(b).filter(|(&x, &y)| x && y).count();
        let either = a.iter().zip(b).filter(|(&x, &y)| x || y).count();
        both as f64 / either.max(1) as f64
    }

    /// The most occluded partly visible object of a seeded 20-block scene.
    fn occluded_target(config: &Config, seed: u64) -> (Simulator, Perception, usize) {
        let sim = Simulator::random(&config.sim, 20, opg_sim::Palette::Vpg, seed).unwrap();
        let perception = Perception::new(&config.sim);
        let obs = perception.observe(&sim);
        let target = opg_sim::masks::select_target(
            &sim,
            &perception.camera,
            &obs.frame,
            opg_sim::TargetSelection::MostOccluded,
        )
        .unwrap();
        (sim, perception, target)
    }

    #[test]
    fn the_exact_camera_mask_projects_onto_the_exact_heightmap_mask() {
        // The learned path's geometry, fed the truth: hidden pixels carried at the visible
        // top's height land on the oracle's cells, far better than at the occluders' depth.
        // Measured on these 12 scenes (most occluded targets, o = 0.57–0.97): IoU 0.79–0.99,
        // mean 0.94, against 0.54–0.94, mean 0.77.
        let config = Config::default();
        let (mut sum_height, mut sum_depth) = (0.0, 0.0);
        let seeds = 0u64..12;
        for seed in seeds.clone() {
            let (sim, perception, target) = occluded_target(&config, seed);
            let obs = perception.observe(&sim);
            let truth = perception.masks(&sim, &obs, target).unwrap();
            let amodal = &truth.amodal_camera.bits;
            let cells = project_camera_mask(&perception, &obs, amodal, &truth.visible_camera.bits);
            let exact = &truth.amodal_heightmap.bits;
            let at_height = iou(&cells, exact);
            let at_depth = iou(
                &perception
                    .projector
                    .cells_of(&perception.camera, &obs.frame, |i| amodal[i]),
                exact,
            );
            assert!(
                at_height > 0.75 && at_height > at_depth,
                "seed {seed} (o = {:.2}): IoU {at_height:.3} at the top's height, {at_depth:.3} at the measured depth",
                truth.occlusion_ratio
            );
            sum_height += at_height;
            sum_depth += at_depth;
        }
        let n = seeds.end as f64;
        assert!(
            sum_height / n > 0.9 && sum_depth / n < 0.85,
            "mean IoU {:.3} at the top's height, {:.3} at the measured depth",
            sum_height / n,
            sum_depth / n
        );
    }

    #[test]
    fn oracle_and_visible_views_read_the_right_masks() {
        let config = Config::default();
        let (sim, perception, target) = occluded_target(&config, 1);
        let obs = perception.observe(&sim);
        let truth = perception.masks(&sim, &obs, target).unwrap();
        assert!(truth.occlusion_ratio > 0.0, "an occluded target");
        let oracle = MaskSource::Oracle.view(&perception, &obs, &truth).unwrap();
        assert_eq!(oracle.amodal_heightmap, truth.amodal_heightmap.bits);
        assert_eq!(oracle.occlusion_ratio, truth.occlusion_ratio);
        let visible = MaskSource::Visible.view(&perception, &obs, &truth).unwrap();
        assert_eq!(visible.amodal_heightmap, truth.visible_heightmap.bits);
        assert_eq!(visible.visible_heightmap, truth.visible_heightmap.bits);
        assert_eq!(visible.occlusion_ratio, 0.0);
        let planes = visible.wire_heightmaps(&obs);
        let wire_amodal = planes.amodal.iter().filter(|&&a| a == 1).count();
        assert_eq!(wire_amodal, truth.visible_heightmap.count());
    }

    #[test]
    fn a_learned_view_holds_the_visible_mask_and_its_own_occlusion() {
        // An untrained network from a real checkpoint file: the plumbing, not the quality
        // (`opg-amodal eval` measures that).
        let dir = tempfile::tempdir().unwrap();
        let source = untrained_learned_source(dir.path());
        assert_eq!(source.mode(), AmodalMode::Learned);
        let config = Config::default();
        let (sim, perception, target) = occluded_target(&config, 2);
        let obs = perception.observe(&sim);
        let truth = perception.masks(&sim, &obs, target).unwrap();
        let view = source.view(&perception, &obs, &truth).unwrap();
        let holds =
            |outer: &[bool], inner: &[bool]| outer.iter().zip(inner).all(|(&o, &i)| o || !i);
        assert!(holds(&view.amodal_heightmap, &truth.visible_heightmap.bits));
        let visible = truth.visible_camera.count();
        assert!(view.amodal_pixels >= visible);
        assert_eq!(
            view.occlusion_ratio,
            occlusion_ratio(visible, view.amodal_pixels)
        );
    }

    /// An untrained network from a real checkpoint file, as `learned` loads it.
    fn untrained_learned_source(dir: &Path) -> MaskSource {
        tch::manual_seed(0);
        let shape = opg_policy::amodal::NetShape {
            input_side: 16,
            window_px: 64,
            channels: 4,
        };
        let net = AmodalNet::new(shape, Device::Cpu).unwrap();
        let file = dir.join("amodal.safetensors");
        std::fs::write(&file, net.to_safetensors().unwrap()).unwrap();
        let method = MethodConfig {
            amodal: AmodalMode::Learned,
            amodal_checkpoint: file.display().to_string(),
            ..MethodConfig::default()
        };
        MaskSource::from_config(&method, Device::Cpu).unwrap()
    }

    #[test]
    fn a_hidden_target_gives_an_empty_learned_and_visible_view_and_the_oracle_its_mask() {
        // GTI's exploration-00: the target lies under a pile of blocks, out of the camera's view.
        let config = Config::default();
        let text = include_str!("../../data/gti/preset/exploration-00.txt");
        let case = opg_sim::parse_case("exploration-00", text, &config.sim.workspace).unwrap();
        let target = case.target.expect("a GTI case names its target");
        let mut sim = Simulator::from_case(&config.sim, &case).unwrap();
        sim.settle();
        let perception = Perception::new(&config.sim);
        let obs = perception.observe(&sim);
        let truth = perception.masks(&sim, &obs, target).unwrap();
        assert_eq!(
            truth.visible_camera.count(),
            0,
            "the preset hides its target"
        );
        assert!(truth.amodal_camera.count() > 0);
        assert_eq!(truth.occlusion_ratio, 1.0);

        let oracle = MaskSource::Oracle.view(&perception, &obs, &truth).unwrap();
        assert!(oracle.sees_target());
        assert_eq!(oracle.amodal_heightmap, truth.amodal_heightmap.bits);
        assert_eq!(oracle.occlusion_ratio, 1.0);

        let visible = MaskSource::Visible.view(&perception, &obs, &truth).unwrap();
        assert!(!visible.sees_target());
        assert_eq!((visible.amodal_pixels, visible.occlusion_ratio), (0, 0.0));

        let dir = tempfile::tempdir().unwrap();
        let learned = untrained_learned_source(dir.path())
            .view(&perception, &obs, &truth)
            .unwrap();
        assert!(!learned.sees_target());
        assert_eq!((learned.amodal_pixels, learned.occlusion_ratio), (0, 1.0));
        assert_eq!(
            learned.amodal_heightmap.len(),
            truth.amodal_heightmap.bits.len()
        );
    }

    #[test]
    fn learned_mode_without_a_readable_checkpoint_names_the_key_and_the_file() {
        let mut method = MethodConfig {
            amodal: AmodalMode::Learned,
            amodal_checkpoint: "no-such-amodal.safetensors".into(),
            ..MethodConfig::default()
        };
        let err = MaskSource::from_config(&method, Device::Cpu).unwrap_err();
        let text = format!("{err:#}");
        assert!(
            text.contains("method.amodal_checkpoint") && text.contains("no-such-amodal"),
            "{text}"
        );
        let dir = tempfile::tempdir().unwrap();
        let junk = dir.path().join("junk.safetensors");
        std::fs::write(&junk, b"not a checkpoint").unwrap();
        method.amodal_checkpoint = junk.display().to_string();
        let text = format!(
            "{:#}",
            MaskSource::from_config(&method, Device::Cpu).unwrap_err()
        );
        assert!(text.contains("junk.safetensors"), "{text}");
    }
}
