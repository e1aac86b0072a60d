//! Hardware drivers, each behind a cargo feature, and the rig that composes them into the
//! driver traits the simulated rig implements ([`crate::robot::driver::ArmDriver`],
//! [`crate::pipeline::Sensors`]), so the pipeline runs on them unchanged.
//!
//! - [`franka`] (feature `franka`, on by default: pure Rust): a Franka FR3 or Panda and
//!   its hand over Franka's network protocol (FCI), through franka-rs.
//! - `realsense` (feature `realsense`): the hand's D435i through librealsense2.
//! - `v4l` (feature `v4l`): the near-eye cameras over V4L2/UVC.
//! - [`rig`]: rig files, which pick a driver per device.
//!
//! A module here may use `robot`, `pipeline`, `camera`, `eye::image`, `session` and
//! `math`; never the simulator, the renderer, scenes or evaluation code.

use crate::math::Pose;
use crate::pipeline::{EyeFrame, RgbdFrame, Sensors};
use crate::robot::driver::{ArmDriver, ArmState, DriverError, GripperCommand};
use nalgebra::Point3;

#[cfg(feature = "franka")]
pub mod franka;
#[cfg(feature = "realsense")]
pub mod realsense;
pub mod rig;
#[cfg(feature = "v4l")]
pub mod v4l;

/// A colour camera with depth aligned to it.
pub trait RgbdCamera {
    fn frame(&mut self) -> Result<RgbdFrame, DriverError>;
}

/// The near-eye cameras, read together.
pub trait EyeCameras {
    fn frame(&mut self) -> Result<EyeFrame, DriverError>;
}

/// Real devices as one rig: an arm, the hand camera, the near-eye cameras and a head
/// that stays where the rig file says (a chin rest or a mounted headset).
pub struct DeviceRig<A> {
    pub arm: A,
    pub rgbd: Box<dyn RgbdCamera>,
    pub eyes: Box<dyn EyeCameras>,
    pub base_from_head: Pose,
    /// How long the user gets to look at a new calibration target (s).
    pub target_settle_s: f64,
}

impl<A: ArmDriver> Sensors for DeviceRig<A> {
    fn rgbd(&mut self) -> Result<RgbdFrame, DriverError> {
        self.rgbd.frame()
    }

    fn eyes(&mut self) -> Result<EyeFrame, DriverError> {
        self.eyes.frame()
    }

    fn base_from_head(&mut self) -> Result<Pose, DriverError> {
        Ok(self.base_from_head)
    }

    /// Tells the user where to look (the point is marked on the table) and gives them
    /// time to get there.
    fn show_target(&mut self, target_base: Option<Point3<f64>>) -> Result<(), DriverError> {
        match target_base {
            Some(p) => {
                eprintln!(
                    "calibration: look at the marker at ({:.3}, {:.3}, {:.3}) m in the robot base",
                    p.x, p.y, p.z
                );
                std::thread::sleep(std::time::Duration::from_secs_f64(self.target_settle_s));
            }
            None => eprintln!("calibration: done"),
        }
        Ok(())
    }
}

impl<A: ArmDriver> ArmDriver for DeviceRig<A> {
    fn dof(&self) -> usize {
        self.arm.dof()
    }
    fn control_period_s(&self) -> f64 {
        self.arm.control_period_s()
    }
    fn state(&self) -> ArmState {
        self.arm.state()
    }
    fn command_joints(&mut self, q: &[f64], dq: &[f64]) -> Result<(), DriverError> {
        self.arm.command_joints(q, dq)
    }
    fn command_gripper(&mut self, cmd: GripperCommand) -> Result<(), DriverError> {
        self.arm.command_gripper(cmd)
    }
    fn tick(&mut self) -> Result<(), DriverError> {
        self.arm.tick()
    }
}
