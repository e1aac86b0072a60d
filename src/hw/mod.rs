//! Hardware drivers, each behind a cargo feature, implementing the same driver traits
//! the simulated rig does ([`crate::robot::driver::ArmDriver`], [`crate::pipeline::Sensors`]),
//! so the pipeline runs on them unchanged.
//!
//! - [`franka`] (feature `franka`, on by default: pure Rust): a Franka FR3 or Panda and
//!   its hand over Franka's network protocol (FCI), through franka-rs.
//!
//! A module here may use `robot`, `pipeline`, `camera` and `math`; never the simulator,
//! the renderer, scenes or evaluation code.

#[cfg(feature = "franka")]
pub mod franka;
