//! Fusion of gaze and grasp (the paper's section III-C): the gaze point, projected into
//! the D435i colour image, becomes an attention map whose spread is the tracker's
//! uncertainty; the grasp quality map is weighed by it and restricted to the surface under
//! the gaze, found from depth and colour alone (region growing from the gaze pixel over
//! continuous depth, off the support plane fitted by RANSAC); the best pixel gives the
//! grasp, which is deprojected with depth, intrinsics and the hand-eye extrinsics into the
//! robot base.
//!
//! It sees what a real RGB-D sensor gives: aligned depth in metres, colour, intrinsics and
//! `base_from_camera`. It never sees the simulator's masks or poses.

use nalgebra::{Point3, Vector3};
use serde::{Deserialize, Serialize};

use crate::camera::Intrinsics;
use crate::grasp::crop::CropSpec;
use crate::grasp::decode::{blur_at, gaussian_blur, grasp_at, DecodeConfig, MapSet};
use crate::grasp::rect::GraspRect;
use crate::math::Pose;
use crate::rng::Rng;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FusionConfig {
    /// Neighbouring pixels belong to one surface if their depths differ by less than this.
    pub depth_step_m: f64,
    /// Pixels this close to the support plane are the table. 3 mm is five times the
    /// D435i's depth noise at the grasp view's 0.4 m, and leaves most of a 7 mm pencil
    /// above it (at 6 mm, a 1 mm ridge in millimetre depth steps broke into fragments).
    pub plane_tolerance_m: f64,
    /// Neighbours whose colours differ (sum of absolute RGB differences) by more than this
    /// belong to different surfaces, unless their depths agree within a quarter step.
    pub colour_step: u32,
    /// The attention map's spread never drops below this (pixels).
    pub min_sigma_px: f64,
    /// Smoothing, threshold and jaw of the grasp read at the chosen pixel.
    pub decode: DecodeConfig,
    /// Below this length of the predicted (cos 2θ, sin 2θ) vector the network has no
    /// angle to give (it predicts the mean of conflicting labels); the grasp then closes
    /// across the gazed surface's narrow axis near the grasp centre, from depth and colour.
    /// 0, with a negative `refine_angle_deg`, always takes the network's angle.
    pub min_angle_confidence: f32,
    /// Where the network's angle lies within this of the gazed surface's narrow axis near
    /// the grasp (degrees), the grasp closes along the shape's line and opens to its chord,
    /// as where the network has no angle: the network chose the grasp and its direction,
    /// the depth places the fingers (a hexagonal handle held 5-10 degrees off its axis
    /// slipped). A negative value keeps the network's angle.
    pub refine_angle_deg: f64,
    /// Radius (pixels) of the surface patch whose shape gives that angle, and the opening
    /// it asks for.
    pub shape_radius_px: f64,
    /// Clearance added on each side to the surface's extent across the closing direction
    /// when the opening comes from the shape, and the least room the network's opening
    /// must leave there (metres).
    pub shape_clearance_m: f64,
    /// The gripper's largest opening (metres): a shape opening and a network one are capped
    /// there (a shape's chord wider than it is kept, and the pipeline refuses the grasp).
    pub max_opening_m: f64,
    /// Half the width of a finger pad across the closing direction (metres; the Panda's
    /// is 8 mm): a shape grasp's opening spans what the pads meet over that strip, and
    /// where that is wider than the stroke less 2.5 mm a side, the nearest closing line
    /// through the same point that fits is taken.
    pub pad_half_width_m: f64,
}

impl Default for FusionConfig {
    fn default() -> Self {
        Self {
            depth_step_m: 0.006,
            plane_tolerance_m: 0.003,
            colour_step: 90,
            min_sigma_px: 4.0,
            decode: DecodeConfig::default(),
            min_angle_confidence: 0.3,
            refine_angle_deg: 20.0,
            shape_radius_px: 90.0,
            shape_clearance_m: 0.01,
            max_opening_m: 0.08,
            pad_half_width_m: 0.008,
        }
    }
}

/// Where the user looks, in the colour image, and how sure the tracker is.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct GazeInImage {
    pub u: f64,
    pub v: f64,
    pub sigma_px: f64,
}

/// One RGB-D frame as the sensor gives it.
#[derive(Debug, Clone, Copy)]
pub struct RgbdView<'a> {
    pub width: usize,
    pub height: usize,
    /// RGB8.
    pub rgb: &'a [u8],
    /// Metres; 0 where there is no depth.
    pub depth_m: &'a [f32],
    pub intrinsics: &'a Intrinsics,
}

/// A plane `normal . p = offset` in the camera frame, `normal` towards the camera.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plane {
    pub normal: Vector3<f64>,
    pub offset: f64,
}

impl Plane {
    pub fn distance(&self, p: &Point3<f64>) -> f64 {
        self.normal.dot(&p.coords) - self.offset
    }
}

#[derive(Debug, thiserror::Error, Clone, PartialEq)]
#[non_exhaustive]
pub enum FusionError {
    #[error("the gaze point ({u:.0}, {v:.0}) is outside the {w}x{h} image")]
    GazeOffImage { u: f64, v: f64, w: usize, h: usize },
    #[error("no support plane in the depth image")]
    NoPlane,
    #[error("no surface above the table within {radius_px:.0} px of the gaze")]
    NoSurface { radius_px: f64 },
    #[error("no grasp above threshold on the gazed surface (best quality {best:.2})")]
    NoGrasp { best: f32 },
    #[error("no depth at the grasp centre ({u:.0}, {v:.0})")]
    NoDepth { u: f64, v: f64 },
}

/// The dominant plane of the depth image (RANSAC over a sparse grid of points, refined by
/// least squares on its inliers).
pub fn support_plane(view: &RgbdView, tolerance_m: f64, seed: u64) -> Option<Plane> {
    let k = view.intrinsics;
    let mut pts = Vec::new();
    for v in (0..view.height).step_by(8) {
        for u in (0..view.width).step_by(8) {
            let d = view.depth_m[v * view.width + u];
            if d > 0.0 && d.is_finite() {
                pts.push(k.deproject(u as f64, v as f64, d as f64));
            }
        }
    }
    if pts.len() < 30 {
        return None;
    }
    let mut rng = Rng::new(seed);
    let mut best: Option<(usize, Plane)> = None;
    for _ in 0..200 {
        let pick = |r: &mut Rng| pts[(r.f64() * pts.len() as f64) as usize];
        let (a, b, c) = (pick(&mut rng), pick(&mut rng), pick(&mut rng));
        let Some(mut n) = (b - a).cross(&(c - a)).try_normalize(1e-9) else {
            continue;
        };
        if n.z > 0.0 {
            n = -n;
        }
        let plane = Plane {
            normal: n,
            offset: n.dot(&a.coords),
        };
        let inliers = pts
            .iter()
            .filter(|p| plane.distance(p).abs() < tolerance_m)
            .count();
        if best.as_ref().is_none_or(|b| inliers > b.0) {
            best = Some((inliers, plane));
        }
    }
    let (_, plane) = best?;
    // Least-squares refinement: the smallest principal axis of the inliers.
    let inl: Vec<&Point3<f64>> = pts
        .iter()
        .filter(|p| plane.distance(p).abs() < tolerance_m)
        .collect();
    let mean = inl.iter().fold(Vector3::zeros(), |s, p| s + p.coords) / inl.len() as f64;
    let mut cov = nalgebra::Matrix3::zeros();
    for p in &inl {
        let d = p.coords - mean;
        cov += d * d.transpose();
    }
    let eig = cov.symmetric_eigen();
    let i = eig.eigenvalues.imin();
    let mut n: Vector3<f64> = eig.eigenvectors.column(i).into();
    if n.z > 0.0 {
        n = -n;
    }
    Some(Plane {
        normal: n,
        offset: n.dot(&mean),
    })
}

/// The surface under the gaze: pixels connected to the seed through continuous depth (and
/// colour where depth alone cannot tell), off the support plane. The seed is the pixel
/// nearest to the gaze that is off the plane, within `radius_px`.
pub fn surface_region(
    view: &RgbdView,
    plane: &Plane,
    gaze: &GazeInImage,
    radius_px: f64,
    cfg: &FusionConfig,
) -> Result<Vec<bool>, FusionError> {
    let (w, h) = (view.width, view.height);
    let k = view.intrinsics;
    let off_plane = |i: usize| -> bool {
        let d = view.depth_m[i];
        d > 0.0
            && d.is_finite()
            && plane.distance(&k.deproject((i % w) as f64, (i / w) as f64, d as f64))
                > cfg.plane_tolerance_m
    };
    // The seed: the nearest pixel to the gaze that is off the plane with its four
    // neighbours (a lone noisy table pixel is not a surface).
    let seed_ok = |i: usize| {
        let (u, v) = (i % w, i / w);
        u > 0
            && v > 0
            && u + 1 < w
            && v + 1 < h
            && [i, i - 1, i + 1, i - w, i + w].into_iter().all(off_plane)
    };
    let (gu, gv) = (gaze.u.round() as isize, gaze.v.round() as isize);
    let r = radius_px.ceil() as isize;
    // Seeds nearest the gaze first (ties in scan order).
    let mut near: Vec<(isize, usize)> = Vec::new();
    for dv in -r..=r {
        for du in -r..=r {
            let (u, v) = (gu + du, gv + dv);
            let d2 = du * du + dv * dv;
            if u < 0
                || v < 0
                || u >= w as isize
                || v >= h as isize
                || d2 as f64 > radius_px * radius_px
            {
                continue;
            }
            near.push((d2, v as usize * w + u as usize));
        }
    }
    near.sort_by_key(|&(d2, _)| d2);
    // A region of fewer pixels than a surface has (a few noisy pixels of a 2.5 mm knife
    // blade that is otherwise within the table's tolerance) is passed over for the next
    // seed.
    let mut passed = vec![false; w * h];
    for &(_, seed) in &near {
        if passed[seed] || !seed_ok(seed) {
            continue;
        }
        let mask = grow(view, seed, &off_plane, cfg);
        let n = mask.iter().filter(|&&m| m).count();
        if n >= MIN_SURFACE_PX {
            return Ok(mask);
        }
        for (p, m) in passed.iter_mut().zip(&mask) {
            *p |= *m;
        }
    }
    Err(FusionError::NoSurface { radius_px })
}

/// A surface has at least this many pixels (as many as its narrow axis needs).
pub const MIN_SURFACE_PX: usize = 20;

/// The pixels connected to `seed` through continuous depth (and colour where depth alone
/// cannot tell) that `off_plane` keeps.
fn grow(
    view: &RgbdView,
    seed: usize,
    off_plane: &dyn Fn(usize) -> bool,
    cfg: &FusionConfig,
) -> Vec<bool> {
    let (w, h) = (view.width, view.height);
    let mut mask = vec![false; w * h];
    let mut stack = vec![seed];
    mask[seed] = true;
    let colour = |i: usize| [view.rgb[3 * i], view.rgb[3 * i + 1], view.rgb[3 * i + 2]];
    while let Some(i) = stack.pop() {
        let (u, v) = (i % w, i / w);
        let di = view.depth_m[i] as f64;
        let ci = colour(i);
        let mut visit = |j: usize| {
            if mask[j] || !off_plane(j) {
                return;
            }
            let dd = (view.depth_m[j] as f64 - di).abs();
            if dd >= cfg.depth_step_m {
                return;
            }
            let cj = colour(j);
            let cdiff: u32 = (0..3)
                .map(|c| (ci[c] as i32 - cj[c] as i32).unsigned_abs())
                .sum();
            if cdiff > cfg.colour_step && dd > cfg.depth_step_m / 4.0 {
                return;
            }
            mask[j] = true;
            stack.push(j);
        };
        if u > 0 {
            visit(i - 1);
        }
        if u + 1 < w {
            visit(i + 1);
        }
        if v > 0 {
            visit(i - w);
        }
        if v + 1 < h {
            visit(i + w);
        }
    }
    mask
}

/// Whether pixel `i` is not the table: off the support plane, or without depth (the steep
/// sides of rounded objects and the holes along edges). The open fingers must clear all
/// of these on their way down, not only the gazed surface's top.
pub fn not_table(view: &RgbdView, plane: &Plane, cfg: &FusionConfig, i: usize) -> bool {
    let d = view.depth_m[i];
    let (w, k) = (view.width, view.intrinsics);
    !(d > 0.0 && d.is_finite())
        || plane.distance(&k.deproject((i % w) as f64, (i / w) as f64, d as f64))
            > cfg.plane_tolerance_m
}

/// The attention map: a Gaussian around the gaze pixel.
pub fn attention_at(gaze: &GazeInImage, u: f64, v: f64, cfg: &FusionConfig) -> f64 {
    let s = gaze.sigma_px.max(cfg.min_sigma_px);
    (-((u - gaze.u).powi(2) + (v - gaze.v).powi(2)) / (2.0 * s * s)).exp()
}

/// Where the chosen grasp's angle and opening came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AngleSource {
    /// GraspFormer's angle and width maps (the opening capped at the stroke and, where the
    /// open fingers would come down on the object, widened: [`clear_opening`]).
    Model,
    /// The gazed surface's shape (the network's angle was below `min_angle_confidence`).
    Shape,
    /// The network's angle was within `refine_angle_deg` of the gazed surface's narrow
    /// axis, and the grasp closes along the shape's line there, as a `Shape` grasp does.
    Refined,
}

/// The chosen grasp, in image pixels, and why it won.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Choice {
    pub rect: GraspRect,
    /// The smoothed quality at the map pixel that won, where the network put the grasp
    /// (before [`centre_across`] moved it): the figure it was ranked by.
    pub quality: f32,
    /// The attention there, and `score` = quality x attention.
    pub attention: f64,
    pub score: f64,
    /// Length of the predicted (cos 2θ, sin 2θ) at the grasp, in [0, ~1].
    pub angle_confidence: f32,
    pub angle_source: AngleSource,
}

/// Whether the pixel `t` pixels along `angle` from `origin` is inside the image and
/// `inside_px`.
fn on_line(
    inside_px: &dyn Fn(usize) -> bool,
    (width, height): (usize, usize),
    origin: (f64, f64),
    angle: f64,
    t: f64,
) -> bool {
    let (dy, dx) = angle.sin_cos();
    let (x, y) = ((origin.0 + t * dx).round(), (origin.1 + t * dy).round());
    x >= 0.0
        && y >= 0.0
        && (x as usize) < width
        && (y as usize) < height
        && inside_px(y as usize * width + x as usize)
}

/// The span of the pixels `inside` says belong to a region along the line through
/// `(u, v)` in direction `angle`: the offsets
/// (pixels, signed along the direction) of its first and last pixels, walking out up to
/// `max_px` each way and bridging holes (missing depth) of up to `gap_px`. `None` if
/// `(u, v)` itself is not near the region.
pub fn span_along(
    inside_px: impl Fn(usize) -> bool,
    width: usize,
    height: usize,
    (u, v): (f64, f64),
    angle: f64,
    max_px: f64,
    gap_px: f64,
) -> Option<(f64, f64)> {
    let inside = |t: f64| on_line(&inside_px, (width, height), (u, v), angle, t);
    let step = 0.5;
    // Start from the region pixel nearest the centre on the line.
    let start = (0..=(2.0 * gap_px / step) as usize)
        .flat_map(|k| [k as f64 * step, -(k as f64) * step])
        .find(|&t| inside(t))?;
    let walk = |sign: f64| {
        let (mut t, mut last, mut gap) = (start, start, 0.0);
        while (t - start).abs() < max_px {
            t += sign * step;
            if inside(t) {
                last = t;
                gap = 0.0;
            } else {
                gap += step;
                if gap > gap_px {
                    break;
                }
            }
        }
        last
    };
    Some((walk(-1.0), walk(1.0)))
}

/// The least room the open fingers of a shape grasp leave on each side of the chord
/// (metres).
pub const FIT_MARGIN_M: f64 = 0.0025;

/// What a finger pad of half width `half_px` closing along `angle` through `centre` would
/// meet of the silhouette: on each line of the strip across the closing line (a pixel
/// apart), the run of silhouette pixels (holes of up to `gap_px` bridged, at most `max_px`
/// out) that overlaps the centre line's chord `[lo, hi]`, joined over the strip. A flat
/// pad meets an object's outermost points within its width, not the chord's ends (the
/// lobe of a scissors' handle beside the notch the chord ends in).
#[allow(clippy::too_many_arguments)]
pub fn strip_span(
    silhouette: &dyn Fn(usize) -> bool,
    (width, height): (usize, usize),
    centre: (f64, f64),
    angle: f64,
    (lo, hi): (f64, f64),
    max_px: f64,
    half_px: f64,
    gap_px: f64,
) -> (f64, f64) {
    let (s, c) = angle.sin_cos();
    let step = 0.5;
    let n = (max_px / step).ceil() as isize;
    let (mut out_lo, mut out_hi) = (lo, hi);
    let k = half_px.floor() as isize;
    for o in -k..=k {
        let origin = (centre.0 - o as f64 * s, centre.1 + o as f64 * c);
        let inside = |t: f64| on_line(silhouette, (width, height), origin, angle, t);
        // Runs of inside samples, gaps up to `gap_px` bridged.
        let mut run: Option<(f64, f64)> = None;
        let mut close = |r: (f64, f64)| {
            if r.1 >= lo && r.0 <= hi {
                out_lo = out_lo.min(r.0);
                out_hi = out_hi.max(r.1);
            }
        };
        for i in -n..=n {
            let t = i as f64 * step;
            if !inside(t) {
                continue;
            }
            run = match run {
                Some((a, b)) if t - b <= gap_px + step => Some((a, t)),
                Some(r) => {
                    close(r);
                    Some((t, t))
                }
                None => Some((t, t)),
            };
        }
        if let Some(r) = run {
            close(r);
        }
    }
    (out_lo, out_hi)
}

/// What finger pads of half width `half_px` closing along `angle` through `centre` meet of
/// the silhouette: [`strip_span`] of its chord there ([`span_along`], holes of up to 3 px
/// bridged, walked up to `max_px` each way). `None` where `centre` is off the silhouette.
fn pad_extent(
    silhouette: &dyn Fn(usize) -> bool,
    (width, height): (usize, usize),
    centre: (f64, f64),
    angle: f64,
    max_px: f64,
    half_px: f64,
) -> Option<(f64, f64)> {
    let chord = span_along(silhouette, width, height, centre, angle, max_px, 3.0)?;
    let dims = (width, height);
    Some(strip_span(
        silhouette, dims, centre, angle, chord, max_px, half_px, 3.0,
    ))
}

/// A grasp along `angle` centred on the extent `(lo, hi)` (pixels along the line from
/// `centre`) that the pads meet, opened to it plus `shape_clearance_m` a side within the
/// stroke (`max_px`), and never narrower than it.
fn centred_on_extent(
    centre: (f64, f64),
    angle: f64,
    (lo, hi): (f64, f64),
    px_per_m: f64,
    max_px: f64,
    cfg: &FusionConfig,
) -> GraspRect {
    let mid = 0.5 * (lo + hi);
    let (s, c) = angle.sin_cos();
    let chord = hi - lo + 1.0;
    let opening = (chord + 2.0 * cfg.shape_clearance_m * px_per_m).min(max_px);
    GraspRect::new(
        centre.0 + mid * c,
        centre.1 + mid * s,
        angle,
        opening.max(chord),
        opening * cfg.decode.jaw_ratio,
    )
}

/// The closing line of a shape grasp through `centre`: the narrow `axis` where what a
/// finger pad of half width `half_px` meets along it ([`strip_span`] of the silhouette's
/// chord, walked up to `max_px` each way) is at most `fit_px` long; otherwise the nearest
/// line through `centre` where it is (5 degree steps, either side, up to a quarter turn);
/// where none is, the axis. Returns the angle and the extent's ends along it.
pub fn closing_line(
    silhouette: &dyn Fn(usize) -> bool,
    (width, height): (usize, usize),
    centre: (f64, f64),
    axis: f64,
    (max_px, fit_px, half_px): (f64, f64, f64),
) -> Option<(f64, f64, f64)> {
    let dims = (width, height);
    let extent = |angle: f64| pad_extent(silhouette, dims, centre, angle, max_px, half_px);
    let fits = |(lo, hi): (f64, f64)| hi - lo + 1.0 <= fit_px;
    let first = extent(axis)?;
    if fits(first) {
        return Some((axis, first.0, first.1));
    }
    (1..=18)
        .flat_map(|k| {
            let d = (5 * k) as f64;
            [d, -d]
        })
        .map(|d| crate::grasp::rect::wrap_half_turn(axis + d.to_radians()))
        .find_map(|a| extent(a).filter(|&e| fits(e)).map(|(lo, hi)| (a, lo, hi)))
        .or(Some((axis, first.0, first.1)))
}

/// The narrow axis of the region's pixels within `radius_px` of `(u, v)`: its direction
/// (radians, image frame) and the region's extent along it (pixels, from the second
/// moment, exact for a band of uniform width). `None` with too few pixels.
pub fn narrow_axis(
    region: &[bool],
    width: usize,
    height: usize,
    u: f64,
    v: f64,
    radius_px: f64,
) -> Option<(f64, f64)> {
    let r = radius_px.ceil() as isize;
    let (cu, cv) = (u.round() as isize, v.round() as isize);
    let (mut n, mut su, mut sv) = (0f64, 0f64, 0f64);
    let mut pts = Vec::new();
    for dv in -r..=r {
        for du in -r..=r {
            let (x, y) = (cu + du, cv + dv);
            if x < 0 || y < 0 || x >= width as isize || y >= height as isize {
                continue;
            }
            if ((du * du + dv * dv) as f64) > radius_px * radius_px {
                continue;
            }
            if region[y as usize * width + x as usize] {
                n += 1.0;
                su += x as f64;
                sv += y as f64;
                pts.push((x as f64, y as f64));
            }
        }
    }
    if n < MIN_SURFACE_PX as f64 {
        return None;
    }
    let (mu, mv) = (su / n, sv / n);
    let (mut cuu, mut cvv, mut cuv) = (0f64, 0f64, 0f64);
    for (x, y) in pts {
        cuu += (x - mu) * (x - mu);
        cvv += (y - mv) * (y - mv);
        cuv += (x - mu) * (y - mv);
    }
    let (cuu, cvv, cuv) = (cuu / n, cvv / n, cuv / n);
    // The major axis is at 0.5 atan2(2 cuv, cuu - cvv); the narrow one across it.
    let major = 0.5 * (2.0 * cuv).atan2(cuu - cvv);
    let tr = cuu + cvv;
    let det = cuu * cvv - cuv * cuv;
    let lmin = (tr / 2.0 - ((tr * tr / 4.0 - det).max(0.0)).sqrt()).max(0.0);
    Some((
        crate::grasp::rect::wrap_half_turn(major + std::f64::consts::FRAC_PI_2),
        (12.0 * lmin).sqrt(),
    ))
}

/// The best grasp of a crop's maps on the gazed surface: arg max of smoothed quality times
/// attention over the region's pixels. Where the angle comes from the shape, the opening
/// spans the pixels `silhouette` says are not table along the closing line (asked only
/// there, so the whole view is never classified); where it comes from the network, the
/// network's opening is widened where the open fingers would come down on those pixels
/// ([`clear_opening`]).
pub fn choose(
    maps: &MapSet,
    spec: &CropSpec,
    region: &[bool],
    silhouette: &dyn Fn(usize) -> bool,
    view: &RgbdView,
    gaze: &GazeInImage,
    cfg: &FusionConfig,
) -> Result<Choice, FusionError> {
    let (mh, mw) = (maps.h, maps.w);
    let q = gaussian_blur(&maps.quality, mh, mw, cfg.decode.quality_sigma_px);
    let mut best: Option<(f64, usize, f64)> = None;
    let mut best_q = 0f32;
    for y in 0..mh {
        for x in 0..mw {
            let (u, v) = spec.to_source(x as f64 + 0.5, y as f64 + 0.5);
            let (ui, vi) = (u.floor() as isize, v.floor() as isize);
            if ui < 0 || vi < 0 || ui >= view.width as isize || vi >= view.height as isize {
                continue;
            }
            if !region[vi as usize * view.width + ui as usize] {
                continue;
            }
            let qi = q[y * mw + x];
            best_q = best_q.max(qi);
            if qi < cfg.decode.min_quality {
                continue;
            }
            let a = attention_at(gaze, u, v, cfg);
            let score = qi as f64 * a;
            if best.as_ref().is_none_or(|b| score > b.0) {
                best = Some((score, y * mw + x, a));
            }
        }
    }
    let Some((score, i, attention)) = best else {
        return Err(FusionError::NoGrasp { best: best_q });
    };
    let (x, y) = (i % mw, i / mw);
    let rect = spec.rect_to_source(&grasp_at(maps, x, y, &cfg.decode));
    let rect = centre_across(
        &rect,
        region,
        silhouette,
        view.depth_m,
        (view.width, view.height),
        px_per_m_at(view, region, rect.x, rect.y),
        cfg,
    );
    // The scale where the grasp now is: a grasp moved from a ball's side onto its top is
    // nearer the camera.
    let px_per_m = px_per_m_at(view, region, rect.x, rect.y);
    let sigma = cfg.decode.angle_sigma_px;
    let confidence =
        blur_at(&maps.cos2, mh, mw, sigma, x, y).hypot(blur_at(&maps.sin2, mh, mw, sigma, x, y));
    let mut choice = Choice {
        rect,
        quality: q[i],
        attention,
        score,
        angle_confidence: confidence,
        angle_source: AngleSource::Model,
    };
    let uncertain = confidence < cfg.min_angle_confidence;
    let axis = (uncertain || cfg.refine_angle_deg >= 0.0)
        .then(|| {
            let (w, h) = (view.width, view.height);
            narrow_axis(region, w, h, rect.x, rect.y, cfg.shape_radius_px)
        })
        .flatten();
    let near_axis = axis.is_some_and(|(a, _)| {
        crate::grasp::rect::angle_between_lines(a, rect.angle_rad)
            <= cfg.refine_angle_deg.to_radians()
    });
    if uncertain || near_axis {
        if let Some((axis, _)) = axis {
            let max_px = cfg.max_opening_m * px_per_m;
            let line = closing_line(
                silhouette,
                (view.width, view.height),
                (rect.x, rect.y),
                axis,
                // The fingers need room around the chord: 2.5 mm a side at least.
                (
                    max_px,
                    max_px - 2.0 * FIT_MARGIN_M * px_per_m,
                    cfg.pad_half_width_m * px_per_m,
                ),
            );
            if let Some((angle, lo, hi)) = line {
                // Centre the fingers on what the pads meet of the object along the closing
                // line (its silhouette: a rounded body is wider below its top surface), and
                // open to that plus clearance, within the gripper's stroke.
                let centre = (rect.x, rect.y);
                choice.rect = centred_on_extent(centre, angle, (lo, hi), px_per_m, max_px, cfg);
                choice.angle_source = if uncertain {
                    AngleSource::Shape
                } else {
                    AngleSource::Refined
                };
            }
        }
    }
    if choice.angle_source == AngleSource::Model {
        let dims = (view.width, view.height);
        choice.rect = clear_opening(&rect, silhouette, dims, px_per_m, cfg);
    }
    Ok(choice)
}

/// Metres to pixels at the surface's depth under `(x, y)`; where that is a hole, at the
/// gazed surface's median valid depth, or 0.4 m (the hand camera's working distance) if it
/// has none.
fn px_per_m_at(view: &RgbdView, region: &[bool], x: f64, y: f64) -> f64 {
    let (ui, vi) = (x.round().max(0.0) as usize, y.round().max(0.0) as usize);
    let d = view.depth_m[vi.min(view.height - 1) * view.width + ui.min(view.width - 1)];
    if d > 0.0 && d.is_finite() {
        return view.intrinsics.fx / d as f64;
    }
    let surface = crate::grasp::crop::median(
        view.depth_m
            .iter()
            .zip(region)
            .filter(|&(d, &on)| on && *d > 0.0 && d.is_finite())
            .map(|(&d, _)| d)
            .collect(),
    );
    view.intrinsics.fx / if surface > 0.0 { surface as f64 } else { 0.4 }
}

/// Once a grasp moves across ([`centre_across`]), it walks on while the object is wider
/// under one pad edge than under the other by more than this (metres): about 5 px at the
/// grasp view's 1500 px a metre, above the pixel or two a ragged depth silhouette moves a
/// chord's ends (a guess, not measured).
pub const LEAN_TOLERANCE_M: f64 = 0.003;

/// A grasp moves across ([`centre_across`]) where the object's outline, averaged over the
/// pads' width, slopes away from the pad faces by more than this angle (degrees): the
/// labeller's friction cone, which the normal where a pad's edge meets it then leaves.
pub const EDGE_CONE_DEG: f64 = 20.0;

/// ... and where the gazed surface under the pad edge on the narrower side lies deeper than
/// under the other by more than this (metres; five times the D435i's noise at the grasp
/// view's 0.4 m), or is not there: a rounded body, not a flat part whose outline flares.
/// A flat part's edge with a pad edge beyond it (a bar's end, or where the gazed region
/// stops at a colour boundary) counts too, so such a grasp moves in by up to about a pad's
/// half width.
pub const DOME_M: f64 = 0.003;

/// The grasp `rect` moved across its closing line (along the pads' width) to where the pads
/// meet a rounded object on its widest line. A flat pad meets the outermost points within
/// its width: off a ball's widest line it meets the ball with its edge only, where the
/// surface's normal is well off the closing line, and the squeeze turns the ball out of the
/// grasp (an apple grasped 3 cm off its middle, where the gaze met its near side, closed to
/// 6.2 cm on its 7.5 and slipped). The object's chord along the closing line
/// ([`span_along`], three lines averaged) under the pads' two edges tells: where it
/// differs by more than the outline's slope at [`EDGE_CONE_DEG`] allows and the surface
/// falls away on the narrower side ([`DOME_M`]), the grasp walks a pixel at a time towards
/// the longer, while the difference stays over [`LEAN_TOLERANCE_M`] and the surface still
/// falls away, on the gazed surface (`region`), up to half the stroke; then back to where
/// what the pads meet ([`pad_extent`]) fits the stroke. Kept where the pads meet an even
/// width (a pencil, a handle, a box), a gentle taper (a blade) or a flat part whose outline
/// flares (a scissors' handles beside the blade: moved there, grasps came out wider than
/// the stroke or slipped), or where the centre is off the silhouette.
pub fn centre_across(
    rect: &GraspRect,
    region: &[bool],
    silhouette: &dyn Fn(usize) -> bool,
    depth_m: &[f32],
    (width, height): (usize, usize),
    px_per_m: f64,
    cfg: &FusionConfig,
) -> GraspRect {
    let angle = rect.angle_rad;
    let max_px = cfg.max_opening_m * px_per_m;
    let half_px = cfg.pad_half_width_m * px_per_m;
    let tol = LEAN_TOLERANCE_M * px_per_m;
    let reach = 0.5 * max_px;
    let (s, c) = angle.sin_cos();
    let at = |o: f64| (rect.x - o * s, rect.y + o * c);
    let line = |o: f64| {
        span_along(silhouette, width, height, at(o), angle, max_px, 3.0)
            .map_or(0.0, |(lo, hi)| hi - lo + 1.0)
    };
    let chord = |o: f64| (line(o - 1.0) + line(o) + line(o + 1.0)) / 3.0;
    let lean = |o: f64| chord(o + half_px) - chord(o - half_px);
    if line(0.0) == 0.0 {
        return *rect;
    }
    // Each end of the chord moves by half the difference over the pads' width.
    let l0 = lean(0.0);
    if l0.abs() / (4.0 * half_px) <= EDGE_CONE_DEG.to_radians().tan() {
        return *rect;
    }
    let pixel = |(x, y): (f64, f64)| {
        let (x, y) = (x.round(), y.round());
        (x >= 0.0 && y >= 0.0 && (x as usize) < width && (y as usize) < height)
            .then(|| y as usize * width + x as usize)
            .filter(|&i| region[i])
    };
    let on_surface = |o: f64| pixel(at(o)).is_some();
    // The gazed surface's depth about a point: the median of its valid pixels within 2 px.
    let depth_near = |(x, y): (f64, f64)| {
        let ds: Vec<f32> = (-2..=2)
            .flat_map(|dy| (-2..=2).map(move |dx| (x + dx as f64, y + dy as f64)))
            .filter_map(pixel)
            .map(|i| depth_m[i])
            .filter(|d| *d > 0.0 && d.is_finite())
            .collect();
        (!ds.is_empty()).then(|| crate::grasp::crop::median(ds))
    };
    let dir = l0.signum();
    let falls_away = |o: f64| match (
        depth_near(at(o + dir * half_px)),
        depth_near(at(o - dir * half_px)),
    ) {
        (Some(wide), Some(narrow)) => (narrow - wide) as f64 > DOME_M,
        (Some(_), None) => true,
        _ => false,
    };
    let mut o = 0.0;
    while (o + dir).abs() <= reach && lean(o) * dir > tol && falls_away(o) && on_surface(o + dir) {
        o += dir;
    }
    let fits = |o: f64| {
        pad_extent(silhouette, (width, height), at(o), angle, max_px, half_px)
            .is_some_and(|(lo, hi)| hi - lo + 1.0 <= max_px)
    };
    while o != 0.0 && !fits(o) {
        o -= dir;
    }
    let (x, y) = at(o);
    GraspRect::new(x, y, angle, rect.width_px, rect.jaw_px)
}

/// The network's grasp `rect` with its opening capped at the stroke, whatever the network
/// asks, and widened where the open fingers would come down on the object: where what the
/// pads meet of `silhouette` along the closing line ([`pad_extent`]) reaches closer to
/// either finger than `shape_clearance_m`. Widened about the same centre while the stroke
/// allows, else centred on what the pads meet, as a shape grasp is. Kept (capped) where
/// the fingers clear already, where the centre is off the silhouette, or where the object
/// is wider along the line than the stroke (a network's opening there is no better or
/// worse). An object that fits the stroke with less room than 2.5 mm a side is centred on
/// too: off centre, one finger would come down on it (in the study's apple, pencil and toy
/// trials this changed no grasp).
pub fn clear_opening(
    rect: &GraspRect,
    silhouette: &dyn Fn(usize) -> bool,
    dims: (usize, usize),
    px_per_m: f64,
    cfg: &FusionConfig,
) -> GraspRect {
    let max_px = cfg.max_opening_m * px_per_m;
    let (centre, angle) = ((rect.x, rect.y), rect.angle_rad);
    let jaw = cfg.decode.jaw_ratio;
    let capped = if rect.width_px > max_px {
        GraspRect::new(rect.x, rect.y, angle, max_px, max_px * jaw)
    } else {
        *rect
    };
    let half_px = cfg.pad_half_width_m * px_per_m;
    let Some((lo, hi)) = pad_extent(silhouette, dims, centre, angle, max_px, half_px) else {
        return capped;
    };
    let clear_px = cfg.shape_clearance_m * px_per_m;
    // The outermost pixels' centres: the object reaches half a pixel beyond them.
    let need = 2.0 * ((-lo).max(hi) + 0.5 + clear_px);
    if need <= capped.width_px {
        capped
    } else if need <= max_px {
        GraspRect::new(rect.x, rect.y, angle, need, need * jaw)
    } else if hi - lo + 1.0 > max_px {
        capped
    } else {
        centred_on_extent(centre, angle, (lo, hi), px_per_m, max_px, cfg)
    }
}

/// A top-down grasp in the robot base: the surface point under the grasp centre, the
/// closing direction's yaw, the opening, and the support plane's height there.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GraspInBase {
    pub surface_point_base: [f64; 3],
    pub yaw_rad: f64,
    pub width_m: f64,
    pub table_z_base: f64,
}

/// Deprojects an image grasp into the base frame.
pub fn grasp_in_base(
    rect: &GraspRect,
    view: &RgbdView,
    plane: &Plane,
    base_from_camera: &Pose,
) -> Result<GraspInBase, FusionError> {
    let (w, h) = (view.width as isize, view.height as isize);
    let (cu, cv) = (rect.x.round() as isize, rect.y.round() as isize);
    let mut ds: Vec<f32> = Vec::new();
    for dv in -2..=2 {
        for du in -2..=2 {
            let (u, v) = (cu + du, cv + dv);
            if u >= 0 && v >= 0 && u < w && v < h {
                let d = view.depth_m[(v * w + u) as usize];
                if d > 0.0 && d.is_finite() {
                    ds.push(d);
                }
            }
        }
    }
    if ds.is_empty() {
        return Err(FusionError::NoDepth {
            u: rect.x,
            v: rect.y,
        });
    }
    ds.sort_by(f32::total_cmp);
    // The nearest quartile: the object's top rather than the table at its edge.
    let depth = ds[ds.len() / 4] as f64;
    let k = view.intrinsics;
    let centre = k.deproject(rect.x, rect.y, depth);
    let (s, c) = rect.angle_rad.sin_cos();
    let half = rect.width_px / 2.0;
    let p1 = k.deproject(rect.x - c * half, rect.y - s * half, depth);
    let p2 = k.deproject(rect.x + c * half, rect.y + s * half, depth);
    let centre_b = base_from_camera * centre;
    let dir_b = base_from_camera.rotation * (p2 - p1);
    // The table under the grasp: the plane point straight below the centre in the base.
    let n_b = base_from_camera.rotation * plane.normal;
    let p0_b = base_from_camera * Point3::from(plane.normal * plane.offset);
    let table_z = if n_b.z.abs() > 1e-6 {
        p0_b.z - (n_b.x * (centre_b.x - p0_b.x) + n_b.y * (centre_b.y - p0_b.y)) / n_b.z
    } else {
        p0_b.z
    };
    Ok(GraspInBase {
        surface_point_base: [centre_b.x, centre_b.y, centre_b.z],
        yaw_rad: dir_b.y.atan2(dir_b.x),
        width_m: (p2 - p1).norm(),
        table_z_base: table_z,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A camera 0.5 m above a table looking straight down, a 6x4 cm box 5 cm tall at the
    /// image centre and a second box to the right.
    fn scene() -> (Intrinsics, Vec<f32>, Vec<u8>) {
        let k = Intrinsics::d435i_color();
        let (w, h) = (k.width as usize, k.height as usize);
        let mut depth = vec![0.5f32; w * h];
        let mut rgb = vec![120u8; w * h * 3];
        for v in 0..h {
            for u in 0..w {
                let x = (u as f64 - k.cx) / k.fx * 0.45;
                let y = (v as f64 - k.cy) / k.fy * 0.45;
                let i = v * w + u;
                if x.abs() < 0.03 && y.abs() < 0.02 {
                    depth[i] = 0.45;
                    rgb[3 * i] = 200;
                } else if (x - 0.09).abs() < 0.02 && y.abs() < 0.02 {
                    depth[i] = 0.46;
                    rgb[3 * i + 2] = 220;
                }
            }
        }
        (k, depth, rgb)
    }

    fn view<'a>(k: &'a Intrinsics, depth: &'a [f32], rgb: &'a [u8]) -> RgbdView<'a> {
        RgbdView {
            width: k.width as usize,
            height: k.height as usize,
            rgb,
            depth_m: depth,
            intrinsics: k,
        }
    }

    #[test]
    fn plane_region_and_deprojection() {
        let (k, depth, rgb) = scene();
        let view = view(&k, &depth, &rgb);
        let cfg = FusionConfig::default();
        let plane = support_plane(&view, cfg.plane_tolerance_m, 1).unwrap();
        assert!(
            (plane.normal.z + 1.0).abs() < 1e-6 && (plane.offset + 0.5).abs() < 1e-6,
            "{plane:?}"
        );
        // Looking at the table just off the box's edge still finds the box.
        let gaze = GazeInImage {
            u: k.cx + 0.034 / 0.45 * k.fx,
            v: k.cy,
            sigma_px: 10.0,
        };
        let region = surface_region(&view, &plane, &gaze, 30.0, &cfg).unwrap();
        let area = region.iter().filter(|m| **m).count() as f64;
        let expect = (0.06 / 0.45 * k.fx) * (0.04 / 0.45 * k.fy);
        assert!((area / expect - 1.0).abs() < 0.05, "{area} vs {expect}");
        // The neighbour is another region.
        let nb = (k.cy as usize) * k.width as usize + (k.cx + 0.09 / 0.45 * k.fx) as usize;
        assert!(!region[nb]);
        // Far from any object: no surface.
        let far = GazeInImage {
            u: 20.0,
            v: 20.0,
            sigma_px: 5.0,
        };
        assert!(matches!(
            surface_region(&view, &plane, &far, 10.0, &cfg),
            Err(FusionError::NoSurface { .. })
        ));

        // A grasp across the box's short side, camera at the base origin looking down.
        let base_from_camera = Pose::from_parts(
            nalgebra::Translation3::new(0.0, 0.0, 0.5),
            nalgebra::UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
        );
        let rect = GraspRect::new(
            k.cx,
            k.cy,
            std::f64::consts::FRAC_PI_2,
            0.04 / 0.45 * k.fy,
            10.0,
        );
        let g = grasp_in_base(&rect, &view, &plane, &base_from_camera).unwrap();
        assert!((g.surface_point_base[2] - 0.05).abs() < 1e-6, "{g:?}");
        assert!(g.table_z_base.abs() < 1e-6);
        assert!((g.width_m - 0.04).abs() < 1e-3);
        // Image +y (down) is base -y for this camera.
        assert!(
            crate::grasp::rect::angle_between_lines(g.yaw_rad, std::f64::consts::FRAC_PI_2) < 1e-6
        );
    }

    #[test]
    fn choice_follows_the_gaze_among_equal_grasps() {
        let (k, depth, rgb) = scene();
        let view = view(&k, &depth, &rgb);
        let cfg = FusionConfig::default();
        let region = vec![true; view.width * view.height];
        let spec = CropSpec::centred(k.cx.round(), k.cy.round(), 64);
        let n = 64;
        let mut m = MapSet {
            h: n,
            w: n,
            quality: vec![0.0; n * n],
            cos2: vec![1.0; n * n],
            sin2: vec![0.0; n * n],
            width: vec![0.2; n * n],
        };
        for &(x, y) in &[(16usize, 32usize), (48, 32)] {
            for dy in 0..3 {
                for dx in 0..3 {
                    m.quality[(y + dy - 1) * n + x + dx - 1] = 0.9;
                }
            }
        }
        for (gu, want) in [(spec.cx - 16.0, 16.0), (spec.cx + 16.0, 48.0)] {
            let gaze = GazeInImage {
                u: gu,
                v: spec.cy,
                sigma_px: 8.0,
            };
            let c = choose(&m, &spec, &region, &|i| region[i], &view, &gaze, &cfg).unwrap();
            let (x, _) = spec.to_crop(c.rect.x, c.rect.y);
            assert!((x - want).abs() < 1.5, "gaze at {gu}: chose {x}");
        }
        let none = MapSet {
            quality: vec![0.05; n * n],
            ..m
        };
        let gaze = GazeInImage {
            u: spec.cx,
            v: spec.cy,
            sigma_px: 8.0,
        };
        assert!(matches!(
            choose(&none, &spec, &region, &|i| region[i], &view, &gaze, &cfg),
            Err(FusionError::NoGrasp { .. })
        ));
    }

    #[test]
    fn an_uncertain_angle_closes_across_the_gazed_surface() {
        // The 6x4 cm box of `scene`: long along x, so the fingers close along y.
        let (k, depth, rgb) = scene();
        let view = view(&k, &depth, &rgb);
        let cfg = FusionConfig::default();
        let plane = support_plane(&view, cfg.plane_tolerance_m, 1).unwrap();
        let gaze = GazeInImage {
            u: k.cx,
            v: k.cy,
            sigma_px: 8.0,
        };
        let region = surface_region(&view, &plane, &gaze, 30.0, &cfg).unwrap();
        let (angle, extent) =
            narrow_axis(&region, view.width, view.height, k.cx, k.cy, 200.0).unwrap();
        assert!(
            crate::grasp::rect::angle_between_lines(angle, std::f64::consts::FRAC_PI_2) < 0.02,
            "{angle}"
        );
        // 4 cm at 0.45 m.
        let want = 0.04 * k.fy / 0.45;
        assert!((extent - want).abs() < 0.05 * want, "{extent} vs {want}");

        let spec = CropSpec::centred(k.cx.round(), k.cy.round(), 64);
        let n = 64;
        let mut m = MapSet {
            h: n,
            w: n,
            quality: vec![0.0; n * n],
            // A confident angle along y ... (cos 2θ = -1 at θ = 90°)
            cos2: vec![-0.9; n * n],
            sin2: vec![0.0; n * n],
            width: vec![0.2; n * n],
        };
        for dy in 0..3 {
            for dx in 0..3 {
                m.quality[(31 + dy) * n + 31 + dx] = 0.9;
            }
        }
        let c = choose(&m, &spec, &region, &|i| region[i], &view, &gaze, &cfg).unwrap();
        assert_eq!(c.angle_source, AngleSource::Refined);
        // ... lies on the narrow axis, so the shape's line places the fingers; along x
        // (wrong for this box, but confident) is kept.
        m.cos2 = vec![0.9; n * n];
        let c = choose(&m, &spec, &region, &|i| region[i], &view, &gaze, &cfg).unwrap();
        assert_eq!(c.angle_source, AngleSource::Model);
        assert!(c.rect.angle_rad.abs() < 0.01);
        // No angle (the mean of conflicting labels): the shape decides, with clearance.
        m.cos2 = vec![0.05; n * n];
        let c = choose(&m, &spec, &region, &|i| region[i], &view, &gaze, &cfg).unwrap();
        assert_eq!(c.angle_source, AngleSource::Shape);
        assert!(
            crate::grasp::rect::angle_between_lines(c.rect.angle_rad, std::f64::consts::FRAC_PI_2)
                < 0.05,
            "{}",
            c.rect.angle_rad
        );
        let opening_m = c.rect.width_px * 0.45 / k.fx;
        assert!((0.05..0.07).contains(&opening_m), "{opening_m}");
        // A depth hole under the grasp: the scale comes from the gazed surface's depth, and
        // the grasp is the same (a fixed working distance gave another opening).
        let mut holed = depth.clone();
        let (cu, cv) = (k.cx.round() as usize, k.cy.round() as usize);
        for v in cv - 3..=cv + 3 {
            for u in cu - 3..=cu + 3 {
                holed[v * k.width as usize + u] = 0.0;
            }
        }
        let hv = RgbdView {
            depth_m: &holed,
            ..view
        };
        let h = choose(&m, &spec, &region, &|i| region[i], &hv, &gaze, &cfg).unwrap();
        assert_eq!(h.angle_source, AngleSource::Shape);
        assert!(
            (h.rect.width_px - c.rect.width_px).abs() < 0.5,
            "{} vs {}",
            h.rect.width_px,
            c.rect.width_px
        );
        // An off-centre grasp point: the fingers are centred on the box's chord.
        m.quality = vec![0.0; n * n];
        for dy in 0..3 {
            for dx in 0..3 {
                m.quality[(41 + dy) * n + 31 + dx] = 0.9;
            }
        }
        let c = choose(&m, &spec, &region, &|i| region[i], &view, &gaze, &cfg).unwrap();
        assert_eq!(c.angle_source, AngleSource::Shape);
        assert!((c.rect.y - k.cy).abs() < 2.0, "{} vs {}", c.rect.y, k.cy);
    }

    #[test]
    fn a_thin_pencil_on_a_noisy_table_is_one_surface() {
        // A 7 mm pencil along x on a table 0.40 m below the camera, depth in whole
        // millimetres with the D435i's noise there (0.6 mm), and a lone noisy table pixel
        // nearer the gaze than the pencil.
        let k = Intrinsics::d435i_color();
        let (w, h) = (k.width as usize, k.height as usize);
        let mut rng = Rng::new(4);
        let (table, r) = (0.40, 0.0035);
        let mut depth = vec![0f32; w * h];
        let rgb = vec![150u8; w * h * 3];
        for v in 0..h {
            for u in 0..w {
                let y = (v as f64 + 0.5 - k.cy) / k.fy * table;
                let x = (u as f64 + 0.5 - k.cx) / k.fx * table;
                let top = if y.abs() < r && x.abs() < 0.08 {
                    r + (r * r - y * y).sqrt()
                } else {
                    0.0
                };
                let z = table - top + 0.0006 * rng.normal();
                depth[v * w + u] = ((z * 1000.0).round() / 1000.0) as f32;
            }
        }
        let (gu, gv) = (k.cx.round() as usize + 5, k.cy.round() as usize - 14);
        depth[gv * w + gu] = 0.39;
        let view = view(&k, &depth, &rgb);
        let cfg = FusionConfig::default();
        let plane = support_plane(&view, cfg.plane_tolerance_m, 1).unwrap();
        let gaze = GazeInImage {
            u: gu as f64,
            v: gv as f64 + 2.0,
            sigma_px: 10.0,
        };
        let region = surface_region(&view, &plane, &gaze, 30.0, &cfg).unwrap();
        let n = region.iter().filter(|&&b| b).count();
        // Most of the pencil (about 11 x 245 px) and nothing of the table.
        assert!(n > 1500, "{n} pixels");
        assert!(!region[gv * w + gu], "the lone pixel seeded the region");
        let (angle, _) = narrow_axis(&region, w, h, k.cx, k.cy, cfg.shape_radius_px).unwrap();
        assert!(
            crate::grasp::rect::angle_between_lines(angle, std::f64::consts::FRAC_PI_2) < 0.05,
            "{angle}"
        );
    }

    #[test]
    fn the_opening_clears_what_the_region_misses() {
        // The 6x4 cm box with its top 1 cm across showing only its top surface: the
        // rest (a rounded side, say) has no depth. The region is the 3 cm that has; the
        // fingers must open across all 4 cm.
        let (k, mut depth, rgb) = scene();
        let (w, h) = (k.width as usize, k.height as usize);
        for v in 0..h {
            let y = (v as f64 - k.cy) / k.fy * 0.45;
            if (-0.02..-0.01).contains(&y) {
                for u in 0..w {
                    let x = (u as f64 - k.cx) / k.fx * 0.45;
                    if x.abs() < 0.03 {
                        depth[v * w + u] = 0.0;
                    }
                }
            }
        }
        let view = view(&k, &depth, &rgb);
        let cfg = FusionConfig::default();
        let plane = support_plane(&view, cfg.plane_tolerance_m, 1).unwrap();
        let gaze = GazeInImage {
            u: k.cx,
            v: k.cy + 10.0,
            sigma_px: 8.0,
        };
        let region = surface_region(&view, &plane, &gaze, 30.0, &cfg).unwrap();
        let sil = |i: usize| not_table(&view, &plane, &cfg, i);
        let n = 64;
        let spec = CropSpec::centred(k.cx.round(), k.cy.round() + 10.0, n);
        let mut m = MapSet {
            h: n,
            w: n,
            quality: vec![0.0; n * n],
            cos2: vec![0.05; n * n],
            sin2: vec![0.0; n * n],
            width: vec![0.2; n * n],
        };
        for dy in 0..3 {
            for dx in 0..3 {
                m.quality[(31 + dy) * n + 31 + dx] = 0.9;
            }
        }
        let px_m = 0.45 / k.fx;
        let on_region = choose(&m, &spec, &region, &|i| region[i], &view, &gaze, &cfg).unwrap();
        let c = choose(&m, &spec, &region, &sil, &view, &gaze, &cfg).unwrap();
        assert_eq!(c.angle_source, AngleSource::Shape);
        assert!(
            on_region.rect.width_px * px_m < 0.052,
            "{}",
            on_region.rect.width_px * px_m
        );
        let opening = c.rect.width_px * px_m;
        assert!((0.058..0.064).contains(&opening), "{opening}");
        // Centred on the whole box, not on the part with depth.
        assert!((c.rect.y - k.cy).abs() < 3.0, "{} vs {}", c.rect.y, k.cy);
    }

    /// `n` x `n` maps with one 3x3 quality peak of 0.9 at the centre and the same angle
    /// and width everywhere.
    fn peak_maps(n: usize, cos2: f32, sin2: f32, width: f32) -> MapSet {
        let mut m = MapSet {
            h: n,
            w: n,
            quality: vec![0.0; n * n],
            cos2: vec![cos2; n * n],
            sin2: vec![sin2; n * n],
            width: vec![width; n * n],
        };
        let c = n / 2 - 1;
        for dy in 0..3 {
            for dx in 0..3 {
                m.quality[(c + dy) * n + c + dx] = 0.9;
            }
        }
        m
    }

    #[test]
    fn a_network_opening_is_widened_to_clear_the_object() {
        // The network closes across the 6x4 cm box's 4 cm (image v) at its own angle (not
        // refined to the shape's line, which would open to the chord anyway).
        let (k, depth, rgb) = scene();
        let view = view(&k, &depth, &rgb);
        let cfg = FusionConfig {
            refine_angle_deg: -1.0,
            ..FusionConfig::default()
        };
        let plane = support_plane(&view, cfg.plane_tolerance_m, 1).unwrap();
        let sil = |i: usize| not_table(&view, &plane, &cfg, i);
        let px_m = 0.45 / k.fx;
        let n = 64;
        let pick = |off: f64, width: f32| {
            let gaze = GazeInImage {
                u: k.cx,
                v: k.cy + off,
                sigma_px: 8.0,
            };
            let region = surface_region(&view, &plane, &gaze, 30.0, &cfg).unwrap();
            let spec = CropSpec::centred(k.cx.round(), k.cy.round() + off, n);
            let m = peak_maps(n, -1.0, 0.0, width);
            choose(&m, &spec, &region, &sil, &view, &gaze, &cfg).unwrap()
        };
        let across = |c: &Choice| {
            crate::grasp::rect::angle_between_lines(c.rect.angle_rad, std::f64::consts::FRAC_PI_2)
        };
        // A 2.2 cm opening would put the fingers on the box: 4 cm and 1 cm a side.
        let c = pick(0.0, 0.2);
        assert_eq!(c.angle_source, AngleSource::Model);
        assert!(across(&c) < 1e-6, "{}", c.rect.angle_rad);
        let opening = c.rect.width_px * px_m;
        assert!((0.058..0.064).contains(&opening), "{opening}");
        assert!((c.rect.y - k.cy).abs() < 2.0, "{} vs {}", c.rect.y, k.cy);
        // 6.6 cm clears it: the network's opening stays.
        let c = pick(0.0, 0.6);
        assert!((c.rect.width_px - 90.0).abs() < 0.5, "{}", c.rect.width_px);
        // 9.9 cm is more than the gripper opens: the stroke, which clears it.
        let c = pick(0.0, 0.9);
        let opening = c.rect.width_px * px_m;
        assert!((opening - cfg.max_opening_m).abs() < 1e-6, "{opening}");
        // 22 px off the box's centre, clearing it about that centre would take more than
        // the 8 cm stroke: the fingers are centred on the box instead.
        let c = pick(22.0, 0.2);
        assert!(across(&c) < 1e-6, "{}", c.rect.angle_rad);
        let opening = c.rect.width_px * px_m;
        assert!((0.058..0.064).contains(&opening), "{opening}");
        assert!((c.rect.y - k.cy).abs() < 2.0, "{} vs {}", c.rect.y, k.cy);
    }

    #[test]
    fn a_network_angle_near_the_narrow_axis_is_refined_to_it() {
        // The 6x4 cm box's narrow axis is image v; the network closes 12 degrees off it,
        // then 45 degrees off it.
        let (k, depth, rgb) = scene();
        let view = view(&k, &depth, &rgb);
        let cfg = FusionConfig::default();
        let plane = support_plane(&view, cfg.plane_tolerance_m, 1).unwrap();
        let sil = |i: usize| not_table(&view, &plane, &cfg, i);
        let gaze = GazeInImage {
            u: k.cx,
            v: k.cy,
            sigma_px: 8.0,
        };
        let region = surface_region(&view, &plane, &gaze, 30.0, &cfg).unwrap();
        let n = 64;
        let spec = CropSpec::centred(k.cx.round(), k.cy.round(), n);
        let pick = |theta_deg: f64| {
            let t = 2.0 * theta_deg.to_radians();
            let m = peak_maps(n, t.cos() as f32, t.sin() as f32, 0.6);
            choose(&m, &spec, &region, &sil, &view, &gaze, &cfg).unwrap()
        };
        let off_axis = |c: &Choice| {
            crate::grasp::rect::angle_between_lines(c.rect.angle_rad, std::f64::consts::FRAC_PI_2)
                .to_degrees()
        };
        let c = pick(78.0);
        assert_eq!(c.angle_source, AngleSource::Refined);
        assert!(off_axis(&c) < 1.0, "{}", off_axis(&c));
        let opening = c.rect.width_px * 0.45 / k.fx;
        assert!((0.058..0.064).contains(&opening), "{opening}");
        let c = pick(45.0);
        assert_eq!(c.angle_source, AngleSource::Model);
        assert!((off_axis(&c) - 45.0).abs() < 1.0, "{}", off_axis(&c));
    }

    /// A mask `w` x `h` from a predicate on pixel centres.
    fn mask(w: usize, h: usize, inside: impl Fn(f64, f64) -> bool) -> Vec<bool> {
        (0..w * h)
            .map(|i| inside((i % w) as f64, (i / w) as f64))
            .collect()
    }

    #[test]
    fn a_pad_meets_the_lobe_beside_the_chord() {
        let (w, h) = (300, 200);
        // A bar x 100..140 across y 45..55, a lobe below it reaching left to x = 80 at
        // y 54..70 (in the pad's strip, not on the centre line), and a separate block at
        // x 160..170 on the line.
        let m = mask(w, h, |x, y| {
            ((100.0..=140.0).contains(&x) && (45.0..=55.0).contains(&y))
                || ((80.0..=140.0).contains(&x) && (54.0..=70.0).contains(&y))
                || ((160.0..=170.0).contains(&x) && (45.0..=55.0).contains(&y))
        });
        let sil = |i: usize| m[i];
        let centre = (120.0, 50.0);
        let chord = span_along(sil, w, h, centre, 0.0, 100.0, 3.0).unwrap();
        assert!(
            (chord.0 + 20.0).abs() <= 0.5 && (chord.1 - 20.0).abs() <= 0.5,
            "{chord:?}"
        );
        let strip = strip_span(&sil, (w, h), centre, 0.0, chord, 100.0, 8.0, 3.0);
        // The lobe widens it to x = 80; the separate block does not join it.
        assert!((strip.0 + 40.0).abs() <= 0.5, "{strip:?}");
        assert!((strip.1 - 20.0).abs() <= 0.5, "{strip:?}");
        // A narrow strip that misses the lobe is the chord.
        let thin = strip_span(&sil, (w, h), centre, 0.0, chord, 100.0, 3.0, 3.0);
        assert_eq!(thin, chord);
    }

    #[test]
    fn a_grasp_off_a_balls_widest_line_moves_onto_it_and_a_bar_grasp_stays() {
        let (w, h) = (300, 300);
        let cfg = FusionConfig::default();
        // 1000 px a metre: the stroke is 80 px, a pad's half width 8, the tolerance 3.
        let px_per_m = 1000.0;
        // A ball 70 px across at (150, 150) whose top rises to 35 mm, and a flat bar 12 px
        // across, x 20..120, y 40..52, 12 mm high, seen from 0.4 m.
        let ball = |x: f64, y: f64, r: f64| r * r - (x - 150.0).powi(2) - (y - 150.0).powi(2);
        let on_bar = |x: f64, y: f64| (20.0..=120.0).contains(&x) && (40.0..=52.0).contains(&y);
        let m = mask(w, h, |x, y| ball(x, y, 35.0) >= 0.0 || on_bar(x, y));
        let depth: Vec<f32> = (0..w * h)
            .map(|i| {
                let (x, y) = ((i % w) as f64, (i / w) as f64);
                let top = if on_bar(x, y) {
                    12.0
                } else {
                    ball(x, y, 35.0).max(0.0).sqrt()
                };
                (0.4 - top / 1000.0) as f32
            })
            .collect();
        let across = |r: &GraspRect, m: &[bool], d: &[f32]| {
            centre_across(r, m, &|i: usize| m[i], d, (w, h), px_per_m, &cfg)
        };
        // Closing along x, 25 px below the ball's middle: it moves up to within a few
        // pixels of it (where the top under the pad edges differs by under 3 mm: 6 px off,
        // the pads' strip covers the widest line), keeping its angle and opening.
        let off = GraspRect::new(150.0, 175.0, 0.0, 78.0, 39.0);
        let r = across(&off, &m, &depth);
        assert!((r.x - 150.0).abs() < 1e-9, "{r:?}");
        assert!((r.y - 150.0).abs() <= 7.0, "{r:?}");
        assert_eq!((r.angle_rad, r.width_px, r.jaw_px), (0.0, 78.0, 39.0));
        // The same outline flat (a disc 35 mm high): no dome, so it stays.
        let flat = vec![0.365f32; w * h];
        assert_eq!(across(&off, &m, &flat), off);
        // Across the bar (closing along y) in its middle and near its end: the chord is
        // the same under both pad edges in the middle, so it stays; with a pad edge off
        // the end it moves in until the surface's depth is found within 2 px of that edge.
        let right = std::f64::consts::FRAC_PI_2;
        let mid = GraspRect::new(70.0, 46.0, right, 30.0, 15.0);
        assert_eq!(across(&mid, &m, &depth), mid);
        let end = GraspRect::new(116.0, 46.0, right, 30.0, 15.0);
        let r = across(&end, &m, &depth);
        assert!((110.0..=114.0).contains(&r.x), "{r:?}");
        // A blade that widens gently (its edges 7 degrees off its axis), rounded across and
        // rising 0.3 mm a pixel towards its wide end (the narrower side is deeper, by 4.8
        // mm over the pads' width): only the outline's slope, too small, keeps it.
        let blade_at = |x: f64, y: f64| {
            let half = (250.0 - x) / 8.0;
            ((150.0..=250.0).contains(&x) && (y - 150.0).abs() <= half).then_some(half)
        };
        let blade = mask(w, h, |x, y| blade_at(x, y).is_some());
        let blade_depth: Vec<f32> = (0..w * h)
            .map(|i| {
                let (x, y) = ((i % w) as f64, (i / w) as f64);
                let top = blade_at(x, y).map_or(0.0, |half| {
                    8.0 - 8.0 * ((y - 150.0) / half).powi(2) + 0.3 * (250.0 - x)
                });
                (0.4 - top / 1000.0) as f32
            })
            .collect();
        let on_blade = GraspRect::new(200.0, 150.0, right, 30.0, 15.0);
        assert_eq!(across(&on_blade, &blade, &blade_depth), on_blade);
        // A ball wider than the stroke is not walked onto: a 100 px one.
        let big = mask(w, h, |x, y| ball(x, y, 50.0) >= 0.0);
        let big_depth: Vec<f32> = (0..w * h)
            .map(|i| {
                let (x, y) = ((i % w) as f64, (i / w) as f64);
                (0.4 - ball(x, y, 50.0).max(0.0).sqrt() / 1000.0) as f32
            })
            .collect();
        let off = GraspRect::new(150.0, 190.0, 0.0, 78.0, 39.0);
        let r = across(&off, &big, &big_depth);
        // (what the pads meet passes 80 px above y = 189)
        assert!((188.5..=189.5).contains(&r.y), "{r:?}");
    }

    #[test]
    fn a_closing_line_too_long_for_the_stroke_is_turned_until_it_fits() {
        let (w, h) = (300, 300);
        // A bar 200 px long along x and 20 px across: its narrow axis is the image y.
        let m = mask(w, h, |x, y| {
            (x - 150.0).abs() <= 100.0 && (y - 150.0).abs() <= 10.0
        });
        let sil = |i: usize| m[i];
        let narrow = std::f64::consts::FRAC_PI_2;
        let limits = (100.0, 60.0, 4.0);
        // Along the narrow axis: kept, the extent the bar's width.
        let on_axis = |a: f64| crate::grasp::rect::angle_between_lines(a, narrow) < 1e-9;
        let (a, lo, hi) = closing_line(&sil, (w, h), (150.0, 150.0), narrow, limits).unwrap();
        assert!(on_axis(a), "{a}");
        assert!((hi - lo - 20.0).abs() <= 1.0, "{lo} {hi}");
        // Along the bar the extent is 200 px, more than the 60 px fit: it turns to the
        // nearest line that fits (at 20 degrees to the bar, 20 / sin 20 = 58 px; the
        // pad's strip adds 4 / tan(a) each side, so a step or two more).
        let (a, lo, hi) = closing_line(&sil, (w, h), (150.0, 150.0), 0.0, limits).unwrap();
        assert!(hi - lo + 1.0 <= 60.0, "{lo} {hi}");
        let off_bar = crate::grasp::rect::angle_between_lines(a, 0.0).to_degrees();
        assert!((20.0..=35.0).contains(&off_bar), "{off_bar}");
        // Nothing fits (a fit narrower than the bar): the axis, with its extent.
        let (a, lo, hi) =
            closing_line(&sil, (w, h), (150.0, 150.0), narrow, (100.0, 10.0, 4.0)).unwrap();
        assert!(on_axis(a), "{a}");
        assert!((hi - lo - 20.0).abs() <= 1.0, "{lo} {hi}");
    }

    #[test]
    fn a_few_noisy_pixels_are_passed_over_for_the_surface_beyond() {
        let (k, mut depth, rgb) = scene();
        let w = k.width as usize;
        // A 3x3 patch standing 2 cm off the table 80 px left of the box's centre (the
        // box's edge is 41 px left of it): a seed, but no surface.
        let (bu, bv) = (k.cx as usize - 80, k.cy as usize);
        for v in bv - 1..=bv + 1 {
            for u in bu - 1..=bu + 1 {
                depth[v * w + u] = 0.48;
            }
        }
        let view = view(&k, &depth, &rgb);
        let cfg = FusionConfig::default();
        let plane = support_plane(&view, cfg.plane_tolerance_m, 1).unwrap();
        let gaze = GazeInImage {
            u: bu as f64,
            v: bv as f64,
            sigma_px: 10.0,
        };
        // Within reach of the box: the box, not the patch.
        let region = surface_region(&view, &plane, &gaze, 60.0, &cfg).unwrap();
        assert!(!region[bv * w + bu]);
        assert!(region[k.cy as usize * w + k.cx as usize]);
        // Only the patch within reach: no surface.
        assert!(matches!(
            surface_region(&view, &plane, &gaze, 20.0, &cfg),
            Err(FusionError::NoSurface { .. })
        ));
    }
}
