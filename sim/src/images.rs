//! PNG output for frames, masks and heightmaps.

use std::path::Path;

use anyhow::Context;
use image::{ImageBuffer, Rgb};

/// Writes an RGB image.
pub fn write_rgb(
    path: &Path,
    width: usize,
    height: usize,
    pixels: &[[u8; 3]],
) -> anyhow::Result<()> {
    let mut img = ImageBuffer::<Rgb<u8>, Vec<u8>>::new(width as u32, height as u32);
    for (k, p) in img.pixels_mut().enumerate() {
        *p = Rgb(pixels[k]);
    }
    img.save(path)
        .with_context(|| format!("writing {}", path.display()))
}

/// Writes a binary mask as white on black.
pub fn write_mask(path: &Path, width: usize, height: usize, bits: &[bool]) -> anyhow::Result<()> {
    let pixels: Vec<[u8; 3]> = bits
        .iter()
        .map(|&b| if b { [255; 3] } else { [0; 3] })
        .collect();
    write_rgb(path, width, height, &pixels)
}

/// Writes scalar values colour-mapped (turbo) over [lo, hi]; `None` values are black.
pub fn write_colormapped(
    path: &Path,
    width: usize,
    height: usize,
    values: &[Option<f32>],
    lo: f32,
    hi: f32,
) -> anyhow::Result<()> {
    let span = (hi - lo).max(1e-9);
    let pixels: Vec<[u8; 3]> = values
        .iter()
        .map(|v| v.map_or([0; 3], |x| turbo(((x - lo) / span).clamp(0.0, 1.0))))
        .collect();
    write_rgb(path, width, height, &pixels)
}

/// Google's Turbo colour map, polynomial approximation (t in [0, 1]).
pub fn turbo(t: f32) -> [u8; 3] {
    let t = t as f64;
    let r = 0.13572138
        + t * (4.61539260
            + t * (-42.66032258 + t * (132.13108234 + t * (-152.94239396 + t * 59.28637943))));
    let g = 0.09140261
        + t * (2.19418839
            + t * (4.84296658 + t * (-14.18503333 + t * (4.27729857 + t * 2.82956604))));
    let b = 0.10667330
        + t * (12.64194608
            + t * (-60.58204836 + t * (110.36276771 + t * (-89.90310912 + t * 27.34824973))));
    [r, g, b].map(|c| (c.clamp(0.0, 1.0) * 255.0).round() as u8)
}
