//! The simulated arm driver: the robot's motion code talks to the physics
//! world only through this, exactly as it would talk to the hardware.

use super::world::SimWorld;
use crate::robot::driver::{check_command, ArmDriver, ArmState, DriverError, GripperCommand};

/// Steps the world once per control period (the control and physics rates
/// are the same).
/// A read-only look at the world after each step.
pub type Observer = Box<dyn FnMut(&SimWorld)>;

pub struct SimArm {
    pub world: SimWorld,
    /// Called after every physics step with the world (for recording
    /// trajectories and logging); it cannot change the world.
    pub observer: Option<Observer>,
}

impl SimArm {
    pub fn new(world: SimWorld) -> Self {
        SimArm {
            world,
            observer: None,
        }
    }
}

impl ArmDriver for SimArm {
    fn dof(&self) -> usize {
        self.world.arm_dof()
    }

    fn control_period_s(&self) -> f64 {
        self.world.cfg.dt_s
    }

    fn state(&self) -> ArmState {
        let (q, dq) = self.world.arm_state();
        let (w, v) = self.world.gripper_state();
        ArmState {
            q,
            dq,
            gripper_width_m: w,
            gripper_speed_mps: v,
            time_s: self.world.time_s(),
        }
    }

    fn command_joints(&mut self, q: &[f64], dq: &[f64]) -> Result<(), DriverError> {
        check_command(self.dof(), q, dq)?;
        self.world.set_arm_targets(q, dq);
        Ok(())
    }

    fn command_gripper(&mut self, cmd: GripperCommand) -> Result<(), DriverError> {
        match cmd {
            GripperCommand::Move { width_m, speed_mps } => {
                self.world.gripper_move(width_m, speed_mps)
            }
            GripperCommand::Grasp { speed_mps, force_n } => {
                self.world.gripper_grasp(speed_mps, force_n)
            }
        }
        Ok(())
    }

    fn tick(&mut self) -> Result<(), DriverError> {
        self.world.step();
        if let Some(obs) = self.observer.as_mut() {
            obs(&self.world);
        }
        Ok(())
    }
}
