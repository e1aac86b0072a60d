//! The D435i's depth as users see it, made from a noise-free depth image
//! aligned to colour: error growing as Z^2 (RMS = Z^2 * subpixel / (f * B)),
//! no depth where the right imager cannot see the point (occlusion shadows
//! left of foreground edges, and the band along the left edge), holes at
//! depth discontinuities, nothing below the minimum range or beyond the
//! maximum, and nothing on transparent or very dark surfaces.

use crate::assets::Material;
use crate::rng::Rng;
use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DepthModel {
    /// Stereo baseline between the two IR imagers.
    pub baseline_m: f64,
    /// Sub-pixel disparity accuracy (0.05-0.1; 0.08 typical).
    pub subpixel: f64,
    /// Focal length of the depth imagers in their pixels (848 px wide, 87 deg).
    pub depth_focal_px: f64,
    /// Horizontal field of view of the depth imagers.
    pub depth_hfov_deg: f64,
    pub min_depth_m: f64,
    pub max_depth_m: f64,
    /// Relative depth jump between neighbours that counts as a discontinuity.
    pub edge_jump: f64,
    /// Share of discontinuity pixels that lose their depth.
    pub edge_dropout: f64,
}

impl Default for DepthModel {
    fn default() -> Self {
        DepthModel {
            baseline_m: 0.05,
            subpixel: 0.08,
            depth_focal_px: 0.5 * 848.0 / (0.5 * 87f64.to_radians()).tan(),
            depth_hfov_deg: 87.0,
            min_depth_m: 0.15,
            max_depth_m: 6.0,
            edge_jump: 0.03,
            edge_dropout: 0.6,
        }
    }
}

impl DepthModel {
    /// RMS depth error at distance `z_m`.
    pub fn rms_m(&self, z_m: f64) -> f64 {
        z_m * z_m * self.subpixel / (self.depth_focal_px * self.baseline_m)
    }

    /// Applies the artefacts to a rendered frame seen with `intrinsics`.
    pub fn apply_to(
        &self,
        frame: &super::Frame,
        intrinsics: &super::Intrinsics,
        material_of: impl Fn(u32) -> Material + Sync,
        seed: u64,
    ) -> Vec<u16> {
        self.apply(
            &frame.depth_m,
            frame.width as usize,
            frame.height as usize,
            intrinsics.fx,
            intrinsics.cx,
            &frame.ids,
            material_of,
            seed,
        )
    }

    /// Applies the artefacts to `depth_m` (row-major, 0 = no depth) seen by a
    /// camera with focal length `fx` and principal point `cx` (the colour
    /// camera for aligned depth, the left imager for the raw stream); `material_of` gives
    /// each pixel's material from its instance id. Returns millimetres. The
    /// noise of each row comes from `seed` and the row alone, so the result
    /// does not depend on how many threads share the work.
    #[allow(clippy::too_many_arguments)]
    pub fn apply(
        &self,
        depth_m: &[f32],
        width: usize,
        height: usize,
        fx: f64,
        cx: f64,
        ids: &[u32],
        material_of: impl Fn(u32) -> Material + Sync,
        seed: u64,
    ) -> Vec<u16> {
        if width == 0 || height == 0 {
            return Vec::new();
        }
        let threads = std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1)
            .clamp(1, 8);
        let rows_per = height.div_ceil(threads).max(1);
        // Depth the projector pattern comes back from: none on transparent or dark
        // surfaces.
        let material_of = &material_of;
        let returned = move |y: usize, into: &mut [f32]| {
            let row = y * width..(y + 1) * width;
            for (z, (&d, &id)) in into
                .iter_mut()
                .zip(depth_m[row.clone()].iter().zip(&ids[row]))
            {
                *z = match material_of(id) {
                    Material::Transparent | Material::Dark => 0.0,
                    _ => d,
                };
            }
        };
        let mut out = vec![0u16; width * height];
        std::thread::scope(|s| {
            for (chunk, rows) in out.chunks_mut(rows_per * width).enumerate() {
                s.spawn(move || {
                    let mut scratch = Scratch::new(width);
                    // The returned depth of the rows above, at and below the one
                    // worked on.
                    let mut z = [vec![0f32; width], vec![0f32; width], vec![0f32; width]];
                    let y0 = chunk * rows_per;
                    if y0 > 0 {
                        returned(y0 - 1, &mut z[0]);
                    }
                    returned(y0, &mut z[1]);
                    for (k, row_out) in rows.chunks_mut(width).enumerate() {
                        let y = y0 + k;
                        if y + 1 < height {
                            returned(y + 1, &mut z[2]);
                        }
                        let [above, at, below] = &z;
                        self.row(
                            at,
                            (y > 0).then_some(&above[..]),
                            (y + 1 < height).then_some(&below[..]),
                            y,
                            fx,
                            cx,
                            seed,
                            &mut scratch,
                            row_out,
                        );
                        z.rotate_left(1);
                    }
                });
            }
        });
        out
    }

    /// One row of the result from its depth `row` and its neighbours' rows.
    #[allow(clippy::too_many_arguments)]
    fn row(
        &self,
        row: &[f32],
        above: Option<&[f32]>,
        below: Option<&[f32]>,
        y: usize,
        fx: f64,
        cx: f64,
        seed: u64,
        scratch: &mut Scratch,
        out: &mut [u16],
    ) {
        let Scratch {
            keep,
            jump,
            x_right,
        } = scratch;
        let width = row.len();
        let mut rng = Rng::derive(seed, y as u64);
        let tan_half = (0.5 * self.depth_hfov_deg.to_radians()).tan();
        // Right-imager visibility: pixel u appears at u - d(u) there, with
        // d = fx * B / Z in colour pixels. A nearer point to its right landing
        // at or left of it hides it (scan right to left). First, in a loop the
        // compiler turns into vector code, where each point lands (no depth: nowhere)
        // and whether it lies outside that imager's field of view (the left band: the
        // point's tangent from the right imager, (x - B) / z, below -tan_half); then
        // the scan, whose running minimum alone is sequential.
        let (fb, inv_fx) = (fx * self.baseline_m, 1.0 / fx);
        let (keep, x_right) = (&mut keep[..width], &mut x_right[..width]);
        for (u, ((k, xr), &z)) in keep.iter_mut().zip(x_right.iter_mut()).zip(row).enumerate() {
            let (zu, u) = (z as f64, u as f64);
            let inv_z = 1.0 / zu;
            let valid = zu > 0.0;
            let outside = (u - cx) * inv_fx - self.baseline_m * inv_z < -tan_half;
            *k = valid & !outside;
            *xr = if valid { u - fb * inv_z } else { f64::INFINITY };
        }
        let mut min_right = f64::INFINITY;
        for (k, &xr) in keep.iter_mut().zip(x_right.iter()).rev() {
            if min_right < xr - 0.5 {
                *k = false;
            }
            min_right = if xr < min_right { xr } else { min_right };
        }
        // Holes at discontinuities (stereo matching fails on mixed windows): a pixel
        // whose neighbour has no depth or one that differs by more than `edge_jump`.
        // Worked out for the whole row first, in vector code again (no `||`, whose
        // branches kept the compiler from it); the loop after draws the random numbers
        // in the pixels' order, as before.
        let jump = &mut jump[..width];
        jump.fill(false);
        let edge_jump = self.edge_jump;
        let differs = |zn: f32, zi: f32| {
            let (zn, zi) = (zn as f64, zi as f64);
            (zn <= 0.0) | ((zn - zi).abs() > edge_jump * zi)
        };
        for (j, (&zi, &zn)) in jump[1..].iter_mut().zip(row[1..].iter().zip(row)) {
            *j |= differs(zn, zi);
        }
        for (j, (&zi, &zn)) in jump.iter_mut().zip(row.iter().zip(&row[1..])) {
            *j |= differs(zn, zi);
        }
        for other in [above, below].into_iter().flatten() {
            for (j, (&zi, &zn)) in jump.iter_mut().zip(row.iter().zip(other)) {
                *j |= differs(zn, zi);
            }
        }
        let rms_per_z2 = self.rms_m(1.0);
        for x in 0..width {
            let zi = row[x] as f64;
            if !keep[x]
                || (jump[x] && rng.f64() < self.edge_dropout)
                || !(zi >= self.min_depth_m && zi <= self.max_depth_m)
            {
                out[x] = 0;
                continue;
            }
            let noisy = zi + rng.normal_fast() * (zi * zi * rms_per_z2);
            // Rounded to millimetres (adding a half and truncating: the value is
            // not negative, and no libm call).
            out[x] = ((noisy * 1000.0).clamp(0.0, u16::MAX as f64) + 0.5) as u16;
        }
    }
}

/// A row's working buffers, made once a thread.
struct Scratch {
    keep: Vec<bool>,
    jump: Vec<bool>,
    x_right: Vec<f64>,
}

impl Scratch {
    fn new(width: usize) -> Self {
        Scratch {
            keep: vec![false; width],
            jump: vec![false; width],
            x_right: vec![0.0; width],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rms_matches_the_published_figure() {
        // About 0.94 mm at 0.5 m for 848 px (Intel's formula).
        let m = DepthModel::default();
        assert!((m.rms_m(0.5) - 0.00094).abs() < 0.0001, "{}", m.rms_m(0.5));
        assert!((m.rms_m(1.0) / m.rms_m(0.5) - 4.0).abs() < 1e-9);
    }

    #[test]
    fn occlusion_shadow_falls_left_of_a_near_object_and_range_limits_apply() {
        let (w, h) = (200, 4);
        let mut z = vec![1.0f32; w * h];
        for y in 0..h {
            for x in 100..140 {
                z[y * w + x] = 0.5;
            }
            z[y * w + 10] = 0.1; // too near
        }
        let ids = vec![1u32; w * h];
        let m = DepthModel {
            edge_dropout: 0.0,
            ..DepthModel::default()
        };
        let out = m.apply(&z, w, h, 600.0, 100.0, &ids, |_| Material::Matte, 1);
        // Disparity 600*0.05/0.5 = 60 px for the box, 30 px for the wall:
        // the wall is hidden for 30 px left of the box.
        let row = &out[0..w];
        assert!(row[75..100].iter().all(|&v| v == 0), "{:?}", &row[60..105]);
        assert!(row[60..68].iter().all(|&v| v > 900));
        assert!(row[100..140].iter().all(|&v| (480..520).contains(&v)));
        assert_eq!(row[10], 0);
        // Dark objects have no depth.
        let out = m.apply(&z, w, h, 600.0, 100.0, &ids, |_| Material::Dark, 1);
        assert!(out.iter().all(|&v| v == 0));
    }
}
