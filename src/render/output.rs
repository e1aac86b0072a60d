//! Writing rendered frames as image files a person can look at, and the
//! ground truth beside them.

use crate::io::{write_atomic, WriteError};
use image::{ImageBuffer, ImageFormat, Luma, Rgba};
use std::io::Cursor;
use std::path::Path;

fn encode<P: image::Pixel<Subpixel = S> + image::PixelWithColorType, S: image::Primitive>(
    img: &ImageBuffer<P, Vec<S>>,
    path: &Path,
) -> Result<(), WriteError>
where
    [S]: image::EncodableLayout,
{
    let mut bytes = Cursor::new(Vec::new());
    img.write_to(&mut bytes, ImageFormat::Png)
        .map_err(|e| WriteError {
            path: path.to_owned(),
            source: std::io::Error::other(e),
        })?;
    write_atomic(path, bytes.get_ref())
}

pub fn write_rgba(path: &Path, width: u32, height: u32, rgba: &[u8]) -> Result<(), WriteError> {
    let img: ImageBuffer<Rgba<u8>, Vec<u8>> =
        ImageBuffer::from_raw(width, height, rgba.to_vec()).expect("buffer matches the size");
    encode(&img, path)
}

/// 16-bit grey (depth in millimetres, ids).
pub fn write_u16(path: &Path, width: u32, height: u32, values: &[u16]) -> Result<(), WriteError> {
    let img: ImageBuffer<Luma<u16>, Vec<u16>> =
        ImageBuffer::from_raw(width, height, values.to_vec()).expect("buffer matches the size");
    encode(&img, path)
}

/// Depth as colours (near red, far blue; black where there is no depth).
pub fn depth_vis(depth_mm: &[u16]) -> Vec<u8> {
    let valid: Vec<u16> = depth_mm.iter().copied().filter(|&d| d > 0).collect();
    let (lo, hi) = valid
        .iter()
        .fold((u16::MAX, 0u16), |(a, b), &d| (a.min(d), b.max(d)));
    let span = (hi.saturating_sub(lo)).max(1) as f64;
    depth_mm
        .iter()
        .flat_map(|&d| {
            if d == 0 {
                return [0, 0, 0, 255];
            }
            let t = (d - lo) as f64 / span;
            // A short piecewise-linear ramp: red, yellow, green, cyan, blue.
            let (r, g, b) = if t < 0.25 {
                (1.0, 4.0 * t, 0.0)
            } else if t < 0.5 {
                (1.0 - 4.0 * (t - 0.25), 1.0, 0.0)
            } else if t < 0.75 {
                (0.0, 1.0, 4.0 * (t - 0.5))
            } else {
                (0.0, 1.0 - 4.0 * (t - 0.75), 1.0)
            };
            [(r * 255.0) as u8, (g * 255.0) as u8, (b * 255.0) as u8, 255]
        })
        .collect()
}
