//! Near-eye and scene cameras over V4L2/UVC, through the `v4l` crate (feature `v4l`).
//!
//! Each camera is opened by its device path, asked for the configured size (near-eye
//! cameras in 8-bit grey, `GREY`, with `YUYV` accepted and its luma taken and `MJPG`
//! decoded; the scene camera in `RGB3`, `YUYV` converted with BT.601, or `MJPG`), switched
//! to manual exposure when the rig file gives one, and streamed through memory-mapped
//! buffers. One [`EyeFrame`] is one frame of each near-eye camera, read in turn; its time
//! is the first camera's driver timestamp.
//!
//! A read returns the camera's newest frame: the driver fills the stream's queued buffers
//! while nothing reads them (during a calibration prompt's pause, say), so where more
//! frames wait behind the one dequeued, the read takes them all and then waits for the
//! next, which was captured after the read began (see [`Freshness`]). Frames the driver
//! flags as corrupt are skipped, and so are MJPG frames cut short of their end. A camera that sends nothing for [`READ_TIMEOUT`] is an
//! error, not a hang.
//!
//! Untested here: no V4L2 device exists on the build machines (CI compiles this module and
//! runs its unit tests, which cover the conversions and which frames are dropped).

use super::{EyeCameras, SceneCamera};
use crate::camera::Intrinsics;
use crate::eye::image::Gray;
use crate::math::Pose;
use crate::pipeline::{EyeFrame, SceneFrame};
use crate::robot::driver::DriverError;
use v4l::buffer::Type;
use v4l::io::traits::CaptureStream;
use v4l::prelude::*;
use v4l::video::Capture;
use v4l::{Control, Format, FourCC};

/// V4L2 control ids (linux/v4l2-controls.h): camera class base + 1 and + 2.
const CID_EXPOSURE_AUTO: u32 = 0x009a_0901;
const CID_EXPOSURE_ABSOLUTE: u32 = 0x009a_0902;
/// `V4L2_EXPOSURE_MANUAL`.
const EXPOSURE_MANUAL: i64 = 1;
/// Memory-mapped buffers a stream cycles through.
const BUFFERS: u32 = 4;
/// Frames one read may pass over (a backlog, corrupt frames) before it gives up.
const MAX_SKIPPED: u32 = 64;
/// How long a read waits for a frame.
pub const READ_TIMEOUT: std::time::Duration = std::time::Duration::from_secs(2);

struct Camera {
    path: String,
    stream: MmapStream<'static>,
    format: Format,
}

/// One read's choice among the frames it dequeues, with no clock (a driver's timestamps
/// need not be the host's): a frame with more waiting behind it is old, and so is the
/// last of such a backlog (it was captured before the read, perhaps long before); the
/// frame after a backlog, or a frame with none, is taken.
#[derive(Debug, Default)]
struct Freshness {
    backlog: bool,
}

impl Freshness {
    /// Whether to take a frame: `corrupt` as the driver flags it, `more_waiting` whether
    /// another frame was ready the moment it was dequeued.
    fn take(&mut self, corrupt: bool, more_waiting: bool) -> bool {
        if more_waiting {
            self.backlog = true;
            return false;
        }
        if corrupt {
            return false;
        }
        // The backlog's last frame: the next one is captured after this read began.
        !std::mem::take(&mut self.backlog)
    }
}

/// Four V4L2 cameras, eye 0 camera 0 first.
pub struct V4lEyes {
    cameras: Vec<Camera>,
}

fn dev_err(path: &str, what: &str, e: impl std::fmt::Display) -> DriverError {
    DriverError::Device {
        device: format!("eye camera {path}"),
        message: format!("{what}: {e}"),
    }
}

impl Camera {
    /// Opens one device in the first of `codes` it offers at the size.
    fn open(
        path: &str,
        width: u32,
        height: u32,
        codes: &[&[u8; 4]],
        exposure: Option<i64>,
    ) -> Result<Self, DriverError> {
        let dev = Device::with_path(path).map_err(|e| dev_err(path, "cannot open", e))?;
        let mut format = dev
            .format()
            .map_err(|e| dev_err(path, "reading the format", e))?;
        let mut got = None;
        for code in codes {
            format.width = width;
            format.height = height;
            format.fourcc = FourCC::new(code);
            match dev.set_format(&format) {
                Ok(f) if f.fourcc == FourCC::new(code) => {
                    got = Some(f);
                    break;
                }
                _ => continue,
            }
        }
        let Some(format) = got else {
            let names: Vec<String> = codes
                .iter()
                .map(|c| String::from_utf8_lossy(&c[..]).into_owned())
                .collect();
            return Err(dev_err(
                path,
                "format",
                format!("offers none of {} at {width}x{height}", names.join(", ")),
            ));
        };
        if (format.width, format.height) != (width, height) {
            return Err(dev_err(
                path,
                "format",
                format!(
                    "gives {}x{}, the rig file asks for {width}x{height}",
                    format.width, format.height
                ),
            ));
        }
        if let Some(e) = exposure {
            dev.set_control(Control {
                id: CID_EXPOSURE_AUTO,
                value: v4l::control::Value::Integer(EXPOSURE_MANUAL),
            })
            .and_then(|_| {
                dev.set_control(Control {
                    id: CID_EXPOSURE_ABSOLUTE,
                    value: v4l::control::Value::Integer(e),
                })
            })
            .map_err(|err| dev_err(path, &format!("setting exposure {e}"), err))?;
        }
        let mut stream = MmapStream::with_buffers(&dev, Type::VideoCapture, BUFFERS)
            .map_err(|e| dev_err(path, "starting the stream", e))?;
        stream.set_timeout(READ_TIMEOUT);
        Ok(Camera {
            path: path.to_owned(),
            stream,
            format,
        })
    }

    /// The newest usable frame's bytes and capture time (see the module's notes).
    fn next(&mut self) -> Result<(Vec<u8>, f64), DriverError> {
        let handle = self.stream.handle();
        let mut choice = Freshness::default();
        for _ in 0..=MAX_SKIPPED {
            let (bytes, meta) = self
                .stream
                .next()
                .map_err(|e| dev_err(&self.path, "reading a frame", e))?;
            let used = (meta.bytesused as usize).min(bytes.len());
            let flagged = meta.flags.contains(v4l::buffer::Flags::ERROR);
            let corrupt = corrupt(self.format.fourcc, flagged, &bytes[..used]);
            let more_waiting = handle
                .poll(libc::POLLIN, 0)
                .map_err(|e| dev_err(&self.path, "polling for frames", e))?
                > 0;
            if choice.take(corrupt, more_waiting) {
                let t = meta.timestamp.sec as f64 + meta.timestamp.usec as f64 * 1e-6;
                return Ok((bytes[..used].to_vec(), t));
            }
        }
        Err(dev_err(
            &self.path,
            "reading a frame",
            format!("{MAX_SKIPPED} frames in a row were corrupt or behind others"),
        ))
    }
}

/// Whether a frame is corrupt: flagged so by the driver, or an MJPG frame cut short of
/// its end (a USB bandwidth hiccup), which would decode as a grey lower part without
/// error.
fn corrupt(fourcc: FourCC, flagged: bool, bytes: &[u8]) -> bool {
    flagged || (fourcc == FourCC::new(b"MJPG") && !crate::io::jpeg_complete(bytes))
}

impl V4lEyes {
    /// Opens the cameras; an absent device is an error naming its path.
    pub fn open(
        paths: &[String],
        width: u32,
        height: u32,
        exposure: Option<i64>,
    ) -> Result<Self, DriverError> {
        let cameras = paths
            .iter()
            .map(|p| Camera::open(p, width, height, &[b"GREY", b"YUYV", b"MJPG"], exposure))
            .collect::<Result<_, _>>()?;
        Ok(Self { cameras })
    }
}

/// The headset's scene camera over V4L2, with the calibration it publishes.
pub struct V4lScene {
    camera: Camera,
    intrinsics: Intrinsics,
    head_from_camera: Pose,
}

impl V4lScene {
    /// Opens the camera; `intrinsics` must be of the configured size.
    pub fn open(
        path: &str,
        intrinsics: Intrinsics,
        head_from_camera: Pose,
        exposure: Option<i64>,
    ) -> Result<Self, DriverError> {
        let camera = Camera::open(
            path,
            intrinsics.width,
            intrinsics.height,
            &[b"RGB3", b"YUYV", b"MJPG"],
            exposure,
        )?;
        Ok(Self {
            camera,
            intrinsics,
            head_from_camera,
        })
    }
}

impl SceneCamera for V4lScene {
    fn frame(&mut self) -> Result<SceneFrame, DriverError> {
        let format = self.camera.format;
        let path = self.camera.path.clone();
        let (bytes, _) = self.camera.next()?;
        let rgb = to_rgb(&format, &bytes, &path)?;
        Ok(SceneFrame {
            width: format.width as usize,
            height: format.height as usize,
            rgb,
            intrinsics: self.intrinsics,
            head_from_camera: self.head_from_camera,
        })
    }
}

/// One colour frame's bytes as RGB8, row-major without padding.
fn to_rgb(format: &Format, bytes: &[u8], path: &str) -> Result<Vec<u8>, DriverError> {
    let (w, h) = (format.width as usize, format.height as usize);
    let stride = (format.stride as usize).max(1);
    let short = |row: usize| {
        Err(dev_err(
            path,
            "frame",
            format!("{} bytes for {w}x{h} ({row} bytes a row)", bytes.len()),
        ))
    };
    if format.fourcc == FourCC::new(b"RGB3") {
        let stride = stride.max(3 * w);
        if h == 0 || bytes.len() < stride * (h - 1) + 3 * w {
            return short(stride);
        }
        Ok((0..h)
            .flat_map(|y| bytes[y * stride..y * stride + 3 * w].iter().copied())
            .collect())
    } else if format.fourcc == FourCC::new(b"YUYV") {
        if w % 2 == 1 {
            return Err(dev_err(
                path,
                "frame",
                format!("YUYV at an odd width ({w})"),
            ));
        }
        let stride = stride.max(2 * w);
        if h == 0 || bytes.len() < stride * (h - 1) + 2 * w {
            return short(stride);
        }
        let mut out = Vec::with_capacity(3 * w * h);
        for y in 0..h {
            let row = &bytes[y * stride..];
            for x in 0..w {
                // Each pair of pixels shares its U and V.
                let luma = row[2 * x] as f32;
                let pair = 4 * (x / 2);
                let (u, v) = (row[pair + 1] as f32 - 128.0, row[pair + 3] as f32 - 128.0);
                let c = |v: f32| v.round().clamp(0.0, 255.0) as u8;
                out.extend([
                    c(luma + 1.402 * v),
                    c(luma - 0.344_136 * u - 0.714_136 * v),
                    c(luma + 1.772 * u),
                ]);
            }
        }
        Ok(out)
    } else {
        let img = image::load_from_memory_with_format(bytes, image::ImageFormat::Jpeg)
            .map_err(|e| dev_err(path, "decoding MJPG", e))?
            .to_rgb8();
        if (img.width() as usize, img.height() as usize) != (w, h) {
            return Err(dev_err(path, "frame", "MJPG of another size"));
        }
        Ok(img.into_raw())
    }
}

/// One frame's bytes as grey in [0, 1].
fn to_gray(format: &Format, bytes: &[u8], path: &str) -> Result<Gray, DriverError> {
    let luma = to_luma(format, bytes, path)?;
    Gray::from_u8(format.width as usize, format.height as usize, &luma)
        .map_err(|e| dev_err(path, "frame", e))
}

/// One frame's bytes as 8-bit luma, row-major without padding.
fn to_luma(format: &Format, bytes: &[u8], path: &str) -> Result<Vec<u8>, DriverError> {
    let (w, h) = (format.width as usize, format.height as usize);
    let stride = (format.stride as usize).max(1);
    let luma: Vec<u8> = if format.fourcc == FourCC::new(b"GREY") {
        let stride = stride.max(w);
        if h == 0 || bytes.len() < stride * (h - 1) + w {
            return Err(dev_err(
                path,
                "frame",
                format!("{} bytes for {w}x{h}", bytes.len()),
            ));
        }
        (0..h)
            .flat_map(|y| bytes[y * stride..y * stride + w].iter().copied())
            .collect()
    } else if format.fourcc == FourCC::new(b"YUYV") {
        let stride = stride.max(2 * w);
        if bytes.len() < stride * (h - 1) + 2 * w {
            return Err(dev_err(
                path,
                "frame",
                format!("{} bytes for {w}x{h}", bytes.len()),
            ));
        }
        (0..h)
            .flat_map(|y| (0..w).map(move |x| (y, x)))
            .map(|(y, x)| bytes[y * stride + 2 * x])
            .collect()
    } else {
        let img = image::load_from_memory_with_format(bytes, image::ImageFormat::Jpeg)
            .map_err(|e| dev_err(path, "decoding MJPG", e))?
            .to_luma8();
        if (img.width() as usize, img.height() as usize) != (w, h) {
            return Err(dev_err(path, "frame", "MJPG of another size"));
        }
        img.into_raw()
    };
    Ok(luma)
}

impl EyeCameras for V4lEyes {
    fn frame(&mut self) -> Result<EyeFrame, DriverError> {
        let mut images = Vec::with_capacity(self.cameras.len());
        let mut time_s = None;
        for c in &mut self.cameras {
            let format = c.format;
            let path = c.path.clone();
            let (bytes, t) = c.next()?;
            time_s.get_or_insert(t);
            images.push(to_gray(&format, &bytes, &path)?);
        }
        Ok(EyeFrame {
            images,
            time_s: time_s.unwrap_or(0.0),
            simulated_ms: 0.0,
            recorded_ms: 0.0,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frames_in_every_format_become_grey() {
        let mut f = Format::new(4, 2, FourCC::new(b"GREY"));
        f.stride = 6;
        let grey = [0, 51, 102, 255, 9, 9, 10, 20, 30, 40, 9, 9];
        let g = to_luma(&f, &grey, "/dev/x").unwrap();
        assert_eq!(g, [0, 51, 102, 255, 10, 20, 30, 40]);
        f.fourcc = FourCC::new(b"YUYV");
        f.stride = 8;
        let yuyv = [255, 1, 0, 2, 51, 3, 0, 4, 0, 5, 0, 6, 0, 7, 102, 8];
        let g = to_luma(&f, &yuyv, "/dev/x").unwrap();
        assert_eq!(g, [255, 0, 51, 0, 0, 0, 0, 102]);
        let e = to_luma(&f, &yuyv[..5], "/dev/x").unwrap_err().to_string();
        assert!(e.contains("/dev/x") && e.contains("5 bytes"), "{e}");
        assert!(
            V4lEyes::open(&["/dev/does-not-exist".into()], 400, 400, None)
                .err()
                .unwrap()
                .to_string()
                .contains("/dev/does-not-exist")
        );
    }

    #[test]
    fn an_mjpg_frame_cut_short_is_corrupt() {
        let mut jpg = Vec::new();
        image::codecs::jpeg::JpegEncoder::new(&mut jpg)
            .encode_image(&image::GrayImage::from_pixel(16, 16, image::Luma([90])))
            .expect("encode");
        let (mjpg, grey) = (FourCC::new(b"MJPG"), FourCC::new(b"GREY"));
        assert!(!corrupt(mjpg, false, &jpg));
        assert!(corrupt(mjpg, true, &jpg));
        assert!(corrupt(mjpg, false, &jpg[..jpg.len() - 10]));
        // Raw formats have no end marker to miss.
        assert!(!corrupt(grey, false, &jpg[..jpg.len() - 10]));
    }

    #[test]
    fn a_read_takes_the_newest_frame_and_skips_corrupt_ones() {
        // Steady reading: each frame is the only one ready.
        let mut f = Freshness::default();
        assert!(f.take(false, false));
        // After a pause four frames wait: the first three have more behind them, the
        // fourth is the backlog's last, and the one after it is taken.
        let mut f = Freshness::default();
        let took: Vec<bool> = [true, true, true, false, false]
            .into_iter()
            .map(|more| f.take(false, more))
            .collect();
        assert_eq!(took, [false, false, false, false, true]);
        // A corrupt frame is passed over; the next good one is taken.
        let mut f = Freshness::default();
        assert!(!f.take(true, false));
        assert!(f.take(false, false));
    }

    #[test]
    fn colour_frames_become_rgb() {
        let mut f = Format::new(2, 2, FourCC::new(b"RGB3"));
        f.stride = 7;
        let rgb3 = [1, 2, 3, 4, 5, 6, 0, 7, 8, 9, 10, 11, 12, 0];
        let c = to_rgb(&f, &rgb3, "/dev/s").unwrap();
        assert_eq!(c, [1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12]);
        // YUYV: grey where U = V = 128; pure red's Y, U, V (BT.601 full range).
        f.fourcc = FourCC::new(b"YUYV");
        f.stride = 4;
        let yuyv = [100, 128, 200, 128, 76, 85, 76, 255];
        let c = to_rgb(&f, &yuyv, "/dev/s").unwrap();
        assert_eq!(&c[..6], &[100, 100, 100, 200, 200, 200]);
        for px in c[6..].chunks(3) {
            assert!(px[0] >= 250 && px[1] <= 5 && px[2] <= 5, "{px:?}");
        }
        let e = to_rgb(&f, &yuyv[..6], "/dev/s").unwrap_err().to_string();
        assert!(e.contains("/dev/s") && e.contains("6 bytes"), "{e}");
        // YUYV pairs pixels: an odd width has no chroma for its last pixel.
        let odd = Format::new(3, 2, FourCC::new(b"YUYV"));
        let e = to_rgb(&odd, &[128; 16], "/dev/s").unwrap_err().to_string();
        assert!(e.contains("odd width (3)"), "{e}");
    }
}
