//! The network's view of a target: a square window of the camera frame centred on the
//! target's visible mask, resampled to the network's input side, and the way back from a
//! prediction in that window to a mask over the whole frame.
//!
//! A target is at most about 10 cm long and the camera sees about 1 mm per pixel, so a
//! window of `window_px` = 160 pixels around the visible part holds the whole object unless
//! less than a third of it shows at one end. The window is clamped inside the frame.

/// A camera frame as the window reads it.
#[derive(Debug, Clone, Copy)]
pub struct FrameView<'a> {
    /// Width, pixels.
    pub width: usize,
    /// Height, pixels.
    pub height: usize,
    /// Colour, row-major RGB.
    pub rgb: &'a [u8],
    /// Depth, m; 0 where the sensor has no return.
    pub depth_m: &'a [f32],
}

/// Where a window lies in the frame.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Window {
    /// First column.
    pub x0: usize,
    /// First row.
    pub y0: usize,
    /// Side, frame pixels.
    pub side: usize,
}

/// Input planes per pixel: R, G, B, relative depth, visible mask.
pub const INPUT_PLANES: usize = 5;
/// Depth enters relative to the visible target's median depth, in units of this (m), clipped
/// to ±1: the blocks are 2.5–5 cm tall.
const DEPTH_SCALE_M: f32 = 0.05;

/// The window of side `window_px` (at most the frame's smaller side) centred on the bounding
/// box of `visible`; `None` when the mask is empty.
pub fn window_around(
    visible: &[bool],
    width: usize,
    height: usize,
    window_px: usize,
) -> Option<Window> {
    let (mut r0, mut r1, mut c0, mut c1) = (usize::MAX, 0, usize::MAX, 0);
    for (i, _) in visible.iter().enumerate().filter(|(_, &v)| v) {
        let (r, c) = (i / width, i % width);
        (r0, r1, c0, c1) = (r0.min(r), r1.max(r), c0.min(c), c1.max(c));
    }
    if r0 == usize::MAX {
        return None;
    }
    let side = window_px.min(width).min(height);
    let place = |lo: usize, hi: usize, len: usize| -> usize {
        let centre = (lo + hi).div_ceil(2);
        centre.saturating_sub(side / 2).min(len - side)
    };
    Some(Window {
        x0: place(c0, c1, width),
        y0: place(r0, r1, height),
        side,
    })
}

/// The frame pixel an input cell (row, col) of an `input_side` grid samples (its centre).
fn source_pixel(w: &Window, input_side: usize, row: usize, col: usize) -> (usize, usize) {
    let scale = w.side as f32 / input_side as f32;
    let at = |i: usize| (((i as f32 + 0.5) * scale) as usize).min(w.side - 1);
    (w.y0 + at(row), w.x0 + at(col))
}

/// A frame mask (amodal, for a training target) resampled onto the window's grid as 0 / 1.
pub fn mask_grid(mask: &[bool], width: usize, window: &Window, input_side: usize) -> Vec<f32> {
    let mut grid = vec![0.0f32; input_side * input_side];
    for row in 0..input_side {
        for col in 0..input_side {
            let (r, c) = source_pixel(window, input_side, row, col);
            grid[row * input_side + col] = mask[r * width + c] as u8 as f32;
        }
    }
    grid
}

/// The network input for the target with visible mask `visible` in `frame`, cut by `window`:
/// `INPUT_PLANES` planes of `input_side`² values, plane-major.
pub fn input_planes(
    frame: &FrameView<'_>,
    visible: &[bool],
    window: &Window,
    input_side: usize,
) -> Vec<f32> {
    let n = input_side * input_side;
    let width = frame.width;
    let mut depths: Vec<f32> = visible
        .iter()
        .zip(frame.depth_m)
        .filter(|(&v, &d)| v && d > 0.0)
        .map(|(_, &d)| d)
        .collect();
    depths.sort_by(f32::total_cmp);
    let reference = depths.get(depths.len() / 2).copied().unwrap_or(0.0);
    let mut planes = vec![0.0f32; INPUT_PLANES * n];
    for row in 0..input_side {
        for col in 0..input_side {
            let (r, c) = source_pixel(window, input_side, row, col);
            let i = r * width + c;
            let k = row * input_side + col;
            for ch in 0..3 {
                planes[ch * n + k] = frame.rgb[3 * i + ch] as f32 / 255.0;
            }
            let d = frame.depth_m[i];
            // Nearer the camera (higher) is positive; no return reads as the table's level.
            planes[3 * n + k] = if d > 0.0 {
                ((reference - d) / DEPTH_SCALE_M).clamp(-1.0, 1.0)
            } else {
                -1.0
            };
            planes[4 * n + k] = visible[i] as u8 as f32;
        }
    }
    planes
}

/// A prediction over the `input_side`² grid of `window` (true = amodal) as a mask over the
/// whole `width` × `height` frame: each frame pixel of the window takes the cell it falls in;
/// pixels outside the window are false. The visible mask is added, since the amodal mask
/// holds it by definition.
pub fn paste_back(
    predicted: &[bool],
    input_side: usize,
    window: &Window,
    visible: &[bool],
    width: usize,
    height: usize,
) -> Vec<bool> {
    let mut out = visible.to_vec();
    debug_assert_eq!(out.len(), width * height);
    let scale = input_side as f32 / window.side as f32;
    for dy in 0..window.side {
        let row = ((dy as f32 * scale) as usize).min(input_side - 1);
        for dx in 0..window.side {
            let col = ((dx as f32 * scale) as usize).min(input_side - 1);
            if predicted[row * input_side + col] {
                out[(window.y0 + dy) * width + window.x0 + dx] = true;
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    struct Scene {
        width: usize,
        height: usize,
        rgb: Vec<u8>,
        depth_m: Vec<f32>,
        visible: Vec<bool>,
    }

    impl Scene {
        fn frame(&self) -> FrameView<'_> {
            FrameView {
                width: self.width,
                height: self.height,
                rgb: &self.rgb,
                depth_m: &self.depth_m,
            }
        }
    }

    fn sample(width: usize, height: usize, on: impl Fn(usize, usize) -> bool) -> Scene {
        let n = width * height;
        let visible: Vec<bool> = (0..n).map(|i| on(i / width, i % width)).collect();
        Scene {
            width,
            height,
            rgb: (0..3 * n).map(|i| (i % 251) as u8).collect(),
            depth_m: (0..n)
                .map(|i| if visible[i] { 0.60 } else { 0.65 })
                .collect(),
            visible,
        }
    }

    #[test]
    fn the_window_centres_on_the_visible_part_and_stays_in_the_frame() {
        let s = sample(40, 30, |r, c| {
            (10..14).contains(&r) && (20..26).contains(&c)
        });
        let w = window_around(&s.visible, 40, 30, 8).unwrap();
        assert_eq!(
            w,
            Window {
                x0: 19,
                y0: 8,
                side: 8
            }
        );
        let corner = sample(40, 30, |r, c| r < 2 && c > 37);
        let w = window_around(&corner.visible, 40, 30, 8).unwrap();
        assert_eq!(
            w,
            Window {
                x0: 32,
                y0: 0,
                side: 8
            }
        );
        let w = window_around(&corner.visible, 40, 30, 100).unwrap();
        assert_eq!(
            w,
            Window {
                x0: 10,
                y0: 0,
                side: 30
            },
            "at most the frame"
        );
        assert!(window_around(&[false; 12], 4, 3, 2).is_none());
    }

    #[test]
    fn input_planes_and_paste_back_agree_on_the_grid() {
        // A 4 × 4 block in a 16 × 16 window sampled to 8 × 8: cells of 2 × 2 pixels.
        let s = sample(32, 32, |r, c| (8..12).contains(&r) && (10..14).contains(&c));
        let w = Window {
            x0: 4,
            y0: 2,
            side: 16,
        };
        let planes = input_planes(&s.frame(), &s.visible, &w, 8);
        let target = mask_grid(&s.visible, 32, &w, 8);
        let n = 64;
        let on: Vec<usize> = (0..n).filter(|&k| planes[4 * n + k] == 1.0).collect();
        // Rows 8..12 → window rows 6..10 → cells 3, 4; cols 10..14 → 6..10 → cells 3, 4.
        assert_eq!(on, vec![3 * 8 + 3, 3 * 8 + 4, 4 * 8 + 3, 4 * 8 + 4]);
        assert_eq!(target.iter().filter(|&&t| t == 1.0).count(), 4);
        assert_eq!(
            planes[3 * n + 3 * 8 + 3],
            0.0,
            "the target at its own median depth"
        );
        assert!((planes[3 * n] + 1.0).abs() < 1e-5, "the table 5 cm below");
        let predicted: Vec<bool> = target.iter().map(|&t| t == 1.0).collect();
        let none = vec![false; 32 * 32];
        let back = paste_back(&predicted, 8, &w, &none, 32, 32);
        assert_eq!(back, s.visible, "the block comes back where it was");
        let mut one = vec![false; 64];
        one[0] = true;
        let back = paste_back(&one, 8, &w, &s.visible, 32, 32);
        assert!(back[2 * 32 + 4] && back[3 * 32 + 5] && !back[2 * 32 + 6]);
        assert_eq!(
            back.iter().filter(|&&b| b).count(),
            16 + 4,
            "cell 0 plus the visible mask"
        );
    }
}
