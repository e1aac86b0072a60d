//! The pinhole camera model shared by the sensors, the renderer and perception:
//! intrinsics in OpenCV's convention, projection and back-projection.

use nalgebra::{Matrix4, Point3, Vector3};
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

    /// The point at `depth_m` along the optical axis behind pixel `(u, v)`, in the
    /// optical frame.
    pub fn deproject(&self, u: f64, v: f64, depth_m: f64) -> Point3<f64> {
        Point3::new(
            (u - self.cx) / self.fx * depth_m,
            (v - self.cy) / self.fy * depth_m,
            depth_m,
        )
    }

    /// The unit ray through pixel `(u, v)`, in the optical frame.
    pub fn ray(&self, u: f64, v: f64) -> Vector3<f64> {
        Vector3::new((u - self.cx) / self.fx, (v - self.cy) / self.fy, 1.0).normalize()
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
