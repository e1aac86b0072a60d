//! Synthetic bars for pretraining: crops of one to three boxes lying on a tilted, noisy
//! table, each labelled with grasps across its short side, in the encoding of
//! [`super::crop::input`] and the targets of [`super::crop::targets`].
//!
//! Why: trained from scratch on the twin's images, GraspFormer's angle heads sit at the
//! best constant (zero) for thousands of steps (models/README.md). On clean bars the Swin
//! learns orientation within a few hundred steps, and a `nano` model that has learnt it on
//! bars then learns the angle on the twin's images, where one that has not stays at chance. The
//! bars are drawn with the nuisances that lengthen that plateau (sensor noise, a tilted
//! table, dim objects, clutter), so what the backbone learns from them is object-scale
//! orientation rather than the exact pixel pattern of a clean bar's edge.

use super::config::InputKind;
use super::crop::{batch_of, median, stack_channels, targets};
use super::rect::GraspRect;
use crate::rng::Rng;

/// One box: centre, direction of its long side, half-length, half-width (crop pixels),
/// height (decimetres) and colour.
struct Bar {
    cx: f64,
    cy: f64,
    phi: f64,
    half_len: f64,
    half_wid: f64,
    height: f64,
    rgb: [f64; 3],
}

impl Bar {
    fn covers(&self, x: f64, y: f64) -> bool {
        let (s, c) = self.phi.sin_cos();
        let (dx, dy) = (x - self.cx, y - self.cy);
        (c * dx + s * dy).abs() <= self.half_len && (-s * dx + c * dy).abs() <= self.half_wid
    }
}

/// A batch of `b` synthetic crops of side `n`: the inputs (`b * channels * n * n`) and the
/// four target maps (each `b * n * n`).
pub fn batch(rng: &mut Rng, b: usize, n: usize, kind: InputKind) -> (Vec<f32>, [Vec<f32>; 4]) {
    batch_of(b, || one(rng, n, kind))
}

fn one(rng: &mut Rng, n: usize, kind: InputKind) -> (Vec<f32>, [Vec<f32>; 4]) {
    let bars = draw_bars(rng, n);
    render(rng, &bars, n, kind)
}

/// One to three boxes 5-26 pixels wide in a crop of 64 (scaled with `n`), 1.6-4 times as
/// long as wide, 1.5-10 cm high, anywhere in the middle of the crop, at any angle.
fn draw_bars(rng: &mut Rng, n: usize) -> Vec<Bar> {
    let nf = n as f64;
    let count = 1 + (rng.f64() * 3.0) as usize;
    (0..count)
        .map(|_| {
            let half_wid = rng.range(0.04, 0.2) * nf;
            Bar {
                cx: nf * rng.range(0.2, 0.8),
                cy: nf * rng.range(0.2, 0.8),
                phi: rng.range(0.0, std::f64::consts::PI),
                half_len: half_wid * rng.range(1.6, 4.0),
                half_wid,
                height: rng.range(0.15, 1.0),
                rgb: [rng.f64(), rng.f64(), rng.f64()],
            }
        })
        .collect()
}

/// The input and targets of `bars` on a table drawn from `rng`.
fn render(rng: &mut Rng, bars: &[Bar], n: usize, kind: InputKind) -> (Vec<f32>, [Vec<f32>; 4]) {
    let nf = n as f64;
    // The table: a tilted plane (up to 0.26 dm across a crop of 64, some 15-20 degrees at
    // the half zoom the twin's crops are cut at), a colour, and per-pixel noise in depth
    // and colour.
    let (gx, gy) = (rng.range(-0.004, 0.004), rng.range(-0.004, 0.004));
    let depth_noise = rng.range(0.0, 0.05);
    let colour_noise = rng.range(0.0, 0.08);
    let table = [
        rng.range(0.3, 0.9),
        rng.range(0.3, 0.9),
        rng.range(0.3, 0.9),
    ];
    let mut height = vec![0f32; n * n];
    let mut rgb = vec![0f32; 3 * n * n];
    let mut top = vec![usize::MAX; n * n];
    for v in 0..n {
        for u in 0..n {
            let (x, y) = (u as f64 + 0.5, v as f64 + 0.5);
            let i = v * n + u;
            let mut h = gx * (x - nf / 2.0) + gy * (y - nf / 2.0);
            let mut colour = table;
            // Later bars lie on top of earlier ones.
            for (k, bar) in bars.iter().enumerate() {
                if bar.covers(x, y) {
                    top[i] = k;
                    colour = bar.rgb;
                }
            }
            if let Some(bar) = bars.get(top[i]) {
                h += bar.height;
            }
            height[i] = (h + depth_noise * rng.normal()) as f32;
            for c in 0..3 {
                rgb[c * n * n + i] =
                    ((colour[c] + colour_noise * rng.normal()).clamp(0.0, 1.0) - 0.5) as f32;
            }
        }
    }
    // Height above the crop's median surface, as the real input is.
    let median = median(height.clone());
    let depth: Vec<f32> = height
        .iter()
        .map(|h| (h - median).clamp(-3.0, 3.0))
        .collect();
    // Grasps across each bar every 3 pixels along it, where the bar is on top.
    let mut rects = Vec::new();
    for (k, bar) in bars.iter().enumerate() {
        let opening = 2.0 * bar.half_wid + 4.0;
        let jaw = 0.5 * opening;
        let (s, c) = bar.phi.sin_cos();
        let reach = bar.half_len - jaw / 2.0;
        let mut t = -reach;
        while t <= reach {
            let (x, y) = (bar.cx + c * t, bar.cy + s * t);
            let (u, v) = (x.floor() as isize, y.floor() as isize);
            let inside = u >= 0 && v >= 0 && (u as usize) < n && (v as usize) < n;
            if inside && top[v as usize * n + u as usize] == k {
                let across = bar.phi + std::f64::consts::FRAC_PI_2;
                rects.push(GraspRect::new(x, y, across, opening, jaw));
            }
            t += 3.0;
        }
    }
    let t = targets(&rects, n);
    (stack_channels(kind, depth, rgb), t)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grasp::decode::angle_from_components;
    use crate::grasp::rect::angle_between_lines;

    /// The crops have the input's layout and range, and every labelled pixel lies on a bar
    /// with the angle across that bar and an opening wider than it.
    #[test]
    fn bars_are_labelled_across_their_short_side() {
        let mut rng = Rng::new(4);
        let n = 64;
        let mut labelled = 0;
        for kind in [InputKind::Rgbd, InputKind::Depth, InputKind::Rgb] {
            for _ in 0..6 {
                let bars = draw_bars(&mut rng, n);
                let (x, t) = render(&mut rng, &bars, n, kind);
                assert_eq!(x.len(), kind.channels() * n * n);
                assert!(x.iter().all(|v| v.is_finite() && v.abs() <= 3.0));
                for i in (0..n * n).filter(|&i| t[0][i] > 0.0) {
                    labelled += 1;
                    let (x, y) = ((i % n) as f64 + 0.5, (i / n) as f64 + 0.5);
                    let a = angle_from_components(t[1][i], t[2][i]);
                    let width = t[3][i] as f64 * crate::grasp::graspformer::WIDTH_SCALE_PX as f64;
                    let fits = bars.iter().any(|b| {
                        b.covers(x, y)
                            && angle_between_lines(a, b.phi + std::f64::consts::FRAC_PI_2) < 1e-4
                            && width > 2.0 * b.half_wid
                    });
                    assert!(fits, "pixel ({x}, {y}): angle {a:.3}, width {width:.1}");
                }
            }
        }
        assert!(labelled > 18 * 20, "{labelled} labelled pixels");
    }
}
