//! The modelled eye and the head-mounted rig that images it, with the
//! analytic ground truth of each near-eye image: cornea and pupil centres,
//! optical and visual axes, the apparent (refracted) pupil ellipse and the
//! glints of the IR LEDs on the cornea.
//!
//! Geometry (Le Grand eye, as in Guestrin and Eizenman 2006): the eyeball
//! rotates about its centre E; the cornea is a sphere of radius 7.8 mm whose
//! centre C lies 5.3 mm in front of E on the optical axis; the pupil is a
//! disc 4.2 mm in front of C; the cornea refracts with n = 1.3375. The
//! eyelids are a shell just outside the cornea, fixed to the head, open
//! between two curves. Units are metres; frames are the head's (x forward,
//! y left, z up) unless named.

use crate::math::Pose;
use crate::rng::Rng;
use nalgebra::{Point3, Rotation3, Unit, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// Per-person eye parameters.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EyeParams {
    pub eyeball_radius_m: f64,
    pub cornea_radius_m: f64,
    /// Rotation centre to cornea centre.
    pub rotation_to_cornea_m: f64,
    /// Cornea centre to pupil centre (K).
    pub cornea_to_pupil_m: f64,
    pub iris_radius_m: f64,
    pub pupil_radius_m: f64,
    pub refractive_index: f64,
    /// Horizontal and vertical angles from the optical to the visual axis
    /// (kappa; positive alpha turns the visual axis towards the nose).
    pub kappa_alpha_deg: f64,
    pub kappa_beta_deg: f64,
    /// Radius of the eyelid shell about E (it hugs the eyeball; the cornea
    /// bulges through the fissure).
    pub lid_radius_m: f64,
    /// Elevation of the upper and lower lid margins at the middle (deg, from
    /// the eye centre), and how open the eye is (1 open, 0 closed).
    pub upper_lid_deg: f64,
    pub lower_lid_deg: f64,
    pub openness: f64,
    /// How much the upper and lower lids follow the gaze's elevation.
    pub upper_lid_follow: f64,
    pub lower_lid_follow: f64,
    pub iris_seed: u32,
}

impl Default for EyeParams {
    fn default() -> Self {
        EyeParams {
            eyeball_radius_m: 0.012,
            cornea_radius_m: 0.0078,
            rotation_to_cornea_m: 0.0053,
            cornea_to_pupil_m: 0.0042,
            iris_radius_m: 0.006,
            pupil_radius_m: 0.002,
            refractive_index: 1.3375,
            kappa_alpha_deg: 5.0,
            kappa_beta_deg: 1.5,
            lid_radius_m: 0.0126,
            upper_lid_deg: 24.0,
            lower_lid_deg: -22.0,
            openness: 1.0,
            upper_lid_follow: 0.7,
            lower_lid_follow: 0.3,
            iris_seed: 1,
        }
    }
}

impl EyeParams {
    /// A person drawn from documented ranges: kappa 3-7 deg horizontal and
    /// 0.5-2.5 deg vertical, pupil radius 1-4 mm, cornea radius 7.5-8.1 mm,
    /// lid margins 18-30 deg above and 16-26 deg below the eye centre.
    pub fn sample(rng: &mut Rng) -> Self {
        EyeParams {
            cornea_radius_m: rng.range(0.0075, 0.0081),
            pupil_radius_m: rng.range(0.001, 0.004),
            kappa_alpha_deg: rng.range(3.0, 7.0),
            kappa_beta_deg: rng.range(0.5, 2.5),
            upper_lid_deg: rng.range(18.0, 30.0),
            lower_lid_deg: -rng.range(16.0, 26.0),
            iris_seed: (rng.next_u64() % 100_000) as u32,
            ..EyeParams::default()
        }
    }
}

/// One eye's state: parameters, where it is and where it looks.
#[derive(Clone, Debug)]
pub struct EyeState {
    pub params: EyeParams,
    /// Rotation centre in the head frame.
    pub center: Point3<f64>,
    /// Unit optical axis in the head frame.
    pub optical_axis: Unit<Vector3<f64>>,
    /// +1 for the left eye (nose towards -y), -1 for the right.
    pub side: f64,
}

impl EyeState {
    /// The eye turned so that its visual axis passes through `target`.
    pub fn looking_at(
        params: EyeParams,
        center: Point3<f64>,
        side: f64,
        target: &Point3<f64>,
    ) -> Self {
        let want = Unit::new_normalize(target - center);
        let mut eye = EyeState {
            params,
            center,
            optical_axis: want,
            side,
        };
        // Turn the optical axis until the visual axis (kappa applied in the
        // eye's own frame) points at the target; a few steps converge.
        for _ in 0..8 {
            let v = eye.visual_axis();
            let fix = UnitQuaternion::rotation_between(&v, &want)
                .unwrap_or_else(UnitQuaternion::identity);
            eye.optical_axis = Unit::new_normalize(fix * eye.optical_axis.into_inner());
        }
        eye
    }

    pub fn cornea_center(&self) -> Point3<f64> {
        self.center + self.optical_axis.into_inner() * self.params.rotation_to_cornea_m
    }

    pub fn pupil_center(&self) -> Point3<f64> {
        self.cornea_center() + self.optical_axis.into_inner() * self.params.cornea_to_pupil_m
    }

    /// The visual axis: the optical axis turned by kappa.
    pub fn visual_axis(&self) -> Unit<Vector3<f64>> {
        let frame = look_rotation(&self.optical_axis);
        Unit::new_normalize(frame * (kappa_rotation(&self.params, self.side) * Vector3::x()))
    }

    pub fn is_blink(&self) -> bool {
        self.params.openness < 0.15
    }

    /// Elevation of the optical axis (deg).
    pub fn gaze_elevation_deg(&self) -> f64 {
        self.optical_axis.z.clamp(-1.0, 1.0).asin().to_degrees()
    }

    /// Lid margins (upper, lower) in degrees of elevation at azimuth `az_deg`.
    pub fn lid_margins(&self, az_deg: f64) -> (f64, f64) {
        lid_margins(&self.params, az_deg, self.gaze_elevation_deg())
    }

    /// Whether the camera at `o` sees the eye surface point `s` (on the
    /// cornea or the eyeball) through the fissure: the lid shell or the
    /// corneal bulge, whichever the ray meets first, must be open there.
    pub fn visible_from(&self, o: &Point3<f64>, s: &Point3<f64>) -> bool {
        let r_l = self.params.lid_radius_m;
        if (s - self.center).norm() > r_l {
            return self.in_fissure(s);
        }
        let d = (s - o).normalize();
        match ray_sphere(o, &d, &self.center, r_l) {
            Some(t) => self.in_fissure(&(o + d * t)),
            None => self.in_fissure(s),
        }
    }

    /// Whether a point on the lid shell is inside the open fissure.
    pub fn in_fissure(&self, p: &Point3<f64>) -> bool {
        let v = p - self.center;
        let az = v.y.atan2(v.x).to_degrees();
        let el = (v.z / v.norm()).asin().to_degrees();
        let (up, lo) = self.lid_margins(az);
        el < up && el > lo
    }
}

/// The lid margins as parabolas in azimuth that follow the gaze's
/// elevation, closing towards their mean in a blink.
pub fn lid_margins(p: &EyeParams, az_deg: f64, gaze_el_deg: f64) -> (f64, f64) {
    let s = (az_deg / 45.0).powi(2);
    let up = p.upper_lid_deg * (1.0 - s) + p.upper_lid_follow * gaze_el_deg;
    let lo = p.lower_lid_deg * (1.0 - s) + p.lower_lid_follow * gaze_el_deg;
    let mid = 0.5 * (up + lo) - 4.0;
    let o = p.openness.clamp(0.0, 1.0);
    (mid + (up - mid) * o, mid + (lo - mid) * o)
}

fn kappa_rotation(p: &EyeParams, side: f64) -> UnitQuaternion<f64> {
    // Towards the nose is -y for the left eye (side +1), +y for the right.
    UnitQuaternion::from_axis_angle(&Vector3::z_axis(), -side * p.kappa_alpha_deg.to_radians())
        * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), -p.kappa_beta_deg.to_radians())
}

/// A rotation taking x onto `dir` with no roll about it (z stays up).
fn look_rotation(dir: &Unit<Vector3<f64>>) -> UnitQuaternion<f64> {
    let x = dir.into_inner();
    let y = Vector3::z()
        .cross(&x)
        .try_normalize(1e-9)
        .unwrap_or(Vector3::y());
    let z = x.cross(&y);
    UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(
        nalgebra::Matrix3::from_columns(&[x, y, z]),
    ))
}

fn ray_sphere(o: &Point3<f64>, d: &Vector3<f64>, c: &Point3<f64>, r: f64) -> Option<f64> {
    let oc = o - c;
    let b = oc.dot(d);
    let disc = b * b - (oc.norm_squared() - r * r);
    if disc < 0.0 {
        return None;
    }
    let t = -b - disc.sqrt();
    (t > 0.0).then_some(t)
}

/// Snell refraction of unit `d` at unit normal `n` (pointing against `d`),
/// from index 1 into `eta_ratio` = n1/n2.
pub fn refract(d: &Vector3<f64>, n: &Vector3<f64>, eta_ratio: f64) -> Option<Vector3<f64>> {
    let cos_i = -n.dot(d);
    let k = 1.0 - eta_ratio * eta_ratio * (1.0 - cos_i * cos_i);
    (k >= 0.0).then(|| d * eta_ratio + n * (eta_ratio * cos_i - k.sqrt()))
}

/// Where a ray from the camera centre `o` along unit `d` ends on the pupil
/// plane after refraction at the cornea, if it hits the cornea cap.
pub fn trace_to_pupil_plane(
    eye: &EyeState,
    o: &Point3<f64>,
    d: &Vector3<f64>,
) -> Option<Point3<f64>> {
    let p = &eye.params;
    let c = eye.cornea_center();
    let t = ray_sphere(o, d, &c, p.cornea_radius_m)?;
    let s = o + d * t;
    if (s - eye.center).norm() < p.eyeball_radius_m {
        return None; // inside the sclera: not the cornea cap
    }
    let n = (s - c) / p.cornea_radius_m;
    let r = refract(d, &n, 1.0 / p.refractive_index)?;
    let axis = eye.optical_axis.into_inner();
    let pc = eye.pupil_center();
    let denom = r.dot(&axis);
    if denom.abs() < 1e-12 {
        return None;
    }
    let tp = (pc - s).dot(&axis) / denom;
    (tp > 0.0).then(|| s + r * tp)
}

/// A near-eye camera: intrinsics, pose in the head frame and its LEDs.
#[derive(Clone, Debug)]
pub struct EyeCamera {
    pub intrinsics: super::Intrinsics,
    /// Optical frame (z forward, x right, y down) in the head frame.
    pub head_from_camera: Pose,
    pub leds: Vec<Point3<f64>>,
}

/// The apparent pupil in one image.
#[derive(Clone, Debug, Serialize)]
pub struct ApparentPupil {
    /// Area centroid of the refracted pupil outline (px).
    pub center_px: [f64; 2],
    /// Ellipse from the outline's second moments: semi-axes (px) and the
    /// angle of the major axis from image x (rad).
    pub semi_axes_px: [f64; 2],
    pub angle_rad: f64,
    /// The refracted outline itself (px).
    pub outline_px: Vec<[f64; 2]>,
    /// Share of the outline hidden by the lids or behind the limbus.
    pub occluded_fraction: f64,
}

#[derive(Clone, Debug, Serialize)]
pub struct Glint {
    pub led: usize,
    pub image_px: [f64; 2],
    /// The reflection point on the cornea (head frame).
    pub cornea_point: [f64; 3],
    pub visible: bool,
}

impl EyeCamera {
    pub fn camera_from_head(&self) -> Pose {
        self.head_from_camera.inverse()
    }

    pub fn project(&self, p_head: &Point3<f64>) -> Option<[f64; 2]> {
        let q = self.camera_from_head() * p_head;
        self.intrinsics.project(&q).map(|(u, v)| [u, v])
    }

    fn center(&self) -> Point3<f64> {
        Point3::from(self.head_from_camera.translation.vector)
    }

    /// The image of a point behind the cornea seen through it: the cornea
    /// point S with O, S, Q in a plane with C (Snell's law keeps the ray in
    /// the plane of incidence), found by bisection on the angle about C.
    pub fn refracted_image(
        &self,
        eye: &EyeState,
        q: &Point3<f64>,
    ) -> Option<(Point3<f64>, [f64; 2])> {
        let c = eye.cornea_center();
        let o = self.center();
        let oc = (o - c).normalize();
        let qc = q - c;
        let mut e2 = qc - oc * qc.dot(&oc);
        if e2.norm() < 1e-12 {
            e2 = oc.cross(&Vector3::z());
        }
        let e2 = e2.normalize();
        let r = eye.params.cornea_radius_m;
        // Miss along the plane: signed angle between the traced ray's
        // landing point and q, as a function of the cornea point's angle.
        let residual = |th: f64| -> Option<f64> {
            let s = c + (oc * th.cos() + e2 * th.sin()) * r;
            let d = (s - o).normalize();
            let n = (s - c) / r;
            let rd = refract(&d, &n, 1.0 / eye.params.refractive_index)?;
            let to_q = q - s;
            // Sign of the cross product's component along the plane normal.
            Some(rd.cross(&to_q).dot(&oc.cross(&e2)))
        };
        let th = bisect(|t| residual(t).unwrap_or(f64::NAN), -0.2, 1.3)?;
        let s = c + (oc * th.cos() + e2 * th.sin()) * r;
        self.project(&s).map(|px| (s, px))
    }

    /// The apparent pupil: 64 outline points refracted and projected.
    pub fn apparent_pupil(&self, eye: &EyeState) -> Option<ApparentPupil> {
        let axis = eye.optical_axis.into_inner();
        let u = axis
            .cross(&Vector3::z())
            .try_normalize(1e-9)
            .unwrap_or(Vector3::y());
        let v = axis.cross(&u);
        let pc = eye.pupil_center();
        let n = 64;
        let mut outline = Vec::with_capacity(n);
        let mut hidden = 0;
        for k in 0..n {
            let a = std::f64::consts::TAU * k as f64 / n as f64;
            let q = pc + (u * a.cos() + v * a.sin()) * eye.params.pupil_radius_m;
            let (s, px) = self.refracted_image(eye, &q)?;
            // Seen through the cornea only where the refracting point is on the corneal
            // cap: beyond the limbus the ray meets the sclera (a steep view of a large
            // pupil loses its far side there), and elsewhere the lids may cover it.
            let on_cap = (s - eye.center).norm() >= eye.params.eyeball_radius_m;
            if !on_cap || !eye.visible_from(&self.center(), &s) {
                hidden += 1;
            }
            outline.push(px);
        }
        let (cx, cy, _area) = polygon_centroid(&outline);
        let (mut sxx, mut syy, mut sxy) = (0.0, 0.0, 0.0);
        for p in &outline {
            let (dx, dy) = (p[0] - cx, p[1] - cy);
            sxx += dx * dx;
            syy += dy * dy;
            sxy += dx * dy;
        }
        let m = n as f64;
        let (sxx, syy, sxy) = (sxx / m, syy / m, sxy / m);
        let tr = sxx + syy;
        let det = sxx * syy - sxy * sxy;
        let disc = (0.25 * tr * tr - det).max(0.0).sqrt();
        let (l1, l2) = (0.5 * tr + disc, 0.5 * tr - disc);
        // For points spread evenly on an ellipse the variance is a^2 / 2.
        Some(ApparentPupil {
            center_px: [cx, cy],
            semi_axes_px: [(2.0 * l1).sqrt(), (2.0 * l2.max(0.0)).sqrt()],
            angle_rad: 0.5 * (2.0 * sxy).atan2(sxx - syy),
            outline_px: outline,
            occluded_fraction: hidden as f64 / m,
        })
    }

    /// Each LED's glint: the cornea point whose normal bisects the
    /// directions to the LED and to the camera.
    pub fn glints(&self, eye: &EyeState) -> Vec<Glint> {
        let c = eye.cornea_center();
        let o = self.center();
        let r = eye.params.cornea_radius_m;
        let mut out = Vec::new();
        for (i, l) in self.leds.iter().enumerate() {
            let (a, b) = ((o - c).normalize(), (l - c).normalize());
            let e2 = (b - a * a.dot(&b))
                .try_normalize(1e-12)
                .unwrap_or(a.cross(&Vector3::z()).normalize());
            let gamma = a.dot(&b).clamp(-1.0, 1.0).acos();
            let residual = |th: f64| {
                let n = a * th.cos() + e2 * th.sin();
                let s = c + n * r;
                let to_o = (o - s).normalize();
                let to_l = (l - s).normalize();
                // Reflection: the angles to O and L about n are equal.
                n.dot(&to_o) - n.dot(&to_l)
            };
            let Some(th) = bisect(residual, 0.0, gamma) else {
                continue;
            };
            let s = c + (a * th.cos() + e2 * th.sin()) * r;
            let on_cap = (s - eye.center).norm() >= eye.params.eyeball_radius_m;
            let visible = on_cap && eye.visible_from(&o, &s) && !eye.is_blink();
            if let Some(px) = self.project(&s) {
                out.push(Glint {
                    led: i,
                    image_px: px,
                    cornea_point: [s.x, s.y, s.z],
                    visible,
                });
            }
        }
        out
    }
}

/// A root of `f` in [lo, hi] by 60 bisections, given a sign change there.
fn bisect(f: impl Fn(f64) -> f64, mut lo: f64, mut hi: f64) -> Option<f64> {
    let mut flo = f(lo);
    if !flo.is_finite() || flo * f(hi) > 0.0 {
        return None;
    }
    for _ in 0..60 {
        let mid = 0.5 * (lo + hi);
        let fm = f(mid);
        if !fm.is_finite() {
            return None;
        }
        if (fm > 0.0) == (flo > 0.0) {
            lo = mid;
            flo = fm;
        } else {
            hi = mid;
        }
    }
    Some(0.5 * (lo + hi))
}

/// Centroid and signed area of a polygon.
fn polygon_centroid(p: &[[f64; 2]]) -> (f64, f64, f64) {
    let (mut a, mut cx, mut cy) = (0.0, 0.0, 0.0);
    for i in 0..p.len() {
        let (x0, y0) = (p[i][0], p[i][1]);
        let (x1, y1) = (p[(i + 1) % p.len()][0], p[(i + 1) % p.len()][1]);
        let w = x0 * y1 - x1 * y0;
        a += w;
        cx += (x0 + x1) * w;
        cy += (y0 + y1) * w;
    }
    a *= 0.5;
    if a.abs() < 1e-12 {
        let n = p.len().max(1) as f64;
        return (
            p.iter().map(|q| q[0]).sum::<f64>() / n,
            p.iter().map(|q| q[1]).sum::<f64>() / n,
            0.0,
        );
    }
    (cx / (6.0 * a), cy / (6.0 * a), a)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn kappa_turns_the_visual_axis_onto_the_target() {
        let target = Point3::new(0.6, 0.1, -0.2);
        let eye = EyeState::looking_at(
            EyeParams::default(),
            Point3::new(0.0, 0.032, 0.0),
            1.0,
            &target,
        );
        let v = eye.visual_axis();
        let want = (target - eye.center).normalize();
        assert!(
            v.dot(&want) > (0.01f64.to_radians()).cos(),
            "{}",
            v.dot(&want).acos().to_degrees()
        );
        let angle = eye.optical_axis.dot(&v).acos().to_degrees();
        assert!(
            (angle - (5.0f64.powi(2) + 1.5f64.powi(2)).sqrt()).abs() < 0.1,
            "{angle}"
        );
    }

    #[test]
    fn refraction_obeys_snell() {
        let n = Vector3::z();
        let d = Vector3::new(0.5f64.sin(), 0.0, -(0.5f64.cos()));
        let r = refract(&d, &n, 1.0 / 1.3375).expect("refracts");
        let sin_t = (r.x * r.x + r.y * r.y).sqrt() / r.norm();
        assert!((0.5f64.sin() - 1.3375 * sin_t).abs() < 1e-12);
    }
}
