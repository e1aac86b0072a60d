//! The interface between motion code and an arm with a parallel gripper:
//! joint states in, joint set-points and gripper commands out, one control
//! period at a time. The simulator implements it; so will the hardware.

/// What the arm reports each control period.
#[derive(Clone, Debug, PartialEq)]
pub struct ArmState {
    /// Arm joint positions (rad), in chain order.
    pub q: Vec<f64>,
    /// Arm joint velocities (rad/s).
    pub dq: Vec<f64>,
    /// Distance between the fingers (m).
    pub gripper_width_m: f64,
    /// Speed at which the fingers are opening (m/s; negative while closing).
    pub gripper_speed_mps: f64,
    /// Time since the driver started (s).
    pub time_s: f64,
}

/// A command for the gripper; it runs until the next one.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum GripperCommand {
    /// Move the fingers to `width_m` apart.
    Move { width_m: f64, speed_mps: f64 },
    /// Close at `speed_mps` until the fingers are blocked, then squeeze with
    /// `force_n` (the normal force of each finger), and keep squeezing.
    Grasp { speed_mps: f64, force_n: f64 },
}

#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum DriverError {
    #[error("{device}: {message}")]
    Device { device: String, message: String },
    #[error("command has {got} joint values; the arm has {expected}")]
    WrongLength { expected: usize, got: usize },
    #[error("joint set-point {value} for joint {joint} is not finite")]
    NotFinite { joint: usize, value: f64 },
}

pub trait ArmDriver {
    /// Number of arm joints.
    fn dof(&self) -> usize;
    /// The control period (s).
    fn control_period_s(&self) -> f64;
    fn state(&self) -> ArmState;
    /// Sets the joint position and velocity set-points for the next period.
    fn command_joints(&mut self, q: &[f64], dq: &[f64]) -> Result<(), DriverError>;
    fn command_gripper(&mut self, cmd: GripperCommand) -> Result<(), DriverError>;
    /// Lets one control period pass.
    fn tick(&mut self) -> Result<(), DriverError>;
}

/// The body of an `impl ArmDriver` for a type that passes every call to its field
/// `$field` (a rig made of an arm and other devices).
macro_rules! delegate_arm_driver {
    ($field:ident) => {
        fn dof(&self) -> usize {
            self.$field.dof()
        }
        fn control_period_s(&self) -> f64 {
            self.$field.control_period_s()
        }
        fn state(&self) -> $crate::robot::driver::ArmState {
            self.$field.state()
        }
        fn command_joints(
            &mut self,
            q: &[f64],
            dq: &[f64],
        ) -> Result<(), $crate::robot::driver::DriverError> {
            self.$field.command_joints(q, dq)
        }
        fn command_gripper(
            &mut self,
            cmd: $crate::robot::driver::GripperCommand,
        ) -> Result<(), $crate::robot::driver::DriverError> {
            self.$field.command_gripper(cmd)
        }
        fn tick(&mut self) -> Result<(), $crate::robot::driver::DriverError> {
            self.$field.tick()
        }
    };
}
pub(crate) use delegate_arm_driver;

/// Checks a joint command's length and values.
pub fn check_command(dof: usize, q: &[f64], dq: &[f64]) -> Result<(), DriverError> {
    for v in [q, dq] {
        if v.len() != dof {
            return Err(DriverError::WrongLength {
                expected: dof,
                got: v.len(),
            });
        }
        if let Some((joint, &value)) = v.iter().enumerate().find(|(_, x)| !x.is_finite()) {
            return Err(DriverError::NotFinite { joint, value });
        }
    }
    Ok(())
}
