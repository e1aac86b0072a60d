#![doc = include_str!("../README.md")]

pub mod assets;
pub mod camera;
pub mod cli;
pub mod eval;
pub mod eye;
pub mod fusion;
pub mod grasp;
pub mod hw;
pub mod io;
pub mod math;
pub mod pipeline;
pub mod render;
pub mod rng;
pub mod robot;
pub mod scene;
pub mod sim;
