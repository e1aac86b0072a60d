//! The pupil and glints in one near-eye IR image, as in the paper: coarse
//! localisation by the fast radial symmetry transform (Loy and Zelinsky
//! 2003) on a downscaled image, which also rejects blinks; then Canny-style
//! edges with sub-pixel positions around it, filtered (glints, eyelid and
//! iris edges removed: the pupil edge is the one with the dark pupil on its
//! inner side), and a robust ellipse fit (direct least squares inside
//! RANSAC) with a confidence.

use super::ellipse::{fit, through_five, Conic, Ellipse};
use super::image::{Gray, Moments};
use crate::rng::Rng;
use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PupilConfig {
    /// Pupil radius range in pixels of the full image.
    pub min_radius_px: f64,
    pub max_radius_px: f64,
    /// Downscale factor for the radial symmetry transform: 6 makes a 400x400 frame 66x66
    /// (eye-eval: the accuracy targets met as with 4, in less time; see the README).
    pub coarse_scale: usize,
    /// Radial strictness of the transform.
    pub frst_alpha: f64,
    /// Minimum dark-blob strength (the transform's response at its peak,
    /// scaled by image contrast) for a pupil; below it the frame is a blink.
    pub min_symmetry: f64,
    pub ransac_iterations: usize,
    pub inlier_px: f64,
    /// Minimum confidence to report a pupil.
    pub min_confidence: f64,
}

impl Default for PupilConfig {
    fn default() -> Self {
        PupilConfig {
            min_radius_px: 8.0,
            max_radius_px: 80.0,
            coarse_scale: 6,
            frst_alpha: 2.0,
            min_symmetry: 0.0,
            ransac_iterations: 200,
            inlier_px: 0.8,
            min_confidence: 0.5,
        }
    }
}

#[derive(Clone, Debug, Serialize)]
pub struct GlintObs {
    pub x: f64,
    pub y: f64,
    pub area_px: usize,
}

#[derive(Clone, Debug, Serialize)]
pub struct PupilObs {
    /// `None` when no pupil was found (blink, or none in view).
    pub ellipse: Option<Ellipse>,
    /// In [0, 1]; 0 when no pupil was found.
    pub confidence: f64,
    pub glints: Vec<GlintObs>,
    /// The coarse centre (radial symmetry, then the dark region's centroid).
    pub coarse: Option<[f64; 2]>,
    /// Why no pupil was reported, when none was.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub rejected: Option<String>,
}

impl PupilObs {
    fn none(glints: Vec<GlintObs>, why: impl Into<String>) -> Self {
        PupilObs {
            ellipse: None,
            confidence: 0.0,
            glints,
            coarse: None,
            rejected: Some(why.into()),
        }
    }
}

/// Fast radial symmetry transform for dark blobs; returns up to `count` of its
/// strongest, separated peaks (coarse image pixels) with their responses, strongest
/// first.
fn frst_dark(img: &Gray, radii: &[usize], alpha: f64, count: usize) -> Vec<(usize, usize, f64)> {
    crate::wide::with_avx2(
        #[inline(always)]
        || frst_dark_impl(img, radii, alpha, count),
    )
}

#[inline(always)]
fn frst_dark_impl(
    img: &Gray,
    radii: &[usize],
    alpha: f64,
    count: usize,
) -> Vec<(usize, usize, f64)> {
    let (w, h) = (img.width, img.height);
    let grad = img.gradients_box(0, 0, w, h);
    let (gx, gy, mags) = grad.parts();
    // The 75th percentile of the magnitudes, the image's zero border included.
    let q = w * h * 3 / 4;
    let border = w * h - grad.width * grad.height;
    let beta = if q < border {
        0.0
    } else {
        // Selected over integer keys of the same order (faster than `total_cmp`'s).
        let mut keys: Vec<i32> = mags.iter().map(|&m| total_order_key(m)).collect();
        f32::from_bits(flip_negatives(*keys.select_nth_unstable(q - border).1) as u32)
    }
    .max(1e-4);
    // The strong gradients, once: where they are, their direction and magnitude, in
    // arrays of their own (so that the cells below are worked out eight at a time). A
    // row's strong pixels are listed first: each pixel is written, then the end moves
    // past it or not (no branch to mispredict).
    let n_all = mags.len();
    let (mut sx, mut sy) = (Vec::with_capacity(n_all), Vec::with_capacity(n_all));
    let (mut su, mut sv) = (Vec::with_capacity(n_all), Vec::with_capacity(n_all));
    let mut sg = Vec::with_capacity(n_all);
    let gw = grad.width.max(1);
    let mut listed = vec![0u32; gw];
    for (y, ((rx, ry), rm)) in gx
        .chunks_exact(gw)
        .zip(gy.chunks_exact(gw))
        .zip(mags.chunks_exact(gw))
        .enumerate()
    {
        let mut len = 0;
        for (x, &g) in rm.iter().enumerate() {
            listed[len] = x as u32;
            len += (g > beta) as usize;
        }
        // Each array extended on its own (a loop of one kind of load and store, its
        // length known, not five pushes each checking the capacity).
        let (listed, x0) = (&listed[..len], grad.x0 as i32);
        sx.extend(listed.iter().map(|&x| x0 + x as i32));
        sy.extend(std::iter::repeat_n((grad.y0 + y) as i32, len));
        su.extend(listed.iter().map(|&x| rx[x as usize]));
        sv.extend(listed.iter().map(|&x| ry[x as usize]));
        sg.extend(listed.iter().map(|&x| rm[x as usize]));
    }
    let len = sx.len();
    // The directions, divided eight at a time.
    for ((u, v), &g) in su.iter_mut().zip(&mut sv).zip(&sg) {
        (*u, *v) = (*u / g, *v / g);
    }
    let mut total = vec![0.0f32; w * h];
    // The wider radii's responses are blurred at half resolution, where their kernels
    // are half as long over a quarter of the pixels, and summed there.
    let (hw, hh) = (w / 2, h / 2);
    let mut low = vec![0.0f32; hw * hh];
    let mut any_low = false;
    let mut o = vec![0.0f32; w * h];
    let mut m = vec![0.0f32; w * h];
    let mut f = Gray::zeros(w, h);
    let mut half = Gray::zeros(hw, hh);
    let mut fb = Gray::zeros(w, h);
    let mut hb = Gray::zeros(hw, hh);
    // Each strong gradient's cell for the radius, worked out for all of them first, then
    // the votes (the scatter's dependent additions apart from the address arithmetic);
    // `u32::MAX` for a cell off the image.
    let mut cell = vec![0u32; len];
    for &n in radii {
        let nf = n as f32;
        let (wi, hi) = (w as i32, h as i32);
        let dirs = sx.iter().zip(&sy).zip(su.iter().zip(&sv));
        for (c, ((&x, &y), (&ux, &uy))) in cell.iter_mut().zip(dirs) {
            // The gradient points from dark to bright: a dark centre lies
            // against it.
            let px = x.wrapping_sub(round_f32(ux * nf));
            let py = y.wrapping_sub(round_f32(uy * nf));
            let off = px < 0 || py < 0 || px >= wi || py >= hi;
            *c = if off { u32::MAX } else { (py * wi + px) as u32 };
        }
        for (&j, &g) in cell.iter().zip(&sg) {
            if j != u32::MAX {
                o[j as usize] += 1.0;
                m[j as usize] += g;
            }
        }
        let kn = if n == 1 { 9.9 } else { 8.0 };
        let sigma = 0.25 * n as f64;
        let inv = 1.0 / kn;
        // Separate loops: with the power's branch inside, the compiler evaluates
        // `powf` for every pixel to vectorise the select. The votes are cleared for the
        // next radius as they are read.
        let cells = f.data.iter_mut().zip(&mut o).zip(&mut m);
        if alpha == 2.0 {
            for ((d, oi), mi) in cells {
                let on = oi.min(kn) * inv;
                *d = *mi * inv * on * on;
                (*oi, *mi) = (0.0, 0.0);
            }
        } else {
            for ((d, oi), mi) in cells {
                *d = *mi * inv * (oi.min(kn) * inv).powf(alpha as f32);
                (*oi, *mi) = (0.0, 0.0);
            }
        }
        if sigma >= HALF_RES_SIGMA && hw >= 8 && hh >= 8 {
            // 2x2 means; the means and the bilinear upsampling below blur by about
            // 0.9 px^2 themselves.
            for (yy, row) in half.data.chunks_mut(hw).enumerate() {
                let r0 = f.data[2 * yy * w..][..2 * hw].chunks_exact(2);
                let r1 = f.data[(2 * yy + 1) * w..][..2 * hw].chunks_exact(2);
                for ((d, a), b) in row.iter_mut().zip(r0).zip(r1) {
                    *d = 0.25 * (a[0] + a[1] + b[0] + b[1]);
                }
            }
            half.blur_box_into(0.5 * (sigma * sigma - 0.9).sqrt(), [0, 0, hw, hh], &mut hb);
            for (t, v) in low.iter_mut().zip(&hb.data) {
                *t += v;
            }
            any_low = true;
        } else {
            f.blur_box_into(sigma.max(0.5), [0, 0, w, h], &mut fb);
            for (t, v) in total.iter_mut().zip(&fb.data) {
                *t += v;
            }
        }
    }
    if any_low {
        // Bilinear, full-resolution pixel x at half-resolution coordinate (x - 0.5) / 2.
        let at = |v: usize, n: usize| {
            let u = ((v as f32 - 0.5) * 0.5).clamp(0.0, (n - 1) as f32);
            let i = (u as usize).min(n.saturating_sub(2));
            (i, u - i as f32)
        };
        let cols: Vec<(usize, f32)> = (0..w).map(|x| at(x, hw)).collect();
        // Each half-resolution row interpolated along x once (two output rows share it,
        // as the row above one and below another), then the rows between them.
        let mut along = vec![0.0f32; hh * w];
        for (r, a) in along.chunks_exact_mut(w).zip(low.chunks_exact(hw)) {
            for (v, &(i, fx)) in r.iter_mut().zip(&cols) {
                *v = a[i] + fx * (a[i + 1] - a[i]);
            }
        }
        for y in 0..h {
            let (j, fy) = at(y, hh);
            let (top, bot) = (&along[j * w..(j + 1) * w], &along[(j + 1) * w..(j + 2) * w]);
            for ((t, &a), &b) in total[y * w..(y + 1) * w].iter_mut().zip(top).zip(bot) {
                *t += a + fy * (b - a);
            }
        }
    }
    // The strongest peaks, each the largest response within `sep` pixels, strongest
    // first.
    let sep = radii.first().copied().unwrap_or(2).max(3) as isize;
    // Local maxima: at least each row's largest of three in the rows above, at and
    // below, found without branches (which the compiler did not remove from eight
    // comparisons joined by `&&`, and the processor mispredicted).
    let mut row_max = vec![f32::INFINITY; w * h];
    if w >= 3 {
        for (t, r) in total.chunks_exact(w).zip(row_max.chunks_exact_mut(w)) {
            for (((d, &a), &b), &c) in r[1..w - 1].iter_mut().zip(t).zip(&t[1..]).zip(&t[2..]) {
                let ab = if a > b { a } else { b };
                *d = if ab > c { ab } else { c };
            }
        }
    }
    let mut order: Vec<usize> = Vec::new();
    let mut is_max = vec![false; w];
    for y in 1..h.saturating_sub(1) {
        let row = &total[y * w..(y + 1) * w];
        let (above, at, below) = (
            &row_max[(y - 1) * w..y * w],
            &row_max[y * w..(y + 1) * w],
            &row_max[(y + 1) * w..(y + 2) * w],
        );
        // Branch-free, so that it vectorises; the few maxima are then listed.
        for ((((m, &v), &a), &b), &c) in is_max.iter_mut().zip(row).zip(above).zip(at).zip(below) {
            *m = (v > 0.0) & (v >= a) & (v >= b) & (v >= c);
        }
        order.extend((1..w - 1).filter(|&x| is_max[x]).map(|x| y * w + x));
    }
    order.sort_unstable_by(|&a, &b| total[b].total_cmp(&total[a]));
    let mut peaks: Vec<(usize, usize, f64)> = Vec::new();
    for i in order {
        let (x, y) = (i % w, i / w);
        let near = peaks.iter().any(|&(px, py, _)| {
            (px as isize - x as isize).abs() <= sep && (py as isize - y as isize).abs() <= sep
        });
        if !near {
            peaks.push((x, y, total[i] as f64 / radii.len() as f64));
            if peaks.len() == count {
                break;
            }
        }
    }
    peaks
}

/// A vote's offset rounded half away from zero: `(v + 0.5f32.copysign(v)) as i32`
/// (which is `v.round()` but just below a half, where the addition rounds up) for `|v|`
/// below 2^22 and for NaN (0); a vote's offset is at most the radius, and NaN where a
/// gradient's magnitude is infinite. Beyond 2^22 some integer, without a panic. It
/// vectorises: `as i32`, whose saturation the compiler leaves to one lane at a time, is
/// not used. With AVX2, `trunc` is an instruction, not a library call.
#[inline(always)]
fn round_f32(v: f32) -> i32 {
    let v = if v.is_nan() { 0.0 } else { v };
    let t = (v + 0.5f32.copysign(v)).trunc();
    // Added to 1.5 * 2^23, an integer below 2^22 in size is the value's low bits.
    ((t + 12_582_912.0).to_bits() as i32).wrapping_sub(0x4B40_0000)
}

/// From this blur width (coarse pixels) on, the transform's responses are blurred at
/// half resolution.
const HALF_RES_SIGMA: f64 = 2.0;

/// `v.round()` (half away from zero) as an integer, without the library call that
/// `f64::round` is on the baseline x86-64 target (no SSE4.1).
#[inline]
fn round(v: f64) -> isize {
    if v >= 0.0 {
        (v + 0.5) as isize
    } else {
        (v - 0.5) as isize
    }
}

/// A glint's square filled with the darker of the values just above and below it, so
/// that it neither votes in the radial symmetry transform nor cuts the pupil's edge.
struct Fill {
    /// The square's first and last pixels (inclusive, inside the image).
    x0: usize,
    y0: usize,
    x1: usize,
    y1: usize,
    value: f32,
}

fn glint_fills(img: &Gray, glints: &[GlintObs]) -> Vec<Fill> {
    glints
        .iter()
        .filter_map(|g| {
            let r = ((g.area_px as f64 / std::f64::consts::PI).sqrt() + 2.0).ceil() as isize;
            let value = img
                .sample(g.x, g.y + r as f64 + 1.0)
                .min(img.sample(g.x, g.y - r as f64 - 1.0));
            let (gx, gy) = (g.x.round() as isize, g.y.round() as isize);
            let (w, h) = (img.width as isize, img.height as isize);
            let (x0, x1) = ((gx - r).max(0), (gx + r).min(w - 1));
            let (y0, y1) = ((gy - r).max(0), (gy + r).min(h - 1));
            (x0 <= x1 && y0 <= y1).then_some(Fill {
                x0: x0 as usize,
                y0: y0 as usize,
                x1: x1 as usize,
                y1: y1 as usize,
                value,
            })
        })
        .collect()
}

/// Pixel `(x, y)` of `img` with the glints filled in (a later fill over an earlier).
#[inline]
fn filled_at(img: &Gray, fills: &[Fill], x: usize, y: usize) -> f32 {
    fills
        .iter()
        .rev()
        .find(|f| (f.x0..=f.x1).contains(&x) && (f.y0..=f.y1).contains(&y))
        .map_or(img.at(x, y), |f| f.value)
}

/// At most this many glints are kept from one image, those that stand out most (in the
/// order found): an eye shows one a LED (four here) and a stray one or two; an image of
/// hundreds (a checkerboard, salt noise) is no eye, and each glint is filled in and
/// matched to the LEDs.
pub const MAX_GLINTS: usize = 16;

/// Bright, small blobs (glint candidates, with sub-pixel centroids) in `img`, whose
/// values have the moments `m` and whose rows have the largest values `row_max`; at most
/// [`MAX_GLINTS`].
fn glints(img: &Gray, m: &Moments, row_max: &[f32]) -> Vec<GlintObs> {
    if m.mean.is_nan() {
        return Vec::new();
    }
    // Saturated glints must pass even when a dark frame or bright skin widens the spread.
    let thr = (m.mean + 5.0 * m.std).clamp(0.75, 0.95) as f32;
    let (w, h) = (img.width, img.height);
    // Most of a frame is below the threshold: only the rows that reach it are read,
    // sixteen pixels at a time (by their maximum, which vectorises), and the visited
    // mask (a bit per pixel) is made at the first bright pixel.
    let mut seen: Vec<u64> = Vec::new();
    let bit = |i: usize| (i / 64, 1u64 << (i % 64));
    let mut out = Vec::new();
    let bright_rows = (0..h).filter(|&y| row_max.get(y).is_none_or(|&t| t >= thr));
    let chunks = bright_rows.flat_map(|y| {
        let row = &img.data[y * w..(y + 1) * w];
        row.chunks(16)
            .enumerate()
            .map(move |(k, c)| (y * w + k * 16, c))
    });
    for (first, chunk) in chunks {
        let top = chunk
            .iter()
            .fold(f32::NEG_INFINITY, |a, &v| if v > a { v } else { a });
        if top < thr {
            continue;
        }
        for start in first..first + chunk.len() {
            if img.data[start] < thr {
                continue;
            }
            if seen.is_empty() {
                seen = vec![0; (w * h).div_ceil(64)];
            }
            let (word, b) = bit(start);
            if seen[word] & b != 0 {
                continue;
            }
            let mut stack = vec![start];
            seen[word] |= b;
            let (mut sx, mut sy, mut sw, mut area) = (0.0, 0.0, 0.0, 0usize);
            while let Some(i) = stack.pop() {
                let (x, y) = (i % w, i / w);
                let wv = (img.data[i] - thr * 0.8) as f64;
                sx += wv * x as f64;
                sy += wv * y as f64;
                sw += wv;
                area += 1;
                for (nx, ny) in neighbours(x, y, w, h) {
                    let j = ny * w + nx;
                    let (word, b) = bit(j);
                    if seen[word] & b == 0 && img.data[j] >= thr {
                        seen[word] |= b;
                        stack.push(j);
                    }
                }
                if area > 400 {
                    break;
                }
            }
            if !(1..=150).contains(&area) || sw <= 0.0 {
                continue;
            }
            // A specular spot stands at least 0.2 above the median of a ring just outside
            // it: noise on bright skin or sclera crosses the global threshold in many small
            // spots, each barely above its surround.
            let (cx, cy) = (sx / sw, sy / sw);
            if let Some((peak, bg)) = standing_out(img, cx, cy, area, 0.2) {
                let (x, y) = refine_glint(img, cx, cy, area, peak, bg);
                out.push((
                    GlintObs {
                        x,
                        y,
                        area_px: area,
                    },
                    peak - bg,
                ));
            }
        }
    }
    let mut kept: Vec<usize> = (0..out.len()).collect();
    if out.len() > MAX_GLINTS {
        kept.sort_by(|&a, &b| out[b].1.total_cmp(&out[a].1).then(a.cmp(&b)));
        kept.truncate(MAX_GLINTS);
        kept.sort_unstable();
    }
    kept.into_iter().map(|i| out[i].0.clone()).collect()
}

/// A glint's sub-pixel centre: the blob found above the bright threshold holds only
/// its few saturated pixels, so the centre is taken again over a disc of 2 px more
/// radius, weighting each pixel by how far it rises above 40 % of the way from the
/// local background `bg` to the `peak` (from `standing_out`). The blurred flanks then
/// count, and the background does not (eye-eval, 600 frames: median error 0.14 ->
/// 0.07 px).
fn refine_glint(img: &Gray, x: f64, y: f64, area: usize, peak: f64, bg: f64) -> (f64, f64) {
    const LEVEL: f64 = 0.4;
    let win = (area as f64 / std::f64::consts::PI).sqrt() + 2.0;
    let (xi, yi) = (x.round() as isize, y.round() as isize);
    let k = win.ceil() as isize;
    let level = bg + LEVEL * (peak - bg);
    let (mut sx, mut sy, mut sw) = (0.0, 0.0, 0.0);
    for dy in -k..=k {
        for dx in -k..=k {
            let (px, py) = (xi + dx, yi + dy);
            if px < 0 || py < 0 || px as usize >= img.width || py as usize >= img.height {
                continue;
            }
            if (px as f64 - x).hypot(py as f64 - y) > win {
                continue;
            }
            let v = img.at(px as usize, py as usize) as f64 - level;
            if v > 0.0 {
                sx += v * px as f64;
                sy += v * py as f64;
                sw += v;
            }
        }
    }
    if sw > 0.0 {
        (sx / sw, sy / sw)
    } else {
        (x, y)
    }
}

/// The blob at (`x`, `y`) of `area` pixels against its surround: the brightest
/// pixel of the 3x3 about it and the median of a ring just outside it, when the one
/// stands at least `by` above the other. Most blobs do not (noise spots), and most of
/// those are told by a count: the median is above a level when fewer than its rank's
/// values lie at or below it; only the others' medians are selected.
fn standing_out(img: &Gray, x: f64, y: f64, area: usize, by: f64) -> Option<(f64, f64)> {
    let r = (area as f64 / std::f64::consts::PI).sqrt();
    let (xi, yi) = (x.round() as isize, y.round() as isize);
    let mut peak = f32::NEG_INFINITY;
    for dy in -1..=1 {
        for dx in -1..=1 {
            let (px, py) = (xi + dx, yi + dy);
            if px >= 0 && py >= 0 && (px as usize) < img.width && (py as usize) < img.height {
                peak = peak.max(img.at(px as usize, py as usize));
            }
        }
    }
    let mut keys = ring_keys(img, [x, y], r + 2.5, r + 5.0);
    // The median is above `level` when no more of the keys than its rank lie at or below
    // `level`'s (the keys' order is the selection's); a millionth to spare, for the
    // difference's rounding below. An empty ring's median is 0: selected as the rest.
    let level = total_order_key((peak as f64 - by + 1e-6) as f32);
    let at_or_below = keys.iter().filter(|&&k| k <= level).count();
    if !keys.is_empty() && at_or_below <= quantile_rank(keys.len(), 0.5) {
        return None;
    }
    let bg = key_percentile(&mut keys, 0.5);
    (peak as f64 - bg >= by).then_some((peak as f64, bg))
}

/// The radial symmetry transform's six radii, in pixels of the image downscaled by
/// `cfg.coarse_scale`, spanning the configured pupil radii (the smallest at least 2).
fn coarse_radii(cfg: &PupilConfig) -> Vec<usize> {
    let f = cfg.coarse_scale.max(1) as f64;
    let (a, b) = (
        (cfg.min_radius_px / f).max(2.0),
        (cfg.max_radius_px / f).max(3.0),
    );
    let steps = 6;
    let mut r: Vec<usize> = (0..steps)
        .map(|k| (a + (b - a) * k as f64 / (steps - 1) as f64).round() as usize)
        .collect();
    r.dedup();
    r
}

/// Detects the pupil and glints in `img`.
pub fn detect(img: &Gray, cfg: &PupilConfig) -> PupilObs {
    let f = cfg.coarse_scale.max(1);
    let (mut small, moments, row_max) = img.downscale_with_moments_rows(f);
    let (lo, hi) = (moments.lo, moments.hi);
    let glint_list = glints(img, &moments, &row_max);
    // Reject images with no contrast at once (black, white, flat).
    if hi - lo <= 0.05 || hi.is_nan() || lo.is_nan() {
        return PupilObs::none(glint_list, "no contrast");
    }
    // Coarse: radial symmetry on a downscaled image with glints filled in. The blocks
    // under the fills are taken again from the filled image; the full-size image is not
    // copied (only the pupil's surround is, below).
    let fills = glint_fills(img, &glint_list);
    if !small.data.is_empty() {
        for fl in &fills {
            let blocks = |a: usize, b: usize, n: usize| (a / f)..=(b / f).min(n.max(1) - 1);
            for by in blocks(fl.y0, fl.y1, small.height) {
                for bx in blocks(fl.x0, fl.x1, small.width) {
                    // Each row's sum, then the rows'.
                    let sum: f32 = (by * f..by * f + f)
                        .map(|y| {
                            (bx * f..bx * f + f)
                                .map(|x| filled_at(img, &fills, x, y))
                                .sum::<f32>()
                        })
                        .sum();
                    small.data[by * small.width + bx] = sum / (f * f) as f32;
                }
            }
        }
    }
    let small = small.blur(1.0);
    let radii = coarse_radii(cfg);
    let contrast = (hi - lo) as f64;
    let peaks = frst_dark(&small, &radii, cfg.frst_alpha, 3);
    let mut why = String::from("no dark blob");
    for (k, &(cx, cy, strength)) in peaks.iter().enumerate() {
        if strength / contrast < cfg.min_symmetry {
            if k == 0 {
                why = format!(
                    "no round dark blob (symmetry {:.4}): a blink or no pupil in view",
                    strength / contrast
                );
            }
            break;
        }
        let coarse = [
            (cx as f64 + 0.5) * f as f64 - 0.5,
            (cy as f64 + 0.5) * f as f64 - 0.5,
        ];
        // The filled image around the blob, as far as the refinement reads it: its blurred
        // box, the blur's radius and a margin.
        let reach = blurred_reach(cfg) + 8.0;
        let origin = [
            (coarse[0] - reach).max(0.0) as usize,
            (coarse[1] - reach).max(0.0) as usize,
        ];
        let end = [
            ((coarse[0] + reach).max(0.0) as usize + 1).min(img.width),
            ((coarse[1] + reach).max(0.0) as usize + 1).min(img.height),
        ];
        let mut around = img.crop(origin[0], origin[1], end[0], end[1]);
        for fl in &fills {
            for y in fl.y0.max(origin[1])..=fl.y1.min(end[1].saturating_sub(1)) {
                for x in fl.x0.max(origin[0])..=fl.x1.min(end[0].saturating_sub(1)) {
                    around.data[(y - origin[1]) * around.width + (x - origin[0])] = fl.value;
                }
            }
        }
        match refine(&around, origin, &small, &glint_list, coarse, cfg) {
            Ok((e, confidence, centre)) => {
                return PupilObs {
                    ellipse: Some(e),
                    confidence,
                    glints: glint_list,
                    coarse: Some(centre),
                    rejected: None,
                }
            }
            // The strongest blob's reason is reported when none is the pupil.
            Err(e) if k == 0 => why = e,
            Err(_) => {}
        }
    }
    PupilObs::none(glint_list, why)
}

/// How far from the coarse centre the refinement may blur the image (and read it blurred):
/// the dark region's limit and room for the edge window.
fn blurred_reach(cfg: &PupilConfig) -> f64 {
    cfg.max_radius_px * 1.2 + 4.0
}

/// The pupil around the coarse centre `coarse` (full-image pixels): its ellipse,
/// confidence and the dark region's centre (full-image pixels), or why there is none.
/// `filled` is the image, glints filled in, from pixel `origin` on, as far as
/// `blurred_reach(cfg) + 8` beyond `coarse` (or the image's edge): what the blurred box and
/// its blur read.
fn refine(
    filled: &Gray,
    origin: [usize; 2],
    small: &Gray,
    glint_list: &[GlintObs],
    coarse: [f64; 2],
    cfg: &PupilConfig,
) -> Result<(Ellipse, f64, [f64; 2]), String> {
    let o = [origin[0] as f64, origin[1] as f64];
    let local = [coarse[0] - o[0], coarse[1] - o[1]];
    let glints: Vec<GlintObs> = glint_list
        .iter()
        .map(|g| GlintObs {
            x: g.x - o[0],
            y: g.y - o[1],
            area_px: g.area_px,
        })
        .collect();
    let (mut e, confidence, centre) = refine_local(filled, o, small, &glints, local, cfg)?;
    e.cx += o[0];
    e.cy += o[1];
    Ok((e, confidence, [centre[0] + o[0], centre[1] + o[1]]))
}

/// [`refine`] in the pixels of the crop `filled`, whose pixel (0, 0) is the image's
/// `o` (positions in the messages are the image's).
fn refine_local(
    filled: &Gray,
    o: [f64; 2],
    small: &Gray,
    glint_list: &[GlintObs],
    coarse: [f64; 2],
    cfg: &PupilConfig,
) -> Result<(Ellipse, f64, [f64; 2]), String> {
    // The crop: its size bounds the boxes below as the image's did.
    let img = filled;
    let at_image = |p: [f64; 2]| [p[0] + o[0], p[1] + o[1]];
    let coarse_image = at_image(coarse);
    let f = cfg.coarse_scale.max(1);
    // Refine: the connected dark region around the coarse centre (glints
    // filled in), its centroid and equivalent radius. The blurred image is needed
    // only as far as the region can grow (the rest of a 400x400 frame is skin).
    let region = cfg.max_radius_px * 1.2;
    let full = blurred_reach(cfg);
    // The box within `reach` of the coarse centre.
    let boxed = |reach: f64| {
        [
            (coarse[0] - reach).max(0.0) as usize,
            (coarse[1] - reach).max(0.0) as usize,
            ((coarse[0] + reach).max(0.0) as usize + 1).min(img.width),
            ((coarse[1] + reach).max(0.0) as usize + 1).min(img.height),
        ]
    };
    // The blurred image, first of the disc at the coarse centre only.
    let mut sm = Gray::zeros(img.width, img.height);
    let disc_r = cfg.min_radius_px * 0.75;
    filled.blur_box_into(1.0, boxed(disc_r + 1.0), &mut sm);
    // The pupil's brightness: median and robust spread of the disc at the coarse centre.
    let mut disc = ring_values(&sm, coarse, 0.0, disc_r);
    let d0 = percentile(&mut disc, 0.5);
    // The surround's brightness from the downscaled image (its ring reaches 1.8 times
    // the largest pupil radius out).
    let to_small = |v: f64| (v + 0.5) / f as f64 - 0.5;
    let coarse_small = [to_small(coarse_image[0]), to_small(coarse_image[1])];
    let d1 = img_percentile_ring(small, coarse_small, 0.0, region * 1.5 / f as f64, 0.6);
    if d1 - d0 <= 0.04 || d1.is_nan() || d0.is_nan() {
        return Err(format!(
            "blob at {coarse_image:?} is not darker than its surround ({d0:.3} vs {d1:.3})"
        ));
    }
    // The pupil's own spread (noise and texture) bounds how far above its median the
    // region may grow: a dark iris, or the lid's shadow beyond it, often lies below a
    // quarter of the way to the skin.
    let sigma = mad_sigma(&mut disc, d0);
    let dark_thr = d0 + (0.25 * (d1 - d0)).min((5.0 * sigma).max(0.05));
    // The blurred box: as far as the downscaled image's dark region suggests, with room
    // for the edge window, and the whole reach when the region grows to its limit there
    // (the result is then the same as with the whole reach from the start).
    let mut reach = dark_reach(small, coarse_small, region / f as f64, dark_thr as f32)
        .map_or(full, |r| ((r + 2.0) * f as f64 * 1.3 + 10.0).min(full));
    let whole = boxed(full);
    let mut blurred = boxed(reach);
    filled.blur_box_into(1.0, blurred, &mut sm);
    let found = loop {
        let cap = (reach - 4.0).min(region);
        match dark_region(&sm, coarse, cfg.min_radius_px, cap, dark_thr as f32) {
            Some(d) if d.capped && reach < full => {
                reach = full;
                blurred = whole;
                filled.blur_box_into(1.0, whole, &mut sm);
            }
            found => break found,
        }
    };
    let Some(DarkRegion {
        centre,
        r0,
        moments: prior,
        ..
    }) = found
    else {
        return Err(format!("no dark region at {coarse_image:?}"));
    };
    if prior.b < cfg.min_radius_px * 0.8 || prior.a > 4.5 * prior.b {
        return Err(format!(
            "dark region at {:?} is not pupil-shaped ({:.1} x {:.1} px)",
            at_image(centre),
            prior.a,
            prior.b
        ));
    }
    if r0 < cfg.min_radius_px * 0.5 {
        return Err(format!(
            "dark region at {:?} too small (radius {r0:.1} px)",
            at_image(centre)
        ));
    }
    let dark_thr = d0 + (0.3 * (d1 - d0)).min((6.0 * sigma).max(0.06));
    let min_step = (0.1 * (d1 - d0)).max(5.0 * sigma);
    // Edges with sub-pixel positions in a window around the coarse centre, as far as
    // the region's moment ellipse reaches (edges farther out are rejected below) and
    // inside the blurred box.
    let roi = cfg.max_radius_px * 1.3;
    let reach = 1.3 * prior.a + 2.0;
    let lo = |c: f64, cc: f64, b: usize| ((c - reach).max(cc - roi).max(1.0) as usize).max(b + 3);
    let hi = |c: f64, cc: f64, b: usize, n: usize| {
        (((c + reach).min(cc + roi)).max(0.0) as usize)
            .min(n - 2)
            .min(b.saturating_sub(4))
    };
    let [bx0, by0, bx1, by1] = whole;
    let (x0, x1) = (
        lo(centre[0], coarse[0], bx0),
        hi(centre[0], coarse[0], bx1, img.width),
    );
    let (y0, y1) = (
        lo(centre[1], coarse[1], by0),
        hi(centre[1], coarse[1], by1, img.height),
    );
    if x1 <= x0 + 4 || y1 <= y0 + 4 {
        return Err("blob at the image border".into());
    }
    // The gradients read the blurred image from 3 px before the window to 3 px after.
    let inside =
        |b: [usize; 4]| b[0] + 3 <= x0 && b[1] + 3 <= y0 && x1 + 4 <= b[2] && y1 + 4 <= b[3];
    if !inside(blurred) {
        filled.blur_box_into(1.0, [x0 - 3, y0 - 3, x1 + 4, y1 + 4], &mut sm);
    }
    let grad = sm.gradients_box(x0 - 2, y0 - 2, x1 + 3, y1 + 3);
    let (ggx, ggy, gmag) = grad.parts();
    let gw = grad.width;
    let mut nms: Vec<bool> = Vec::new();
    let mut pts: Vec<[f64; 2]> = Vec::new();
    // Edge points this near a glint (squared: its equivalent radius and 3 px) are its rim.
    let near_glint: Vec<(f64, f64, f64)> = glint_list
        .iter()
        .map(|g| (g.x, g.y, ((g.area_px as f64).sqrt() + 3.0).powi(2)))
        .collect();
    let (ca, sa) = (prior.angle_rad.cos(), prior.angle_rad.sin());
    let (ia, ib) = (1.0 / prior.a, 1.0 / prior.b.max(1.0));
    // The sub-pixel offset moves an edge at most half a pixel, so a pixel whose own
    // position is this far outside the band around the prior ellipse cannot pass.
    let slack = 0.5 * ia.max(ib);
    let (rho_lo, rho_hi) = ((0.75 - slack).max(0.0).powi(2), (1.3 + slack).powi(2));
    // Along a row, rho^2 = qa dx^2 + qb dx + qc: only the pixels between the outer
    // ellipse's crossings and outside the inner one's are tested (a pixel's margin on
    // each side; the test below decides).
    let qa = (ca * ia).powi(2) + (sa * ib).powi(2);
    let roots = |qb: f64, qc: f64| {
        let disc = qb * qb - 4.0 * qa * qc;
        (disc >= 0.0).then(|| {
            let r = disc.sqrt();
            ((-qb - r) / (2.0 * qa), (-qb + r) / (2.0 * qa))
        })
    };
    for y in y0..=y1 {
        let dy = y as f64 - centre[1];
        let qb = 2.0 * dy * ca * sa * (ia * ia - ib * ib);
        let qc = dy * dy * ((sa * ia).powi(2) + (ca * ib).powi(2));
        let Some((o1, o2)) = roots(qb, qc - rho_hi) else {
            continue;
        };
        let at = |d: f64| (centre[0] + d).clamp(x0 as f64 - 1.0, x1 as f64 + 1.0);
        let (xa, xb) = (at(o1 - 1.0).ceil() as usize, at(o2 + 1.0).floor() as usize);
        let (xa, xb) = (xa.max(x0), xb.min(x1));
        // The inner ellipse's pixels, less the margin, are skipped.
        let (skip_lo, skip_hi) = match roots(qb, qc - rho_lo) {
            Some((i1, i2)) => (at(i1 + 1.0).ceil() as usize, at(i2 - 1.0).floor() as usize),
            None => (1, 0),
        };
        let (left, right) = if skip_lo <= skip_hi {
            (xa..skip_lo.min(xb + 1), (skip_hi + 1).max(xa)..xb + 1)
        } else {
            (xa..xb + 1, 0..0)
        };
        // Non-maximum suppression for the whole run first (it vectorises); most pixels
        // of the band are not maxima along their gradient.
        // The row's first index in the gradients' arrays (the pixel at `x` is at
        // `row + x - grad.x0`; the window lies 2 px inside the box, so `x > grad.x0`).
        let row = (y - grad.y0) * gw;
        for run in [left, right] {
            if run.is_empty() {
                continue;
            }
            nms.resize(run.len(), false);
            let from = [(run.start as f64 - centre[0]) as f32, dy as f32];
            suppress(grad.parts(), gw, row + run.start - grad.x0, from, &mut nms);
            for (x, _) in run.zip(&nms).filter(|(_, &keep)| keep) {
                let dx = x as f64 - centre[0];
                let (u, v) = ((dx * ca + dy * sa) * ia, (-dx * sa + dy * ca) * ib);
                let rho2 = u * u + v * v;
                if rho2 < rho_lo || rho2 > rho_hi {
                    continue;
                }
                let i = row + x - grad.x0;
                let m0 = gmag[i];
                let (ux, uy) = ((ggx[i] / m0) as f64, (ggy[i] / m0) as f64);
                // The parabola through the three magnitudes (here and at the pixels nearest
                // a step along and against the gradient) for the sub-pixel position.
                let near = |tx: f64, ty: f64| {
                    let (dx, dy) = (step(tx as f32) as isize, step(ty as f32) as isize);
                    gmag[(i as isize + dy * gw as isize + dx) as usize] as f64
                };
                let (mp, mn) = (near(ux, uy), near(-ux, -uy));
                let denom = mn - 2.0 * m0 as f64 + mp;
                let off = if denom.abs() > 1e-12 {
                    (0.5 * (mn - mp) / denom).clamp(-0.5, 0.5)
                } else {
                    0.0
                };
                let (px, py) = (x as f64 + off * ux, y as f64 + off * uy);
                // Radius within range, gradient pointing away from the centre,
                // the dark pupil on the inner side and brighter iris outside.
                let (dx, dy) = (px - centre[0], py - centre[1]);
                let r = (dx * dx + dy * dy).sqrt();
                // Near the outline of the dark region's moment ellipse.
                let (u, v) = ((dx * ca + dy * sa) * ia, (-dx * sa + dy * ca) * ib);
                let rho = (u * u + v * v).sqrt();
                if !(0.75..=1.3).contains(&rho) {
                    continue;
                }
                if (ux * dx + uy * dy) < 0.5 * r {
                    continue;
                }
                let inside = filled.sample(px - 2.5 * ux, py - 2.5 * uy) as f64;
                let outside = filled.sample(px + 2.5 * ux, py + 2.5 * uy) as f64;
                // Where the pupil borders a dark iris or lid shadow the far side is not
                // above the threshold: a clear step up from the pupil's level counts too.
                if inside > dark_thr || (outside < dark_thr && outside - inside < min_step) {
                    continue;
                }
                if near_glint
                    .iter()
                    .any(|&(gx, gy, r2)| (gx - px).powi(2) + (gy - py).powi(2) < r2)
                {
                    continue;
                }
                pts.push([px, py]);
            }
        }
    }
    innermost_edges(&mut pts, centre, 128, 2.0);
    if pts.len() < 8 {
        return Err(format!(
            "only {} pupil edge points around {coarse_image:?}",
            pts.len()
        ));
    }
    // RANSAC over 5-point fits, then a refit on the inliers.
    let mut rng = Rng::new(pts.len() as u64);
    let mut best: Option<(Conic, usize)> = None;
    // Draws stop once an all-inlier sample has come up with probability 0.999 at the
    // best model's inlier share (the standard adaptive stop), after at least 80.
    let mut needed = cfg.ransac_iterations;
    let mut k = 0;
    let (xs, ys): (Vec<f64>, Vec<f64>) = pts.iter().map(|p| (p[0], p[1])).unzip();
    while k < needed.min(cfg.ransac_iterations) {
        k += 1;
        let sample: [[f64; 2]; 5] =
            std::array::from_fn(|_| pts[(rng.next_u64() % pts.len() as u64) as usize]);
        let Some(c) = through_five(&sample) else {
            continue;
        };
        let Some((ex, ey, ea, eb)) = c.centre_axes() else {
            continue;
        };
        if ea > r0 * 2.2
            || eb < r0 * 0.4
            || ea / eb > 4.5
            || (ex - centre[0]).hypot(ey - centre[1]) > 0.6 * r0
        {
            continue;
        }
        let beat = best.as_ref().map_or(0, |b| b.1);
        let count = count_within(&c, &xs, &ys, cfg.inlier_px, beat);
        if count > beat || best.is_none() {
            best = Some((c, count));
            // An all-inlier share of 1 gives ln 0 = -inf and 0 draws, of 0 gives -inf
            // and a saturating 0: both leave the minimum.
            let all_inliers = (count as f64 / pts.len() as f64).powi(5);
            needed = ((1e-3f64.ln() / (1.0 - all_inliers).ln()).ceil() as usize).max(80);
        }
    }
    let mut inliers: Vec<[f64; 2]> = match &best {
        Some((c, _)) => pts
            .iter()
            .copied()
            .filter(|p| c.within(p[0], p[1], cfg.inlier_px))
            .collect(),
        None => Vec::new(),
    };
    let mut ellipse = None;
    for _ in 0..2 {
        let Some(c) = fit(&inliers) else { break };
        let Some(e) = c.to_ellipse() else { break };
        ellipse = Some(e);
        inliers = pts
            .iter()
            .copied()
            .filter(|p| c.within(p[0], p[1], cfg.inlier_px))
            .collect();
    }
    let Some(e) = ellipse else {
        return Err("no ellipse fits the edges".into());
    };
    // A pupil more than about half hidden by a lid: its visible edge is an arc closed by
    // the lid's nearly straight margin, and an ellipse through both is not the pupil.
    // Reported as none rather than as a wrong ellipse.
    let straight = straight_share(&inliers, 1.0, &mut rng);
    if straight > 0.38 {
        return Err(format!(
            "pupil cut by a lid ({:.0} % of its edge on one line)",
            straight * 100.0
        ));
    }
    // Confidence: how much of the outline has edge support, as the share of arcs of
    // about 3 px whose stretch of the ellipse holds an inlier (a count of inliers
    // over the perimeter is lower on diagonal stretches, where the pixel grid gives
    // fewer edge pixels per unit of length, and than an arc with points on it).
    let perimeter =
        std::f64::consts::PI * (3.0 * (e.a + e.b) - ((3.0 * e.a + e.b) * (e.a + 3.0 * e.b)).sqrt());
    let support = arc_support(&e, &inliers, (perimeter / 3.0).clamp(16.0, 128.0) as usize);
    let confidence = if e.a <= cfg.max_radius_px * 1.3 && e.b >= cfg.min_radius_px * 0.4 {
        support
    } else {
        0.0
    };
    if confidence < cfg.min_confidence {
        return Err(format!(
            "confidence {confidence:.2} below {}",
            cfg.min_confidence
        ));
    }
    Ok((e, confidence, centre))
}

/// Whether each pixel of a run of a gradients' box, from index `start` of its arrays
/// (`width` wide) on, has a magnitude of at least 0.01 and is a maximum along its
/// gradient: not below the magnitude of the pixel nearest a step along it, above that of
/// the pixel nearest a step against it; and whether its gradient points away from the
/// centre enough for the edge loop's own test (below) to pass. The run lies at least a
/// pixel inside the box; `from` is its first pixel's offset from the centre.
fn suppress(
    (gx, gy, mag): (&[f32], &[f32], &[f32]),
    width: usize,
    start: usize,
    from: [f32; 2],
    keep: &mut [bool],
) {
    crate::wide::with_avx2(
        #[inline(always)]
        || {
            // The nine pixels about each, as runs of the rows above, at and below (no
            // gathers), and the pair picked by selects, so that the loop vectorises.
            let n = keep.len();
            debug_assert!(
                start > width && start + n + width < mag.len(),
                "suppress: a run of {n} from {start} not a pixel inside a box {width} wide"
            );
            let row = |dy: isize, dx: isize| {
                let o = (start as isize + dy * width as isize + dx) as usize;
                &mag[o..o + n]
            };
            let rows = [-1, 0, 1].map(|dy| [-1, 0, 1].map(|dx| row(dy, dx)));
            let (gx, gy) = (&gx[start..start + n], &gy[start..start + n]);
            // [`step`] as weights of the offsets -1, 0 and 1 (one of them 1).
            let weights = |t: f32| {
                let (up, down) = step_sides(t);
                [
                    down as u8 as f32,
                    (!up & !down) as u8 as f32,
                    up as u8 as f32,
                ]
            };
            // The magnitude at the offsets the weights pick: exactly that value, the others
            // times zero (magnitudes are finite).
            let pick = |k: usize, wx: [f32; 3], wy: [f32; 3]| {
                let mut v = 0.0f32;
                for (r, &a) in rows.iter().zip(&wy) {
                    for (c, &b) in r.iter().zip(&wx) {
                        v += a * b * c[k];
                    }
                }
                v
            };
            for (k, keep) in keep.iter_mut().enumerate() {
                let m0 = rows[1][1][k];
                let (ux, uy) = (gx[k] / m0, gy[k] / m0);
                let mp = pick(k, weights(ux), weights(uy));
                let mn = pick(k, weights(-ux), weights(-uy));
                // (`as i32` first: a conversion of a usize to f32 does not vectorise.)
                let d = [from[0] + k as i32 as f32, from[1]];
                let out = may_point_out([gx[k], gy[k]], m0, d);
                *keep = (m0 >= 0.01) & (m0 >= mp) & (m0 > mn) & out;
            }
        },
    )
}

/// Whether an edge pixel at offset `d` from the centre, its gradient `g` of magnitude
/// `m`, can pass the edge loop's outward test: of its sub-pixel position p (within half
/// a pixel of it along the unit gradient u), u . (p - c) >= |p - c| / 2. That needs
/// u . d >= |d| / 2 - 3/4; tested with a quarter pixel to spare.
#[inline(always)]
fn may_point_out(g: [f32; 2], m: f32, d: [f32; 2]) -> bool {
    let r = (d[0] * d[0] + d[1] * d[1]).sqrt();
    g[0] * d[0] + g[1] * d[1] >= m * (0.5 * r - 1.0)
}

/// The offset, -1, 0 or 1, from a pixel to the pixel nearest a step `t` (at most 1) from
/// it along an axis: `(x + t).round() - x`, half up.
#[inline(always)]
fn step(t: f32) -> i32 {
    let (up, down) = step_sides(t);
    up as i32 - down as i32
}

/// Whether [`step`] is 1 and whether it is -1 (as weights of the offsets these vectorise,
/// where a comparison of the offset did not).
#[inline(always)]
fn step_sides(t: f32) -> (bool, bool) {
    (t >= 0.5, t < -0.5)
}

/// How many of the points `(xs[i], ys[i])` lie within `tol` of the conic
/// ([`Conic::within`]), counted in blocks of sixteen (which vectorise); the count stops
/// once the misses leave too few points to beat `beat`, and is then at most `beat`.
fn count_within(c: &Conic, xs: &[f64], ys: &[f64], tol: f64, beat: usize) -> usize {
    crate::wide::with_avx2(
        #[inline(always)]
        || {
            let (mut count, mut misses) = (0, 0);
            for (bx, by) in xs.chunks(16).zip(ys.chunks(16)) {
                let mut n = 0;
                for (&x, &y) in bx.iter().zip(by) {
                    n += c.within(x, y, tol) as usize;
                }
                count += n;
                misses += bx.len() - n;
                if xs.len() - misses <= beat {
                    break;
                }
            }
            count
        },
    )
}

/// Keeps, in each of `bins` equal sectors around `centre`, the edge points within `keep`
/// px of the sector's innermost one. Seen from the pupil's centre its edge is the first
/// dark-to-bright step (as in Starburst, Li et al. 2005); the lid margin or the iris's
/// outer rim beyond it, where the iris next to the pupil is dim, pulled fits outwards.
fn innermost_edges(pts: &mut Vec<[f64; 2]>, centre: [f64; 2], bins: usize, keep: f64) {
    let tau = std::f64::consts::TAU;
    let sector = |p: &[f64; 2]| {
        let t = (p[1] - centre[1]).atan2(p[0] - centre[0]).rem_euclid(tau);
        ((t / tau * bins as f64) as usize).min(bins - 1)
    };
    let radius = |p: &[f64; 2]| (p[0] - centre[0]).hypot(p[1] - centre[1]);
    // Each point's sector and radius, once (two library calls a point).
    let polar: Vec<(usize, f64)> = pts.iter().map(|p| (sector(p), radius(p))).collect();
    let mut inner = vec![f64::INFINITY; bins];
    for &(s, r) in &polar {
        inner[s] = inner[s].min(r);
    }
    let mut k = polar.iter();
    pts.retain(|_| k.next().is_some_and(|&(s, r)| r <= inner[s] + keep));
}

/// The largest share of `pts` within `tol` px of one line (RANSAC over point pairs).
fn straight_share(pts: &[[f64; 2]], tol: f64, rng: &mut Rng) -> f64 {
    if pts.len() < 10 {
        return 0.0;
    }
    let n = pts.len() as u64;
    let mut best = 0usize;
    for _ in 0..100 {
        let p = pts[(rng.next_u64() % n) as usize];
        let q = pts[(rng.next_u64() % n) as usize];
        let (dx, dy) = (q[0] - p[0], q[1] - p[1]);
        let len = dx.hypot(dy);
        if len < 8.0 {
            continue;
        }
        let (nx, ny) = (-dy / len, dx / len);
        let on = crate::wide::with_avx2(
            #[inline(always)]
            || {
                pts.iter()
                    .map(|r| (((r[0] - p[0]) * nx + (r[1] - p[1]) * ny).abs() < tol) as usize)
                    .sum::<usize>()
            },
        );
        best = best.max(on);
    }
    best as f64 / pts.len() as f64
}

/// The share of `bins` equal steps of the ellipse's parametric angle that hold at
/// least one of `pts`.
fn arc_support(e: &Ellipse, pts: &[[f64; 2]], bins: usize) -> f64 {
    let bins = bins.max(1);
    let (ca, sa) = (e.angle_rad.cos(), e.angle_rad.sin());
    let mut hit = vec![false; bins];
    for p in pts {
        let (dx, dy) = (p[0] - e.cx, p[1] - e.cy);
        let u = (dx * ca + dy * sa) / e.a.max(1e-9);
        let v = (-dx * sa + dy * ca) / e.b.max(1e-9);
        let t = v.atan2(u).rem_euclid(std::f64::consts::TAU);
        hit[((t / std::f64::consts::TAU * bins as f64) as usize).min(bins - 1)] = true;
    }
    hit.iter().filter(|&&h| h).count() as f64 / bins as f64
}

/// [`detect`] on each image (a frame's four near-eye images), spread over the CPU's cores:
/// the images are independent, and a gaze estimate waits for the slowest.
pub fn detect_all(images: &[Gray], cfg: &PupilConfig) -> Vec<PupilObs> {
    // Asked once: the standard library reads the cgroup's quota files each time (a
    // twentieth of a gaze estimate).
    static CORES: std::sync::OnceLock<usize> = std::sync::OnceLock::new();
    let cores = *CORES.get_or_init(|| {
        std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1)
    });
    let threads = cores.min(images.len());
    if threads <= 1 {
        return images.iter().map(|g| detect(g, cfg)).collect();
    }
    // The images are handed out one at a time: a helper thread that starts late (a
    // busy core) then takes fewer, rather than holding back a fixed share.
    let next = std::sync::atomic::AtomicUsize::new(0);
    let slots: Vec<std::sync::OnceLock<PupilObs>> =
        images.iter().map(|_| std::sync::OnceLock::new()).collect();
    let work = || loop {
        let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let Some(g) = images.get(i) else { break };
        let _ = slots[i].set(detect(g, cfg));
    };
    std::thread::scope(|s| {
        let helpers: Vec<_> = (1..threads).map(|_| s.spawn(work)).collect();
        work();
        for h in helpers {
            if let Err(e) = h.join() {
                std::panic::resume_unwind(e);
            }
        }
    });
    slots
        .into_iter()
        .map(|o| o.into_inner().expect("every image is detected once"))
        .collect()
}

/// The 4-connected region darker than `thr` grown from the darkest pixel
/// within `seed_r` of `c` (and at most `max_r` from it), through pixels whose 2-px
/// cross is dark too. It reads `img` within `max_r + 2` of `c`.
fn dark_region(img: &Gray, c: [f64; 2], seed_r: f64, max_r: f64, thr: f32) -> Option<DarkRegion> {
    let (w, h) = (img.width, img.height);
    let mut seed = None;
    let mut best = f32::INFINITY;
    let r = seed_r.ceil() as isize;
    for dy in -r..=r {
        for dx in -r..=r {
            if ((dx * dx + dy * dy) as f64).sqrt() > seed_r {
                continue;
            }
            let (x, y) = (c[0].round() as isize + dx, c[1].round() as isize + dy);
            if x >= 0 && y >= 0 && (x as usize) < w && (y as usize) < h {
                let v = img.at(x as usize, y as usize);
                if v < best {
                    best = v;
                    seed = Some((x as usize, y as usize));
                }
            }
        }
    }
    let (sx0, sy0) = seed?;
    if best >= thr {
        return None;
    }
    // Visited pixels, in the box of side 2 max_r around `c` that the region cannot leave.
    let reach = max_r.max(seed_r).ceil() as usize + 1;
    // Along one axis: the box's first pixel and its length (at least one).
    let span = |c: f64, n: usize| {
        let ci = c.round().max(0.0) as usize;
        let o = ci.saturating_sub(reach);
        (o, (ci + reach + 1).min(n).max(o + 1) - o)
    };
    let ((ox, vw), (oy, vh)) = (span(c[0], w), span(c[1], h));
    let mut g = Grow {
        img,
        thr,
        c,
        r2: max_r * max_r,
        open: vec![0; vw * vh],
        ready: vec![false; vh],
        origin: (ox, oy),
        open_width: vw,
    };
    g.prepare(sy0);
    let at = g.index(sx0, sy0);
    g.open[at] = 0;
    // A scanline fill: the 4-connected region is found a row's run at a time. The seed
    // is in the region whatever its cross; the runs beside a run are found from it.
    let mut stack = vec![g.run(sx0, sy0)];
    // The moments' sums, of whole numbers, exactly in u64 (as they were in f64, whatever
    // the order, below 2^53).
    let (mut sx, mut sy, mut n) = (0u64, 0u64, 0u64);
    let (mut sxx, mut syy, mut sxy) = (0u64, 0u64, 0u64);
    let mut capped = false;
    while let Some((y, a, b)) = stack.pop() {
        let (yu, len) = (y as u64, (b - a + 1) as u64);
        let (a1, b1) = (a as u64, b as u64);
        let sum_x = (a1 + b1) * len / 2;
        let sq = |m: u64| m * (m + 1) * (2 * m + 1) / 6;
        let sum_xx = sq(b1) - if a1 > 0 { sq(a1 - 1) } else { 0 };
        n += len;
        sx += sum_x;
        sy += yu * len;
        sxx += sum_xx;
        syy += yu * yu * len;
        sxy += yu * sum_x;
        // Growth stops at `max_r` when a neighbour in the image lies beyond it: left and
        // right of the run, or above and below it (farthest at the run's ends).
        capped |= (a > 0 && g.beyond(a - 1, y)) || (b + 1 < w && g.beyond(b + 1, y));
        for ny in [y.wrapping_sub(1), y + 1] {
            if ny >= h {
                continue;
            }
            capped |= g.beyond(a, ny) || g.beyond(b, ny);
            g.prepare(ny);
            let mut x = a;
            while x <= b {
                if g.joins(x, ny) {
                    let r = g.run(x, ny);
                    x = r.2 + 2;
                    stack.push(r);
                } else {
                    x += 1;
                }
            }
        }
    }
    let (sx, sy, n) = (sx as f64, sy as f64, n as f64);
    let (sxx, syy, sxy) = (sxx as f64, syy as f64, sxy as f64);
    // The region's second moments give its ellipse (for a filled ellipse
    // the variance along an axis is a^2 / 4); the erosion took about 2 px off.
    let (mx, my) = (sx / n, sy / n);
    let (vxx, vyy, vxy) = (sxx / n - mx * mx, syy / n - my * my, sxy / n - mx * my);
    let tr = vxx + vyy;
    let disc = (0.25 * tr * tr - (vxx * vyy - vxy * vxy)).max(0.0).sqrt();
    let (l1, l2) = (0.5 * tr + disc, (0.5 * tr - disc).max(0.0));
    let moments = Ellipse {
        cx: mx,
        cy: my,
        a: 2.0 * l1.sqrt() + 2.0,
        b: 2.0 * l2.sqrt() + 2.0,
        angle_rad: 0.5 * (2.0 * vxy).atan2(vxx - vyy),
    };
    let r0 = (n / std::f64::consts::PI).sqrt() + 2.0;
    Some(DarkRegion {
        centre: [mx, my],
        r0,
        moments,
        capped,
    })
}

/// The growth of [`dark_region`]: which pixels of `img` join the region.
struct Grow<'a> {
    img: &'a Gray,
    thr: f32,
    /// The centre and the squared radius that the region stays within.
    c: [f64; 2],
    r2: f64,
    /// Over a box from `origin`, `open_width` wide: 1 for a pixel that may join (dark, its
    /// 2-px cross dark too) and is not in yet, else 0; a row is worked out when the growth
    /// first reaches it (`ready`).
    open: Vec<u8>,
    ready: Vec<bool>,
    origin: (usize, usize),
    open_width: usize,
}

impl Grow<'_> {
    /// The index in `open` of pixel `(x, y)`, which lies in its box: the pixels tested
    /// are the seed's and its region's 4-neighbours, within `reach` of the centre.
    #[inline(always)]
    fn index(&self, x: usize, y: usize) -> usize {
        (y - self.origin.1) * self.open_width + (x - self.origin.0)
    }

    /// Whether pixel `(x, y)` lies beyond the radius.
    #[inline(always)]
    fn beyond(&self, x: usize, y: usize) -> bool {
        (x as f64 - self.c[0]).powi(2) + (y as f64 - self.c[1]).powi(2) > self.r2
    }

    /// Works out row `y`'s open pixels (once): those darker than the threshold whose
    /// pixels 2 px left, right, above and below are too, or off the image.
    fn prepare(&mut self, y: usize) {
        let k = y - self.origin.1;
        if self.ready[k] {
            return;
        }
        self.ready[k] = true;
        crate::wide::with_avx2(
            #[inline(always)]
            || self.prepare_row(y),
        )
    }

    #[inline(always)]
    fn prepare_row(&mut self, y: usize) {
        let (w, h, thr) = (self.img.width, self.img.height, self.thr);
        let (x0, vw) = (self.origin.0, self.open_width);
        let row = |y: usize| &self.img.data[y * w..(y + 1) * w];
        // A row off the image counts as dark: the pixel's own row stands in for it (its
        // own test is in the conjunction anyway). A column off it counts as dark too.
        let (mid, up, down) = (
            row(y),
            row(if y >= 2 { y - 2 } else { y }),
            row(if y + 2 < h { y + 2 } else { y }),
        );
        let out = &mut self.open[(y - self.origin.1) * vw..][..vw];
        let dark = |x: usize| mid[x] < thr && up[x] < thr && down[x] < thr;
        let side = |x: usize, d: isize| {
            let s = x as isize + d;
            s < 0 || s >= w as isize || mid[s as usize] < thr
        };
        // Columns 2 px inside the image, whose neighbours are all in it, at once.
        let (a, b) = (x0.max(2).min(x0 + vw), (x0 + vw).min(w.saturating_sub(2)));
        for x in (x0..a).chain(b.max(a)..x0 + vw) {
            out[x - x0] = (dark(x) && side(x, -2) && side(x, 2)) as u8;
        }
        if a < b {
            let cells = out[a - x0..b - x0]
                .iter_mut()
                .zip(&mid[a..b])
                .zip(&mid[a - 2..b - 2])
                .zip(&mid[a + 2..b + 2])
                .zip(up[a..b].iter().zip(&down[a..b]));
            for ((((o, &m), &l), &r), (&u, &d)) in cells {
                *o = ((m < thr) & (l < thr) & (r < thr) & (u < thr) & (d < thr)) as u8;
            }
        }
    }

    /// Whether pixel `(x, y)` (in the image, its row prepared) joins, and it is then
    /// marked: not yet in, dark, its 2-px cross dark too (so that thin dark lashes and lid
    /// shadows do not join the pupil), and within the radius.
    #[inline(always)]
    fn joins(&mut self, x: usize, y: usize) -> bool {
        let i = self.index(x, y);
        let ok = self.open[i] != 0 && !self.beyond(x, y);
        if ok {
            self.open[i] = 0;
        }
        ok
    }

    /// The run of row `y` (prepared) through pixel `x` (already in): its row, first and
    /// last pixel.
    #[inline(always)]
    fn run(&mut self, x: usize, y: usize) -> (usize, usize, usize) {
        let (mut a, mut b) = (x, x);
        while a > 0 && self.joins(a - 1, y) {
            a -= 1;
        }
        while b + 1 < self.img.width && self.joins(b + 1, y) {
            b += 1;
        }
        (y, a, b)
    }
}

/// The 4-connected neighbours of pixel `(x, y)` inside a `w` x `h` image.
#[inline]
fn neighbours(x: usize, y: usize, w: usize, h: usize) -> impl Iterator<Item = (usize, usize)> {
    [
        (x.wrapping_sub(1), y),
        (x + 1, y),
        (x, y.wrapping_sub(1)),
        (x, y + 1),
    ]
    .into_iter()
    .filter(move |&(nx, ny)| nx < w && ny < h)
}

/// What [`dark_region`] finds.
struct DarkRegion {
    /// The centroid.
    centre: [f64; 2],
    /// The equivalent radius.
    r0: f64,
    /// The ellipse of the region's second moments.
    moments: Ellipse,
    /// Whether growth stopped anywhere at `max_r` (a wider limit may give more).
    capped: bool,
}

/// How far (pixels) the 4-connected region of `img` darker than `thr` around `c`
/// reaches from it, up to `max_r`; `None` when `c`'s pixel is not dark. A cheap
/// estimate on the downscaled image of the full-resolution region's size.
fn dark_reach(img: &Gray, c: [f64; 2], max_r: f64, thr: f32) -> Option<f64> {
    let (w, h) = (img.width, img.height);
    let (cx, cy) = (round(c[0]), round(c[1]));
    if cx < 0 || cy < 0 || cx as usize >= w || cy as usize >= h {
        return None;
    }
    let start = cy as usize * w + cx as usize;
    if img.data[start] >= thr {
        return None;
    }
    let mut seen = vec![false; w * h];
    seen[start] = true;
    let mut stack = vec![start];
    let mut far2 = 0.0f64;
    while let Some(i) = stack.pop() {
        let (x, y) = (i % w, i / w);
        far2 = far2.max((x as f64 - c[0]).powi(2) + (y as f64 - c[1]).powi(2));
        for (nx, ny) in neighbours(x, y, w, h) {
            let j = ny * w + nx;
            let d2 = (nx as f64 - c[0]).powi(2) + (ny as f64 - c[1]).powi(2);
            if !seen[j] && d2 <= max_r * max_r && img.data[j] < thr {
                seen[j] = true;
                stack.push(j);
            }
        }
    }
    Some(far2.sqrt())
}

/// 1.4826 times the median absolute deviation of `v` from `median`: a robust standard
/// deviation. Reorders `v`.
fn mad_sigma(v: &mut [f64], median: f64) -> f64 {
    for x in v.iter_mut() {
        *x = (*x - median).abs();
    }
    1.4826 * percentile(v, 0.5)
}

/// Calls `visit` with each run of a row of `img` whose pixels lie at distances
/// `r0..=r1` from `c` (rounded to a pixel), rows top to bottom, runs left to right.
fn ring_runs(img: &Gray, c: [f64; 2], r0: f64, r1: f64, mut visit: impl FnMut(&[f32])) {
    let r1i = r1.ceil() as isize;
    let (lo, hi) = (r0.max(0.0).powi(2), r1 * r1);
    let (cx, cy) = (c[0].round() as isize, c[1].round() as isize);
    for dy in -r1i..=r1i {
        let y = cy + dy;
        if y < 0 || y as usize >= img.height {
            continue;
        }
        let row = &img.data[y as usize * img.width..(y as usize + 1) * img.width];
        // The row's offsets within the ring: |dx| from `inner` to `outer`, the same
        // pixels as the test `lo <= dx^2 + dy^2 <= hi` on each.
        let within = |dx: isize| (dx * dx + dy * dy) as f64 <= hi;
        let mut outer = (hi - (dy * dy) as f64).max(0.0).sqrt() as isize;
        while outer >= 0 && !within(outer) {
            outer -= 1;
        }
        while within(outer + 1) {
            outer += 1;
        }
        let beyond_lo = |dx: isize| (dx * dx + dy * dy) as f64 >= lo;
        let mut inner = 0;
        while inner <= outer && !beyond_lo(inner) {
            inner += 1;
        }
        if outer < 0 || inner > outer {
            continue;
        }
        let mut take = |a: isize, b: isize| {
            let (a, b) = ((cx + a).max(0), (cx + b).min(img.width as isize - 1));
            if a <= b {
                visit(&row[a as usize..=b as usize]);
            }
        };
        if inner == 0 {
            take(-outer, outer);
        } else {
            take(-outer, -inner);
            take(inner, outer);
        }
    }
}

/// The pixels of `img` at distances `r0..=r1` from `c` (rounded to a pixel).
fn ring_values(img: &Gray, c: [f64; 2], r0: f64, r1: f64) -> Vec<f64> {
    let mut v = Vec::new();
    ring_runs(img, c, r0, r1, |run| {
        v.extend(run.iter().map(|&p| p as f64))
    });
    v
}

/// The `q` quantile of `v` (0 when empty), by selection. Reorders `v`.
fn percentile(v: &mut [f64], q: f64) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    *v.select_nth_unstable_by(quantile_rank(v.len(), q), f64::total_cmp)
        .1
}

/// [`percentile`] of [`ring_values`]: the same value, selected among the pixels' `f32`
/// values as integers in the order of `f32::total_cmp` (integer comparisons, and no
/// `f64` copy).
fn img_percentile_ring(img: &Gray, c: [f64; 2], r0: f64, r1: f64, q: f64) -> f64 {
    key_percentile(&mut ring_keys(img, c, r0, r1), q)
}

/// The ring's pixels ([`ring_runs`]) as [`total_order_key`]s.
fn ring_keys(img: &Gray, c: [f64; 2], r0: f64, r1: f64) -> Vec<i32> {
    let mut keys: Vec<i32> = Vec::new();
    ring_runs(img, c, r0, r1, |run| {
        keys.extend(run.iter().map(|&v| total_order_key(v)))
    });
    keys
}

/// The rank of the `q` quantile among `n` values (from 0), as the percentiles take it.
fn quantile_rank(n: usize, q: f64) -> usize {
    ((n.max(1) - 1) as f64 * q) as usize
}

/// The `q` quantile of the values whose keys are `keys` (0 when there are none), by
/// selection. Reorders `keys`.
fn key_percentile(keys: &mut [i32], q: f64) -> f64 {
    if keys.is_empty() {
        return 0.0;
    }
    let key = *keys.select_nth_unstable(quantile_rank(keys.len(), q)).1;
    f32::from_bits(flip_negatives(key) as u32) as f64
}

/// `v`'s bits as an integer that orders as `f32::total_cmp` orders the values.
#[inline]
fn total_order_key(v: f32) -> i32 {
    flip_negatives(v.to_bits() as i32)
}

/// The bits of negative values with all but the sign flipped: [`total_order_key`], and
/// its own inverse.
#[inline]
fn flip_negatives(b: i32) -> i32 {
    b ^ (((b >> 31) as u32) >> 1) as i32
}

#[cfg(test)]
mod tests {
    use super::*;

    fn disc_image(cx: f64, cy: f64, r: f64) -> Gray {
        let (w, h) = (200, 160);
        let mut d = vec![0.6f32; w * h];
        for y in 0..h {
            for x in 0..w {
                // Anti-aliased dark disc by 4x4 supersampling.
                let mut c = 0.0;
                for sy in 0..4 {
                    for sx in 0..4 {
                        let (px, py) = (
                            x as f64 + (sx as f64 + 0.5) / 4.0 - 0.5,
                            y as f64 + (sy as f64 + 0.5) / 4.0 - 0.5,
                        );
                        if (px - cx).hypot(py - cy) < r {
                            c += 1.0;
                        }
                    }
                }
                d[y * w + x] = 0.6 - 0.55 * (c / 16.0) as f32;
            }
        }
        Gray::new(w, h, d).expect("size")
    }

    fn arc(cx: f64, cy: f64, r: f64, from: f64, to: f64, n: usize) -> Vec<[f64; 2]> {
        (0..n)
            .map(|k| from + (to - from) * k as f64 / (n - 1) as f64)
            .map(|t| [cx + r * t.cos(), cy + r * t.sin()])
            .collect()
    }

    #[test]
    fn a_blob_stands_out_as_its_ring_median_says() {
        // Noise with bright spots of a few sizes: the count's early answer is the median's.
        let (w, h) = (120, 100);
        let mut rng = Rng::new(11);
        let mut d: Vec<f32> = (0..w * h).map(|_| rng.range(0.3, 0.9) as f32).collect();
        for k in 0..40 {
            let (x, y) = (10 + (k * 37) % 100, 10 + (k * 53) % 80);
            d[y * w + x] = rng.range(0.5, 1.0) as f32;
        }
        let img = Gray::new(w, h, d).unwrap();
        let (mut some, mut none) = (0, 0);
        for k in 0..400 {
            let (x, y) = (
                rng.range(-2.0, w as f64 + 2.0),
                rng.range(-2.0, h as f64 + 2.0),
            );
            let (area, by) = (1 + k % 30, [0.05, 0.2, 0.4][k % 3]);
            let (xi, yi) = (x.round() as isize, y.round() as isize);
            let mut peak = f32::NEG_INFINITY;
            for (px, py) in (-1..=1).flat_map(|dy| (-1..=1).map(move |dx| (xi + dx, yi + dy))) {
                if (0..w as isize).contains(&px) && (0..h as isize).contains(&py) {
                    peak = peak.max(img.at(px as usize, py as usize));
                }
            }
            let r = (area as f64 / std::f64::consts::PI).sqrt();
            let bg = img_percentile_ring(&img, [x, y], r + 2.5, r + 5.0, 0.5);
            let expected = (peak as f64 - bg >= by).then_some((peak as f64, bg));
            let got = standing_out(&img, x, y, area, by);
            assert_eq!(got, expected, "blob at ({x}, {y}), area {area}, by {by}");
            if got.is_some() {
                some += 1;
            } else {
                none += 1;
            }
        }
        assert!(some > 20 && none > 20, "{some} stand out, {none} do not");
    }

    #[test]
    fn suppression_keeps_every_pixel_the_outward_test_may_pass() {
        // Random gradients and offsets from the centre: wherever a sub-pixel shift within
        // half a pixel along the gradient passes the edge loop's test, the bound keeps the
        // pixel; and it drops some pixels.
        let mut rng = Rng::new(5);
        let mut dropped = 0;
        for _ in 0..20_000 {
            let (m, a) = (rng.range(0.01, 2.0), rng.range(-3.2, 3.2));
            let g = [(m * a.cos()) as f32, (m * a.sin()) as f32];
            let m = (g[0] as f64).hypot(g[1] as f64) as f32;
            let d = [rng.range(-90.0, 90.0) as f32, rng.range(-90.0, 90.0) as f32];
            let (ux, uy) = ((g[0] / m) as f64, (g[1] / m) as f64);
            let passes = (0..=20).any(|k| {
                let off = -0.5 + k as f64 * 0.05;
                let (px, py) = (d[0] as f64 + off * ux, d[1] as f64 + off * uy);
                ux * px + uy * py >= 0.5 * px.hypot(py)
            });
            let kept = may_point_out(g, m, d);
            assert!(kept || !passes, "g {g:?}, d {d:?}");
            dropped += !kept as usize;
        }
        assert!(dropped > 5_000, "{dropped} dropped");
    }

    #[test]
    fn vote_offsets_round_half_away_from_zero() {
        // What the transform rounded its offsets with before.
        let cast = |v: f32| (v + 0.5f32.copysign(v)) as i32;
        // Quarters (halves among them, exactly), and values near halves.
        for i in -400..=400 {
            let v = i as f32 * 0.25;
            assert_eq!(round_f32(v), v.round() as i32, "{v}");
            for d in [-1e-4f32, 1e-4] {
                assert_eq!(round_f32(v + d), (v + d).round() as i32, "{}", v + d);
            }
        }
        // Just below a half the addition rounds up, as it did.
        let below = |v: f32| v.next_down();
        for v in [
            below(0.5),
            -below(0.5),
            below(2.5),
            -below(2.5),
            below(-0.5),
        ] {
            assert_eq!(round_f32(v), cast(v), "{v}");
        }
        // NaN (an infinite gradient's direction) as the cast gave it: 0.
        assert_eq!(round_f32(f32::NAN), 0);
        // The transform's own offsets: unit directions times the radii.
        let mut rng = Rng::new(3);
        for _ in 0..10_000 {
            let (u, n) = (
                rng.range(-1.0, 1.0) as f32,
                rng.range(1.0, 40.0).round() as f32,
            );
            assert_eq!(round_f32(u * n), cast(u * n), "{u} * {n}");
        }
        // No panic off the exact range.
        for v in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY, 1e30, -1e30] {
            let _ = round_f32(v);
        }
    }

    #[test]
    fn an_image_of_hundreds_of_bright_dots_keeps_the_glints_that_stand_out_most() {
        // 2 500 dots (a checkerboard or salt noise before the eye): each was filled in and
        // looked up under every other's fill, seconds an image.
        let (w, h) = (400, 400);
        let mut img = Gray::zeros(w, h);
        img.data.iter_mut().for_each(|v| *v = 0.2);
        for gy in (4..h - 4).step_by(8) {
            for gx in (4..w - 4).step_by(8) {
                // The dots on one row above the threshold, brighter from left to right
                // (so the 16 kept are the row's right end, and in the order found, left
                // to right, not by brightness); the others below it.
                let peak = if gy == 204 {
                    0.96 + 0.0008 * (gx / 8) as f32
                } else {
                    0.8
                };
                for y in gy - 1..=gy + 1 {
                    for x in gx - 1..=gx + 1 {
                        img.data[y * w + x] = peak;
                    }
                }
            }
        }
        let (_, m, rows) = img.downscale_with_moments_rows(PupilConfig::default().coarse_scale);
        let g = glints(&img, &m, &rows);
        assert_eq!(g.len(), MAX_GLINTS);
        assert!(
            g.iter().all(|o| (o.y - 204.0).abs() < 0.5 && o.x > 260.0),
            "{g:?}"
        );
        assert!(g.windows(2).all(|p| p[0].x < p[1].x), "in the order found");
        let obs = detect(&img, &PupilConfig::default());
        assert!(obs.glints.len() <= MAX_GLINTS);
    }

    #[test]
    fn the_refinement_on_the_crop_is_that_on_the_whole_filled_image() {
        // A pupil near the top edge (the crop meets the image's edge there and not on its
        // other sides), a glint on its edge and one across the crop's left border.
        let cfg = PupilConfig {
            max_radius_px: 30.0,
            ..PupilConfig::default()
        };
        let mut img = disc_image(150.0, 50.0, 14.0);
        for (gx, gy) in [(164, 50), (102, 60)] {
            for y in gy - 1..=gy + 1 {
                for x in gx - 1..=gx + 1 {
                    img.data[y * img.width + x] = 1.0;
                }
            }
        }
        let f = cfg.coarse_scale;
        let (small, m, rows) = img.downscale_with_moments_rows(f);
        let glints = glints(&img, &m, &rows);
        assert_eq!(glints.len(), 2, "{glints:?}");
        let fills = glint_fills(&img, &glints);
        let mut whole = img.clone();
        for fl in &fills {
            for y in fl.y0..=fl.y1 {
                for x in fl.x0..=fl.x1 {
                    whole.data[y * img.width + x] = fl.value;
                }
            }
        }
        let small = small.blur(1.0);
        let coarse = [148.0, 52.0];
        let reach = blurred_reach(&cfg) + 8.0;
        let origin = [(coarse[0] - reach) as usize, 0];
        let crop = whole.crop(
            origin[0],
            0,
            (coarse[0] + reach) as usize + 1,
            (coarse[1] + reach) as usize + 1,
        );
        assert!(origin[0] > 0 && crop.width < img.width && crop.height < img.height);
        let (a, ca, pa) = refine(&whole, [0, 0], &small, &glints, coarse, &cfg).expect("whole");
        let (b, cb, pb) = refine(&crop, origin, &small, &glints, coarse, &cfg).expect("crop");
        for (x, y) in [(a.cx, b.cx), (a.cy, b.cy), (a.a, b.a), (a.b, b.b), (ca, cb)] {
            assert!((x - y).abs() < 1e-6, "{a:?} {ca} vs {b:?} {cb}");
        }
        assert!((pa[0] - pb[0]).abs() < 1e-6 && (pa[1] - pb[1]).abs() < 1e-6);
        assert!(
            (a.cx - 150.0).abs() < 0.3 && (a.cy - 50.0).abs() < 0.3,
            "{a:?}"
        );
        // And `detect`, which refines on the crop, finds that ellipse.
        let e = detect(&img, &cfg).ellipse.expect("pupil");
        assert!(
            (e.cx - a.cx).abs() < 0.3 && (e.cy - a.cy).abs() < 0.3,
            "{e:?} vs {a:?}"
        );
    }

    #[test]
    fn arc_support_counts_the_covered_share_of_the_outline() {
        let e = Ellipse {
            cx: 50.0,
            cy: 40.0,
            a: 20.0,
            b: 20.0,
            angle_rad: 0.3,
        };
        let full = arc(50.0, 40.0, 20.0, 0.0, std::f64::consts::TAU, 200);
        let half = arc(50.0, 40.0, 20.0, 0.0, std::f64::consts::PI, 100);
        assert!(arc_support(&e, &full, 40) > 0.99);
        let h = arc_support(&e, &half, 40);
        assert!((0.45..=0.55).contains(&h), "{h}");
    }

    #[test]
    fn a_lid_cut_pupil_edge_is_found_straight_and_a_whole_one_is_not() {
        let mut rng = Rng::new(7);
        // A whole elongated pupil (4:1, flat sides) and a half pupil closed by its chord.
        let long: Vec<[f64; 2]> = (0..200)
            .map(|k| k as f64 / 200.0 * std::f64::consts::TAU)
            .map(|t| [100.0 + 40.0 * t.cos(), 80.0 + 10.0 * t.sin()])
            .collect();
        assert!(straight_share(&long, 1.0, &mut rng) < 0.3);
        let mut cut = arc(
            100.0,
            80.0,
            25.0,
            std::f64::consts::PI,
            std::f64::consts::TAU,
            80,
        );
        cut.extend((0..50).map(|k| [75.0 + k as f64, 80.0]));
        assert!(straight_share(&cut, 1.0, &mut rng) > 0.38);
    }

    #[test]
    fn only_the_innermost_edge_of_each_sector_is_kept() {
        // The pupil's edge at radius 20 all round, and a second edge at 27 (a lid margin
        // or the iris's outer rim) over a quarter of it.
        let mut pts = arc(50.0, 40.0, 20.0, 0.0, std::f64::consts::TAU, 400);
        pts.extend(arc(50.0, 40.0, 27.0, 0.0, std::f64::consts::FRAC_PI_2, 100));
        innermost_edges(&mut pts, [50.0, 40.0], 128, 2.0);
        assert_eq!(pts.len(), 400);
        assert!(pts
            .iter()
            .all(|p| ((p[0] - 50.0).hypot(p[1] - 40.0) - 20.0).abs() < 1e-9));
    }

    #[test]
    fn a_stronger_dark_blob_that_is_not_a_pupil_does_not_hide_the_pupil() {
        // A faint pupil and, stronger to the transform, a dark half disc in a bright
        // frame, which the refinement rejects as cut by a lid.
        let mut img = disc_image(130.0, 90.0, 14.0);
        // A pupil of less contrast (0.35 against 0.6).
        for v in img.data.iter_mut() {
            *v = 0.6 - (0.6 - *v) * 0.45;
        }
        for y in 4..44 {
            for x in 10..90 {
                let inside = (x as f64 - 50.0).hypot(y as f64 - 40.0) < 24.0 && y < 40;
                img.data[y * img.width + x] = if inside { 0.0 } else { 1.0 };
            }
        }
        let cfg = PupilConfig::default();
        let small = img.downscale(cfg.coarse_scale).blur(1.0);
        let peaks = frst_dark(&small, &coarse_radii(&cfg), cfg.frst_alpha, 3);
        let o = detect(&img, &cfg);
        let e = o
            .ellipse
            .unwrap_or_else(|| panic!("{:?} {peaks:?}", o.rejected));
        assert!((e.cx - 130.0).hypot(e.cy - 90.0) < 0.2, "{e:?}");
        // The slit was the first candidate, so this exercised the fallback.
        let (x, y, _) = peaks[0];
        assert!(
            y * cfg.coarse_scale < 40,
            "strongest peak at {x},{y}: {peaks:?}"
        );
    }

    #[test]
    fn the_dark_region_says_when_its_limit_stopped_it() {
        let img = disc_image(100.0, 80.0, 30.0).blur(1.0);
        let c = [100.0, 80.0];
        let near = dark_region(&img, c, 8.0, 15.0, 0.3).expect("a region");
        assert!(near.capped && near.r0 < 20.0, "{}", near.r0);
        let whole = dark_region(&img, c, 8.0, 60.0, 0.3).expect("a region");
        assert!(
            !whole.capped && (whole.r0 - 30.0).abs() < 2.0,
            "{}",
            whole.r0
        );
        assert!((whole.centre[0] - 100.0).abs() < 0.1 && (whole.centre[1] - 80.0).abs() < 0.1);
        // The downscaled image's dark region reaches about as far, from about where it
        // is in that image.
        let small = img.downscale(4);
        let r = dark_reach(&small, [24.625, 19.625], 30.0, 0.3).expect("dark there");
        assert!((r * 4.0 - 30.0).abs() < 6.0, "{r}");
        assert!(dark_reach(&small, [2.0, 2.0], 30.0, 0.3).is_none());
    }

    #[test]
    fn finds_a_dark_disc_to_a_tenth_of_a_pixel() {
        // The largest is wider than the blurred box the downscaled image first suggests.
        for (cx, cy, r) in [
            (100.3, 80.6, 20.0),
            (60.8, 70.2, 9.0),
            (140.1, 90.9, 30.0),
            (100.4, 80.3, 62.0),
        ] {
            let o = detect(&disc_image(cx, cy, r), &PupilConfig::default());
            let e = o
                .ellipse
                .unwrap_or_else(|| panic!("no pupil at {cx},{cy}: {:?}", o.rejected));
            assert!((e.cx - cx).hypot(e.cy - cy) < 0.1, "{e:?} vs {cx},{cy}");
            assert!((e.a - r).abs() < 0.3 && (e.b - r).abs() < 0.3, "{e:?}");
            assert!(o.confidence > 0.8);
        }
    }

    /// A pupil whose outline, over more than half its length, borders a dark band (the
    /// iris's dark far side or the lid's shadow, as a steep view of a large pupil shows)
    /// that is darker than the edge threshold but a clear step above the pupil: those
    /// edges count, and the pupil is found where it is.
    #[test]
    fn a_pupil_against_a_dark_band_is_found() {
        let (w, h, cx, cy, r) = (300usize, 240usize, 150.4, 118.7, 40.0);
        let value = |x: f64, y: f64| {
            let (dx, dy) = (x - cx, y - cy);
            let d = dx.hypot(dy);
            if d < r {
                0.1
            } else if d < r + 10.0 && dy < 0.3 * d {
                0.152
            } else {
                0.5
            }
        };
        let mut px = vec![0f32; w * h];
        for y in 0..h {
            for x in 0..w {
                let mut v = 0.0;
                for s in 0..16 {
                    let (sx, sy) = ((s % 4) as f64, (s / 4) as f64);
                    v += value(
                        x as f64 + (sx + 0.5) / 4.0 - 0.5,
                        y as f64 + (sy + 0.5) / 4.0 - 0.5,
                    );
                }
                px[y * w + x] = (v / 16.0) as f32;
            }
        }
        let o = detect(&Gray::new(w, h, px).expect("size"), &PupilConfig::default());
        let e = o
            .ellipse
            .unwrap_or_else(|| panic!("no pupil: {:?}", o.rejected));
        assert!((e.cx - cx).hypot(e.cy - cy) < 0.5, "{e:?} vs {cx},{cy}");
        assert!((e.a - r).abs() < 1.0 && (e.b - r).abs() < 1.0, "{e:?}");
    }

    #[test]
    fn flat_and_random_images_have_no_pupil() {
        for v in [0.0f32, 1.0, 0.5] {
            let o = detect(
                &Gray::new(64, 64, vec![v; 64 * 64]).expect("size"),
                &PupilConfig::default(),
            );
            assert!(o.ellipse.is_none() && o.confidence == 0.0);
        }
        let mut rng = Rng::new(5);
        for _ in 0..50 {
            let (w, h) = (
                32 + (rng.next_u64() % 200) as usize,
                32 + (rng.next_u64() % 200) as usize,
            );
            let d: Vec<f32> = (0..w * h).map(|_| rng.f64() as f32).collect();
            let o = detect(&Gray::new(w, h, d).expect("size"), &PupilConfig::default());
            assert!(
                o.ellipse.is_none() && o.confidence == 0.0,
                "random {w}x{h}: {o:?}"
            );
        }
    }
}
