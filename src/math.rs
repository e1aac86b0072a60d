//! Small geometry helpers shared by every module, and the one place where our
//! `f64` nalgebra types meet rapier's `f32` glam types.
//!
//! Frames are named in the `a_from_b` convention: `base_from_tcp` maps points
//! given in the TCP frame into the base frame. Units are SI (metres, radians).

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

/// A rigid transform in `f64`.
pub type Pose = Isometry3<f64>;

/// A pose from a translation and roll-pitch-yaw angles (URDF convention:
/// `R = Rz(yaw) * Ry(pitch) * Rx(roll)`).
pub fn pose_xyz_rpy(xyz: [f64; 3], rpy: [f64; 3]) -> Pose {
    Isometry3::from_parts(
        Translation3::new(xyz[0], xyz[1], xyz[2]),
        UnitQuaternion::from_euler_angles(rpy[0], rpy[1], rpy[2]),
    )
}

/// A rotation taking the unit x axis onto `axis` (which need not be unit).
/// Used to express a URDF joint axis as rapier's joint-frame x axis.
pub fn rotation_x_to(axis: Vector3<f64>) -> UnitQuaternion<f64> {
    UnitQuaternion::rotation_between(&Vector3::x(), &axis).unwrap_or_else(|| {
        // Antiparallel: any half-turn about an axis orthogonal to x.
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), std::f64::consts::PI)
    })
}

/// Position and orientation distance between two poses: (metres, radians).
pub fn pose_error(a: &Pose, b: &Pose) -> (f64, f64) {
    let dp = (a.translation.vector - b.translation.vector).norm();
    let dr = a.rotation.angle_to(&b.rotation);
    (dp, dr)
}

/// Wraps an angle into `(-pi, pi]`.
pub fn wrap_angle(a: f64) -> f64 {
    let two_pi = std::f64::consts::TAU;
    let mut r = a.rem_euclid(two_pi);
    if r > std::f64::consts::PI {
        r -= two_pi;
    }
    r
}

/// Conversions between our `f64` nalgebra types and rapier's `f32` glam types.
pub mod convert {
    use super::Pose;
    use nalgebra::{Quaternion, Translation3, UnitQuaternion, Vector3};
    use rapier3d::math::{Pose as RPose, Rotation as RRot, Vector as RVec};

    pub fn vec_to_rapier(v: &Vector3<f64>) -> RVec {
        RVec::new(v.x as f32, v.y as f32, v.z as f32)
    }

    pub fn vec_from_rapier(v: RVec) -> Vector3<f64> {
        Vector3::new(v.x as f64, v.y as f64, v.z as f64)
    }

    pub fn rot_to_rapier(q: &UnitQuaternion<f64>) -> RRot {
        let c = q.coords;
        RRot::from_xyzw(c.x as f32, c.y as f32, c.z as f32, c.w as f32).normalize()
    }

    pub fn rot_from_rapier(q: RRot) -> UnitQuaternion<f64> {
        UnitQuaternion::from_quaternion(Quaternion::new(
            q.w as f64, q.x as f64, q.y as f64, q.z as f64,
        ))
    }

    pub fn pose_to_rapier(p: &Pose) -> RPose {
        RPose::from_parts(
            vec_to_rapier(&p.translation.vector),
            rot_to_rapier(&p.rotation),
        )
    }

    pub fn pose_from_rapier(p: &RPose) -> Pose {
        Pose::from_parts(
            Translation3::from(vec_from_rapier(p.translation)),
            rot_from_rapier(p.rotation),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rpy_matches_urdf_convention() {
        // Yaw of 90 deg turns x onto y.
        let p = pose_xyz_rpy([0.0; 3], [0.0, 0.0, std::f64::consts::FRAC_PI_2]);
        let v = p.rotation * Vector3::x();
        assert!((v - Vector3::y()).norm() < 1e-12);
        // Roll then pitch then yaw, applied to a vector: Rz * Ry * Rx.
        let (r, pch, y) = (0.3, -0.2, 1.1);
        let q = pose_xyz_rpy([0.0; 3], [r, pch, y]).rotation;
        let manual = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), y)
            * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), pch)
            * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), r);
        assert!(q.angle_to(&manual) < 1e-12);
    }

    #[test]
    fn x_axis_rotation_handles_antiparallel() {
        for axis in [Vector3::x(), -Vector3::x(), Vector3::y(), -Vector3::z()] {
            let r = rotation_x_to(axis);
            assert!((r * Vector3::x() - axis).norm() < 1e-12);
        }
    }

    #[test]
    fn rapier_round_trip() {
        let p = pose_xyz_rpy([0.1, -0.2, 0.3], [0.4, 0.5, -0.6]);
        let q = convert::pose_from_rapier(&convert::pose_to_rapier(&p));
        let (dp, dr) = pose_error(&p, &q);
        assert!(dp < 1e-6 && dr < 1e-6);
    }
}
