//! Motion primitives for picking: approach, descend, close, lift, place.
//! Each streams a limit-respecting trajectory to an [`ArmDriver`] one
//! control period at a time and waits for the arm to settle.

use super::driver::{ArmDriver, DriverError, GripperCommand};
use super::kinematics::{Chain, IkConfig, KinematicsError};
use super::trajectory::{cartesian_line, joint_move, Trajectory};
use crate::math::Pose;
use nalgebra::Translation3;
use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MotionConfig {
    /// Fraction of the joint velocity and acceleration limits used.
    pub speed_scale: f64,
    /// TCP speed for straight-line moves.
    pub cartesian_speed_mps: f64,
    /// Pre-grasp height above the grasp.
    pub approach_height_m: f64,
    pub lift_height_m: f64,
    /// Squeezing force of each finger on the object (the Franka hand's
    /// continuous grasp force is about 70 N).
    pub grasp_force_n: f64,
    pub gripper_speed_mps: f64,
    /// Extra opening beyond the object's width before descending.
    pub open_margin_m: f64,
    pub settle_timeout_s: f64,
    pub settle_tolerance_rad: f64,
    pub gripper_timeout_s: f64,
    pub ik: IkConfig,
}

impl Default for MotionConfig {
    fn default() -> Self {
        MotionConfig {
            speed_scale: 0.5,
            cartesian_speed_mps: 0.1,
            approach_height_m: 0.10,
            lift_height_m: 0.10,
            grasp_force_n: 30.0,
            gripper_speed_mps: 0.05,
            open_margin_m: 0.02,
            settle_timeout_s: 1.0,
            settle_tolerance_rad: 2e-3,
            gripper_timeout_s: 3.0,
            ik: IkConfig::default(),
        }
    }
}

/// A parallel-jaw grasp: the TCP pose in the robot base frame (z pointing
/// into the object, y along the closing direction) and the object's width
/// between the fingers.
#[derive(Clone, Debug, PartialEq)]
pub struct Grasp {
    pub base_from_tcp: Pose,
    pub width_m: f64,
}

#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum MotionError {
    #[error("inverse kinematics: {0}")]
    Kinematics(#[from] KinematicsError),
    #[error("driver: {0}")]
    Driver(#[from] DriverError),
    #[error("grasp width {width_m:.3} m exceeds the gripper's opening {max_m:.3} m")]
    TooWide { width_m: f64, max_m: f64 },
    #[error("the gripper closed to {width_m:.4} m: nothing between the fingers")]
    EmptyGrasp { width_m: f64 },
}

/// Maximum opening of the Panda hand.
pub const PANDA_MAX_WIDTH_M: f64 = 0.08;

/// Drives an arm through motion primitives.
pub struct Motion<'a, D: ArmDriver> {
    pub driver: &'a mut D,
    pub chain: &'a Chain,
    pub cfg: MotionConfig,
    /// The last joint set-point sent (the plan starts from it, not from the
    /// measured state, so tracking error does not accumulate).
    q_cmd: Vec<f64>,
}

impl<'a, D: ArmDriver> Motion<'a, D> {
    pub fn new(driver: &'a mut D, chain: &'a Chain, cfg: MotionConfig) -> Self {
        let q_cmd = driver.state().q;
        Motion {
            driver,
            chain,
            cfg,
            q_cmd,
        }
    }

    pub fn commanded(&self) -> &[f64] {
        &self.q_cmd
    }

    /// The TCP pose of the last set-point, in the base frame.
    pub fn commanded_tcp(&self) -> Result<Pose, MotionError> {
        Ok(self.chain.forward(&self.q_cmd)?)
    }

    /// Streams a trajectory, then waits (up to the settle timeout) for the
    /// arm to reach its end.
    pub fn follow(&mut self, traj: &Trajectory) -> Result<(), MotionError> {
        for (q, dq) in traj.q.iter().zip(&traj.dq) {
            self.driver.command_joints(q, dq)?;
            self.driver.tick()?;
        }
        if let Some(last) = traj.last() {
            self.q_cmd = last.to_vec();
        }
        self.settle()
    }

    fn settle(&mut self) -> Result<(), MotionError> {
        let zero = vec![0.0; self.q_cmd.len()];
        let steps = (self.cfg.settle_timeout_s / self.driver.control_period_s()) as usize;
        for _ in 0..steps {
            let s = self.driver.state();
            let err =
                s.q.iter()
                    .zip(&self.q_cmd)
                    .map(|(a, b)| (a - b).abs())
                    .fold(0.0, f64::max);
            if err < self.cfg.settle_tolerance_rad {
                break;
            }
            self.driver.command_joints(&self.q_cmd, &zero)?;
            self.driver.tick()?;
        }
        Ok(())
    }

    /// Holds the current set-point for `seconds`.
    pub fn hold(&mut self, seconds: f64) -> Result<(), MotionError> {
        let zero = vec![0.0; self.q_cmd.len()];
        let steps = (seconds / self.driver.control_period_s()).round() as usize;
        for _ in 0..steps {
            self.driver.command_joints(&self.q_cmd, &zero)?;
            self.driver.tick()?;
        }
        Ok(())
    }

    pub fn move_joints(&mut self, q: &[f64]) -> Result<(), MotionError> {
        self.chain.check_limits(q)?;
        let t = joint_move(
            &self.q_cmd,
            q,
            &self.chain.limits,
            self.cfg.speed_scale,
            self.driver.control_period_s(),
        );
        self.follow(&t)
    }

    /// A joint-space move to a TCP pose.
    pub fn move_to(&mut self, base_from_tcp: &Pose) -> Result<(), MotionError> {
        let q = self
            .chain
            .inverse(base_from_tcp, &self.q_cmd, &self.cfg.ik)?;
        self.move_joints(&q)
    }

    /// A straight-line TCP move.
    pub fn move_linear(&mut self, base_from_tcp: &Pose) -> Result<(), MotionError> {
        let t = cartesian_line(
            self.chain,
            &self.q_cmd,
            base_from_tcp,
            self.cfg.cartesian_speed_mps,
            self.cfg.speed_scale,
            self.driver.control_period_s(),
            &self.cfg.ik,
        )?;
        self.follow(&t)
    }

    /// Runs a gripper command until the fingers stop (or the timeout), holding
    /// the arm still; returns the final width.
    fn run_gripper(&mut self, cmd: GripperCommand) -> Result<f64, MotionError> {
        self.driver.command_gripper(cmd)?;
        let zero = vec![0.0; self.q_cmd.len()];
        let dt = self.driver.control_period_s();
        let steps = (self.cfg.gripper_timeout_s / dt) as usize;
        let mut still = 0usize;
        for i in 0..steps {
            self.driver.command_joints(&self.q_cmd, &zero)?;
            self.driver.tick()?;
            let s = self.driver.state();
            still = if s.gripper_speed_mps.abs() < 1e-3 {
                still + 1
            } else {
                0
            };
            // Stopped for 50 ms after at least 50 ms of motion time.
            if i > 50 && still as f64 * dt >= 0.05 {
                break;
            }
        }
        Ok(self.driver.state().gripper_width_m)
    }

    pub fn open(&mut self, width_m: f64) -> Result<f64, MotionError> {
        let w = width_m.clamp(0.0, PANDA_MAX_WIDTH_M);
        self.run_gripper(GripperCommand::Move {
            width_m: w,
            speed_mps: self.cfg.gripper_speed_mps * 2.0,
        })
    }

    /// Closes with the configured force; fails if the fingers meet.
    pub fn close(&mut self) -> Result<f64, MotionError> {
        let w = self.run_gripper(GripperCommand::Grasp {
            speed_mps: self.cfg.gripper_speed_mps,
            force_n: self.cfg.grasp_force_n,
        })?;
        if w < 0.001 {
            return Err(MotionError::EmptyGrasp { width_m: w });
        }
        Ok(w)
    }

    /// Opens to the grasp width plus a margin and moves above the grasp.
    pub fn approach(&mut self, grasp: &Grasp) -> Result<(), MotionError> {
        if grasp.width_m > PANDA_MAX_WIDTH_M {
            return Err(MotionError::TooWide {
                width_m: grasp.width_m,
                max_m: PANDA_MAX_WIDTH_M,
            });
        }
        self.open(grasp.width_m + self.cfg.open_margin_m)?;
        let pre = pre_grasp(grasp, self.cfg.approach_height_m);
        self.move_to(&pre)
    }

    pub fn descend(&mut self, grasp: &Grasp) -> Result<(), MotionError> {
        self.move_linear(&grasp.base_from_tcp)
    }

    /// Raises the TCP straight up by `height_m` (base z).
    pub fn lift(&mut self, height_m: f64) -> Result<(), MotionError> {
        let up = Translation3::new(0.0, 0.0, height_m) * self.commanded_tcp()?;
        self.move_linear(&up)
    }

    /// Approach, descend and close: returns the closed width.
    pub fn pick(&mut self, grasp: &Grasp) -> Result<f64, MotionError> {
        self.approach(grasp)?;
        self.descend(grasp)?;
        self.close()
    }

    /// Puts a held object down with the TCP at `base_from_tcp`, opens and
    /// retreats upwards.
    pub fn place(&mut self, base_from_tcp: &Pose) -> Result<(), MotionError> {
        let above = Translation3::new(0.0, 0.0, self.cfg.approach_height_m) * base_from_tcp;
        self.move_to(&above)?;
        self.move_linear(base_from_tcp)?;
        let w = self.driver.state().gripper_width_m;
        self.open(w + self.cfg.open_margin_m)?;
        self.move_linear(&above)
    }
}

/// The pose `height_m` back from the grasp along the TCP's approach axis.
pub fn pre_grasp(grasp: &Grasp, height_m: f64) -> Pose {
    grasp.base_from_tcp * Translation3::new(0.0, 0.0, -height_m)
}

/// Distance from the TCP down to the fingertips of the Panda hand.
pub const TCP_TO_TIP_M: f64 = 0.126 - 0.1034;
/// Length of the finger pad that can touch the object, measured up from the tip.
pub const PAD_LENGTH_M: f64 = 0.045;
/// Half the width of a finger pad (across the closing direction).
pub const PAD_HALF_WIDTH_M: f64 = 0.008;

/// A top-down TCP pose at `centre_base` closing along `yaw` (base frame): hand z down,
/// y along the closing direction, with the sign of y that keeps the wrist nearer to the
/// orientation `reference` (e.g. the TCP at the arm's current joints).
pub fn top_down(centre_base: &nalgebra::Vector3<f64>, yaw: f64, reference: &Pose) -> Pose {
    top_down_both(centre_base, yaw, reference)[0]
}

/// Both top-down TCP poses that close along `yaw` (the hand turned by half a turn closes
/// on the same line), the one nearer to `reference` first. Where the wrist cannot turn
/// to the first (joint 7's limits), the second is the same grasp.
pub fn top_down_both(
    centre_base: &nalgebra::Vector3<f64>,
    yaw: f64,
    reference: &Pose,
) -> [Pose; 2] {
    use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};
    let d = Vector3::new(yaw.cos(), yaw.sin(), 0.0);
    let [a, b] = [d, -d].map(|y| {
        let z = -Vector3::z();
        let x = y.cross(&z);
        let r = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(
            Matrix3::from_columns(&[x, y, z]),
        ));
        Pose::from_parts((*centre_base).into(), r)
    });
    if a.rotation.angle_to(&reference.rotation) <= b.rotation.angle_to(&reference.rotation) {
        [a, b]
    } else {
        [b, a]
    }
}
