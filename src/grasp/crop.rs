//! From an RGB-D image to the network's input and, for training, its targets.
//!
//! A crop is a square window of `size` pixels around a centre, optionally rotated and
//! zoomed (augmentation). Input channels: depth as `(median - depth) * 10` (decimetres
//! above the crop's median surface; holes read as the median), colour as `rgb / 255 - 0.5`.
//! Targets follow the field's convention: quality 1 on the middle third of each rectangle
//! along its opening, cos 2θ and sin 2θ there, width / [`WIDTH_SCALE_PX`].

use super::config::InputKind;
use super::data::Sample;
use super::graspformer::WIDTH_SCALE_PX;
use super::rect::GraspRect;

/// Where a crop comes from: output pixel `(u, v)` reads the source at
/// `centre + R(angle) * ((u, v) - size / 2) / scale`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CropSpec {
    pub cx: f64,
    pub cy: f64,
    pub angle_rad: f64,
    pub scale: f64,
    pub size: usize,
}

impl CropSpec {
    /// An axis-aligned crop at native scale.
    pub fn centred(cx: f64, cy: f64, size: usize) -> Self {
        Self {
            cx,
            cy,
            angle_rad: 0.0,
            scale: 1.0,
            size,
        }
    }

    /// The same crop at `scale` crop pixels per source pixel.
    pub fn zoomed(self, scale: f64) -> Self {
        Self { scale, ..self }
    }

    /// Source pixel of crop pixel `(u, v)`.
    pub fn to_source(&self, u: f64, v: f64) -> (f64, f64) {
        let half = self.size as f64 / 2.0;
        let (s, c) = self.angle_rad.sin_cos();
        let (du, dv) = ((u - half) / self.scale, (v - half) / self.scale);
        (self.cx + c * du - s * dv, self.cy + s * du + c * dv)
    }

    /// Crop pixel of source pixel `(x, y)`.
    pub fn to_crop(&self, x: f64, y: f64) -> (f64, f64) {
        let half = self.size as f64 / 2.0;
        let (s, c) = self.angle_rad.sin_cos();
        let (dx, dy) = (x - self.cx, y - self.cy);
        (
            half + self.scale * (c * dx + s * dy),
            half + self.scale * (-s * dx + c * dy),
        )
    }

    /// A source rectangle in crop pixels.
    pub fn rect_to_crop(&self, r: &GraspRect) -> GraspRect {
        let (x, y) = self.to_crop(r.x, r.y);
        GraspRect::new(
            x,
            y,
            r.angle_rad - self.angle_rad,
            r.width_px * self.scale,
            r.jaw_px * self.scale,
        )
    }

    /// A crop rectangle back in source pixels.
    pub fn rect_to_source(&self, r: &GraspRect) -> GraspRect {
        let (x, y) = self.to_source(r.x, r.y);
        GraspRect::new(
            x,
            y,
            r.angle_rad + self.angle_rad,
            r.width_px / self.scale,
            r.jaw_px / self.scale,
        )
    }

    /// Rectangles whose centre falls inside the crop, in crop pixels.
    pub fn rects_in_crop(&self, rects: &[GraspRect]) -> Vec<GraspRect> {
        let n = self.size as f64;
        rects
            .iter()
            .map(|r| self.rect_to_crop(r))
            .filter(|r| r.x >= 0.0 && r.y >= 0.0 && r.x < n && r.y < n)
            .collect()
    }
}

/// The median of `v` (0 for none).
pub(crate) fn median(mut v: Vec<f32>) -> f32 {
    if v.is_empty() {
        return 0.0;
    }
    let mid = v.len() / 2;
    *v.select_nth_unstable_by(mid, f32::total_cmp).1
}

/// The network input of one crop, channels-first (`channels * size * size`).
pub fn input(sample: &Sample, spec: &CropSpec, kind: InputKind) -> Vec<f32> {
    let image = (
        sample.width,
        sample.height,
        &sample.rgb[..],
        &sample.depth_m[..],
    );
    input_from(image, spec, kind)
}

/// [`input`] from an image's parts, `(width, height, rgb, depth_m)`, without a [`Sample`].
pub fn input_from(
    (w, h, rgb_px, depth_m): (usize, usize, &[u8], &[f32]),
    spec: &CropSpec,
    kind: InputKind,
) -> Vec<f32> {
    let n = spec.size;
    let mut depth = vec![0f32; n * n];
    let mut rgb = vec![0f32; 3 * n * n];
    let mut valid = Vec::with_capacity(n * n);
    for v in 0..n {
        for u in 0..n {
            let (x, y) = spec.to_source(u as f64 + 0.5, v as f64 + 0.5);
            let (xi, yi) = (x.floor() as isize, y.floor() as isize);
            let i = v * n + u;
            if xi < 0 || yi < 0 || xi >= w as isize || yi >= h as isize {
                continue;
            }
            let s = yi as usize * w + xi as usize;
            let d = depth_m[s];
            if d > 0.0 && d.is_finite() {
                depth[i] = d;
                valid.push(d);
            }
            for c in 0..3 {
                rgb[c * n * n + i] = rgb_px[3 * s + c] as f32 / 255.0 - 0.5;
            }
        }
    }
    let med = median(valid);
    let dch: Vec<f32> = depth
        .iter()
        .map(|&d| {
            if d > 0.0 {
                ((med - d) * 10.0).clamp(-3.0, 3.0)
            } else {
                0.0
            }
        })
        .collect();
    stack_channels(kind, dch, rgb)
}

/// A batch of `b` examples, each an input and its four target maps, laid end to end.
pub fn batch_of(
    b: usize,
    mut example: impl FnMut() -> (Vec<f32>, [Vec<f32>; 4]),
) -> (Vec<f32>, [Vec<f32>; 4]) {
    let mut xs = Vec::new();
    let mut ts: [Vec<f32>; 4] = Default::default();
    for _ in 0..b {
        let (x, t) = example();
        xs.extend(x);
        for (dst, src) in ts.iter_mut().zip(t) {
            dst.extend(src);
        }
    }
    (xs, ts)
}

/// The network's channels for `kind` from a crop's depth plane and three colour planes:
/// depth, colour, or depth then colour.
pub fn stack_channels(kind: InputKind, depth: Vec<f32>, rgb: Vec<f32>) -> Vec<f32> {
    match kind {
        InputKind::Depth => depth,
        InputKind::Rgb => rgb,
        InputKind::Rgbd => {
            let mut out = depth;
            out.extend_from_slice(&rgb);
            out
        }
    }
}

/// The four target maps (quality, cos 2θ, sin 2θ, width) of rectangles in crop pixels.
///
/// Where rectangles overlap, the narrowest opening gives the pixel its angle and width.
/// Drawn in the labels' order instead (the last one winning), the winner depends on the
/// order the labeller tried its yaws in, which the image does not show: across the two
/// sides of a small box, say, the perpendicular grasps cancel in (cos 2θ, sin 2θ). On the
/// twin's data the covering rectangles' mean (cos 2θ, sin 2θ) has a mean squared length
/// of 0.74 over the grasp pixels, and 0.87 among those within 3 % of the narrowest.
pub fn targets(rects: &[GraspRect], size: usize) -> [Vec<f32>; 4] {
    let n = size;
    let mut q = vec![0f32; n * n];
    let mut c2 = vec![0f32; n * n];
    let mut s2 = vec![0f32; n * n];
    let mut wd = vec![0f32; n * n];
    let mut order: Vec<&GraspRect> = rects.iter().collect();
    order.sort_by(|a, b| b.width_px.total_cmp(&a.width_px));
    for r in order {
        let (s, c) = r.angle_rad.sin_cos();
        let (hu, hv) = (r.width_px / 6.0, r.jaw_px / 2.0);
        let reach = hu.hypot(hv).ceil() as isize + 1;
        let (x0, y0) = (r.x.round() as isize, r.y.round() as isize);
        let (cos2, sin2) = (
            (2.0 * r.angle_rad).cos() as f32,
            (2.0 * r.angle_rad).sin() as f32,
        );
        let width = (r.width_px as f32 / WIDTH_SCALE_PX).clamp(0.0, 1.0);
        for y in (y0 - reach).max(0)..(y0 + reach + 1).min(n as isize) {
            for x in (x0 - reach).max(0)..(x0 + reach + 1).min(n as isize) {
                let (dx, dy) = (x as f64 + 0.5 - r.x, y as f64 + 0.5 - r.y);
                let (a, b) = (c * dx + s * dy, -s * dx + c * dy);
                if a.abs() <= hu.max(0.5) && b.abs() <= hv.max(0.5) {
                    let i = y as usize * n + x as usize;
                    q[i] = 1.0;
                    c2[i] = cos2;
                    s2[i] = sin2;
                    wd[i] = width;
                }
            }
        }
    }
    [q, c2, s2, wd]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crop_maps_round_trip() {
        let spec = CropSpec {
            cx: 300.0,
            cy: 200.0,
            angle_rad: 0.7,
            scale: 1.2,
            size: 224,
        };
        let (u, v) = spec.to_crop(320.0, 180.0);
        let (x, y) = spec.to_source(u, v);
        assert!((x - 320.0).abs() < 1e-9 && (y - 180.0).abs() < 1e-9);
        let r = GraspRect::new(310.0, 190.0, 0.2, 40.0, 20.0);
        let back = spec.rect_to_source(&spec.rect_to_crop(&r));
        assert!((back.x - r.x).abs() < 1e-9 && (back.width_px - r.width_px).abs() < 1e-9);
        assert!(crate::grasp::rect::angle_between_lines(back.angle_rad, r.angle_rad) < 1e-9);
        // The crop's centre is the source centre.
        assert_eq!(spec.to_crop(300.0, 200.0), (112.0, 112.0));
    }

    #[test]
    fn targets_fill_the_middle_third() {
        let r = GraspRect::new(50.0, 40.0, 0.0, 60.0, 12.0);
        let [q, c, s, w] = targets(&[r], 100);
        let at = |x: usize, y: usize| y * 100 + x;
        assert_eq!(q[at(50, 40)], 1.0);
        assert_eq!(q[at(59, 40)], 1.0); // within 10 px (a sixth of 60) along the opening
        assert_eq!(q[at(62, 40)], 0.0);
        assert_eq!(q[at(50, 45)], 1.0);
        assert_eq!(q[at(50, 47)], 0.0);
        assert_eq!((c[at(50, 40)], s[at(50, 40)]), (1.0, 0.0));
        assert!((w[at(50, 40)] - 60.0 / WIDTH_SCALE_PX).abs() < 1e-6);
    }

    #[test]
    fn the_narrowest_overlapping_grasp_gives_the_angle() {
        let across = GraspRect::new(50.0, 50.0, 0.0, 60.0, 30.0);
        let along = GraspRect::new(50.0, 50.0, std::f64::consts::FRAC_PI_2, 90.0, 30.0);
        for rects in [[across, along], [along, across]] {
            let [q, c, s, w] = targets(&rects, 100);
            let i = 50 * 100 + 50;
            assert_eq!(q[i], 1.0);
            assert!((c[i] - 1.0).abs() < 1e-6 && s[i].abs() < 1e-6);
            assert!((w[i] - 60.0 / WIDTH_SCALE_PX).abs() < 1e-6);
            // Where only the wider one reaches, it labels the pixel.
            let j = 50 * 100 + 62;
            assert_eq!(q[j], 1.0);
            assert!((c[j] + 1.0).abs() < 1e-6);
        }
    }

    #[test]
    fn depth_input_is_height_above_the_median() {
        let (w, h) = (8, 8);
        let mut depth = vec![0.5f32; w * h];
        depth[3 * w + 3] = 0.4; // 10 cm closer: one unit per decimetre
        depth[0] = 0.0; // a hole reads as the median
        let s = Sample {
            name: "t".into(),
            width: w,
            height: h,
            rgb: vec![255; w * h * 3],
            depth_m: depth,
            pos: vec![],
            neg: vec![],
        };
        let x = input(&s, &CropSpec::centred(4.0, 4.0, 8), InputKind::Rgbd);
        assert_eq!(x.len(), 4 * 64);
        assert!((x[3 * 8 + 3] - 1.0).abs() < 1e-5);
        assert_eq!(x[0], 0.0);
        assert!((x[64] - 0.5).abs() < 1e-6);
    }
}
