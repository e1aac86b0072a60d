//! Rig files (`--rig FILE`): which driver serves each device, and the calibrations.
//!
//! ```toml
//! [arm]
//! driver = "hardware"          # sim | hardware | replay
//! [arm.franka]                 # hw::franka::FrankaConfig
//! host = "172.16.0.2"
//! model = "panda"
//!
//! [rgbd]                       # the RealSense on the hand
//! driver = "hardware"          # sim | hardware | replay
//! serial = "123456789012"      # optional: which D435i
//!
//! [eyes]                       # the four near-eye IR cameras
//! driver = "hardware"          # sim | hardware | replay
//! devices = ["/dev/video0", "/dev/video1", "/dev/video2", "/dev/video3"]
//! width = 400
//! height = 400
//! exposure = 100               # V4L2 exposure_absolute, 100 us units
//!
//! [head]
//! driver = "fixed"             # sim | fixed | replay (fixed: a chin rest or a mounted headset)
//! base_from_head = [0.0, 0.0, 0.45, 1.0, 0.0, 0.0, 0.0]   # x y z qw qx qy qz
//!
//! [replay]
//! dir = "runs/session"         # for the devices whose driver is replay
//!
//! [calibration]
//! tcp_from_camera = [0.05, 0.0, 0.04, 0.0, 0.7071068, 0.7071068, 0.0]  # hand-eye
//! head_rig = "assets/rig/headset.toml"                                      # near-eye geometry
//! ```
//!
//! The simulated devices share one world, so a rig is either all `sim`, all `replay`, or
//! hardware (each device `hardware`, the head `fixed`). A device whose driver needs a
//! cargo feature that this build lacks is an error naming the feature.

use crate::math::Pose;
use serde::Deserialize;
use std::path::{Path, PathBuf};

/// Errors in a rig file, naming the file and the field.
#[derive(Debug, thiserror::Error)]
#[error("{path}: {field}: {message}")]
pub struct RigError {
    pub path: PathBuf,
    pub field: String,
    pub message: String,
}

#[derive(Clone, Copy, Debug, Deserialize, PartialEq, Eq)]
#[serde(rename_all = "snake_case")]
pub enum DriverKind {
    Sim,
    Hardware,
    Replay,
    /// A fixed pose (the head only).
    Fixed,
}

impl DriverKind {
    fn name(self) -> &'static str {
        match self {
            DriverKind::Sim => "sim",
            DriverKind::Hardware => "hardware",
            DriverKind::Replay => "replay",
            DriverKind::Fixed => "fixed",
        }
    }
}

#[cfg(feature = "franka")]
type FrankaSection = super::franka::FrankaConfig;
#[cfg(not(feature = "franka"))]
type FrankaSection = toml::Value;

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArmSection {
    pub driver: DriverKind,
    pub franka: Option<FrankaSection>,
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RgbdSection {
    pub driver: DriverKind,
    /// The RealSense's serial number (the first one found if absent).
    pub serial: Option<String>,
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EyesSection {
    pub driver: DriverKind,
    /// Eye 0 camera 0, eye 0 camera 1, eye 1 camera 0, eye 1 camera 1.
    #[serde(default)]
    pub devices: Vec<String>,
    #[serde(default = "default_eye_px")]
    pub width: u32,
    #[serde(default = "default_eye_px")]
    pub height: u32,
    /// V4L2 `exposure_absolute` (100 µs units); absent leaves the camera's setting.
    pub exposure: Option<i64>,
}

fn default_eye_px() -> u32 {
    400
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HeadSection {
    pub driver: DriverKind,
    pub base_from_head: Option<[f64; 7]>,
}

#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReplaySection {
    pub dir: PathBuf,
}

#[derive(Clone, Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CalibrationSection {
    /// Hand-eye: the colour camera's optical frame in the TCP frame.
    pub tcp_from_camera: Option<[f64; 7]>,
    /// The head rig's geometry (near-eye cameras and LEDs), as `gazegrasp render --rig`
    /// takes it; the built-in headset if absent.
    pub head_rig: Option<PathBuf>,
}

/// A rig file as written.
#[derive(Clone, Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RigFile {
    pub arm: ArmSection,
    pub rgbd: RgbdSection,
    pub eyes: EyesSection,
    pub head: HeadSection,
    pub replay: Option<ReplaySection>,
    #[serde(default)]
    pub calibration: CalibrationSection,
}

/// What a checked rig file asks for.
#[derive(Clone, Debug)]
pub enum RigPlan {
    /// The simulated rig (scene, renderer, simulated user).
    Sim,
    /// A recorded session.
    Replay { dir: PathBuf },
    /// Real devices.
    Hardware(Box<HardwarePlan>),
}

#[derive(Clone, Debug)]
pub struct HardwarePlan {
    pub arm: FrankaSection,
    pub rgbd: RgbdSection,
    pub eyes: EyesSection,
    pub base_from_head: Pose,
    pub tcp_from_camera: Option<Pose>,
    pub head_rig: Option<PathBuf>,
}

/// The cargo feature a hardware driver needs, and whether this build has it.
fn feature(device: &str) -> (&'static str, bool) {
    match device {
        "arm" => ("franka", cfg!(feature = "franka")),
        "rgbd" => ("realsense", cfg!(feature = "realsense")),
        _ => ("v4l", cfg!(feature = "v4l")),
    }
}

impl RigFile {
    pub fn load(path: &Path) -> Result<(Self, RigPlan), RigError> {
        let err = |field: &str, message: String| RigError {
            path: path.to_owned(),
            field: field.to_owned(),
            message,
        };
        let text = std::fs::read_to_string(path).map_err(|e| err("file", e.to_string()))?;
        Self::parse(&text, path)
    }

    pub fn parse(text: &str, path: &Path) -> Result<(Self, RigPlan), RigError> {
        let err = |field: &str, message: String| RigError {
            path: path.to_owned(),
            field: field.to_owned(),
            message,
        };
        let file: RigFile = toml::from_str(text).map_err(|e| {
            let field = e
                .span()
                .map(|s| {
                    let line = text[..s.start].matches('\n').count() + 1;
                    format!("line {line}")
                })
                .unwrap_or_else(|| "toml".into());
            err(&field, e.message().to_owned())
        })?;
        let plan = file.plan(path)?;
        Ok((file, plan))
    }

    fn plan(&self, path: &Path) -> Result<RigPlan, RigError> {
        let err = |field: &str, message: String| RigError {
            path: path.to_owned(),
            field: field.to_owned(),
            message,
        };
        let devices = [
            ("arm", self.arm.driver),
            ("rgbd", self.rgbd.driver),
            ("eyes", self.eyes.driver),
            ("head", self.head.driver),
        ];
        for (d, k) in devices {
            if k == DriverKind::Fixed && d != "head" {
                return Err(err(
                    &format!("[{d}] driver"),
                    "`fixed` is for the head only (sim, hardware or replay)".into(),
                ));
            }
            if k == DriverKind::Hardware && d == "head" {
                return Err(err(
                    "[head] driver",
                    "there is no head-tracker driver yet: use `fixed` with base_from_head (a \
                     chin rest or a mounted headset), or `sim` / `replay`"
                        .into(),
                ));
            }
        }
        let all = |k: DriverKind| devices.iter().all(|(_, d)| *d == k);
        if all(DriverKind::Sim) {
            return Ok(RigPlan::Sim);
        }
        if all(DriverKind::Replay) {
            let Some(r) = &self.replay else {
                return Err(err(
                    "[replay] dir",
                    "every device replays, but no [replay] table says from where".into(),
                ));
            };
            return Ok(RigPlan::Replay { dir: r.dir.clone() });
        }
        // Hardware: every device real, the head fixed.
        for (d, k) in devices {
            let want = if d == "head" {
                DriverKind::Fixed
            } else {
                DriverKind::Hardware
            };
            if k != want {
                let kinds: Vec<String> = devices
                    .iter()
                    .map(|(d, k)| format!("{d} = {}", k.name()))
                    .collect();
                return Err(err(
                    &format!("[{d}] driver"),
                    format!(
                        "`{}` cannot be mixed with the others ({}): the simulated devices share \
                         one world and a replay answers for the whole rig, so a rig is all sim, \
                         all replay, or hardware with a fixed head",
                        k.name(),
                        kinds.join(", ")
                    ),
                ));
            }
        }
        let Some(arm) = self.arm.franka.clone() else {
            return Err(err(
                "[arm.franka]",
                "the hardware arm needs a [arm.franka] table (host, model, ...)".into(),
            ));
        };
        if self.eyes.devices.len() != 4 {
            return Err(err(
                "[eyes] devices",
                format!(
                    "{} device(s): expected 4 (eye 0 camera 0, eye 0 camera 1, eye 1 camera 0, \
                     eye 1 camera 1)",
                    self.eyes.devices.len()
                ),
            ));
        }
        let Some(h) = self.head.base_from_head else {
            return Err(err(
                "[head] base_from_head",
                "a fixed head needs its pose in the base: [x, y, z, qw, qx, qy, qz]".into(),
            ));
        };
        let pose = |field: &str, a: [f64; 7]| -> Result<Pose, RigError> {
            let n = (a[3] * a[3] + a[4] * a[4] + a[5] * a[5] + a[6] * a[6]).sqrt();
            if !a.iter().all(|v| v.is_finite()) || (n - 1.0).abs() > 1e-3 {
                return Err(err(
                    field,
                    format!("{a:?}: expected x, y, z and a unit quaternion qw, qx, qy, qz"),
                ));
            }
            Ok(crate::session::pose_from(&a))
        };
        let base_from_head = pose("[head] base_from_head", h)?;
        let tcp_from_camera = self
            .calibration
            .tcp_from_camera
            .map(|a| pose("[calibration] tcp_from_camera", a))
            .transpose()?;
        for d in ["arm", "rgbd", "eyes"] {
            let (name, on) = feature(d);
            if !on {
                return Err(err(
                    &format!("[{d}] driver"),
                    format!(
                        "`hardware` needs the cargo feature `{name}`, which this build \
                         lacks: rebuild with `cargo build --release --features {name}`"
                    ),
                ));
            }
        }
        Ok(RigPlan::Hardware(Box::new(HardwarePlan {
            arm,
            rgbd: self.rgbd.clone(),
            eyes: self.eyes.clone(),
            base_from_head,
            tcp_from_camera,
            head_rig: self.calibration.head_rig.clone(),
        })))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<RigPlan, String> {
        RigFile::parse(text, Path::new("rigs/test.toml"))
            .map(|(_, p)| p)
            .map_err(|e| e.to_string())
    }

    const SIM: &str = r#"
[arm]
driver = "sim"
[rgbd]
driver = "sim"
[eyes]
driver = "sim"
[head]
driver = "sim"
"#;

    #[test]
    fn all_sim_and_all_replay() {
        assert!(matches!(parse(SIM), Ok(RigPlan::Sim)));
        let replay = SIM.replace("\"sim\"", "\"replay\"") + "[replay]\ndir = \"runs/s\"\n";
        assert!(
            matches!(parse(&replay), Ok(RigPlan::Replay { dir }) if dir == Path::new("runs/s"))
        );
        let no_dir = SIM.replace("\"sim\"", "\"replay\"");
        let e = parse(&no_dir).unwrap_err();
        assert!(e.contains("rigs/test.toml: [replay] dir"), "{e}");
    }

    #[test]
    fn mixing_and_bad_fields_are_named() {
        let mixed = SIM.replacen("driver = \"sim\"\n[rgbd]", "driver = \"replay\"\n[rgbd]", 1);
        let e = parse(&mixed).unwrap_err();
        assert!(
            e.contains("[arm] driver") && e.contains("cannot be mixed"),
            "{e}"
        );
        let typo = SIM.replace(
            "[head]\ndriver = \"sim\"",
            "[head]\ndriver = \"sim\"\nposee = 1",
        );
        let e = parse(&typo).unwrap_err();
        assert!(
            e.contains("rigs/test.toml: line") && e.contains("posee"),
            "{e}"
        );
        let bad = SIM.replace("[eyes]\ndriver = \"sim\"", "[eyes]\ndriver = \"usb\"");
        let e = parse(&bad).unwrap_err();
        assert!(e.contains("usb"), "{e}");
        let head_hw = SIM.replace("[head]\ndriver = \"sim\"", "[head]\ndriver = \"hardware\"");
        let e = parse(&head_hw).unwrap_err();
        assert!(e.contains("[head] driver") && e.contains("fixed"), "{e}");
    }

    #[test]
    fn hardware_needs_its_features_and_fields() {
        let hw = r#"
[arm]
driver = "hardware"
[arm.franka]
host = "172.16.0.2"
[rgbd]
driver = "hardware"
[eyes]
driver = "hardware"
devices = ["/dev/video0", "/dev/video1", "/dev/video2", "/dev/video3"]
[head]
driver = "fixed"
base_from_head = [0.0, 0.0, 0.45, 1.0, 0.0, 0.0, 0.0]
"#;
        match parse(hw) {
            Ok(RigPlan::Hardware(p)) => {
                let all = cfg!(all(
                    feature = "franka",
                    feature = "realsense",
                    feature = "v4l"
                ));
                assert!(all, "a hardware plan without every driver's feature");
                assert_eq!(p.eyes.width, 400);
            }
            Ok(p) => panic!("{p:?}"),
            Err(e) => {
                // This build lacks a driver's feature: the error names it.
                let missing = if !cfg!(feature = "realsense") {
                    "realsense"
                } else {
                    "v4l"
                };
                assert!(e.contains(&format!("cargo feature `{missing}`")), "{e}");
            }
        }
        let three = hw.replace(", \"/dev/video3\"", "");
        let e = parse(&three).unwrap_err();
        assert!(e.contains("[eyes] devices: 3 device(s)"), "{e}");
        let bad_pose = hw.replace("0.45, 1.0,", "0.45, 2.0,");
        let e = parse(&bad_pose).unwrap_err();
        assert!(e.contains("[head] base_from_head"), "{e}");
        let no_franka = hw.replace("[arm.franka]\nhost = \"172.16.0.2\"\n", "");
        let e = parse(&no_franka).unwrap_err();
        assert!(e.contains("[arm.franka]"), "{e}");
    }

    #[test]
    fn the_shipped_rig_files_parse() {
        let load = |name: &str, text: &str| RigFile::parse(text, Path::new(name)).map(|(_, p)| p);
        let sim = include_str!("../../assets/rig/sim.toml");
        assert!(matches!(load("sim.toml", sim), Ok(RigPlan::Sim)));
        let replay = include_str!("../../assets/rig/replay-example.toml");
        assert!(matches!(
            load("replay.toml", replay),
            Ok(RigPlan::Replay { .. })
        ));
        let lab = include_str!("../../assets/rig/lab-example.toml");
        match load("lab.toml", lab) {
            Ok(RigPlan::Hardware(p)) => assert_eq!(p.eyes.devices.len(), 4),
            Ok(p) => panic!("{p:?}"),
            Err(e) => assert!(e.message.contains("cargo feature"), "{e}"),
        }
    }
}
