//! From the network's maps to grasps: the quality map is smoothed with a Gaussian, its local
//! maxima above a threshold are the grasp centres (best first), and the angle and width are
//! read from the maps at each centre: θ = ½ atan2(sin 2θ, cos 2θ) (the paper prints the ratio
//! inverted), width = map × [`WIDTH_SCALE_PX`].

use serde::{Deserialize, Serialize};

use super::graspformer::WIDTH_SCALE_PX;
use super::rect::GraspRect;

/// One image's maps, row-major `h x w`, as plain numbers.
#[derive(Debug, Clone, PartialEq)]
pub struct MapSet {
    pub h: usize,
    pub w: usize,
    pub quality: Vec<f32>,
    pub cos2: Vec<f32>,
    pub sin2: Vec<f32>,
    /// In units of [`WIDTH_SCALE_PX`].
    pub width: Vec<f32>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DecodeConfig {
    /// Gaussian sigma on the quality map, in pixels (0: none).
    pub quality_sigma_px: f32,
    /// Gaussian sigma on the angle and width maps.
    pub angle_sigma_px: f32,
    /// Two peaks are at least this far apart (the radius of the maximum filter).
    pub min_distance_px: usize,
    /// Peaks below this smoothed quality are not grasps.
    pub min_quality: f32,
    /// The jaw size as a share of the opening width (the field's convention is one half).
    pub jaw_ratio: f64,
}

impl Default for DecodeConfig {
    fn default() -> Self {
        Self {
            quality_sigma_px: 2.0,
            angle_sigma_px: 1.0,
            min_distance_px: 5,
            min_quality: 0.1,
            jaw_ratio: 0.5,
        }
    }
}

/// A decoded grasp and its smoothed quality.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Detection {
    pub rect: GraspRect,
    pub quality: f32,
}

/// Separable Gaussian blur with clamped edges. Each pass adds the taps in order over whole
/// rows (an edge-replicated copy for the horizontal one), which the compiler vectorises:
/// the same sums per pixel as a loop over taps per pixel, a tenth of the time.
pub fn gaussian_blur(src: &[f32], h: usize, w: usize, sigma: f32) -> Vec<f32> {
    assert_eq!(
        src.len(),
        h * w,
        "gaussian_blur: {} values for {h} x {w}",
        src.len()
    );
    if sigma <= 0.0 || h == 0 || w == 0 {
        return src.to_vec();
    }
    let r = (3.0 * sigma).ceil() as usize;
    let kernel: Vec<f32> = (-(r as isize)..=r as isize)
        .map(|i| (-(i * i) as f32 / (2.0 * sigma * sigma)).exp())
        .collect();
    let sum: f32 = kernel.iter().sum();
    let kernel: Vec<f32> = kernel.iter().map(|k| k / sum).collect();
    let mut tmp = vec![0f32; h * w];
    let mut padded = vec![0f32; w + 2 * r];
    for (row, out) in src.chunks_exact(w).zip(tmp.chunks_exact_mut(w)) {
        padded[..r].fill(row[0]);
        padded[r..r + w].copy_from_slice(row);
        padded[r + w..].fill(row[w - 1]);
        for (k, &kv) in kernel.iter().enumerate() {
            for (o, &p) in out.iter_mut().zip(&padded[k..k + w]) {
                *o += kv * p;
            }
        }
    }
    let mut out = vec![0f32; h * w];
    for (y, row) in out.chunks_exact_mut(w).enumerate() {
        for (k, &kv) in kernel.iter().enumerate() {
            let yy = (y + k).saturating_sub(r).min(h - 1);
            for (o, &t) in row.iter_mut().zip(&tmp[yy * w..(yy + 1) * w]) {
                *o += kv * t;
            }
        }
    }
    out
}

/// Pixels that are the maximum of their `(2r+1)^2` neighbourhood and at least `min`,
/// best first. Ties in a plateau keep the first pixel in raster order.
pub fn local_maxima(map: &[f32], h: usize, w: usize, r: usize, min: f32) -> Vec<(usize, usize)> {
    let mut peaks = Vec::new();
    for y in 0..h {
        for x in 0..w {
            let v = map[y * w + x];
            if v.is_nan() || v < min {
                continue;
            }
            let mut is_max = true;
            'n: for yy in y.saturating_sub(r)..(y + r + 1).min(h) {
                for xx in x.saturating_sub(r)..(x + r + 1).min(w) {
                    let u = map[yy * w + xx];
                    let earlier = (yy, xx) < (y, x);
                    if u > v || (u == v && earlier) {
                        is_max = false;
                        break 'n;
                    }
                }
            }
            if is_max {
                peaks.push((y, x));
            }
        }
    }
    peaks.sort_by(|a, b| map[b.0 * w + b.1].total_cmp(&map[a.0 * w + a.1]));
    peaks
}

/// The angle of a line from its doubled-angle components.
pub fn angle_from_components(cos2: f32, sin2: f32) -> f64 {
    0.5 * (sin2 as f64).atan2(cos2 as f64)
}

/// A Gaussian-weighted mean of `map` around `(x, y)` (clamped at the edges): one pixel of
/// [`gaussian_blur`], for reading a map where a grasp was found.
pub fn blur_at(map: &[f32], h: usize, w: usize, sigma: f32, x: usize, y: usize) -> f32 {
    if sigma <= 0.0 {
        return map[y * w + x];
    }
    let r = (3.0 * sigma).ceil() as isize;
    let (mut acc, mut norm) = (0f32, 0f32);
    for dy in -r..=r {
        for dx in -r..=r {
            let k = (-((dx * dx + dy * dy) as f32) / (2.0 * sigma * sigma)).exp();
            let xx = (x as isize + dx).clamp(0, w as isize - 1) as usize;
            let yy = (y as isize + dy).clamp(0, h as isize - 1) as usize;
            acc += k * map[yy * w + xx];
            norm += k;
        }
    }
    acc / norm
}

/// The grasp at pixel `(x, y)` of the maps: angle and width read with `angle_sigma_px` of
/// smoothing, the jaw a share of the opening.
pub fn grasp_at(maps: &MapSet, x: usize, y: usize, cfg: &DecodeConfig) -> GraspRect {
    let (h, w, sigma) = (maps.h, maps.w, cfg.angle_sigma_px);
    let c = blur_at(&maps.cos2, h, w, sigma, x, y);
    let s = blur_at(&maps.sin2, h, w, sigma, x, y);
    let width = (blur_at(&maps.width, h, w, sigma, x, y).max(0.0) * WIDTH_SCALE_PX) as f64;
    GraspRect::new(
        x as f64,
        y as f64,
        angle_from_components(c, s),
        width,
        width * cfg.jaw_ratio,
    )
}

/// The best `k` grasps of one image.
pub fn decode(maps: &MapSet, cfg: &DecodeConfig, k: usize) -> Vec<Detection> {
    let (h, w) = (maps.h, maps.w);
    let q = gaussian_blur(&maps.quality, h, w, cfg.quality_sigma_px);
    local_maxima(&q, h, w, cfg.min_distance_px, cfg.min_quality)
        .into_iter()
        .take(k)
        .map(|(y, x)| Detection {
            rect: grasp_at(maps, x, y, cfg),
            quality: q[y * w + x],
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The row-wise blur gives the very sums of a loop over the taps of each pixel.
    #[test]
    fn blur_equals_the_per_pixel_loop() {
        let (h, w) = (23, 31);
        let src: Vec<f32> = (0..h * w)
            .map(|i| ((i * 7919) % 101) as f32 / 101.0)
            .collect();
        // The last radius (36) is wider and taller than the image.
        for sigma in [0.7f32, 2.0, 6.0, 12.0] {
            let r = (3.0 * sigma).ceil() as isize;
            let k: Vec<f32> = (-r..=r)
                .map(|i| (-(i * i) as f32 / (2.0 * sigma * sigma)).exp())
                .collect();
            let s: f32 = k.iter().sum();
            let k: Vec<f32> = k.iter().map(|v| v / s).collect();
            let pass = |img: &[f32], horizontal: bool| -> Vec<f32> {
                let mut out = vec![0f32; h * w];
                for y in 0..h as isize {
                    for x in 0..w as isize {
                        let mut acc = 0.0;
                        for (j, kv) in k.iter().enumerate() {
                            let d = j as isize - r;
                            let (xx, yy) = if horizontal {
                                ((x + d).clamp(0, w as isize - 1), y)
                            } else {
                                (x, (y + d).clamp(0, h as isize - 1))
                            };
                            acc += kv * img[(yy * w as isize + xx) as usize];
                        }
                        out[(y * w as isize + x) as usize] = acc;
                    }
                }
                out
            };
            let want = pass(&pass(&src, true), false);
            assert_eq!(gaussian_blur(&src, h, w, sigma), want, "sigma {sigma}");
        }
    }
    use crate::grasp::rect::angle_between_lines;

    #[test]
    fn angle_round_trips_through_the_doubled_components() {
        for deg in [-89.0f64, -60.0, -30.0, -1.0, 0.0, 15.0, 45.0, 89.0] {
            let a = deg.to_radians();
            let (s, c) = (2.0 * a).sin_cos();
            let back = angle_from_components(c as f32, s as f32);
            assert!(angle_between_lines(a, back) < 1e-6, "{deg}");
        }
    }

    #[test]
    fn blur_at_is_one_pixel_of_the_blur() {
        let (h, w) = (9, 11);
        let m: Vec<f32> = (0..h * w).map(|i| ((i * 37) % 13) as f32).collect();
        let full = gaussian_blur(&m, h, w, 1.5);
        for (x, y) in [(0, 0), (5, 4), (10, 8)] {
            assert!((blur_at(&m, h, w, 1.5, x, y) - full[y * w + x]).abs() < 1e-4);
        }
    }

    #[test]
    fn decodes_the_painted_grasp() {
        let (h, w) = (64, 80);
        let mut m = MapSet {
            h,
            w,
            quality: vec![0.0; h * w],
            cos2: vec![0.0; h * w],
            sin2: vec![0.0; h * w],
            width: vec![0.0; h * w],
        };
        let a = 0.6f64;
        for y in 0..h {
            for x in 0..w {
                let d2 = (x as f32 - 50.0).powi(2) + (y as f32 - 20.0).powi(2);
                let i = y * w + x;
                let e2 = (x as f32 - 10.0).powi(2) + (y as f32 - 40.0).powi(2);
                m.quality[i] = (-d2 / 20.0).exp() * 0.9 + (-e2 / 20.0).exp() * 0.5;
                m.cos2[i] = (2.0 * a).cos() as f32;
                m.sin2[i] = (2.0 * a).sin() as f32;
                m.width[i] = 30.0 / WIDTH_SCALE_PX;
            }
        }
        let d = decode(&m, &DecodeConfig::default(), 5);
        assert_eq!(d.len(), 2);
        assert_eq!((d[0].rect.x, d[0].rect.y), (50.0, 20.0));
        assert!(angle_between_lines(d[0].rect.angle_rad, a) < 1e-4);
        assert!((d[0].rect.width_px - 30.0).abs() < 1e-3);
        assert_eq!((d[1].rect.x, d[1].rect.y), (10.0, 40.0));
        assert!(d[0].quality > d[1].quality);
        // Nothing above the threshold: no grasps.
        let empty = MapSet {
            quality: vec![0.05; h * w],
            ..m
        };
        assert!(decode(&empty, &DecodeConfig::default(), 5).is_empty());
    }
}
