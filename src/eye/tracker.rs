//! From the four near-eye images of one instant to one gaze ray: per eye,
//! the glints matched to the LEDs that made them (predicted as reflections on
//! the corneal sphere and refined), the cornea centre from the glint rays, the
//! optical axis (the paper's refraction-free planes, or ours through the
//! pupil disc traced back through the cornea), the visual axis through the user's calibrated
//! kappa; both eyes combined with their confidences. A fixation filter turns
//! the stream of rays into dwell-confirmed fixations and rides out blinks.
//!
//! It reads images and calibrations only.

use super::gaze::{
    closest_point, cornea_center, line_gap, optical_axis_paper, pupil_disc_refracted,
    pupil_rays_refracted, CorneaModel, EyeCameraCalib, Kappa,
};
use super::pupil::{GlintObs, PupilObs};
use nalgebra::{Point3, Unit, Vector3};
use serde::{Deserialize, Serialize};

/// Which optical-axis model the tracker uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GazeMode {
    /// The paper's equations 1-3: planes through camera, pupil and glint.
    Paper,
    /// The pupil centre refracted through the corneal sphere (Guestrin and Eizenman).
    Refraction,
}

/// One eye's calibration: its two cameras (with their LEDs), a nominal rotation
/// centre (from the headset's fit) and the user's kappa for each mode.
#[derive(Clone, Debug)]
pub struct EyeCalib {
    pub cameras: [EyeCameraCalib; 2],
    pub rotation_center_head: Point3<f64>,
    pub kappa_paper: Kappa,
    pub kappa_refraction: Kappa,
    /// The user's corneal radius, from the calibration ([`calibrate_cornea_radius`]).
    /// While `None` the cornea model's radius is taken and the cornea centre is the
    /// glint planes' point alone; once set, the refraction mode refines the centre by the
    /// glints' reflections ([`cornea_center_reflection`]).
    pub cornea_radius_m: Option<f64>,
}

#[derive(Clone, Debug)]
pub struct TrackerCalib {
    pub eyes: Vec<EyeCalib>,
    pub cornea: CorneaModel,
    /// Nominal distance from the rotation centre to the cornea centre.
    pub rotation_to_cornea_m: f64,
    /// One eye's angular error at full confidence (rad): the spread of the
    /// gaze ray the fusion turns into an attention map.
    pub sigma_eye_rad: f64,
    /// The most the two cameras' refracted pupil rays may miss each other by, and the
    /// range of the pupil's depth in front of the cornea centre, for one eye's
    /// observations to be taken as consistent.
    pub max_pupil_ray_gap_m: f64,
    pub pupil_depth_m: (f64, f64),
    /// Glints smaller than this share of the median matched glint's area are taken
    /// as part-hidden and not used (`match_glints`).
    pub min_glint_area_ratio: f64,
    /// The most a glint's plane may miss the cornea centre by, in pixels, before
    /// the glint is dropped as an outlier (`cornea_center`).
    pub max_glint_residual_px: f64,
    /// The most the two cameras' pupil circles may differ in radius (as a share of
    /// the larger) for one eye's refraction-mode estimate to be taken.
    pub max_pupil_radius_disagreement: f64,
}

impl TrackerCalib {
    pub fn new(eyes: Vec<EyeCalib>) -> Self {
        TrackerCalib {
            eyes,
            cornea: CorneaModel::default(),
            rotation_to_cornea_m: 0.0053,
            sigma_eye_rad: 0.6f64.to_radians(),
            // Consistent observations (eye-eval, 300 frames): gaps under 0.33 mm and
            // depths 3.7-4.6 mm about the modelled 4.2; people's range is wider.
            max_pupil_ray_gap_m: 0.0004,
            pupil_depth_m: (0.003, 0.0055),
            // Eye-eval, 600 frames: 18 of 29 part-hidden glints (centres 0.5-1.6 px off)
            // were under half the median area, against 20 of 3543 visible ones.
            min_glint_area_ratio: 0.5,
            // Visible glints' centres are within 0.5 px of the true reflection.
            max_glint_residual_px: 0.5,
            // Eye-eval, 2000 frames: 99 % of consistent eyes under 0.015; pupils misfitted
            // under a lid reach 0.2.
            max_pupil_radius_disagreement: 0.03,
        }
    }
}

/// One eye's measurement.
#[derive(Clone, Debug)]
pub struct EyeGaze {
    pub cornea_center: Point3<f64>,
    pub optical_axis: Unit<Vector3<f64>>,
    pub visual_axis: Unit<Vector3<f64>>,
    /// The lower of the two pupil fits' confidences.
    pub confidence: f64,
    /// Glints matched to LEDs, per camera.
    pub matched_glints: [Vec<Option<[f64; 2]>>; 2],
}

/// A gaze ray in the head frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GazeRay {
    pub origin: Point3<f64>,
    pub direction: Unit<Vector3<f64>>,
    /// Angular standard deviation (rad).
    pub sigma_rad: f64,
    pub eyes: usize,
}

/// Where LED `led` shows on a cornea of radius `r` about `c`, seen by `cam`:
/// the sphere point whose normal halves the directions to the camera and the
/// LED, projected.
pub fn predict_glint(
    cam: &EyeCameraCalib,
    led: &Point3<f64>,
    c: &Point3<f64>,
    r: f64,
) -> Option<[f64; 2]> {
    let o = cam.center();
    let mut n = ((o - c).normalize() + (led - c).normalize()).try_normalize(1e-12)?;
    // A fixed point: each step shrinks the error by about r / distance.
    for _ in 0..50 {
        let s = c + n * r;
        let next = ((o - s).normalize() + (led - s).normalize()).try_normalize(1e-12)?;
        let done = (next - n).norm() < 1e-13;
        n = next;
        if done {
            break;
        }
    }
    let s = c + n * r;
    let p = cam.head_from_camera.inverse() * s;
    (p.z > 1e-6).then(|| [cam.fx * p.x / p.z + cam.cx, cam.fy * p.y / p.z + cam.cy])
}

/// Each matched glint's miss (x and y, pixels) from where a spherical cornea of radius
/// `r` centred at `c` reflects its LED; `None` where a reflection falls behind a camera.
fn glint_residuals(
    cams: [&EyeCameraCalib; 2],
    matched: [&[Option<[f64; 2]>]; 2],
    c: &Point3<f64>,
    r: f64,
    out: &mut Vec<f64>,
) -> Option<()> {
    out.clear();
    for (cam, m) in cams.iter().zip(matched) {
        for (led, g) in cam.leds_head.iter().zip(m.iter()) {
            if let Some(g) = g {
                let p = predict_glint(cam, led, c, r)?;
                out.push(p[0] - g[0]);
                out.push(p[1] - g[1]);
            }
        }
    }
    Some(())
}

/// The cornea centre moved to where a spherical cornea of radius `r` reflects each
/// matched LED onto its glint: damped Gauss-Newton on the glints' reprojection error in
/// pixels, from `c0`, the glint planes' point. The planes fix the centre without the
/// radius, but along the cameras' common direction only as well as the two nearby
/// cameras triangulate it; the reflections' spread fixes that depth once the user's
/// radius is known. `None` with fewer than four glints, a reflection behind a camera at
/// `c0`, no improvement on it, or a centre moved more than a millimetre (a wrong glint
/// pulling it away rather than a loose depth).
pub fn cornea_center_reflection(
    cams: [&EyeCameraCalib; 2],
    matched: [&[Option<[f64; 2]>]; 2],
    c0: &Point3<f64>,
    r: f64,
) -> Option<Point3<f64>> {
    let cost = |v: &[f64]| v.iter().map(|x| x * x).sum::<f64>();
    let mut f = Vec::new();
    glint_residuals(cams, matched, c0, r, &mut f)?;
    if f.len() < 8 {
        return None;
    }
    let start = cost(&f);
    let (mut c, mut lambda) = (*c0, 1e-3);
    let (mut fp, mut trial) = (Vec::new(), Vec::new());
    // A micrometre: far above the fixed point's precision, far below the errors sought.
    let h = 1e-6;
    'descent: for _ in 0..8 {
        let mut jac = [vec![0.0; f.len()], vec![0.0; f.len()], vec![0.0; f.len()]];
        for (k, col) in jac.iter_mut().enumerate() {
            let mut cp = c;
            cp[k] += h;
            if glint_residuals(cams, matched, &cp, r, &mut fp).is_none() {
                break 'descent;
            }
            for ((j, a), b) in col.iter_mut().zip(&fp).zip(&f) {
                *j = (a - b) / h;
            }
        }
        let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
        let a = nalgebra::Matrix3::from_fn(|i, j| dot(&jac[i], &jac[j]));
        let b = Vector3::from_fn(|i, _| -dot(&jac[i], &f));
        let mut stepped = None;
        for _ in 0..6 {
            let mut damped = a;
            for i in 0..3 {
                damped[(i, i)] *= 1.0 + lambda;
            }
            let Some(inv) = damped.try_inverse() else {
                break 'descent;
            };
            let step = inv * b;
            let next = c + step;
            if glint_residuals(cams, matched, &next, r, &mut trial).is_some()
                && cost(&trial) < cost(&f)
            {
                stepped = Some((next, step.norm()));
                break;
            }
            lambda *= 10.0;
        }
        let Some((next, len)) = stepped else { break };
        c = next;
        std::mem::swap(&mut f, &mut trial);
        lambda = (lambda * 0.3).max(1e-9);
        // A tenth of a micrometre: well inside the glints' noise.
        if len < 1e-7 {
            break;
        }
    }
    (cost(&f) < start && (c - c0).norm() < 1e-3).then_some(c)
}

/// The user's corneal radius from calibration frames (each eye's two observations): in
/// each frame whose glints match at least three LEDs in each camera, the glint planes fix
/// the cornea centre without the radius, and the radius is the one whose reflections of
/// the LEDs from those centres land nearest the glints (a golden-section search over
/// 6-10 mm; people's corneas are about 7.5-8.1). `None` with fewer than three such
/// frames, or a best radius at the search's ends (below 6.1 or above 9.9 mm).
pub fn calibrate_cornea_radius(
    calib: &EyeCalib,
    tc: &TrackerCalib,
    frames: &[[&PupilObs; 2]],
) -> Option<f64> {
    let cams = [&calib.cameras[0], &calib.cameras[1]];
    let sets: Vec<_> = frames
        .iter()
        .filter_map(|obs| glint_cornea(calib, tc, *obs, tc.cornea.radius_m))
        .filter(|(_, m)| m.iter().all(|m| m.iter().flatten().count() >= 3))
        .collect();
    if sets.len() < 3 {
        return None;
    }
    let mut v = Vec::new();
    let mut cost = |r: f64| {
        sets.iter()
            .map(
                |(c, m)| match glint_residuals(cams, [&m[0], &m[1]], c, r, &mut v) {
                    Some(()) => v.iter().map(|x| x * x).sum::<f64>(),
                    None => f64::INFINITY,
                },
            )
            .sum::<f64>()
    };
    let (mut lo, mut hi) = (0.006, 0.010);
    let g = 0.5 * (5f64.sqrt() - 1.0);
    let (mut x1, mut x2) = (hi - g * (hi - lo), lo + g * (hi - lo));
    let (mut f1, mut f2) = (cost(x1), cost(x2));
    // 4 mm to a micrometre.
    while hi - lo > 1e-6 {
        if f1 < f2 {
            (hi, x2, f2) = (x2, x1, f1);
            x1 = hi - g * (hi - lo);
            f1 = cost(x1);
        } else {
            (lo, x1, f1) = (x1, x2, f2);
            x2 = lo + g * (hi - lo);
            f2 = cost(x2);
        }
    }
    let r = 0.5 * (lo + hi);
    (cost(r).is_finite() && r > 0.0061 && r < 0.0099).then_some(r)
}

/// Sets each eye's corneal radius ([`calibrate_cornea_radius`]) from calibration frames,
/// each the four images' observations (eye `i`'s cameras at `2i` and `2i + 1`); an eye
/// whose frames do not fix it gets none (the model's, as before any calibration), not
/// an earlier user's.
pub fn calibrate_cornea_radii(tc: &mut TrackerCalib, frames: &[&[PupilObs]]) {
    for i in 0..tc.eyes.len() {
        let views: Vec<[&PupilObs; 2]> = frames
            .iter()
            .filter_map(|o| Some([o.get(2 * i)?, o.get(2 * i + 1)?]))
            .collect();
        // The search places centres with the model's radius, not an earlier user's.
        tc.eyes[i].cornea_radius_m = None;
        tc.eyes[i].cornea_radius_m = calibrate_cornea_radius(&tc.eyes[i], tc, &views);
    }
}

/// Per camera, each LED's matched glint (pixels), where one was.
type Matched = [Vec<Option<[f64; 2]>>; 2];

/// The cornea centre from the glints (the planes' point, [`cornea_center`]) and the
/// glints matched to LEDs, with those it dropped removed: first matched loosely around
/// a centre placed from the pupil rays and the nominal eye, then tightly around the
/// centre found.
fn glint_cornea(
    calib: &EyeCalib,
    tc: &TrackerCalib,
    obs: [&PupilObs; 2],
    r: f64,
) -> Option<(Point3<f64>, Matched)> {
    let e0 = obs[0].ellipse.as_ref()?;
    let e1 = obs[1].ellipse.as_ref()?;
    let cams = [&calib.cameras[0], &calib.cameras[1]];
    // A first cornea centre: the pupil rays meet near the apparent pupil,
    // about 9 mm out from the rotation centre along the axis.
    let p = closest_point(
        (cams[0].center(), cams[0].ray([e0.cx, e0.cy])),
        (cams[1].center(), cams[1].ray([e1.cx, e1.cy])),
    )?;
    let axis0 = (p - calib.rotation_center_head).try_normalize(1e-9)?;
    let mut c = calib.rotation_center_head + axis0 * tc.rotation_to_cornea_m;
    let mut matched: [Vec<Option<[f64; 2]>>; 2] = [Vec::new(), Vec::new()];
    for tol in [30.0, 6.0] {
        for i in 0..2 {
            matched[i] = match_glints(cams[i], &c, r, &obs[i].glints, tol, tc.min_glint_area_ratio);
        }
        let (centre, dropped) =
            cornea_center(cams, [&matched[0], &matched[1]], tc.max_glint_residual_px)?;
        for (cam, led) in dropped {
            matched[cam][led] = None;
        }
        c = centre;
    }
    Some((c, matched))
}

/// Assigns detected glints to the camera's LEDs: each LED takes the nearest
/// unclaimed glint within `tol_px` of its prediction, closest pairs first. Of three
/// or more matched, those with less than `min_area_ratio` of the median area are
/// dropped, smallest first, while two remain.
pub fn match_glints(
    cam: &EyeCameraCalib,
    c: &Point3<f64>,
    r: f64,
    glints: &[GlintObs],
    tol_px: f64,
    min_area_ratio: f64,
) -> Vec<Option<[f64; 2]>> {
    let mut pairs = Vec::new();
    for (k, led) in cam.leds_head.iter().enumerate() {
        if let Some(p) = predict_glint(cam, led, c, r) {
            for (j, g) in glints.iter().enumerate() {
                let d = ((g.x - p[0]).powi(2) + (g.y - p[1]).powi(2)).sqrt();
                if d <= tol_px {
                    pairs.push((d, k, j));
                }
            }
        }
    }
    pairs.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut take: Vec<Option<usize>> = vec![None; cam.leds_head.len()];
    let mut used = vec![false; glints.len()];
    for (_, k, j) in pairs {
        if take[k].is_none() && !used[j] {
            take[k] = Some(j);
            used[j] = true;
        }
    }
    // A glint much smaller than the others is part-hidden by the lid or cut by the
    // cornea's edge, and its centre is off.
    let mut small: Vec<(usize, usize)> = take
        .iter()
        .enumerate()
        .filter_map(|(k, t)| t.map(|j| (glints[j].area_px, k)))
        .collect();
    small.sort_unstable();
    if small.len() >= 3 {
        let median = small[small.len() / 2].0 as f64;
        let mut keep = small.len();
        for &(area, k) in &small {
            if keep <= 2 || area as f64 >= min_area_ratio * median {
                break;
            }
            take[k] = None;
            keep -= 1;
        }
    }
    take.iter()
        .map(|t| t.map(|j| [glints[j].x, glints[j].y]))
        .collect()
}

/// One eye from its two cameras' pupil and glint observations; `None` when a
/// camera saw no pupil (blink), the glints do not fix the cornea, or the
/// observations disagree (the refracted pupil rays miss each other or meet at an
/// implausible depth, or, with refraction, the two pupil circles differ in size).
pub fn estimate_eye(
    calib: &EyeCalib,
    tc: &TrackerCalib,
    obs: [&PupilObs; 2],
    mode: GazeMode,
) -> Option<EyeGaze> {
    let e0 = obs[0].ellipse.as_ref()?;
    let e1 = obs[1].ellipse.as_ref()?;
    let pupils = [[e0.cx, e0.cy], [e1.cx, e1.cy]];
    let cams = [&calib.cameras[0], &calib.cameras[1]];
    let cornea = CorneaModel {
        radius_m: calib.cornea_radius_m.unwrap_or(tc.cornea.radius_m),
        ..tc.cornea
    };
    let (mut c, matched) = glint_cornea(calib, tc, obs, cornea.radius_m)?;
    // With the user's radius, the reflections fix the centre's depth as well (the
    // refraction mode only: the paper's mode stays the paper's method).
    if calib.cornea_radius_m.is_some() && mode == GazeMode::Refraction {
        if let Some(better) =
            cornea_center_reflection(cams, [&matched[0], &matched[1]], &c, cornea.radius_m)
        {
            c = better;
        }
    }
    // The four observations must agree on one eye: the two pupil rays, refracted into
    // the cornea found from the glints, meet near each other about the pupil's depth in
    // front of the cornea centre. A pupil misfitted in one camera (a lid-cut pupil, the
    // iris's edge) or a wrong glint breaks this, and the eye gives no estimate rather
    // than a wrong one.
    let rays = pupil_rays_refracted(cams, &c, pupils, &cornea)?;
    let pupil = closest_point(rays[0], rays[1])?;
    let depth = (pupil - c).norm();
    if line_gap(rays[0], rays[1]) > tc.max_pupil_ray_gap_m
        || !(tc.pupil_depth_m.0..=tc.pupil_depth_m.1).contains(&depth)
    {
        return None;
    }
    let optical = match mode {
        GazeMode::Refraction => {
            // Traced back onto the pupil's plane, the two ellipses must be one circle: an
            // ellipse fitted to a lid-cut arc gives a circle of another size.
            let disc = pupil_disc_refracted(cams, &c, [e0, e1], pupil, &cornea)?;
            if disc.radius_disagreement > tc.max_pupil_radius_disagreement {
                return None;
            }
            Unit::try_new(disc.center - c, 1e-9)?
        }
        GazeMode::Paper => {
            // Per camera the glint of the LED nearest to it (the paper's single glint).
            let mut g = [[0.0; 2]; 2];
            for i in 0..2 {
                let o = cams[i].center();
                let best = (0..cams[i].leds_head.len())
                    .filter(|&k| matched[i][k].is_some())
                    .min_by(|&a, &b| {
                        (cams[i].leds_head[a] - o)
                            .norm()
                            .total_cmp(&(cams[i].leds_head[b] - o).norm())
                    })?;
                g[i] = matched[i][best]?;
            }
            optical_axis_paper(cams, pupils, g)?
        }
    };
    let kappa = match mode {
        GazeMode::Paper => calib.kappa_paper,
        GazeMode::Refraction => calib.kappa_refraction,
    };
    Some(EyeGaze {
        cornea_center: c,
        optical_axis: optical,
        visual_axis: kappa.visual_axis(&optical),
        confidence: obs[0].confidence.min(obs[1].confidence),
        matched_glints: matched,
    })
}

/// Both eyes into one ray from between the corneas: directions weighted by
/// confidence, spread shrinking with the number of eyes that agree.
pub fn binocular(eyes: &[EyeGaze], tc: &TrackerCalib) -> Option<GazeRay> {
    let w: Vec<f64> = eyes.iter().map(|e| e.confidence.max(1e-3)).collect();
    let total: f64 = w.iter().sum();
    if eyes.is_empty() || total <= 0.0 {
        return None;
    }
    let mut o = Vector3::zeros();
    let mut d = Vector3::zeros();
    let mut info = 0.0;
    for (e, &wi) in eyes.iter().zip(&w) {
        o += e.cornea_center.coords * (wi / total);
        d += e.visual_axis.into_inner() * wi;
        info += (wi / tc.sigma_eye_rad).powi(2);
    }
    Some(GazeRay {
        origin: Point3::from(o),
        direction: Unit::try_new(d, 1e-9)?,
        sigma_rad: 1.0 / info.sqrt(),
        eyes: eyes.len(),
    })
}

/// The whole instant: observations ordered as the calibration's eyes and
/// cameras (eye 0 camera 0, eye 0 camera 1, eye 1 camera 0, ...).
pub fn gaze_ray(obs: &[PupilObs], tc: &TrackerCalib, mode: GazeMode) -> Option<GazeRay> {
    let eyes: Vec<EyeGaze> = tc
        .eyes
        .iter()
        .enumerate()
        .filter_map(|(i, e)| {
            let a = obs.get(2 * i)?;
            let b = obs.get(2 * i + 1)?;
            estimate_eye(e, tc, [a, b], mode)
        })
        .collect();
    binocular(&eyes, tc)
}

/// Dwell-based selection over a stream (dispersion threshold, as in I-DT):
/// a fixation is confirmed when the rays of the last `dwell_s` stay within
/// `dispersion_rad` of their mean; gaps (blinks) up to `max_gap_s` are ridden out.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FixationConfig {
    pub dwell_s: f64,
    pub dispersion_deg: f64,
    pub max_gap_s: f64,
}

impl Default for FixationConfig {
    fn default() -> Self {
        FixationConfig {
            dwell_s: 0.4,
            dispersion_deg: 1.5,
            max_gap_s: 0.25,
        }
    }
}

/// A confirmed fixation: the mean ray and its uncertainty.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Fixation {
    pub ray: GazeRay,
    pub start_s: f64,
    pub end_s: f64,
    pub samples: usize,
}

#[derive(Clone, Debug, Default)]
pub struct FixationFilter {
    pub cfg: FixationConfig,
    window: Vec<(f64, GazeRay)>,
    last_seen_s: Option<f64>,
}

impl FixationFilter {
    pub fn new(cfg: FixationConfig) -> Self {
        FixationFilter {
            cfg,
            window: Vec::new(),
            last_seen_s: None,
        }
    }

    /// Adds the ray at time `t` (`None` for a blink or a lost frame); returns the
    /// fixation once one is confirmed.
    pub fn push(&mut self, t: f64, ray: Option<GazeRay>) -> Option<Fixation> {
        // A gap longer than `max_gap_s` since the last ray restarts the dwell, whether the
        // frames between were pushed as `None` (blinks) or never came (a camera that
        // dropped frames, a pause in reading them).
        if self.last_seen_s.is_some_and(|s| t - s > self.cfg.max_gap_s) {
            self.window.clear();
        }
        let ray = ray?;
        self.last_seen_s = Some(t);
        self.window.push((t, ray));
        let limit = self.cfg.dispersion_deg.to_radians();
        // Drop the oldest samples until the window is one fixation.
        loop {
            let mean = mean_ray(&self.window);
            let spread = self
                .window
                .iter()
                .map(|(_, r)| angle(&r.direction, &mean.direction))
                .fold(0.0, f64::max);
            if spread <= limit || self.window.len() <= 1 {
                break;
            }
            self.window.remove(0);
        }
        let start = self.window.first().map(|w| w.0).unwrap_or(t);
        if t - start + 1e-9 < self.cfg.dwell_s {
            return None;
        }
        let mut ray = mean_ray(&self.window);
        let n = self.window.len() as f64;
        let spread2 = self
            .window
            .iter()
            .map(|(_, r)| angle(&r.direction, &ray.direction).powi(2))
            .sum::<f64>()
            / n;
        let meas = self.window.iter().map(|(_, r)| r.sigma_rad).sum::<f64>() / n;
        ray.sigma_rad = (meas * meas / n + spread2).sqrt().max(meas * 0.5);
        let f = Fixation {
            ray,
            start_s: start,
            end_s: t,
            samples: self.window.len(),
        };
        self.window.clear();
        Some(f)
    }
}

fn angle(a: &Unit<Vector3<f64>>, b: &Unit<Vector3<f64>>) -> f64 {
    a.dot(b).clamp(-1.0, 1.0).acos()
}

fn mean_ray(w: &[(f64, GazeRay)]) -> GazeRay {
    let n = w.len().max(1) as f64;
    let o = w.iter().map(|(_, r)| r.origin.coords).sum::<Vector3<f64>>() / n;
    let d = w
        .iter()
        .map(|(_, r)| r.direction.into_inner())
        .sum::<Vector3<f64>>();
    GazeRay {
        origin: Point3::from(o),
        direction: Unit::try_new(d, 1e-12).unwrap_or(w[0].1.direction),
        sigma_rad: w.iter().map(|(_, r)| r.sigma_rad).sum::<f64>() / n,
        eyes: w.iter().map(|(_, r)| r.eyes).min().unwrap_or(0),
    }
}

/// Where a gaze ray (world frame) first meets a point cloud (world frame): the
/// nearest cluster of points within the ray's cone. Returns the point and its
/// distance along the ray.
pub fn intersect_cloud(
    origin: &Point3<f64>,
    dir: &Unit<Vector3<f64>>,
    cone_rad: f64,
    cloud: &[Point3<f64>],
) -> Option<(Point3<f64>, f64)> {
    let tan = cone_rad.tan();
    let mut ts: Vec<f64> = cloud
        .iter()
        .filter_map(|p| {
            let v = p - origin;
            let t = v.dot(dir);
            if t <= 0.05 {
                return None;
            }
            let perp = (v - dir.into_inner() * t).norm();
            (perp <= t * tan + 0.002).then_some(t)
        })
        .collect();
    if ts.len() < 3 {
        return None;
    }
    ts.sort_by(f64::total_cmp);
    // The first surface: the median of the points within 1.5 cm of the nearest few.
    let front = ts[ts.len().min(3) - 1];
    let near: Vec<f64> = ts.iter().copied().filter(|&t| t <= front + 0.015).collect();
    let t = near[near.len() / 2];
    Some((origin + dir.into_inner() * t, t))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::math::Pose;

    fn cam() -> EyeCameraCalib {
        EyeCameraCalib {
            fx: 500.0,
            fy: 500.0,
            cx: 200.0,
            cy: 200.0,
            head_from_camera: Pose::identity(),
            leds_head: vec![Point3::new(-0.01, 0.0, 0.0), Point3::new(0.01, 0.0, 0.0)],
        }
    }

    #[test]
    fn glint_prediction_obeys_the_law_of_reflection() {
        let c = cam();
        let centre = Point3::new(0.002, -0.001, 0.04);
        for led in &c.leds_head {
            let g = predict_glint(&c, led, &centre, 0.0078).unwrap();
            // Back on the sphere along the pixel's ray, the normal bisects the
            // directions to camera and LED.
            let d = c.ray(g);
            let oc = -centre.coords;
            let b = oc.dot(&d);
            let t = -b - (b * b - (oc.norm_squared() - 0.0078f64.powi(2))).sqrt();
            let s = Point3::from(d * t);
            let n = (s - centre).normalize();
            let to_cam = (-s.coords).normalize();
            let to_led = (led - s).normalize();
            assert!((n.dot(&to_cam) - n.dot(&to_led)).abs() < 1e-7);
            assert!(n.cross(&(to_cam + to_led)).norm() < 1e-6);
        }
    }

    #[test]
    fn glints_match_their_leds_despite_a_stray_reflection() {
        let c = cam();
        let centre = Point3::new(0.0, 0.0, 0.04);
        let p: Vec<[f64; 2]> = c
            .leds_head
            .iter()
            .map(|l| predict_glint(&c, l, &centre, 0.0078).unwrap())
            .collect();
        let obs = |x: f64, y: f64| GlintObs { x, y, area_px: 4 };
        let glints = vec![
            obs(p[1][0] + 1.0, p[1][1]),
            obs(p[0][0] + 12.0, p[0][1] + 3.0),
            obs(p[0][0] - 0.5, p[0][1] + 0.5),
        ];
        let m = match_glints(&c, &centre, 0.0078, &glints, 6.0, 0.5);
        assert_eq!(m[0], Some([p[0][0] - 0.5, p[0][1] + 0.5]));
        assert_eq!(m[1], Some([p[1][0] + 1.0, p[1][1]]));
        let none = match_glints(&c, &centre, 0.0078, &glints[1..2], 6.0, 0.5);
        assert_eq!(none, vec![None, None]);
    }

    #[test]
    fn a_part_hidden_glint_is_not_matched() {
        let mut c = cam();
        c.leds_head = (0..4)
            .map(|k| Point3::new(-0.015 + 0.01 * k as f64, 0.005 * (k % 2) as f64, 0.0))
            .collect();
        let centre = Point3::new(0.0, 0.0, 0.04);
        let glints: Vec<GlintObs> = c
            .leds_head
            .iter()
            .zip([9, 8, 2, 10])
            .map(|(l, area_px)| {
                let p = predict_glint(&c, l, &centre, 0.0078).unwrap();
                GlintObs {
                    x: p[0],
                    y: p[1],
                    area_px,
                }
            })
            .collect();
        let m = match_glints(&c, &centre, 0.0078, &glints, 6.0, 0.5);
        assert_eq!(
            m.iter().map(Option::is_some).collect::<Vec<_>>(),
            [true, true, false, true]
        );
        // Never fewer than two, the smallest going first.
        let m = match_glints(&c, &centre, 0.0078, &glints, 6.0, 2.0);
        assert_eq!(
            m.iter().map(Option::is_some).collect::<Vec<_>>(),
            [true, false, false, true]
        );
    }

    fn ray(yaw_deg: f64) -> GazeRay {
        let a = yaw_deg.to_radians();
        GazeRay {
            origin: Point3::origin(),
            direction: Unit::new_normalize(Vector3::new(a.cos(), a.sin(), 0.0)),
            sigma_rad: 0.01,
            eyes: 2,
        }
    }

    #[test]
    fn fixations_need_the_dwell_and_survive_a_short_blink() {
        let mut f = FixationFilter::new(FixationConfig::default());
        // A glance at 10 deg, a saccade to 0 deg.
        for i in 0..5 {
            assert!(f.push(i as f64 / 30.0, Some(ray(10.0))).is_none());
        }
        let mut got = None;
        for i in 5..40 {
            let t = i as f64 / 30.0;
            let r = if (12..16).contains(&i) {
                None
            } else {
                Some(ray(0.2 * ((i % 3) as f64 - 1.0)))
            };
            if let Some(x) = f.push(t, r) {
                got = Some((i, x));
                break;
            }
        }
        let (i, fix) = got.expect("a fixation");
        assert!(fix.start_s >= 5.0 / 30.0 - 1e-9, "{fix:?}");
        assert!(i as f64 / 30.0 - fix.start_s >= 0.4 - 1e-9);
        assert!(fix.ray.direction.y.abs() < 0.01);
        // A long gap restarts the dwell.
        let mut f = FixationFilter::new(FixationConfig::default());
        for i in 0..10 {
            f.push(i as f64 / 30.0, Some(ray(0.0)));
        }
        assert!(f.push(0.8, None).is_none());
        assert!(f.push(0.9, Some(ray(0.0))).is_none());
        // So does a long gap with no frames at all: rays from before a pause and one
        // after it are not a dwell over the pause.
        let mut f = FixationFilter::new(FixationConfig::default());
        for i in 0..3 {
            assert!(f.push(i as f64 / 30.0, Some(ray(0.0))).is_none());
        }
        assert!(f.push(2.0, Some(ray(0.0))).is_none());
        let fix = (1..20)
            .find_map(|i| f.push(2.0 + i as f64 / 30.0, Some(ray(0.0))))
            .expect("a fixation after the pause");
        assert!(fix.start_s >= 2.0, "{fix:?}");
    }

    #[test]
    fn the_ray_meets_the_first_surface_of_a_cloud() {
        let mut cloud = Vec::new();
        for i in -20..=20 {
            for j in -20..=20 {
                // A table at z = 0 and a box top at z = 0.05 over x in [0.9, 1.1].
                let (x, y) = (1.0 + i as f64 * 0.01, j as f64 * 0.01);
                cloud.push(Point3::new(x, y, 0.0));
                if (x - 1.0).abs() <= 0.1 && y.abs() <= 0.1 {
                    cloud.push(Point3::new(x, y, 0.05));
                }
            }
        }
        let o = Point3::new(0.0, 0.0, 0.5);
        let d = Unit::new_normalize(Point3::new(1.0, 0.0, 0.05) - o);
        let (p, _) = intersect_cloud(&o, &d, 0.01, &cloud).unwrap();
        assert!((p.z - 0.05).abs() < 0.01 && (p.x - 1.0).abs() < 0.03, "{p}");
        let away = Unit::new_normalize(Vector3::new(-1.0, 0.0, 0.0));
        assert!(intersect_cloud(&o, &away, 0.01, &cloud).is_none());
    }
}
