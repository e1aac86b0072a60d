//! Offscreen rendering with wgpu: the RealSense D435i's colour and depth on
//! the Panda's hand, the head's scene camera, with the D435i's depth
//! artefacts applied afterwards (`depth_model`). Render into textures, read
//! back with rows padded to 256 bytes; no window.
//!
//! On machines without a GPU this runs on Mesa's lavapipe (Vulkan on the
//! CPU, Debian package `mesa-vulkan-drivers`), or on llvmpipe through EGL.

pub mod depth_model;
pub mod eye;
mod gpu;
pub mod near_eye;
pub mod output;
pub mod rig;
pub mod scene;

pub use crate::camera::Intrinsics;
pub use gpu::{Frame, Instance, RenderError, Renderer};

use crate::math::Pose;

/// A camera: its intrinsics and its optical frame in the world.
#[derive(Clone, Debug)]
pub struct Camera {
    pub intrinsics: Intrinsics,
    pub world_from_camera: Pose,
}

/// The scene's light.
#[derive(Clone, Copy, Debug)]
pub struct Light {
    /// Direction the light travels, in the world.
    pub direction: [f64; 3],
    pub intensity: f64,
    pub ambient: f64,
}
