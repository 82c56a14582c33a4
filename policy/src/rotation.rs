//! The rotations behind the pixel-wise Q maps (paper §III-C, after VPG).
//!
//! Rotation k has angle θ_k = k · 360° / rotations, measured from +x toward +y — the primitives'
//! convention (`opg-actor` `primitives::rotation_angle`). A heightmap cell (row, col) is (y, x),
//! so in image terms +x is along the columns and +y along the rows.
//!
//! For rotation k the state is padded (so no corner is cut), then resampled into the frame of
//! the primitive: `canonical(p) = world(R(θ_k) · p)` about the centre, which turns the action
//! direction θ_k into the canonical +x. The network's output is resampled back with
//! `R(−θ_k)` and the padding cropped, so Q map k is indexed by the same cells as the heightmap.
//! Both resamplings are bilinear (`grid_sample`, zeros outside, `align_corners = false`); at
//! multiples of 90° they are exact permutations, which the rotation-consistency test relies on.

use tch::Tensor;

/// θ_k in radians.
pub fn angle(k: i64, rotations: i64) -> f64 {
    k as f64 * std::f64::consts::TAU / rotations as f64
}

/// Side of the padded input: at least `side · √2` (a rotated square keeps its corners) and a
/// multiple of `multiple` (the trunk's stride). When `side` has the parity the multiples allow
/// (always for an even side and an even stride), the margin is even, so the padding is
/// symmetric and the centre stays on the same point — what makes quarter turns exact.
pub fn padded_side(side: i64, multiple: i64) -> i64 {
    let need = (side as f64 * std::f64::consts::SQRT_2).ceil() as i64;
    let p = (need + multiple - 1) / multiple * multiple;
    if (p - side) % 2 != 0 && multiple % 2 != 0 {
        p + multiple
    } else {
        p
    }
}

/// Zero-pads `[N, C, side, side]` symmetrically to `[N, C, padded, padded]`.
pub fn pad(x: &Tensor, padded: i64) -> Tensor {
    let side = *x.size().last().expect("4-d input");
    let before = (padded - side) / 2;
    let after = padded - side - before;
    x.constant_pad_nd([before, after, before, after])
}

/// Crops the centre `[.., side, side]` of a padded `[N, C, padded, padded]` tensor.
pub fn crop(x: &Tensor, side: i64) -> Tensor {
    let padded = *x.size().last().expect("4-d input");
    let m = (padded - side) / 2;
    x.narrow(2, m, side).narrow(3, m, side)
}

/// Which way a resampling goes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Direction {
    /// World → the primitive's frame: `out(p) = in(R(θ) p)`.
    IntoPrimitiveFrame,
    /// The primitive's frame → world: `out(p) = in(R(−θ) p)`.
    BackToWorld,
}

/// Resamples each item `i` of `[N, C, H, W]` (square) by its angle `angles[i]`, same size.
pub fn rotate(x: &Tensor, angles: &[f64], direction: Direction) -> Tensor {
    let side = x.size()[3];
    resample(x, angles, direction, 1.0, side)
}

/// Resamples each item `i` of a square `[N, C, H, W]` into `[N, C, out_side, out_side]`, by its
/// angle `angles[i]`, where the output spans `scale` times the input's extent about the same
/// centre (normalised coordinates `in = scale · R(±θ) · out`).
///
/// Two uses avoid materialising padded or upsampled copies: into the primitive frame,
/// `scale = P / S` turns an `S`-cell state into its zero-padded, rotated `P`-cell input in one
/// pass; back to the world, `scale = S / P` reads the trunk's coarse map at the exact
/// position of every heightmap cell — the value bilinear upsampling to `P` would give there —
/// and the crop is implied.
pub fn resample(
    x: &Tensor,
    angles: &[f64],
    direction: Direction,
    scale: f64,
    out_side: i64,
) -> Tensor {
    // interpolation 0 = bilinear, padding 0 = zeros.
    x.grid_sampler(&grid(x, angles, direction, scale, out_side), 0, 0, false)
}

/// The `width`-pixel square windows at `origins[i]` (top, left) of what [`resample`] makes of
/// item `i`, `[N, C, width, width]`: the same sampling positions, so the same values, at a
/// window's share of the cost (the learner's loss and a decision's inference need only the
/// part of the rotated input their cells depend on).
pub fn resample_windows(
    x: &Tensor,
    angles: &[f64],
    (direction, scale, out_side): (Direction, f64, i64),
    origins: &[(i64, i64)],
    width: i64,
) -> Tensor {
    assert_eq!(origins.len(), angles.len(), "one window per item");
    let grid = grid(x, angles, direction, scale, out_side);
    let windows: Vec<Tensor> = origins
        .iter()
        .enumerate()
        .map(|(n, &(top, left))| {
            grid.get(n as i64)
                .narrow(0, top, width)
                .narrow(1, left, width)
        })
        .collect();
    x.grid_sampler(&Tensor::stack(&windows, 0), 0, 0, false)
}

/// The sampling grid of [`resample`]: `[N, out_side, out_side, 2]` input positions.
fn grid(x: &Tensor, angles: &[f64], direction: Direction, scale: f64, out_side: i64) -> Tensor {
    let size = x.size();
    assert_eq!(size.len(), 4, "resample takes [N, C, H, W]");
    assert_eq!(size[0] as usize, angles.len(), "one angle per item");
    assert_eq!(size[2], size[3], "square maps only");
    let sign = match direction {
        Direction::IntoPrimitiveFrame => 1.0,
        Direction::BackToWorld => -1.0,
    };
    // affine_grid maps output coordinates (x = column, y = row, normalised to [-1, 1]) through
    // [[a, b, tx], [c, d, ty]] to input coordinates; on square maps normalised and pixel
    // rotations about the centre agree.
    let theta: Vec<f32> = angles
        .iter()
        .flat_map(|&a| {
            let (s, c) = (sign * a).sin_cos();
            let (s, c) = (s * scale, c * scale);
            [c as f32, -s as f32, 0.0, s as f32, c as f32, 0.0]
        })
        .collect();
    let theta = Tensor::from_slice(&theta)
        .view([size[0], 2, 3])
        .to_device(x.device())
        .to_kind(x.kind());
    Tensor::affine_grid_generator(&theta, [size[0], size[1], out_side, out_side], false)
}

/// Rotates heightmap-like maps `[.., S, S]` by +90° in the world (x → y): the content at
/// cell (row, col) moves to (col, S − 1 − row). Exact; for tests and augmentation.
pub fn rotate_world_90(x: &Tensor) -> Tensor {
    let d = x.dim() as i64;
    x.flip([d - 2]).transpose(d - 2, d - 1)
}

/// The angles of rotations `ks`.
pub fn angles(ks: &[i64], rotations: i64) -> Vec<f64> {
    ks.iter().map(|&k| angle(k, rotations)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use tch::{Device, Kind};

    fn marked(side: i64, row: i64, col: i64) -> Tensor {
        let x = Tensor::zeros([1, 1, side, side], (Kind::Float, Device::Cpu));
        let _ = x.get(0).get(0).get(row).get(col).fill_(1.0);
        x
    }

    #[test]
    fn a_window_of_the_resampled_map_is_the_same_values() {
        tch::manual_seed(3);
        let x = Tensor::rand([3, 5, 40, 40], (Kind::Float, Device::Cpu));
        let angles = [0.0, 0.7, 2.9];
        let whole = resample(&x, &angles, Direction::IntoPrimitiveFrame, 1.5, 64);
        let origins = [(0, 0), (16, 32), (48, 8)];
        let into = (Direction::IntoPrimitiveFrame, 1.5, 64);
        let windows = resample_windows(&x, &angles, into, &origins, 16);
        for (n, &(top, left)) in origins.iter().enumerate() {
            let expected = whole.get(n as i64).narrow(1, top, 16).narrow(2, left, 16);
            assert!(windows.get(n as i64).equal(&expected), "window {n}");
        }
    }

    fn argmax_cell(x: &Tensor) -> (i64, i64) {
        let side = *x.size().last().unwrap();
        let i = x.flatten(0, -1).argmax(0, false).int64_value(&[]);
        (i / side, i % side)
    }

    #[test]
    fn padding_is_symmetric_and_large_enough() {
        assert_eq!(padded_side(224, 32), 320);
        assert_eq!(padded_side(224, 16), 320);
        let p = padded_side(7, 3);
        assert!(
            p as f64 >= 7.0 * 2f64.sqrt() && p % 3 == 0 && (p - 7) % 2 == 0,
            "{p}"
        );
    }

    #[test]
    fn a_quarter_turn_maps_the_action_direction_onto_canonical_x() {
        // canonical(p) = world(R(90°) p) = world(−p_y, p_x), offsets about the centre 3.5.
        // A world mark at (row 5, col 4), offsets (x, y) = (0.5, 1.5), mostly along +y (the
        // 90° action direction), appears at canonical (x, y) = (1.5, −0.5): mostly along +x,
        // i.e. at (row 3, col 5).
        let side = 8;
        let c = side / 2;
        let x = marked(side, c + 1, c);
        let r = rotate(
            &x,
            &[std::f64::consts::FRAC_PI_2],
            Direction::IntoPrimitiveFrame,
        );
        assert_eq!(argmax_cell(&r), (c - 1, c + 1));
        // And back again is the identity at a quarter turn.
        let back = rotate(&r, &[std::f64::consts::FRAC_PI_2], Direction::BackToWorld);
        assert!((back - &x).abs().max().double_value(&[]) < 1e-5);
    }

    #[test]
    fn world_quarter_turn_moves_x_onto_y() {
        // Content one step along +x from the centre ends one step along +y.
        let x = marked(8, 4, 5);
        assert_eq!(argmax_cell(&rotate_world_90(&x)), (5, 3));
    }

    #[test]
    fn into_and_back_is_close_to_identity_inside_the_disk() {
        let side = 32;
        // A smooth field, so bilinear resampling is nearly lossless.
        let r = Tensor::arange(side, (Kind::Float, Device::Cpu));
        let x = ((&r * 0.2).sin().unsqueeze(1) * (&r * 0.15).cos().unsqueeze(0))
            .view([1, 1, side, side]);
        let a = angle(3, 16);
        let r = rotate(
            &rotate(&pad(&x, 48), &[a], Direction::IntoPrimitiveFrame),
            &[a],
            Direction::BackToWorld,
        );
        let diff = (crop(&r, side) - &x)
            .abs()
            .narrow(2, 8, 16)
            .narrow(3, 8, 16);
        let worst = diff.max().double_value(&[]);
        assert!(worst < 0.02, "{worst}");
    }
}
