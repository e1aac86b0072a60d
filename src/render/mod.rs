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

pub use gpu::{Frame, Instance, RenderError, Renderer};

use crate::math::Pose;
use nalgebra::{Matrix4, Point3};
use serde::{Deserialize, Serialize};

/// Pinhole intrinsics in OpenCV's convention (pixel centres at integers).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Intrinsics {
    pub width: u32,
    pub height: u32,
    pub fx: f64,
    pub fy: f64,
    pub cx: f64,
    pub cy: f64,
}

impl Intrinsics {
    /// The colour stream of a real D435i unit at 640x480.
    pub fn d435i_color() -> Self {
        Intrinsics {
            width: 640,
            height: 480,
            fx: 612.4,
            fy: 610.6,
            cx: 314.3,
            cy: 237.8,
        }
    }

    /// A camera with the given horizontal field of view, centred.
    pub fn from_hfov(width: u32, height: u32, hfov_deg: f64) -> Self {
        let f = 0.5 * width as f64 / (0.5 * hfov_deg.to_radians()).tan();
        Intrinsics {
            width,
            height,
            fx: f,
            fy: f,
            cx: 0.5 * (width as f64 - 1.0),
            cy: 0.5 * (height as f64 - 1.0),
        }
    }

    /// Pixel coordinates of a point in the optical frame (z forward, x
    /// right, y down), if it is in front of the camera.
    pub fn project(&self, p: &Point3<f64>) -> Option<(f64, f64)> {
        (p.z > 1e-6).then(|| (self.fx * p.x / p.z + self.cx, self.fy * p.y / p.z + self.cy))
    }

    /// Clip coordinates for wgpu (y up, depth in [0, 1]) from the optical frame.
    pub fn clip_from_camera(&self, near: f64, far: f64) -> Matrix4<f64> {
        let (w, h) = (self.width as f64, self.height as f64);
        let a = far / (far - near);
        Matrix4::new(
            2.0 * self.fx / w,
            0.0,
            2.0 * (self.cx + 0.5) / w - 1.0,
            0.0,
            0.0,
            -2.0 * self.fy / h,
            1.0 - 2.0 * (self.cy + 0.5) / h,
            0.0,
            0.0,
            0.0,
            a,
            -a * near,
            0.0,
            0.0,
            1.0,
            0.0,
        )
    }
}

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
