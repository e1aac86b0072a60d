//! The robot side of the system: its model, kinematics, trajectories and
//! motion primitives. This module sees joint states and sends commands
//! through [`driver::ArmDriver`]; it never reaches into the physics world.

pub mod driver;
pub mod kinematics;
pub mod mjcf;
pub mod model;
pub mod motion;
pub mod trajectory;
