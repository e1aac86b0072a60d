//! The simulated world: a rapier physics world with the table, the objects
//! and the robot as a reduced-coordinate multibody built from its URDF, and
//! the simulated arm driver. Ground truth (object poses) lives here and is
//! read only by evaluation code.

mod arm;
pub mod shapes;
mod world;

pub use arm::{Observer, SimArm};
pub use world::{ContactReport, SimConfig, SimObject, SimWorld};
