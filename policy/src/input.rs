//! Heightmaps → the network's input: five planes per state, channel order R, G, B (colour I,
//! ImageNet-normalised as DenseNet expects), D (height / `depth_scale_m`), A (amodal mask, 0/1).

use opg_common::transition::Heightmaps;
use tch::{Device, Kind, Tensor};

/// Planes per state.
pub const INPUT_CHANNELS: i64 = 5;
/// Index of the height plane D.
pub const DEPTH_PLANE: i64 = 3;
/// Index of the amodal-mask plane A.
pub const MASK_PLANE: i64 = 4;
/// ImageNet colour statistics (torchvision's), applied to colour in [0, 1].
pub const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
/// See [`IMAGENET_MEAN`].
pub const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];

/// Appends one state's planes (channel-major) to `out`.
pub fn append_planes(h: &Heightmaps, depth_scale_m: f32, out: &mut Vec<f32>) {
    let n = h.side as usize * h.side as usize;
    out.reserve(INPUT_CHANNELS as usize * n);
    for c in 0..3 {
        let (mean, std) = (IMAGENET_MEAN[c], IMAGENET_STD[c]);
        out.extend(
            h.color
                .iter()
                .skip(c)
                .step_by(3)
                .map(|&v| (v as f32 / 255.0 - mean) / std),
        );
    }
    out.extend((0..n).map(|k| h.height_m(k) / depth_scale_m));
    out.extend(h.amodal.iter().map(|&m| m as f32));
}

/// A batch of states as an `[N, 5, side, side]` float tensor on `device`. Every state must have
/// the same side.
pub fn states_tensor(states: &[&Heightmaps], depth_scale_m: f32, device: Device) -> Tensor {
    assert!(!states.is_empty(), "no states");
    let side = states[0].side as i64;
    assert!(
        states.iter().all(|h| h.side as i64 == side),
        "states of different sides"
    );
    let mut planes = Vec::new();
    for h in states {
        append_planes(h, depth_scale_m, &mut planes);
    }
    Tensor::from_slice(&planes)
        .view([states.len() as i64, INPUT_CHANNELS, side, side])
        .to_kind(Kind::Float)
        .to_device(device)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn planes_are_normalised_colour_scaled_depth_and_mask() {
        let side = 2u16;
        let h = Heightmaps::from_parts(
            side,
            vec![255, 0, 0, 0, 255, 0, 0, 0, 255, 124, 116, 104],
            &[0.0, 0.05, 0.1, 0.2],
            &[false, true, true, false],
            &[false, true, false, false],
        );
        let t = states_tensor(&[&h], 0.1, Device::Cpu);
        assert_eq!(t.size(), vec![1, 5, 2, 2]);
        let v: Vec<f32> = t.flatten(0, -1).try_into().unwrap();
        // R of cell 0 is 255: (1 − 0.485) / 0.229.
        assert!((v[0] - (1.0 - 0.485) / 0.229).abs() < 1e-5);
        // G of cell 1 is 255.
        assert!((v[4 + 1] - (1.0 - 0.456) / 0.224).abs() < 1e-5);
        // Depth plane: heights / 0.1 m (quantised to 0.1 mm on the wire).
        assert!(
            (v[12..16]
                .iter()
                .zip([0.0, 0.5, 1.0, 2.0])
                .all(|(a, b)| (a - b).abs() < 1e-3))
        );
        assert_eq!(&v[16..20], &[0.0, 1.0, 1.0, 0.0]);
    }
}
