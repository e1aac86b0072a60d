//! Hardware drivers, each behind a cargo feature, and the rig that composes them into the
//! driver traits the simulated rig implements ([`crate::robot::driver::ArmDriver`],
//! [`crate::pipeline::Sensors`]), so the pipeline runs on them unchanged.
//!
//! - [`franka`] (feature `franka`, on by default: pure Rust): a Franka FR3 or Panda and
//!   its hand over Franka's network protocol (FCI), through franka-rs.
//! - `realsense` (feature `realsense`): the hand's D435i through librealsense2.
//! - `v4l` (feature `v4l`): the near-eye and scene cameras over V4L2/UVC.
//! - [`rig`]: rig files, which pick a driver per device.
//!
//! [`DeviceRig`] composes a rig per device: the hand ([`HandRig`]: an arm and its camera,
//! or the simulated rig) and a [`Headset`] whose eyes, head pose, scene camera and
//! calibration display each come from their own driver.
//!
//! A module here may use `robot`, `pipeline`, `camera`, `eye::image`, `session` and
//! `math`; never the simulator, the renderer, scenes or evaluation code.

use crate::math::Pose;
use crate::pipeline::{EyeFrame, RgbdFrame, SceneFrame, Sensors};
use crate::robot::driver::{delegate_arm_driver, ArmDriver, DriverError};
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

/// The head's scene camera (the user's view).
pub trait SceneCamera {
    fn frame(&mut self) -> Result<SceneFrame, DriverError>;
}

/// Where the head is, in the robot base.
pub trait HeadPose {
    fn base_from_head(&mut self) -> Result<Pose, DriverError>;
}

/// How the user is shown a calibration target.
pub trait TargetDisplay {
    fn show(&mut self, target_base: Option<Point3<f64>>) -> Result<(), DriverError>;
}

/// A head that stays where the rig file says (a chin rest or a mounted headset).
pub struct FixedHead(pub Pose);

impl HeadPose for FixedHead {
    fn base_from_head(&mut self) -> Result<Pose, DriverError> {
        Ok(self.0)
    }
}

/// Tells a person where to look (the point is marked on the table) and gives them time
/// to get there.
pub struct PromptTargets {
    pub settle_s: f64,
}

impl TargetDisplay for PromptTargets {
    fn show(&mut self, target_base: Option<Point3<f64>>) -> Result<(), DriverError> {
        match target_base {
            Some(p) => {
                eprintln!(
                    "calibration: look at the marker at ({:.3}, {:.3}, {:.3}) m in the robot base",
                    p.x, p.y, p.z
                );
                std::thread::sleep(std::time::Duration::from_secs_f64(self.settle_s));
            }
            None => eprintln!("calibration: done"),
        }
        Ok(())
    }
}

/// An arm with a camera on its hand: the part of a rig that moves. The simulated rig is
/// one too (`eval::simrig`).
pub struct HandRig<A> {
    pub arm: A,
    pub camera: Box<dyn RgbdCamera>,
}

impl<A> RgbdCamera for HandRig<A> {
    fn frame(&mut self) -> Result<RgbdFrame, DriverError> {
        self.camera.frame()
    }
}

impl<A: ArmDriver> ArmDriver for HandRig<A> {
    delegate_arm_driver!(arm);
}

/// The user's side of a rig, each device from its own driver (real, replayed or, through
/// `eval::simrig`, simulated).
pub struct Headset<'a> {
    pub eyes: Box<dyn EyeCameras + 'a>,
    /// `None`: the simulated rig's own head pose (a rig without one reports an error).
    pub head: Option<Box<dyn HeadPose + 'a>>,
    pub scene: Option<Box<dyn SceneCamera + 'a>>,
    pub targets: Box<dyn TargetDisplay + 'a>,
}

/// A rig composed per device, as a rig file picks them: the hand (`H`: an arm with its
/// camera) and a headset.
pub struct DeviceRig<'a, H> {
    pub hand: H,
    pub headset: Headset<'a>,
}

impl<H: RgbdCamera> Sensors for DeviceRig<'_, H> {
    fn rgbd(&mut self) -> Result<RgbdFrame, DriverError> {
        self.hand.frame()
    }

    fn eyes(&mut self) -> Result<EyeFrame, DriverError> {
        self.headset.eyes.frame()
    }

    fn base_from_head(&mut self) -> Result<Pose, DriverError> {
        match &mut self.headset.head {
            Some(h) => h.base_from_head(),
            None => Err(DriverError::Device {
                device: "head pose".into(),
                message: "this rig has no head pose source".into(),
            }),
        }
    }

    fn show_target(&mut self, target_base: Option<Point3<f64>>) -> Result<(), DriverError> {
        self.headset.targets.show(target_base)
    }

    fn scene(&mut self) -> Result<Option<SceneFrame>, DriverError> {
        self.headset.scene.as_mut().map(|s| s.frame()).transpose()
    }
}

impl<H: ArmDriver> ArmDriver for DeviceRig<'_, H> {
    delegate_arm_driver!(hand);
}
