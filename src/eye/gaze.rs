//! 3D eye geometry from two calibrated near-eye cameras: the optical axis
//! as the paper computes it (equations 1-3: back-projected pupil and glint
//! rays span a plane per camera through the optical axis, refraction
//! ignored; the axis is n1 x n2), the cornea centre from the glint rays
//! (Guestrin and Eizenman 2006: each glint's plane through its camera and LED
//! holds the centre; all planes of both cameras meet there in least squares),
//! and the pupil as a disc traced back through the cornea.

use crate::eye::ellipse::Ellipse;
use crate::math::Pose;
use nalgebra::{Point3, Unit, Vector3};

/// A near-eye camera's calibration: pinhole intrinsics, its pose in the head
/// frame (optical frame: z forward, x right, y down) and the LEDs it lights.
#[derive(Clone, Debug)]
pub struct EyeCameraCalib {
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
    pub head_from_camera: Pose,
    pub leds_head: Vec<Point3<f64>>,
}

impl EyeCameraCalib {
    pub fn center(&self) -> Point3<f64> {
        Point3::from(self.head_from_camera.translation.vector)
    }

    /// The unit ray through pixel `px`, in the head frame (equations 1-2).
    pub fn ray(&self, px: [f64; 2]) -> Vector3<f64> {
        let d = Vector3::new(
            (px[0] - self.cx) / self.fx,
            (px[1] - self.cy) / self.fy,
            1.0,
        );
        (self.head_from_camera.rotation * d).normalize()
    }
}

/// The optical axis from each camera's pupil centre and one glint (pixels),
/// pointing out of the eye (away from the head, +x). `None` if the planes are
/// parallel.
pub fn optical_axis_paper(
    cams: [&EyeCameraCalib; 2],
    pupils: [[f64; 2]; 2],
    glints: [[f64; 2]; 2],
) -> Option<Unit<Vector3<f64>>> {
    let n: Vec<Vector3<f64>> = (0..2)
        .map(|i| cams[i].ray(pupils[i]).cross(&cams[i].ray(glints[i])))
        .collect();
    let a = n[0].cross(&n[1]);
    let a = Unit::try_new(a, 1e-12)?;
    Some(if a.x < 0.0 { -a } else { a })
}

/// A glint by its camera (0 or 1) and LED index.
pub type GlintId = (usize, usize);

/// The cornea centre from glints of at least two LEDs in each of two cameras
/// (Guestrin and Eizenman 2006). Each glint's LED, its camera and its back-projected
/// ray span a plane through the centre of a spherical cornea: n = (l - o) x u. The
/// centre is the point nearest all planes of both cameras in least squares. A glint
/// whose plane misses that point by more than `max_residual_px` (the miss over the
/// distance to the camera, in pixels of that camera) is dropped, the worst of those
/// whose camera has more than two first, and the centre solved again: a reflection
/// cut by the lid or the cornea's edge, or a stray one taken for an LED's, has its
/// centre moved. `glints[c][k]` is the image of LED k of camera `c`'s calibration,
/// where seen. Returns the centre and the (camera, LED) pairs dropped; `None` with
/// fewer than two glints in a camera or planes that do not fix a point.
pub fn cornea_center(
    cams: [&EyeCameraCalib; 2],
    glints: [&[Option<[f64; 2]>]; 2],
    max_residual_px: f64,
) -> Option<(Point3<f64>, Vec<GlintId>)> {
    // (camera, LED, unit normal)
    let mut planes: Vec<(usize, usize, Vector3<f64>)> = Vec::new();
    for (c, cam) in cams.iter().enumerate() {
        let o = cam.center();
        for (k, (l, g)) in cam.leds_head.iter().zip(glints[c]).enumerate() {
            if let Some(n) = g.and_then(|g| (l - o).cross(&cam.ray(g)).try_normalize(1e-12)) {
                planes.push((c, k, n));
            }
        }
    }
    let mut dropped = Vec::new();
    loop {
        let count = |c: usize| planes.iter().filter(|p| p.0 == c).count();
        if count(0) < 2 || count(1) < 2 {
            return None;
        }
        // Minimise the sum over planes of (n . (x - o))^2.
        let mut a = nalgebra::Matrix3::zeros();
        let mut b = Vector3::zeros();
        for (c, _, n) in &planes {
            a += n * n.transpose();
            b += n * n.dot(&cams[*c].center().coords);
        }
        // Nearly parallel planes leave the point along their line unfixed.
        let eig = a.symmetric_eigenvalues();
        if eig.min() < 1e-6 * eig.max() {
            return None;
        }
        let x = Point3::from(a.try_inverse()? * b);
        let miss_px = |&(c, _, n): &(usize, usize, Vector3<f64>)| {
            let v = x - cams[c].center();
            n.dot(&v).abs() / v.norm() * cams[c].fx
        };
        let worst = planes
            .iter()
            .enumerate()
            .filter(|(_, p)| count(p.0) > 2)
            .map(|(i, p)| (i, miss_px(p)))
            .max_by(|a, b| a.1.total_cmp(&b.1));
        match worst {
            Some((i, miss)) if miss > max_residual_px => {
                let (c, k, _) = planes.remove(i);
                dropped.push((c, k));
            }
            _ => return Some((x, dropped)),
        }
    }
}

/// Length of the shortest segment between two lines (directions need not be unit).
pub(crate) fn line_gap(
    (p1, d1): (Point3<f64>, Vector3<f64>),
    (p2, d2): (Point3<f64>, Vector3<f64>),
) -> f64 {
    let n = d1.cross(&d2);
    match n.try_normalize(1e-12) {
        Some(n) => (p1 - p2).dot(&n).abs(),
        None => {
            let u = d1.normalize();
            let w = p1 - p2;
            (w - u * w.dot(&u)).norm()
        }
    }
}

/// Midpoint of the shortest segment between two lines.
pub(crate) fn closest_point(
    (p1, d1): (Point3<f64>, Vector3<f64>),
    (p2, d2): (Point3<f64>, Vector3<f64>),
) -> Option<Point3<f64>> {
    let w = p1 - p2;
    let (a, b, c, d, e) = (
        d1.dot(&d1),
        d1.dot(&d2),
        d2.dot(&d2),
        d1.dot(&w),
        d2.dot(&w),
    );
    let den = a * c - b * b;
    if den.abs() < 1e-12 {
        return None;
    }
    let s = (b * e - c * d) / den;
    let t = (a * e - b * d) / den;
    Some(Point3::from(
        (p1.coords + d1 * s + p2.coords + d2 * t) * 0.5,
    ))
}

/// The optical axis as in `optical_axis_paper`, but with each plane through
/// the camera, the cornea centre `c` and the pupil ray: exact when the pupil
/// is seen without refraction, so what remains is refraction's share.
pub fn optical_axis_through_cornea(
    cams: [&EyeCameraCalib; 2],
    c: &Point3<f64>,
    pupils: [[f64; 2]; 2],
) -> Option<Unit<Vector3<f64>>> {
    let n: Vec<Vector3<f64>> = (0..2)
        .map(|i| (c - cams[i].center()).cross(&cams[i].ray(pupils[i])))
        .collect();
    let a = Unit::try_new(n[0].cross(&n[1]), 1e-15)?;
    Some(if a.x < 0.0 { -a } else { a })
}

/// Snell refraction of unit `d` at unit normal `n` (against `d`), ratio n1/n2.
fn refract(d: &Vector3<f64>, n: &Vector3<f64>, eta: f64) -> Option<Vector3<f64>> {
    let cos_i = -n.dot(d);
    let k = 1.0 - eta * eta * (1.0 - cos_i * cos_i);
    (k >= 0.0).then(|| d * eta + n * (eta * cos_i - k.sqrt()))
}

/// Corneal model used by the refraction mode.
#[derive(Clone, Copy, Debug, serde::Serialize, serde::Deserialize)]
pub struct CorneaModel {
    pub radius_m: f64,
    pub refractive_index: f64,
}

impl Default for CorneaModel {
    fn default() -> Self {
        CorneaModel {
            radius_m: 0.0078,
            refractive_index: 1.3375,
        }
    }
}

/// The pupil centre in 3D with refraction (after Guestrin and Eizenman): each
/// camera's pupil ray is refracted where it enters the corneal sphere about
/// `c`, and the two refracted rays meet at the pupil centre.
pub fn pupil_center_refracted(
    cams: [&EyeCameraCalib; 2],
    c: &Point3<f64>,
    pupils: [[f64; 2]; 2],
    cornea: &CorneaModel,
) -> Option<Point3<f64>> {
    let [a, b] = pupil_rays_refracted(cams, c, pupils, cornea)?;
    closest_point(a, b)
}

/// Each camera's pupil ray refracted where it enters the corneal sphere about `c`:
/// (entry point, direction inside the cornea).
pub fn pupil_rays_refracted(
    cams: [&EyeCameraCalib; 2],
    c: &Point3<f64>,
    pupils: [[f64; 2]; 2],
    cornea: &CorneaModel,
) -> Option<[(Point3<f64>, Vector3<f64>); 2]> {
    Some([
        refracted_ray(cams[0], c, pupils[0], cornea)?,
        refracted_ray(cams[1], c, pupils[1], cornea)?,
    ])
}

/// The ray through pixel `px` refracted where it enters the corneal sphere about
/// `c`: (entry point, direction inside the cornea); `None` if it misses the sphere.
pub fn refracted_ray(
    cam: &EyeCameraCalib,
    c: &Point3<f64>,
    px: [f64; 2],
    cornea: &CorneaModel,
) -> Option<(Point3<f64>, Vector3<f64>)> {
    let o = cam.center();
    let d = cam.ray(px);
    let oc = o - c;
    let b = oc.dot(&d);
    let disc = b * b - (oc.norm_squared() - cornea.radius_m * cornea.radius_m);
    if disc < 0.0 {
        return None;
    }
    let s = o + d * (-b - disc.sqrt());
    let n = (s - c) / cornea.radius_m;
    Some((s, refract(&d, &n, 1.0 / cornea.refractive_index)?))
}

/// The pupil as a disc in 3D, free of the bias of taking the image ellipse's centre
/// for the image of the pupil's centre (refraction magnifies the near side of the
/// pupil more than the far side): each camera's fitted ellipse is traced back
/// through the cornea onto the pupil's plane, a circle is fitted there, and the two
/// cameras' circles are met as their centre rays are. Starts from `pupil`, the
/// centre rays' meeting point.
pub fn pupil_disc_refracted(
    cams: [&EyeCameraCalib; 2],
    c: &Point3<f64>,
    ellipses: [&Ellipse; 2],
    pupil: Point3<f64>,
    cornea: &CorneaModel,
) -> Option<PupilDisc> {
    const SAMPLES: usize = 24;
    // Per camera the outline's and the centre's rays inside the cornea; only the plane
    // they are cut by changes from one round to the next.
    let mut outline: [Vec<(Point3<f64>, Vector3<f64>)>; 2] = [Vec::new(), Vec::new()];
    let mut centre_dir = [Vector3::zeros(); 2];
    for k in 0..2 {
        let e = ellipses[k];
        let (sin, cos) = e.angle_rad.sin_cos();
        outline[k] = (0..SAMPLES)
            .filter_map(|j| {
                let t = std::f64::consts::TAU * j as f64 / SAMPLES as f64;
                let (x, y) = (e.a * t.cos(), e.b * t.sin());
                let px = [e.cx + x * cos - y * sin, e.cy + x * sin + y * cos];
                refracted_ray(cams[k], c, px, cornea)
            })
            .collect();
        centre_dir[k] = refracted_ray(cams[k], c, [e.cx, e.cy], cornea)?.1;
    }
    let mut p = pupil;
    let mut radii = [0.0; 2];
    for _ in 0..3 {
        let axis = (p - c).try_normalize(1e-12)?;
        // Any direction across the axis: from z, or from x where the axis is within 26 deg
        // of z (the cross product would be short).
        let across = if axis.z.abs() < 0.9 {
            Vector3::z()
        } else {
            Vector3::x()
        };
        let u = axis.cross(&across).try_normalize(1e-9)?;
        let v = axis.cross(&u);
        let mut lines = Vec::with_capacity(2);
        for k in 0..2 {
            // Points of the circle's plane, in (u, v) about p.
            let mut pts = Vec::with_capacity(SAMPLES);
            for &(s, d) in &outline[k] {
                let den = d.dot(&axis);
                if den.abs() < 1e-9 {
                    continue;
                }
                let q = s + d * ((p - s).dot(&axis) / den) - p;
                pts.push([q.dot(&u), q.dot(&v)]);
            }
            let (m, r) = fit_circle(&pts)?;
            radii[k] = r;
            lines.push((p + u * m[0] + v * m[1], centre_dir[k]));
        }
        p = closest_point(lines[0], lines[1])?;
    }
    Some(PupilDisc {
        center: p,
        radius_m: 0.5 * (radii[0] + radii[1]),
        radius_disagreement: (radii[0] - radii[1]).abs() / radii[0].max(radii[1]),
    })
}

/// The pupil in 3D, from `pupil_disc_refracted`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PupilDisc {
    pub center: Point3<f64>,
    pub radius_m: f64,
    /// How far the two cameras' circles differ in radius, as a share of the larger:
    /// well under 0.02 when both ellipses fit the pupil.
    pub radius_disagreement: f64,
}

/// Least-squares circle through points (Kasa's algebraic fit): centre and radius;
/// `None` for fewer than three points or collinear ones.
fn fit_circle(pts: &[[f64; 2]]) -> Option<([f64; 2], f64)> {
    if pts.len() < 3 {
        return None;
    }
    // x^2 + y^2 + D x + E y + F = 0, solved in the normal equations.
    let mut m = nalgebra::Matrix3::zeros();
    let mut rhs = Vector3::zeros();
    for &[x, y] in pts {
        let row = Vector3::new(x, y, 1.0);
        m += row * row.transpose();
        rhs -= row * (x * x + y * y);
    }
    let sol = m.try_inverse()? * rhs;
    let centre = [-0.5 * sol.x, -0.5 * sol.y];
    let r2 = centre[0] * centre[0] + centre[1] * centre[1] - sol.z;
    (r2 > 0.0).then(|| (centre, r2.sqrt()))
}

/// The optical axis with refraction: from the cornea centre to the refracted
/// pupil centre.
pub fn optical_axis_refracted(
    cams: [&EyeCameraCalib; 2],
    c: &Point3<f64>,
    pupils: [[f64; 2]; 2],
    cornea: &CorneaModel,
) -> Option<Unit<Vector3<f64>>> {
    let p = pupil_center_refracted(cams, c, pupils, cornea)?;
    Unit::try_new(p - c, 1e-9)
}

/// Horizontal and vertical angles between the optical and visual axes, found
/// by a user fixating known targets.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Kappa {
    /// Rotation about the head's z axis (deg).
    pub alpha_deg: f64,
    /// Rotation about the eye's horizontal axis (deg).
    pub beta_deg: f64,
}

/// A rotation taking x onto `dir` with no roll (z stays up).
fn frame_of(dir: &Vector3<f64>) -> nalgebra::UnitQuaternion<f64> {
    let x = dir.normalize();
    let y = Vector3::z()
        .cross(&x)
        .try_normalize(1e-9)
        .unwrap_or(Vector3::y());
    let z = x.cross(&y);
    nalgebra::UnitQuaternion::from_rotation_matrix(&nalgebra::Rotation3::from_matrix_unchecked(
        nalgebra::Matrix3::from_columns(&[x, y, z]),
    ))
}

impl Kappa {
    /// The visual axis for an optical axis (the same convention as the
    /// modelled eye: kappa applied in the eye's own, roll-free frame).
    pub fn visual_axis(&self, optical: &Vector3<f64>) -> Unit<Vector3<f64>> {
        let k = nalgebra::UnitQuaternion::from_axis_angle(
            &Vector3::z_axis(),
            self.alpha_deg.to_radians(),
        ) * nalgebra::UnitQuaternion::from_axis_angle(
            &Vector3::y_axis(),
            -self.beta_deg.to_radians(),
        );
        Unit::new_normalize(frame_of(optical) * (k * Vector3::x()))
    }

    /// Calibrates from fixations: per target, the measured optical axis, the
    /// cornea centre and the target (head frame). Coarse grid, then a finer one.
    pub fn calibrate(samples: &[(Vector3<f64>, Point3<f64>, Point3<f64>)]) -> Option<Kappa> {
        if samples.len() < 2 {
            return None;
        }
        let cost = |k: &Kappa| -> f64 {
            samples
                .iter()
                .map(|(o, c, t)| {
                    let v = k.visual_axis(o);
                    let want = (t - c).normalize();
                    v.dot(&want).clamp(-1.0, 1.0).acos().powi(2)
                })
                .sum()
        };
        let mut best = Kappa::default();
        let mut step = 1.0;
        let mut span = 10.0;
        for _ in 0..4 {
            let centre = best;
            let n = (span / step) as i32;
            for i in -n..=n {
                for j in -n..=n {
                    let k = Kappa {
                        alpha_deg: centre.alpha_deg + i as f64 * step,
                        beta_deg: centre.beta_deg + j as f64 * step,
                    };
                    if cost(&k) < cost(&best) {
                        best = k;
                    }
                }
            }
            span = step * 2.0;
            step /= 10.0;
        }
        Some(best)
    }
}
