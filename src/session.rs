//! Recorded sessions: everything a rig gave the pipeline, written as it happens, and a
//! replay rig that feeds it back, so a run can be repeated with no hardware.
//!
//! [`Recorder`] wraps any rig (`Sensors + ArmDriver`, simulated or real) and logs each
//! call and its answer; [`Replay`] implements the same traits from the log. The pipeline
//! is deterministic given its inputs, so a replay asks the same questions in the same
//! order: each answer is returned from the log, and each command the pipeline sends is
//! checked against the recorded one, so a replay that diverges (other weights, other
//! code) stops with an error naming the event instead of silently drifting.
//!
//! The directory format (version 2; version 1, which had no scene camera, is read too):
//!
//! - `session.json`: `{"format": "gazegrasp-session", "version": 2, "dof", "control_period_s",
//!   "meta": {...}}` (`meta` is free-form: scene, seed, calibrations of the recording rig).
//! - `events.jsonl`: one JSON object per call, in call order, tagged by `"event"`:
//!   `rgbd` (`rgb`, `depth` file names, `intrinsics`, `host_time_s`), `eyes` (`time_s`, `images`: file
//!   names, eye 0 camera 0 first), `head` (`pose`: `[x, y, z, qw, qx, qy, qz]`, base from
//!   head), `target` (`point` or null), `state` (`q`, `dq`, `gripper_width_m`,
//!   `gripper_speed_mps`, `time_s`), `joints` (`q`, `dq`), `gripper` (the command),
//!   `tick`, `scene` (`frame`: `rgb` file name, `intrinsics`, `head_from_camera`, `host_time_s`; null
//!   where the rig has no scene camera), and `error` (`message`, and `call`, the event the
//!   failed call would have written) where a call failed.
//! - `frames/rgbd_NNNNNN.png` (RGB8), `frames/rgbd_NNNNNN.f32` (depth in metres,
//!   little-endian f32, row-major, aligned to colour; 0 is no depth),
//!   `frames/eye_NNNNNN_K.png` (8-bit grey near-eye images) and `frames/scene_NNNNNN.png`
//!   (RGB8).
//!
//! A whole rig replays in strict order ([`Replay::open`]). A rig file may also replay only
//! some devices (the headset, say, into the simulated arm): [`Replay::open_streams`] keeps
//! each device's events in their own order, and [`Replayed`] serves them as devices.
//!
//! Files are written before the event that names them, so a session cut off mid-run
//! replays up to its last complete event.

use crate::camera::Intrinsics;
use crate::eye::image::Gray;
use crate::math::Pose;
use crate::pipeline::{EyeFrame, RgbdFrame, SceneFrame, Sensors};
use crate::robot::driver::{ArmDriver, ArmState, DriverError, GripperCommand};
use nalgebra::{Point3, Quaternion, Translation3, UnitQuaternion};
use serde::{Deserialize, Serialize};
use std::cell::RefCell;
use std::collections::VecDeque;
use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};

pub const FORMAT: &str = "gazegrasp-session";
pub const VERSION: u32 = 2;

/// `session.json`.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SessionHeader {
    pub format: String,
    pub version: u32,
    pub dof: usize,
    pub control_period_s: f64,
    #[serde(default)]
    pub meta: serde_json::Value,
}

/// One line of `events.jsonl`.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(tag = "event", rename_all = "snake_case", deny_unknown_fields)]
pub enum Event {
    Rgbd {
        rgb: String,
        depth: String,
        intrinsics: Intrinsics,
        /// When the frame came, in seconds of the recording host's monotonic clock since
        /// the recorder started (each appended part of a session starts again at 0).
        #[serde(default, skip_serializing_if = "Option::is_none")]
        host_time_s: Option<f64>,
    },
    Eyes {
        time_s: f64,
        images: Vec<String>,
    },
    Head {
        pose: [f64; 7],
    },
    Target {
        point: Option<[f64; 3]>,
    },
    State {
        q: Vec<f64>,
        dq: Vec<f64>,
        gripper_width_m: f64,
        gripper_speed_mps: f64,
        time_s: f64,
    },
    Joints {
        q: Vec<f64>,
        dq: Vec<f64>,
    },
    Gripper {
        command: GripperEvent,
    },
    Tick,
    Scene {
        frame: Option<SceneRecord>,
    },
    Error {
        message: String,
        /// The event the call would have written.
        #[serde(default, skip_serializing_if = "Option::is_none")]
        call: Option<String>,
    },
}

/// A scene camera frame as recorded.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct SceneRecord {
    pub rgb: String,
    pub intrinsics: Intrinsics,
    pub head_from_camera: [f64; 7],
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub host_time_s: Option<f64>,
}

/// A gripper command as recorded.
#[derive(Clone, Copy, Debug, Serialize, Deserialize, PartialEq)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum GripperEvent {
    Move { width_m: f64, speed_mps: f64 },
    Grasp { speed_mps: f64, force_n: f64 },
}

impl From<GripperCommand> for GripperEvent {
    fn from(c: GripperCommand) -> Self {
        match c {
            GripperCommand::Move { width_m, speed_mps } => {
                GripperEvent::Move { width_m, speed_mps }
            }
            GripperCommand::Grasp { speed_mps, force_n } => {
                GripperEvent::Grasp { speed_mps, force_n }
            }
        }
    }
}

impl Event {
    fn name(&self) -> &'static str {
        match self {
            Event::Rgbd { .. } => "rgbd",
            Event::Eyes { .. } => "eyes",
            Event::Head { .. } => "head",
            Event::Target { .. } => "target",
            Event::State { .. } => "state",
            Event::Joints { .. } => "joints",
            Event::Gripper { .. } => "gripper",
            Event::Tick => "tick",
            Event::Scene { .. } => "scene",
            Event::Error { .. } => "error",
        }
    }
}

/// The device an event belongs to, for replaying devices apart.
fn stream_of(event: &str) -> &'static str {
    match event {
        "rgbd" => "rgbd",
        "eyes" => "eyes",
        "head" => "head",
        "target" => "target",
        "scene" => "scene",
        _ => "arm",
    }
}

/// A pose as `[x, y, z, qw, qx, qy, qz]`.
pub fn pose7(p: &Pose) -> [f64; 7] {
    let t = p.translation.vector;
    let q = p.rotation.quaternion();
    [t.x, t.y, t.z, q.w, q.i, q.j, q.k]
}

/// A pose from `[x, y, z, qw, qx, qy, qz]`.
pub fn pose_from(a: &[f64; 7]) -> Pose {
    Pose::from_parts(
        Translation3::new(a[0], a[1], a[2]),
        UnitQuaternion::new_unchecked(Quaternion::new(a[3], a[4], a[5], a[6])),
    )
}

fn png(w: usize, h: usize, kind: image::ColorType, px: &[u8]) -> Result<Vec<u8>, String> {
    let mut out = Vec::new();
    image::ImageEncoder::write_image(
        image::codecs::png::PngEncoder::new(&mut out),
        px,
        w as u32,
        h as u32,
        kind.into(),
    )
    .map_err(|e| e.to_string())?;
    Ok(out)
}

fn io_err(device: &str, path: &Path, e: impl std::fmt::Display) -> DriverError {
    DriverError::Device {
        device: device.to_owned(),
        message: format!("{}: {e}", path.display()),
    }
}

/// Wraps a rig and records every call into a session directory.
pub struct Recorder<R> {
    pub inner: R,
    dir: PathBuf,
    events: RefCell<std::io::BufWriter<std::fs::File>>,
    frames: usize,
    failed: RefCell<Option<String>>,
    start: std::time::Instant,
}

impl<R: Sensors + ArmDriver> Recorder<R> {
    /// Starts a session in `dir` (created; an existing session there is refused) or, with
    /// `append`, continues the one there (a recording made of several rigs in turn, such
    /// as a calibration on the bare table and then a pick).
    pub fn create(
        inner: R,
        dir: &Path,
        meta: serde_json::Value,
        append: bool,
    ) -> Result<Self, DriverError> {
        let dev = "recording";
        let events_path = dir.join("events.jsonl");
        std::fs::create_dir_all(dir.join("frames")).map_err(|e| io_err(dev, dir, e))?;
        let header_path = dir.join("session.json");
        let frames = if append {
            let h = read_header(dir)?;
            if h.version != VERSION {
                return Err(io_err(
                    dev,
                    &header_path,
                    format!(
                        "version {} recorded: cannot append version {VERSION} events",
                        h.version
                    ),
                ));
            }
            if h.dof != inner.dof() {
                return Err(io_err(
                    dev,
                    &header_path,
                    format!("dof {} recorded, this rig has {}", h.dof, inner.dof()),
                ));
            }
            count_frames(&events_path)?
        } else {
            if events_path.exists() {
                return Err(io_err(
                    dev,
                    &events_path,
                    "a session is already recorded here; choose another folder",
                ));
            }
            let header = SessionHeader {
                format: FORMAT.into(),
                version: VERSION,
                dof: inner.dof(),
                control_period_s: inner.control_period_s(),
                meta,
            };
            crate::io::write_json(&header_path, &header).map_err(|e| io_err(dev, dir, e))?;
            0
        };
        let file = std::fs::OpenOptions::new()
            .create(true)
            .append(true)
            .open(&events_path)
            .map_err(|e| io_err(dev, &events_path, e))?;
        Ok(Self {
            inner,
            dir: dir.to_owned(),
            events: RefCell::new(std::io::BufWriter::new(file)),
            frames,
            failed: RefCell::new(None),
            start: std::time::Instant::now(),
        })
    }

    fn push(&self, e: &Event) {
        let mut w = self.events.borrow_mut();
        let line = serde_json::to_string(e).expect("events serialise");
        if let Err(err) = writeln!(w, "{line}") {
            self.failed
                .borrow_mut()
                .get_or_insert(format!("writing events.jsonl: {err}"));
        }
    }

    /// Writes out buffered events; reports the first write error of the session.
    pub fn flush(&self) -> Result<(), DriverError> {
        let r = self.events.borrow_mut().flush();
        if let Some(f) = self.failed.borrow().clone() {
            return Err(io_err("recording", &self.dir, f));
        }
        r.map_err(|e| io_err("recording", &self.dir, e))
    }

    fn record<T>(
        &self,
        call: &str,
        r: Result<T, DriverError>,
        ok: impl FnOnce(&T) -> Event,
    ) -> Result<T, DriverError> {
        match &r {
            Ok(v) => self.push(&ok(v)),
            Err(e) => self.push(&Event::Error {
                message: e.to_string(),
                call: Some(call.to_owned()),
            }),
        }
        r
    }

    /// Writes an image into `frames/`.
    fn write_png(
        &self,
        name: &str,
        w: usize,
        h: usize,
        kind: image::ColorType,
        px: &[u8],
    ) -> Result<(), DriverError> {
        let p = self.frame_path(name);
        png(w, h, kind, px)
            .and_then(|d| crate::io::write_atomic(&p, &d).map_err(|e| e.to_string()))
            .map_err(|e| io_err("recording", &p, e))
    }

    /// The wrapped rig (buffered events are flushed first, as on drop).
    pub fn into_inner(self) -> R {
        let _ = self.events.borrow_mut().flush();
        self.inner
    }

    fn frame_path(&self, name: &str) -> PathBuf {
        self.dir.join("frames").join(name)
    }
}

fn count_frames(events: &Path) -> Result<usize, DriverError> {
    let n = std::fs::File::open(events)
        .map(|f| std::io::BufReader::new(f).lines().count())
        .unwrap_or(0);
    Ok(n)
}

impl<R: Sensors + ArmDriver> Sensors for Recorder<R> {
    fn rgbd(&mut self) -> Result<RgbdFrame, DriverError> {
        let mut r = self.inner.rgbd();
        if let Ok(f) = &mut r {
            let writing = std::time::Instant::now();
            self.frames += 1;
            let (rgb, depth) = (
                format!("rgbd_{:06}.png", self.frames),
                format!("rgbd_{:06}.f32", self.frames),
            );
            let png = png(f.width, f.height, image::ColorType::Rgb8, &f.rgb);
            let bytes: Vec<u8> = f.depth_m.iter().flat_map(|d| d.to_le_bytes()).collect();
            for (name, data) in [(&rgb, png), (&depth, Ok(bytes))] {
                let p = self.frame_path(name);
                let w = data
                    .map_err(|e| e.to_string())
                    .and_then(|d| crate::io::write_atomic(&p, &d).map_err(|e| e.to_string()));
                if let Err(e) = w {
                    return Err(io_err("recording", &p, e));
                }
            }
            self.push(&Event::Rgbd {
                rgb,
                depth,
                intrinsics: f.intrinsics,
                host_time_s: Some(self.start.elapsed().as_secs_f64()),
            });
            f.recorded_ms += writing.elapsed().as_secs_f64() * 1e3;
            return r;
        }
        self.record("rgbd", r, |_| unreachable!("handled above"))
    }

    fn eyes(&mut self) -> Result<EyeFrame, DriverError> {
        let mut r = self.inner.eyes();
        if let Ok(f) = &mut r {
            let writing = std::time::Instant::now();
            self.frames += 1;
            let mut images = Vec::new();
            for (k, g) in f.images.iter().enumerate() {
                let name = format!("eye_{:06}_{k}.png", self.frames);
                let px = g.to_u8();
                self.write_png(&name, g.width, g.height, image::ColorType::L8, &px)?;
                images.push(name);
            }
            self.push(&Event::Eyes {
                time_s: f.time_s,
                images,
            });
            f.recorded_ms += writing.elapsed().as_secs_f64() * 1e3;
            return r;
        }
        self.record("eyes", r, |_| unreachable!("handled above"))
    }

    fn base_from_head(&mut self) -> Result<Pose, DriverError> {
        let r = self.inner.base_from_head();
        self.record("head", r, |p| Event::Head { pose: pose7(p) })
    }

    fn show_target(&mut self, target_base: Option<Point3<f64>>) -> Result<(), DriverError> {
        let r = self.inner.show_target(target_base);
        self.record("target", r, |_| Event::Target {
            point: target_base.map(|p| [p.x, p.y, p.z]),
        })
    }

    fn scene(&mut self) -> Result<Option<SceneFrame>, DriverError> {
        let r = self.inner.scene();
        let frame = match &r {
            Ok(Some(f)) => {
                self.frames += 1;
                let name = format!("scene_{:06}.png", self.frames);
                self.write_png(&name, f.width, f.height, image::ColorType::Rgb8, &f.rgb)?;
                Some(SceneRecord {
                    rgb: name,
                    intrinsics: f.intrinsics,
                    head_from_camera: pose7(&f.head_from_camera),
                    host_time_s: Some(self.start.elapsed().as_secs_f64()),
                })
            }
            _ => None,
        };
        self.record("scene", r, |_| Event::Scene { frame })
    }
}

impl<R: Sensors + ArmDriver> ArmDriver for Recorder<R> {
    fn dof(&self) -> usize {
        self.inner.dof()
    }

    fn control_period_s(&self) -> f64 {
        self.inner.control_period_s()
    }

    fn state(&self) -> ArmState {
        let s = self.inner.state();
        self.push(&Event::State {
            q: s.q.clone(),
            dq: s.dq.clone(),
            gripper_width_m: s.gripper_width_m,
            gripper_speed_mps: s.gripper_speed_mps,
            time_s: s.time_s,
        });
        s
    }

    fn command_joints(&mut self, q: &[f64], dq: &[f64]) -> Result<(), DriverError> {
        let r = self.inner.command_joints(q, dq);
        self.record("joints", r, |_| Event::Joints {
            q: q.to_vec(),
            dq: dq.to_vec(),
        })
    }

    fn command_gripper(&mut self, cmd: GripperCommand) -> Result<(), DriverError> {
        let r = self.inner.command_gripper(cmd);
        self.record("gripper", r, |_| Event::Gripper {
            command: cmd.into(),
        })
    }

    fn tick(&mut self) -> Result<(), DriverError> {
        let r = self.inner.tick();
        self.record("tick", r, |_| Event::Tick)
    }
}

/// Reads `session.json`, checking its format and version.
pub fn read_header(dir: &Path) -> Result<SessionHeader, DriverError> {
    let p = dir.join("session.json");
    let text = std::fs::read_to_string(&p).map_err(|e| io_err("replay", &p, e))?;
    let h: SessionHeader = serde_json::from_str(&text).map_err(|e| io_err("replay", &p, e))?;
    if h.format != FORMAT || !(1..=VERSION).contains(&h.version) {
        return Err(io_err(
            "replay",
            &p,
            format!(
                "format `{}` version {}: expected `{FORMAT}` version 1 to {VERSION}",
                h.format, h.version
            ),
        ));
    }
    // A control period far from an arm's (Franka's 1 ms, the twin's 2 ms) would make the
    // replayed motion's trajectories of billions of samples, or none.
    if !(1e-4..=1.0).contains(&h.control_period_s) {
        return Err(io_err(
            "replay",
            &p,
            format!(
                "control_period_s {} must be in [0.0001, 1] s",
                h.control_period_s
            ),
        ));
    }
    if !(1..=32).contains(&h.dof) {
        return Err(io_err(
            "replay",
            &p,
            format!("dof {} must be in 1..=32", h.dof),
        ));
    }
    Ok(h)
}

/// A rig that answers from a recorded session.
pub struct Replay {
    dir: PathBuf,
    pub header: SessionHeader,
    /// Strict: one queue, every call in the recorded order. Streams: a queue per device.
    streams: RefCell<std::collections::HashMap<&'static str, VecDeque<(usize, Event)>>>,
    strict: bool,
    /// Events consumed.
    pub done: RefCell<usize>,
    last_state: RefCell<Option<ArmState>>,
}

/// Commands must match the recording to this (they are computed from the same inputs).
const COMMAND_TOLERANCE: f64 = 1e-9;

/// What a recorded event must hold for the pipeline to take it as a device's reading:
/// finite numbers, unit quaternions, intrinsics a camera could have, an arm state of the
/// session's degrees of freedom, and two images an eye.
fn check_event(e: &Event, dof: usize) -> Result<(), String> {
    let finite = |what: &str, v: &[f64]| {
        if v.iter().all(|x| x.is_finite()) {
            Ok(())
        } else {
            Err(format!("{what} {v:?} is not finite"))
        }
    };
    let pose = |what: &str, a: &[f64; 7]| {
        finite(what, a)?;
        let norm = a[3..].iter().map(|x| x * x).sum::<f64>().sqrt();
        if (norm - 1.0).abs() > 1e-6 {
            return Err(format!(
                "{what} {a:?}: its quaternion has norm {norm}, not 1"
            ));
        }
        Ok(())
    };
    let intrinsics = |k: &Intrinsics| {
        let sane = (1..=8192).contains(&k.width)
            && (1..=8192).contains(&k.height)
            && k.fx > 0.0
            && k.fy > 0.0
            && k.fx.is_finite()
            && k.fy.is_finite()
            && k.cx.is_finite()
            && k.cy.is_finite();
        if sane {
            Ok(())
        } else {
            Err(format!(
                "intrinsics {k:?}: the size must be 1..=8192 pixels and fx, fy positive"
            ))
        }
    };
    let joints = |q: &[f64], dq: &[f64]| {
        if q.len() != dof || dq.len() != dof {
            return Err(format!(
                "q has {} and dq {} values; the session's arm has {dof} degrees of freedom",
                q.len(),
                dq.len()
            ));
        }
        finite("q", q)?;
        finite("dq", dq)
    };
    match e {
        Event::Rgbd { intrinsics: k, .. } => intrinsics(k),
        Event::Eyes { time_s, images } => {
            finite("time_s", &[*time_s])?;
            if images.len() == 2 || images.len() == 4 {
                Ok(())
            } else {
                Err(format!(
                    "{} images; a head rig gives 2 (one eye) or 4 (two eyes)",
                    images.len()
                ))
            }
        }
        Event::Head { pose: a } => pose("pose", a),
        Event::Target { point } => point.map_or(Ok(()), |p| finite("point", &p)),
        Event::State {
            q,
            dq,
            gripper_width_m,
            gripper_speed_mps,
            time_s,
        } => {
            joints(q, dq)?;
            finite(
                "gripper width, speed and time",
                &[*gripper_width_m, *gripper_speed_mps, *time_s],
            )
        }
        Event::Joints { q, dq } => joints(q, dq),
        Event::Scene { frame: Some(f) } => {
            intrinsics(&f.intrinsics)?;
            pose("head_from_camera", &f.head_from_camera)
        }
        _ => Ok(()),
    }
}

impl Replay {
    /// A whole rig: every call must come in the recorded order.
    pub fn open(dir: &Path) -> Result<Self, DriverError> {
        Self::load(dir, true)
    }

    /// Devices apart: each device's events in their recorded order, whatever the order
    /// between devices (for a rig that replays only some of them).
    pub fn open_streams(dir: &Path) -> Result<Self, DriverError> {
        Self::load(dir, false)
    }

    fn load(dir: &Path, strict: bool) -> Result<Self, DriverError> {
        let header = read_header(dir)?;
        let p = dir.join("events.jsonl");
        let f = std::fs::File::open(&p).map_err(|e| io_err("replay", &p, e))?;
        let mut streams = std::collections::HashMap::new();
        let lines = count_frames(&p)?;
        for (n, line) in std::io::BufReader::new(f).lines().enumerate() {
            let line = line.map_err(|e| io_err("replay", &p, e))?;
            if line.trim().is_empty() {
                continue;
            }
            let e = match serde_json::from_str::<Event>(&line) {
                Ok(e) => e,
                // A torn last line (the recording was cut off) ends the session.
                Err(_) if n + 1 == lines => {
                    eprintln!(
                        "warning: {}:{}: a torn last line (the recording was cut off), left out",
                        p.display(),
                        n + 1
                    );
                    break;
                }
                Err(e) => return Err(io_err("replay", &p, format!("line {}: {e}", n + 1))),
            };
            if let Err(why) = check_event(&e, header.dof) {
                return Err(io_err(
                    "replay",
                    &p,
                    format!("line {}: `{}` event: {why}", n + 1, e.name()),
                ));
            }
            let stream = match (&e, strict) {
                (_, true) => "all",
                (Event::Error { call: Some(c), .. }, false) => stream_of(c),
                // An error of a version-1 recording names no device: it ends every stream.
                (Event::Error { call: None, .. }, false) => {
                    for q in ["rgbd", "eyes", "head", "target", "scene", "arm"] {
                        streams
                            .entry(q)
                            .or_insert_with(VecDeque::new)
                            .push_back((n + 1, e.clone()));
                    }
                    continue;
                }
                (e, false) => stream_of(e.name()),
            };
            streams
                .entry(stream)
                .or_insert_with(VecDeque::new)
                .push_back((n + 1, e));
        }
        Ok(Self {
            dir: dir.to_owned(),
            header,
            streams: RefCell::new(streams),
            strict,
            done: RefCell::new(0),
            last_state: RefCell::new(None),
        })
    }

    /// Events not yet asked for.
    pub fn remaining(&self) -> usize {
        self.streams.borrow().values().map(|q| q.len()).sum()
    }

    fn err(&self, message: String) -> DriverError {
        DriverError::Device {
            device: format!("replay {}", self.dir.display()),
            message,
        }
    }

    /// The next event, which must be `want` (or an error event, returned as the error).
    fn next(&self, want: &str) -> Result<Event, DriverError> {
        let stream = if self.strict { "all" } else { stream_of(want) };
        let next = self
            .streams
            .borrow_mut()
            .get_mut(stream)
            .and_then(|q| q.pop_front());
        let Some((line, e)) = next else {
            return Err(self.err(format!(
                "the recording ends; the pipeline asked for `{want}` (it ran past the recorded session)"
            )));
        };
        *self.done.borrow_mut() += 1;
        match e {
            Event::Error { message, .. } => {
                Err(self.err(format!("line {line}: recorded error: {message}")))
            }
            e if e.name() == want => Ok(e),
            e => Err(self.err(format!(
                "line {line}: recorded `{}`, the pipeline asked for `{want}` (the run diverged from the recording)",
                e.name()
            ))),
        }
    }

    /// A recorded frame's file: a plain name inside `frames/` (a recording that names a
    /// path elsewhere, `../x` or `/x`, is refused, not read).
    fn frame(&self, name: &str) -> Result<PathBuf, DriverError> {
        let mut parts = Path::new(name).components();
        let plain = matches!(
            (parts.next(), parts.next()),
            (Some(std::path::Component::Normal(_)), None)
        );
        if !plain {
            return Err(io_err(
                "replay",
                &self.dir.join("events.jsonl"),
                format!("frame `{name}` is not a file name inside frames/"),
            ));
        }
        Ok(self.dir.join("frames").join(name))
    }

    fn check_same(&self, what: &str, got: &[f64], recorded: &[f64]) -> Result<(), DriverError> {
        let same = got.len() == recorded.len()
            && got
                .iter()
                .zip(recorded)
                .all(|(a, b)| (a - b).abs() <= COMMAND_TOLERANCE * (1.0 + b.abs()));
        if same {
            Ok(())
        } else {
            Err(self.err(format!(
                "event {}: {what} {got:?} differs from the recorded {recorded:?} (the run diverged from the recording)",
                self.done.borrow()
            )))
        }
    }

    fn rgb_png(&self, name: &str, size: (u32, u32)) -> Result<Vec<u8>, DriverError> {
        let p = self.frame(name)?;
        let img = image::open(&p)
            .map_err(|e| io_err("replay", &p, e))?
            .to_rgb8();
        if img.dimensions() != size {
            return Err(io_err(
                "replay",
                &p,
                format!(
                    "{}x{}, the intrinsics say {}x{}",
                    img.width(),
                    img.height(),
                    size.0,
                    size.1
                ),
            ));
        }
        Ok(img.into_raw())
    }

    fn read_rgbd(&self) -> Result<RgbdFrame, DriverError> {
        let Event::Rgbd {
            rgb,
            depth,
            intrinsics,
            ..
        } = self.next("rgbd")?
        else {
            unreachable!("checked by next")
        };
        let rgb = self.rgb_png(&rgb, (intrinsics.width, intrinsics.height))?;
        let (w, h) = (intrinsics.width as usize, intrinsics.height as usize);
        let dp = self.frame(&depth)?;
        let bytes = std::fs::read(&dp).map_err(|e| io_err("replay", &dp, e))?;
        if bytes.len() != w * h * 4 {
            return Err(io_err(
                "replay",
                &dp,
                format!(
                    "{} bytes, expected {} for {w}x{h} f32",
                    bytes.len(),
                    w * h * 4
                ),
            ));
        }
        let depth_m = bytes
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        Ok(RgbdFrame {
            width: w,
            height: h,
            rgb,
            depth_m,
            intrinsics,
            simulated_ms: 0.0,
            recorded_ms: 0.0,
        })
    }

    fn read_eyes(&self) -> Result<EyeFrame, DriverError> {
        let Event::Eyes { time_s, images } = self.next("eyes")? else {
            unreachable!("checked by next")
        };
        let mut out = Vec::with_capacity(images.len());
        for name in images {
            let p = self.frame(&name)?;
            let img = image::open(&p)
                .map_err(|e| io_err("replay", &p, e))?
                .to_luma8();
            let g = Gray::from_u8(img.width() as usize, img.height() as usize, img.as_raw())
                .map_err(|e| io_err("replay", &p, e))?;
            out.push(g);
        }
        Ok(EyeFrame {
            images: out,
            time_s,
            simulated_ms: 0.0,
            recorded_ms: 0.0,
        })
    }

    fn read_head(&self) -> Result<Pose, DriverError> {
        let Event::Head { pose } = self.next("head")? else {
            unreachable!("checked by next")
        };
        Ok(pose_from(&pose))
    }

    fn read_scene(&self) -> Result<Option<SceneFrame>, DriverError> {
        // Version 1 had no scene camera.
        if self.header.version < 2 {
            return Ok(None);
        }
        let Event::Scene { frame } = self.next("scene")? else {
            unreachable!("checked by next")
        };
        let Some(f) = frame else {
            return Ok(None);
        };
        let k = f.intrinsics;
        Ok(Some(SceneFrame {
            width: k.width as usize,
            height: k.height as usize,
            rgb: self.rgb_png(&f.rgb, (k.width, k.height))?,
            intrinsics: k,
            head_from_camera: pose_from(&f.head_from_camera),
        }))
    }

    /// The recorded user looked at the recorded targets: the pipeline must ask for the
    /// same ones, or the replayed eyes would calibrate on other points.
    fn check_target(&self, target_base: Option<Point3<f64>>) -> Result<(), DriverError> {
        let Event::Target { point } = self.next("target")? else {
            unreachable!("checked by next")
        };
        match (point, target_base) {
            (None, None) => Ok(()),
            (Some(a), Some(b)) => self.check_same("calibration target", &[b.x, b.y, b.z], &a),
            _ => Err(self.err(format!(
                "event {}: calibration target {target_base:?} differs from the recorded {point:?}",
                self.done.borrow()
            ))),
        }
    }
}

impl Sensors for Replay {
    fn rgbd(&mut self) -> Result<RgbdFrame, DriverError> {
        self.read_rgbd()
    }

    fn eyes(&mut self) -> Result<EyeFrame, DriverError> {
        self.read_eyes()
    }

    fn base_from_head(&mut self) -> Result<Pose, DriverError> {
        self.read_head()
    }

    fn show_target(&mut self, target_base: Option<Point3<f64>>) -> Result<(), DriverError> {
        self.check_target(target_base)
    }

    fn scene(&mut self) -> Result<Option<SceneFrame>, DriverError> {
        self.read_scene()
    }
}

/// Replayed devices, one recording shared between them (see [`Replay::open_streams`]).
#[derive(Clone)]
pub struct Replayed(pub std::rc::Rc<Replay>);

impl crate::hw::RgbdCamera for Replayed {
    fn frame(&mut self) -> Result<RgbdFrame, DriverError> {
        self.0.read_rgbd()
    }
}

impl crate::hw::EyeCameras for Replayed {
    fn frame(&mut self) -> Result<EyeFrame, DriverError> {
        self.0.read_eyes()
    }
}

impl crate::hw::HeadPose for Replayed {
    fn base_from_head(&mut self) -> Result<Pose, DriverError> {
        self.0.read_head()
    }
}

impl crate::hw::TargetDisplay for Replayed {
    fn show(&mut self, target_base: Option<Point3<f64>>) -> Result<(), DriverError> {
        self.0.check_target(target_base)
    }
}

/// The scene camera's stream; a recording without scene frames gives a clear error.
impl crate::hw::SceneCamera for Replayed {
    fn frame(&mut self) -> Result<SceneFrame, DriverError> {
        self.0.read_scene()?.ok_or_else(|| {
            self.0.err(
                "the recording has no scene camera frames (its rig had none): set [scene] \
                 driver = \"none\""
                    .into(),
            )
        })
    }
}

impl ArmDriver for Replay {
    fn dof(&self) -> usize {
        self.header.dof
    }

    fn control_period_s(&self) -> f64 {
        self.header.control_period_s
    }

    /// The next recorded state. `state` cannot fail, so past a divergence it repeats the
    /// last state; the next command then reports the divergence.
    fn state(&self) -> ArmState {
        match self.next("state") {
            Ok(Event::State {
                q,
                dq,
                gripper_width_m,
                gripper_speed_mps,
                time_s,
            }) => {
                let s = ArmState {
                    q,
                    dq,
                    gripper_width_m,
                    gripper_speed_mps,
                    time_s,
                };
                *self.last_state.borrow_mut() = Some(s.clone());
                s
            }
            _ => self.last_state.borrow().clone().unwrap_or(ArmState {
                q: vec![f64::NAN; self.header.dof],
                dq: vec![f64::NAN; self.header.dof],
                gripper_width_m: f64::NAN,
                gripper_speed_mps: f64::NAN,
                time_s: f64::NAN,
            }),
        }
    }

    fn command_joints(&mut self, q: &[f64], dq: &[f64]) -> Result<(), DriverError> {
        let Event::Joints { q: rq, dq: rdq } = self.next("joints")? else {
            unreachable!("checked by next")
        };
        self.check_same("joint set-point", q, &rq)?;
        self.check_same("joint velocity", dq, &rdq)
    }

    fn command_gripper(&mut self, cmd: GripperCommand) -> Result<(), DriverError> {
        let Event::Gripper { command } = self.next("gripper")? else {
            unreachable!("checked by next")
        };
        let got = GripperEvent::from(cmd);
        if got == command {
            Ok(())
        } else {
            Err(self.err(format!(
                "event {}: gripper command {got:?} differs from the recorded {command:?}",
                self.done.borrow()
            )))
        }
    }

    fn tick(&mut self) -> Result<(), DriverError> {
        self.next("tick").map(|_| ())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn events_no_device_could_give_are_refused_naming_the_line() {
        let dir = std::env::temp_dir().join(format!("gg-session-events-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        std::fs::write(
            dir.join("session.json"),
            format!(
                r#"{{"format":"{FORMAT}","version":{VERSION},"dof":9,"control_period_s":0.002}}"#
            ),
        )
        .expect("header");
        let k = Intrinsics::d435i_color();
        let cases = [
            (
                Event::Head {
                    pose: [0.0, 0.0, 0.0, 2.0, 0.0, 0.0, 0.0],
                },
                "norm 2",
            ),
            (
                Event::State {
                    q: vec![0.0; 3],
                    dq: vec![0.0; 3],
                    gripper_width_m: 0.08,
                    gripper_speed_mps: 0.0,
                    time_s: 0.0,
                },
                "9 degrees of freedom",
            ),
            (
                Event::Joints {
                    q: vec![0.0; 8],
                    dq: vec![0.0; 9],
                },
                "q has 8 and dq 9 values",
            ),
            (
                Event::Rgbd {
                    rgb: "a.png".into(),
                    depth: "a.f32".into(),
                    intrinsics: Intrinsics { fx: 0.0, ..k },
                    host_time_s: None,
                },
                "fx, fy positive",
            ),
            (
                Event::Eyes {
                    time_s: 0.0,
                    images: vec!["a.png".into(); 3],
                },
                "3 images",
            ),
        ];
        for (event, why) in cases {
            let ok = Event::Tick;
            let text = [&ok, &event]
                .map(|e| serde_json::to_string(e).expect("json"))
                .join("\n");
            std::fs::write(dir.join("events.jsonl"), text + "\n").expect("events");
            let e = Replay::open(&dir).err().expect(why).to_string();
            assert!(
                e.contains("events.jsonl") && e.contains("line 2") && e.contains(why),
                "{why}: {e}"
            );
        }
        std::fs::remove_dir_all(&dir).expect("cleanup");
    }

    #[test]
    fn a_recording_naming_a_frame_outside_its_folder_is_refused() {
        let dir = std::env::temp_dir().join(format!("gg-session-paths-{}", std::process::id()));
        std::fs::create_dir_all(dir.join("frames")).expect("dir");
        std::fs::write(
            dir.join("session.json"),
            format!(
                r#"{{"format":"{FORMAT}","version":{VERSION},"dof":9,"control_period_s":0.002}}"#
            ),
        )
        .expect("header");
        for name in ["../secret.png", "/etc/passwd", "a/b.png"] {
            let event = Event::Eyes {
                time_s: 0.0,
                images: vec![name.into(), "b.png".into()],
            };
            std::fs::write(
                dir.join("events.jsonl"),
                serde_json::to_string(&event).expect("json") + "\n",
            )
            .expect("events");
            let mut r = Replay::open(&dir).expect("opens");
            let e = r.eyes().expect_err("refused").to_string();
            assert!(e.contains("not a file name inside frames/"), "{name}: {e}");
        }
        std::fs::remove_dir_all(&dir).expect("cleanup");
    }
}
