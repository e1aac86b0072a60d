//! The hand's Intel RealSense D435i through librealsense2 (realsense-rust, feature
//! `realsense`): colour 640x480 RGB8 and depth Z16 at 30 Hz, depth aligned to colour by
//! librealsense's own align block, the colour stream's factory intrinsics published with
//! every frame, depth scaled by the sensor's depth units.
//!
//! Untested here: librealsense2 is not packaged for Debian 12 (README says what to
//! install); CI compiles this module against the headers-free bindings of realsense-sys.

use super::RgbdCamera;
use crate::camera::Intrinsics;
use crate::pipeline::RgbdFrame;
use crate::robot::driver::DriverError;
use realsense_rust::{
    config::Config,
    context::Context,
    frame::{ColorFrame, DepthFrame, FrameEx, PixelKind},
    kind::{Rs2Format, Rs2StreamKind},
    pipeline::{ActivePipeline, InactivePipeline},
    processing_blocks::align::Align,
};
use std::collections::HashSet;
use std::time::Duration;

const WIDTH: usize = 640;
const HEIGHT: usize = 480;

pub struct RealSense {
    name: String,
    pipeline: ActivePipeline,
    align: Align,
}

fn err(name: &str, what: &str, e: impl std::fmt::Display) -> DriverError {
    DriverError::Device {
        device: name.to_owned(),
        message: format!("{what}: {e}"),
    }
}

impl RealSense {
    /// Opens the camera with this serial number, or the first one found.
    pub fn open(serial: Option<&str>) -> Result<Self, DriverError> {
        let name = match serial {
            Some(s) => format!("realsense {s}"),
            None => "realsense".to_owned(),
        };
        let context = Context::new().map_err(|e| err(&name, "librealsense context", e))?;
        if context.query_devices(HashSet::new()).is_empty() {
            return Err(err(&name, "open", "no RealSense device is connected"));
        }
        let pipeline =
            InactivePipeline::try_from(&context).map_err(|e| err(&name, "pipeline", e))?;
        let mut config = Config::new();
        if let Some(s) = serial {
            let c = std::ffi::CString::new(s).map_err(|e| err(&name, "serial", e))?;
            config
                .enable_device_from_serial(&c)
                .map_err(|e| err(&name, "selecting the device", e))?;
        }
        config
            .enable_stream(
                Rs2StreamKind::Depth,
                None,
                WIDTH,
                HEIGHT,
                Rs2Format::Z16,
                30,
            )
            .and_then(|c| {
                c.enable_stream(
                    Rs2StreamKind::Color,
                    None,
                    WIDTH,
                    HEIGHT,
                    Rs2Format::Rgb8,
                    30,
                )
            })
            .map_err(|e| err(&name, "configuring the streams", e))?;
        let pipeline = pipeline
            .start(Some(config))
            .map_err(|e| err(&name, "starting the streams", e))?;
        let align = Align::new(Rs2StreamKind::Color, 10).map_err(|e| err(&name, "align", e))?;
        Ok(Self {
            name,
            pipeline,
            align,
        })
    }
}

impl RgbdCamera for RealSense {
    fn frame(&mut self) -> Result<RgbdFrame, DriverError> {
        let name = self.name.clone();
        let frames = self
            .pipeline
            .wait(Some(Duration::from_millis(2000)))
            .map_err(|e| err(&name, "waiting for frames", e))?;
        self.align
            .queue(frames)
            .map_err(|e| err(&name, "aligning", e))?;
        let aligned = self
            .align
            .wait(Duration::from_millis(1000))
            .map_err(|e| err(&name, "aligning", e))?;
        let depth: Vec<DepthFrame> = aligned.frames_of_type();
        let colour: Vec<ColorFrame> = aligned.frames_of_type();
        let (Some(d), Some(c)) = (depth.first(), colour.first()) else {
            return Err(err(&name, "frames", "no aligned colour and depth pair"));
        };
        let (w, h) = (c.width(), c.height());
        if (d.width(), d.height()) != (w, h) {
            return Err(err(&name, "frames", "aligned depth of another size"));
        }
        let units = d.depth_units().map_err(|e| err(&name, "depth units", e))?;
        let k = c
            .stream_profile()
            .intrinsics()
            .map_err(|e| err(&name, "intrinsics", e))?;
        let mut rgb = Vec::with_capacity(w * h * 3);
        for px in c.iter() {
            match px {
                PixelKind::Rgb8 { r, g, b } | PixelKind::Bgr8 { r, g, b } => {
                    rgb.extend_from_slice(&[*r, *g, *b])
                }
                _ => return Err(err(&name, "colour", "not RGB8")),
            }
        }
        let depth_m = d
            .iter()
            .map(|px| match px {
                PixelKind::Z16 { depth } => *depth as f32 * units,
                _ => 0.0,
            })
            .collect();
        Ok(RgbdFrame {
            width: w,
            height: h,
            rgb,
            depth_m,
            intrinsics: Intrinsics {
                width: w as u32,
                height: h as u32,
                fx: k.fx() as f64,
                fy: k.fy() as f64,
                cx: k.ppx() as f64,
                cy: k.ppy() as f64,
            },
            simulated_ms: 0.0,
            recorded_ms: 0.0,
        })
    }
}
