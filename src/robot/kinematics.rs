//! Forward and inverse kinematics of a serial chain taken from a robot model
//! (the Panda's seven joints from `panda_link0` to the TCP).
//!
//! Inverse kinematics is damped least squares (Levenberg-Marquardt damping
//! that shrinks near the solution) with joint limits, a null-space pull
//! towards a rest posture, and seeded restarts. A pose it cannot reach within
//! tolerance is refused with an error, never returned as a wrong solution.

use super::model::{JointKind, RobotModel};
use crate::math::{pose_error, Pose};
use crate::rng::Rng;
use nalgebra::{DMatrix, DVector, Translation3, UnitQuaternion, Vector3};

/// Per-joint limits the planner must respect.
#[derive(Clone, Debug)]
pub struct JointLimits {
    pub lower: Vec<f64>,
    pub upper: Vec<f64>,
    pub max_velocity: Vec<f64>,
    pub max_acceleration: Vec<f64>,
}

#[derive(Debug, thiserror::Error, PartialEq)]
#[non_exhaustive]
pub enum KinematicsError {
    #[error("link `{0}` is not in the robot model")]
    UnknownLink(String),
    #[error("link `{tip}` is not below `{base}`")]
    NotAChain { base: String, tip: String },
    #[error("expected {expected} joint positions, got {got}")]
    WrongLength { expected: usize, got: usize },
    #[error("joint `{joint}` position {position:.4} is outside [{lower:.4}, {upper:.4}]")]
    OutOfLimits {
        joint: String,
        position: f64,
        lower: f64,
        upper: f64,
    },
    #[error(
        "pose unreachable: best solution is {position_error_m:.4} m and {orientation_error_deg:.2} deg away"
    )]
    Unreachable {
        position_error_m: f64,
        orientation_error_deg: f64,
    },
}

#[derive(Clone, Debug)]
enum Motion {
    Revolute,
    Prismatic,
}

#[derive(Clone, Debug)]
struct Segment {
    /// Transform from the previous movable joint's frame to this joint's frame.
    prev_from_joint: Pose,
    axis: Vector3<f64>,
    motion: Motion,
}

/// A serial chain of movable joints from a base link to a tip frame.
#[derive(Clone, Debug)]
pub struct Chain {
    pub joint_names: Vec<String>,
    pub limits: JointLimits,
    segments: Vec<Segment>,
    last_from_tip: Pose,
}

/// The Panda's acceleration limits (rad/s^2), which URDF cannot carry.
pub const PANDA_MAX_ACCELERATION: [f64; 7] = [15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0];

/// The TCP of the Panda hand, 0.1034 m along the hand's z axis.
pub fn panda_hand_from_tcp() -> Pose {
    Pose::from_parts(
        Translation3::new(0.0, 0.0, 0.1034),
        UnitQuaternion::identity(),
    )
}

impl Chain {
    /// The chain from `base` to `tip`, with `tip_from_tcp` appended.
    /// `max_acceleration` is per movable joint; `None` gives 10 (rad|m)/s^2.
    pub fn new(
        model: &RobotModel,
        base: &str,
        tip: &str,
        tip_from_tcp: Pose,
        max_acceleration: Option<&[f64]>,
    ) -> Result<Self, KinematicsError> {
        let b = model
            .link_index(base)
            .ok_or_else(|| KinematicsError::UnknownLink(base.into()))?;
        let t = model
            .link_index(tip)
            .ok_or_else(|| KinematicsError::UnknownLink(tip.into()))?;
        let path = model
            .joint_path(b, t)
            .ok_or_else(|| KinematicsError::NotAChain {
                base: base.into(),
                tip: tip.into(),
            })?;
        let mut segments = Vec::new();
        let mut names = Vec::new();
        let mut limits = JointLimits {
            lower: vec![],
            upper: vec![],
            max_velocity: vec![],
            max_acceleration: vec![],
        };
        let mut pending = Pose::identity();
        for &ji in &path {
            let j = &model.joints[ji];
            pending *= j.origin;
            let motion = match j.kind {
                JointKind::Fixed => continue,
                JointKind::Revolute { .. } | JointKind::Continuous => Motion::Revolute,
                JointKind::Prismatic { .. } => Motion::Prismatic,
            };
            segments.push(Segment {
                prev_from_joint: pending,
                axis: j.axis,
                motion,
            });
            pending = Pose::identity();
            let (lo, hi) = j.limits();
            let k = names.len();
            names.push(j.name.clone());
            limits.lower.push(lo);
            limits.upper.push(hi);
            limits.max_velocity.push(if j.max_velocity > 0.0 {
                j.max_velocity
            } else {
                1.0
            });
            limits.max_acceleration.push(
                max_acceleration
                    .and_then(|a| a.get(k).copied())
                    .unwrap_or(10.0),
            );
        }
        Ok(Chain {
            joint_names: names,
            limits,
            segments,
            last_from_tip: pending * tip_from_tcp,
        })
    }

    /// The Panda's arm from `panda_link0` to the TCP, with Franka's limits.
    pub fn panda_arm(model: &RobotModel) -> Result<Self, KinematicsError> {
        Chain::new(
            model,
            "panda_link0",
            "panda_hand",
            panda_hand_from_tcp(),
            Some(&PANDA_MAX_ACCELERATION),
        )
    }

    pub fn dof(&self) -> usize {
        self.segments.len()
    }

    fn check_len(&self, q: &[f64]) -> Result<(), KinematicsError> {
        if q.len() == self.dof() {
            Ok(())
        } else {
            Err(KinematicsError::WrongLength {
                expected: self.dof(),
                got: q.len(),
            })
        }
    }

    /// Fails if any joint is outside its limits.
    pub fn check_limits(&self, q: &[f64]) -> Result<(), KinematicsError> {
        self.check_len(q)?;
        for (i, &v) in q.iter().enumerate() {
            let (lo, hi) = (self.limits.lower[i], self.limits.upper[i]);
            if !(v >= lo - 1e-9 && v <= hi + 1e-9) {
                return Err(KinematicsError::OutOfLimits {
                    joint: self.joint_names[i].clone(),
                    position: v,
                    lower: lo,
                    upper: hi,
                });
            }
        }
        Ok(())
    }

    /// `base_from_tcp` at joint positions `q`.
    pub fn forward(&self, q: &[f64]) -> Result<Pose, KinematicsError> {
        self.check_len(q)?;
        Ok(self.forward_frames(q).1)
    }

    /// Each joint's frame in the base, and the TCP pose.
    fn forward_frames(&self, q: &[f64]) -> (Vec<Pose>, Pose) {
        let mut t = Pose::identity();
        let mut frames = Vec::with_capacity(self.dof());
        for (s, &qi) in self.segments.iter().zip(q) {
            t *= s.prev_from_joint;
            frames.push(t);
            t *= match s.motion {
                Motion::Revolute => Pose::from_parts(
                    Translation3::identity(),
                    UnitQuaternion::from_scaled_axis(s.axis * qi),
                ),
                Motion::Prismatic => {
                    Pose::from_parts(Translation3::from(s.axis * qi), UnitQuaternion::identity())
                }
            };
        }
        (frames, t * self.last_from_tip)
    }

    /// The geometric Jacobian (linear rows first) of the TCP in the base frame.
    pub fn jacobian(&self, q: &[f64]) -> Result<DMatrix<f64>, KinematicsError> {
        self.check_len(q)?;
        let (frames, tcp) = self.forward_frames(q);
        Ok(self.jacobian_from(&frames, &tcp))
    }

    fn jacobian_from(&self, frames: &[Pose], tcp: &Pose) -> DMatrix<f64> {
        let p = tcp.translation.vector;
        let mut j = DMatrix::zeros(6, self.dof());
        for (i, (f, s)) in frames.iter().zip(&self.segments).enumerate() {
            let a = f.rotation * s.axis;
            let (lin, ang) = match s.motion {
                Motion::Revolute => (a.cross(&(p - f.translation.vector)), a),
                Motion::Prismatic => (a, Vector3::zeros()),
            };
            j.fixed_view_mut::<3, 1>(0, i).copy_from(&lin);
            j.fixed_view_mut::<3, 1>(3, i).copy_from(&ang);
        }
        j
    }

    /// Solves for joint positions that put the TCP at `base_from_tcp`.
    pub fn inverse(
        &self,
        base_from_tcp: &Pose,
        seed: &[f64],
        cfg: &IkConfig,
    ) -> Result<Vec<f64>, KinematicsError> {
        self.check_len(seed)?;
        let n = self.dof();
        let rest: Vec<f64> = match &cfg.rest_posture {
            Some(r) if r.len() == n => r.clone(),
            _ => (0..n).map(|i| self.mid(i)).collect(),
        };
        let mut rng = Rng::new(cfg.seed);
        let mut best = (f64::INFINITY, f64::INFINITY);
        let mut start: Vec<f64> = seed
            .iter()
            .enumerate()
            .map(|(i, &v)| self.clamp(i, v))
            .collect();
        for attempt in 0..=cfg.restarts {
            if attempt == 1 {
                start = rest.clone();
            } else if attempt > 1 {
                start = (0..n)
                    .map(|i| {
                        let (lo, hi) = (self.limits.lower[i], self.limits.upper[i]);
                        if lo.is_finite() && hi.is_finite() {
                            rng.range(lo, hi)
                        } else {
                            rng.range(-std::f64::consts::PI, std::f64::consts::PI)
                        }
                    })
                    .collect();
            }
            let (mut q, mut err) = self.solve_from(base_from_tcp, start.clone(), &rest, cfg);
            if err.0 < 10.0 * cfg.position_tolerance_m
                && err.1 < 10.0 * cfg.orientation_tolerance_rad
            {
                // Close: polish without the posture pull and with little damping.
                let polish = IkConfig {
                    posture_gain: 0.0,
                    damping: cfg.damping * 0.1,
                    max_iterations: 50,
                    ..cfg.clone()
                };
                (q, err) = self.solve_from(base_from_tcp, q, &rest, &polish);
            }
            if err.0 <= cfg.position_tolerance_m && err.1 <= cfg.orientation_tolerance_rad {
                return Ok(q);
            }
            if err.0 + 0.1 * err.1 < best.0 + 0.1 * best.1 {
                best = err;
            }
        }
        Err(KinematicsError::Unreachable {
            position_error_m: best.0,
            orientation_error_deg: best.1.to_degrees(),
        })
    }

    fn mid(&self, i: usize) -> f64 {
        let (lo, hi) = (self.limits.lower[i], self.limits.upper[i]);
        if lo.is_finite() && hi.is_finite() {
            0.5 * (lo + hi)
        } else {
            0.0
        }
    }

    fn clamp(&self, i: usize, v: f64) -> f64 {
        v.clamp(self.limits.lower[i], self.limits.upper[i])
    }

    fn solve_from(
        &self,
        target: &Pose,
        mut q: Vec<f64>,
        rest: &[f64],
        cfg: &IkConfig,
    ) -> (Vec<f64>, (f64, f64)) {
        let n = self.dof();
        let mut err = (f64::INFINITY, f64::INFINITY);
        for _ in 0..cfg.max_iterations {
            let (frames, tcp) = self.forward_frames(&q);
            err = pose_error(&tcp, target);
            if err.0 <= cfg.position_tolerance_m * 0.5
                && err.1 <= cfg.orientation_tolerance_rad * 0.5
            {
                break;
            }
            let dp = target.translation.vector - tcp.translation.vector;
            let dr = (target.rotation * tcp.rotation.inverse()).scaled_axis();
            let e = DVector::from_vec(vec![dp.x, dp.y, dp.z, dr.x, dr.y, dr.z]);
            let j = self.jacobian_from(&frames, &tcp);
            let lambda2 = cfg.damping * cfg.damping * (1.0 + 100.0 * e.norm_squared()).min(1e3);
            let jjt = &j * j.transpose() + DMatrix::identity(6, 6) * lambda2;
            let Some(inv) = jjt.try_inverse() else { break };
            let pinv = j.transpose() * inv;
            let mut dq = &pinv * e;
            let z = DVector::from_iterator(n, (0..n).map(|i| cfg.posture_gain * (rest[i] - q[i])));
            dq += (DMatrix::identity(n, n) - &pinv * &j) * z;
            let scale = (cfg.max_step_rad / dq.amax()).min(1.0);
            for i in 0..n {
                q[i] = self.clamp(i, q[i] + scale * dq[i]);
            }
        }
        (q, err)
    }
}

/// Settings of the IK solver.
#[derive(Clone, Debug, serde::Deserialize, serde::Serialize)]
#[serde(deny_unknown_fields, default)]
pub struct IkConfig {
    pub max_iterations: usize,
    /// Restarts after the first try from the seed: one from the rest posture,
    /// then seeded random postures.
    pub restarts: usize,
    pub position_tolerance_m: f64,
    pub orientation_tolerance_rad: f64,
    pub damping: f64,
    pub posture_gain: f64,
    pub max_step_rad: f64,
    pub rest_posture: Option<Vec<f64>>,
    pub seed: u64,
}

impl Default for IkConfig {
    fn default() -> Self {
        IkConfig {
            max_iterations: 200,
            restarts: 12,
            position_tolerance_m: 2e-4,
            orientation_tolerance_rad: 0.1f64.to_radians(),
            damping: 0.01,
            posture_gain: 0.05,
            max_step_rad: 0.3,
            rest_posture: Some(PANDA_HOME.to_vec()),
            seed: 0,
        }
    }
}

/// The Panda's usual ready posture.
pub const PANDA_HOME: [f64; 7] = [
    0.0,
    -std::f64::consts::FRAC_PI_4,
    0.0,
    -3.0 * std::f64::consts::FRAC_PI_4,
    0.0,
    std::f64::consts::FRAC_PI_2,
    std::f64::consts::FRAC_PI_4,
];

/// Forward kinematics by Craig's modified DH parameters, for checking the URDF
/// chain against Franka's published table. Returns `base_from_flange`.
pub fn panda_dh_flange(q: &[f64; 7]) -> Pose {
    use std::f64::consts::FRAC_PI_2 as H;
    // (a, d, alpha) per joint, then the flange.
    let dh = [
        (0.0, 0.333, 0.0),
        (0.0, 0.0, -H),
        (0.0, 0.316, H),
        (0.0825, 0.0, H),
        (-0.0825, 0.384, -H),
        (0.0, 0.0, H),
        (0.088, 0.0, H),
    ];
    let link = |a: f64, d: f64, alpha: f64, theta: f64| {
        Pose::from_parts(
            Translation3::new(a, 0.0, 0.0),
            UnitQuaternion::from_axis_angle(&Vector3::x_axis(), alpha),
        ) * Pose::from_parts(
            Translation3::new(0.0, 0.0, d),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), theta),
        )
    };
    let mut t = Pose::identity();
    for (i, &(a, d, alpha)) in dh.iter().enumerate() {
        t *= link(a, d, alpha, q[i]);
    }
    t * link(0.0, 0.107, 0.0, 0.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn panda() -> Chain {
        Chain::panda_arm(&RobotModel::panda()).expect("chain")
    }

    fn random_q(chain: &Chain, rng: &mut Rng) -> Vec<f64> {
        (0..7)
            .map(|i| rng.range(chain.limits.lower[i] + 0.1, chain.limits.upper[i] - 0.1))
            .collect()
    }

    #[test]
    fn forward_kinematics_matches_dh_table() {
        let m = RobotModel::panda();
        let flange =
            Chain::new(&m, "panda_link0", "panda_link8", Pose::identity(), None).expect("chain");
        let mut rng = Rng::new(3);
        for _ in 0..200 {
            let q = random_q(&flange, &mut rng);
            let a = flange.forward(&q).expect("fk");
            let b = panda_dh_flange(&q.clone().try_into().expect("7 joints"));
            let (dp, dr) = pose_error(&a, &b);
            assert!(dp < 1e-12 && dr < 1e-9, "dp {dp} dr {dr}");
        }
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let c = panda();
        let q = vec![0.1, -0.4, 0.2, -2.0, 0.3, 1.8, 0.5];
        let j = c.jacobian(&q).expect("jacobian");
        let t0 = c.forward(&q).expect("fk");
        let h = 1e-6;
        for i in 0..7 {
            let mut q1 = q.clone();
            q1[i] += h;
            let t1 = c.forward(&q1).expect("fk");
            let dp = (t1.translation.vector - t0.translation.vector) / h;
            let dr = (t1.rotation * t0.rotation.inverse()).scaled_axis() / h;
            for k in 0..3 {
                assert!((j[(k, i)] - dp[k]).abs() < 1e-5);
                assert!((j[(k + 3, i)] - dr[k]).abs() < 1e-5);
            }
        }
    }

    #[test]
    fn ik_reaches_random_reachable_poses() {
        let c = panda();
        let mut rng = Rng::new(11);
        let cfg = IkConfig::default();
        let mut worst = (0.0f64, 0.0f64);
        for trial in 0..100 {
            let q_true = random_q(&c, &mut rng);
            let target = c.forward(&q_true).expect("fk");
            let q = c
                .inverse(
                    &target,
                    &PANDA_HOME,
                    &IkConfig {
                        seed: trial,
                        ..cfg.clone()
                    },
                )
                .unwrap_or_else(|e| panic!("trial {trial}: {e}"));
            c.check_limits(&q).expect("within limits");
            let (dp, dr) = pose_error(&c.forward(&q).expect("fk"), &target);
            worst = (worst.0.max(dp), worst.1.max(dr));
        }
        assert!(
            worst.0 < 1e-3 && worst.1.to_degrees() < 0.5,
            "worst {worst:?}"
        );
    }

    #[test]
    fn ik_refuses_unreachable_poses() {
        let c = panda();
        let far = Pose::from_parts(Translation3::new(1.5, 0.0, 0.5), UnitQuaternion::identity());
        match c.inverse(&far, &PANDA_HOME, &IkConfig::default()) {
            Err(KinematicsError::Unreachable {
                position_error_m, ..
            }) => assert!(position_error_m > 0.3),
            other => panic!("expected Unreachable, got {other:?}"),
        }
        assert!(matches!(
            c.forward(&[0.0; 3]),
            Err(KinematicsError::WrongLength {
                expected: 7,
                got: 3
            })
        ));
        assert!(matches!(
            c.check_limits(&[0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]),
            Err(KinematicsError::OutOfLimits { .. })
        ));
    }
}
