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
//! driver = "hardware"          # sim | hardware | replay (as the arm: it rides on the hand)
//! serial = "123456789012"      # optional: which D435i
//!
//! [eyes]                       # the four near-eye IR cameras
//! driver = "hardware"          # sim | hardware | replay
//! devices = ["/dev/video0", "/dev/video1", "/dev/video2", "/dev/video3"]
//! width = 400
//! height = 400
//! exposure = 100               # V4L2 exposure_absolute, 100 us units
//!
//! [scene]                      # the headset's scene camera (optional)
//! driver = "hardware"          # sim | hardware | replay | none
//! device = "/dev/video8"
//! width = 640
//! height = 480
//! intrinsics = [500.0, 500.0, 320.0, 240.0]  # fx fy cx cy; the head rig's if absent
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
//! Each device picks its driver, within what is physically one rig:
//!
//! - the hand camera rides on the arm, so `[rgbd]` takes the arm's driver;
//! - a replayed arm is a whole replayed rig (its recorded frames were taken where the
//!   recorded arm was);
//! - the simulated user's eyes and head live in the simulated world, so `sim` eyes or a
//!   `sim` head need the simulated arm, and `sim` eyes a `sim` head;
//! - with the simulated arm, the user's side may be replayed or real: recorded gaze (or
//!   a person at a real headset, head `fixed` or `sim`, the scene's head pose) drives the
//!   twin;
//! - with the real arm, the user's side is real or replayed (a recorded person's gaze
//!   drives the robot).
//!
//! `[scene]` is optional: by default it follows the eyes (`sim` and `replay` keep their
//! scene camera, `hardware` has none unless configured). A device whose driver needs a
//! cargo feature that this build lacks is an error naming the feature.

use crate::camera::Intrinsics;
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
    /// No device (the scene camera only).
    None,
}

impl DriverKind {
    fn name(self) -> &'static str {
        match self {
            DriverKind::Sim => "sim",
            DriverKind::Hardware => "hardware",
            DriverKind::Replay => "replay",
            DriverKind::Fixed => "fixed",
            DriverKind::None => "none",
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
pub struct SceneSection {
    pub driver: DriverKind,
    /// The V4L2 device of a real scene camera.
    pub device: Option<String>,
    #[serde(default = "default_scene_w")]
    pub width: u32,
    #[serde(default = "default_scene_h")]
    pub height: u32,
    pub exposure: Option<i64>,
    /// fx, fy, cx, cy in pixels; absent: the head rig's scene camera model.
    pub intrinsics: Option<[f64; 4]>,
}

fn default_scene_w() -> u32 {
    640
}

fn default_scene_h() -> u32 {
    480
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
    pub scene: Option<SceneSection>,
    pub head: HeadSection,
    pub replay: Option<ReplaySection>,
    #[serde(default)]
    pub calibration: CalibrationSection,
}

/// What a checked rig file asks for.
#[derive(Clone, Debug)]
pub enum RigPlan {
    /// The simulated rig (scene, renderer, simulated user), with or without the head's
    /// scene camera.
    Sim { scene_camera: bool },
    /// A whole recorded session.
    Replay { dir: PathBuf },
    /// The simulated arm and hand camera, the user's side from other drivers.
    SimHand(Box<HeadsetPlan>),
    /// The real arm and hand camera.
    Hardware(Box<HardwarePlan>),
}

/// The near-eye cameras of a headset that is not the simulated user.
#[derive(Clone, Debug)]
pub enum EyesPlan {
    Replay,
    Hardware(EyesSection),
}

#[derive(Clone, Debug)]
pub enum HeadPlan {
    /// Where the scene puts the simulated user's head.
    Sim,
    Fixed(Pose),
    Replay,
}

#[derive(Clone, Debug)]
pub enum ScenePlan {
    None,
    /// Rendered from the head (with the simulated arm only).
    Sim,
    Replay,
    Hardware {
        device: String,
        width: u32,
        height: u32,
        exposure: Option<i64>,
        intrinsics: Option<Intrinsics>,
    },
}

/// The user's side of a rig that is not all simulated.
#[derive(Clone, Debug)]
pub struct HeadsetPlan {
    pub eyes: EyesPlan,
    pub head: HeadPlan,
    pub scene: ScenePlan,
    /// Where the replayed devices' recording is, if any device replays.
    pub replay_dir: Option<PathBuf>,
    pub head_rig: Option<PathBuf>,
}

#[derive(Clone, Debug)]
pub struct HardwarePlan {
    pub arm: FrankaSection,
    pub rgbd: RgbdSection,
    pub headset: HeadsetPlan,
    pub tcp_from_camera: Option<Pose>,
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
        if let Some((field, v)) = crate::io::non_finite_in_toml(text) {
            return Err(err(&field, format!("{v}: must be a finite number")));
        }
        let plan = file.plan(path)?;
        Ok((file, plan))
    }

    /// The scene camera's driver: as written, or following the eyes.
    fn scene_driver(&self) -> DriverKind {
        match &self.scene {
            Some(s) => s.driver,
            None => match self.eyes.driver {
                DriverKind::Hardware => DriverKind::None,
                k => k,
            },
        }
    }

    fn plan(&self, path: &Path) -> Result<RigPlan, RigError> {
        use DriverKind as K;
        let err = |field: &str, message: String| RigError {
            path: path.to_owned(),
            field: field.to_owned(),
            message,
        };
        let (arm, rgbd, eyes, head) = (
            self.arm.driver,
            self.rgbd.driver,
            self.eyes.driver,
            self.head.driver,
        );
        let scene = self.scene_driver();
        let allowed: [(&str, DriverKind, &[DriverKind]); 5] = [
            ("arm", arm, &[K::Sim, K::Hardware, K::Replay]),
            ("rgbd", rgbd, &[K::Sim, K::Hardware, K::Replay]),
            ("eyes", eyes, &[K::Sim, K::Hardware, K::Replay]),
            ("scene", scene, &[K::Sim, K::Hardware, K::Replay, K::None]),
            ("head", head, &[K::Sim, K::Fixed, K::Replay]),
        ];
        for (d, k, ok) in allowed {
            if !ok.contains(&k) {
                let names: Vec<&str> = ok.iter().map(|k| k.name()).collect();
                let mut m = format!(
                    "`{}` is not a driver for it ({})",
                    k.name(),
                    names.join(", ")
                );
                if d == "head" && k == K::Hardware {
                    m.push_str(
                        ": there is no head-tracker driver yet; use `fixed` with \
                         base_from_head (a chin rest or a mounted headset)",
                    );
                }
                return Err(err(&format!("[{d}] driver"), m));
            }
        }
        if rgbd != arm {
            return Err(err(
                "[rgbd] driver",
                format!(
                    "`{}` with the arm `{}`: the hand camera rides on the arm, so it takes \
                     the arm's driver",
                    rgbd.name(),
                    arm.name()
                ),
            ));
        }
        let replay_dir = || -> Result<PathBuf, RigError> {
            self.replay.as_ref().map(|r| r.dir.clone()).ok_or_else(|| {
                err(
                    "[replay] dir",
                    "a device replays, but no [replay] table says from where".into(),
                )
            })
        };
        if arm == K::Replay {
            for (d, k) in [("eyes", eyes), ("head", head), ("scene", scene)] {
                if k != K::Replay {
                    return Err(err(
                        &format!("[{d}] driver"),
                        format!(
                            "`{}` with a replayed arm: the recorded frames were taken where \
                             the recorded arm was, so a replayed arm replays the whole rig \
                             (every device `replay`)",
                            k.name()
                        ),
                    ));
                }
            }
            return Ok(RigPlan::Replay { dir: replay_dir()? });
        }
        if arm != K::Sim {
            for (d, k) in [("eyes", eyes), ("head", head), ("scene", scene)] {
                if k == K::Sim {
                    return Err(err(
                        &format!("[{d}] driver"),
                        format!(
                            "`sim` with the arm `{}`: the simulated user and their view live \
                             in the simulated world, which needs the simulated arm",
                            arm.name()
                        ),
                    ));
                }
            }
        }
        if eyes == K::Sim {
            if head != K::Sim {
                return Err(err(
                    "[head] driver",
                    format!(
                        "`{}` with simulated eyes: the simulated user's eyes are in the \
                         simulated head, so the head is `sim` too",
                        head.name()
                    ),
                ));
            }
            if !matches!(scene, K::Sim | K::None) {
                return Err(err(
                    "[scene] driver",
                    format!(
                        "`{}` with simulated eyes: the simulated user's scene camera is \
                         `sim` (or `none`)",
                        scene.name()
                    ),
                ));
            }
            return Ok(RigPlan::Sim {
                scene_camera: scene == K::Sim,
            });
        }
        let pose = |field: &str, a: [f64; 7]| -> Result<Pose, RigError> {
            let n = (a[3] * a[3] + a[4] * a[4] + a[5] * a[5] + a[6] * a[6]).sqrt();
            if !a.iter().all(|v| v.is_finite()) || (n - 1.0).abs() > 1e-3 {
                return Err(err(
                    field,
                    format!("{a:?}: expected x, y, z and a unit quaternion qw, qx, qy, qz"),
                ));
            }
            // Normalised: a hand-typed quaternion within the tolerance above would scale
            // every vector it turns by its squared length.
            Ok(Pose::from_parts(
                nalgebra::Translation3::new(a[0], a[1], a[2]),
                nalgebra::UnitQuaternion::from_quaternion(nalgebra::Quaternion::new(
                    a[3], a[4], a[5], a[6],
                )),
            ))
        };
        // The user's side: eyes hardware or replay.
        let eyes_plan = if eyes == K::Hardware {
            if self.eyes.devices.len() != 4 {
                return Err(err(
                    "[eyes] devices",
                    format!(
                        "{} device(s): expected 4 (eye 0 camera 0, eye 0 camera 1, eye 1 \
                         camera 0, eye 1 camera 1)",
                        self.eyes.devices.len()
                    ),
                ));
            }
            EyesPlan::Hardware(self.eyes.clone())
        } else {
            EyesPlan::Replay
        };
        let head_plan = match head {
            K::Sim => HeadPlan::Sim,
            K::Replay => HeadPlan::Replay,
            _ => {
                let Some(h) = self.head.base_from_head else {
                    return Err(err(
                        "[head] base_from_head",
                        "a fixed head needs its pose in the base: [x, y, z, qw, qx, qy, qz]".into(),
                    ));
                };
                HeadPlan::Fixed(pose("[head] base_from_head", h)?)
            }
        };
        let scene_plan = match scene {
            K::None => ScenePlan::None,
            K::Sim => ScenePlan::Sim,
            K::Replay => ScenePlan::Replay,
            _ => {
                let s = self.scene.as_ref().expect("hardware is never the default");
                let Some(device) = s.device.clone() else {
                    return Err(err(
                        "[scene] device",
                        "a hardware scene camera needs its V4L2 device (\"/dev/videoN\")".into(),
                    ));
                };
                let intrinsics = match s.intrinsics {
                    None => None,
                    Some([fx, fy, cx, cy]) => {
                        if !(fx > 0.0 && fy > 0.0 && cx.is_finite() && cy.is_finite()) {
                            return Err(err(
                                "[scene] intrinsics",
                                format!("{:?}: expected fx, fy > 0 and cx, cy", [fx, fy, cx, cy]),
                            ));
                        }
                        Some(Intrinsics {
                            width: s.width,
                            height: s.height,
                            fx,
                            fy,
                            cx,
                            cy,
                        })
                    }
                };
                ScenePlan::Hardware {
                    device,
                    width: s.width,
                    height: s.height,
                    exposure: s.exposure,
                    intrinsics,
                }
            }
        };
        let replays = [eyes, head, scene].contains(&K::Replay);
        let headset = HeadsetPlan {
            eyes: eyes_plan,
            head: head_plan,
            scene: scene_plan,
            replay_dir: if replays { Some(replay_dir()?) } else { None },
            head_rig: self.calibration.head_rig.clone(),
        };
        let tcp_from_camera = self
            .calibration
            .tcp_from_camera
            .map(|a| pose("[calibration] tcp_from_camera", a))
            .transpose()?;
        let hardware = [
            ("arm", arm),
            ("rgbd", rgbd),
            ("eyes", eyes),
            ("scene", scene),
        ];
        let plan = if arm == K::Sim {
            RigPlan::SimHand(Box::new(headset))
        } else {
            let Some(franka) = self.arm.franka.clone() else {
                return Err(err(
                    "[arm.franka]",
                    "the hardware arm needs a [arm.franka] table (host, model, ...)".into(),
                ));
            };
            RigPlan::Hardware(Box::new(HardwarePlan {
                arm: franka,
                rgbd: self.rgbd.clone(),
                headset,
                tcp_from_camera,
            }))
        };
        for (d, k) in hardware {
            let (name, on) = feature(d);
            if k == K::Hardware && !on {
                return Err(err(
                    &format!("[{d}] driver"),
                    format!(
                        "`hardware` needs the cargo feature `{name}`, which this build \
                         lacks: rebuild with `cargo build --release --features {name}`"
                    ),
                ));
            }
        }
        Ok(plan)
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

    /// `SIM` with one device's driver replaced.
    fn with(text: &str, device: &str, driver: &str) -> String {
        let at = text.find(&format!("[{device}]\n")).expect("section");
        let line = text[at..].find("driver = ").expect("driver") + at;
        let end = text[line..].find('\n').expect("line end") + line;
        format!("{}driver = \"{driver}\"{}", &text[..line], &text[end..])
    }

    #[test]
    fn all_sim_and_all_replay() {
        assert!(matches!(
            parse(SIM),
            Ok(RigPlan::Sim { scene_camera: true })
        ));
        let no_scene = format!("{SIM}[scene]\ndriver = \"none\"\n");
        assert!(matches!(
            parse(&no_scene),
            Ok(RigPlan::Sim {
                scene_camera: false
            })
        ));
        let replay = SIM.replace("\"sim\"", "\"replay\"") + "[replay]\ndir = \"runs/s\"\n";
        assert!(
            matches!(parse(&replay), Ok(RigPlan::Replay { dir }) if dir == Path::new("runs/s"))
        );
        let no_dir = SIM.replace("\"sim\"", "\"replay\"");
        let e = parse(&no_dir).unwrap_err();
        assert!(e.contains("rigs/test.toml: [replay] dir"), "{e}");
    }

    #[test]
    fn the_users_side_may_replay_into_the_simulated_arm() {
        let r = with(&with(SIM, "eyes", "replay"), "head", "replay") + "[replay]\ndir = \"s\"\n";
        match parse(&r) {
            Ok(RigPlan::SimHand(h)) => {
                assert!(matches!(h.eyes, EyesPlan::Replay));
                assert!(matches!(h.head, HeadPlan::Replay));
                // The scene camera follows the eyes by default.
                assert!(matches!(h.scene, ScenePlan::Replay));
                assert_eq!(h.replay_dir.as_deref(), Some(Path::new("s")));
            }
            p => panic!("{p:?}"),
        }
        // The head where the scene puts it, and the twin's own view from it.
        let r = with(SIM, "eyes", "replay") + "[scene]\ndriver = \"sim\"\n[replay]\ndir = \"s\"\n";
        match parse(&r) {
            Ok(RigPlan::SimHand(h)) => {
                assert!(matches!(h.head, HeadPlan::Sim));
                assert!(matches!(h.scene, ScenePlan::Sim));
            }
            p => panic!("{p:?}"),
        }
        let e = parse(&with(SIM, "eyes", "replay")).unwrap_err();
        assert!(e.contains("[replay] dir"), "{e}");
    }

    #[test]
    fn a_fixed_heads_pose_is_finite_and_its_quaternion_normalised() {
        let fixed = |pose: &str| {
            let r = with(&with(SIM, "eyes", "replay"), "head", "fixed") + "[replay]\ndir = \"s\"\n";
            r.replace(
                "driver = \"fixed\"",
                &format!("driver = \"fixed\"\nbase_from_head = {pose}"),
            )
        };
        // A hand-typed quaternion a little off unit length is taken as the rotation it
        // means, of unit length.
        match parse(&fixed("[0.0, 0.0, 0.45, 1.0005, 0.0, 0.0, 0.0]")) {
            Ok(RigPlan::SimHand(h)) => match h.head {
                HeadPlan::Fixed(p) => {
                    assert!((p.rotation.quaternion().norm() - 1.0).abs() < 1e-12);
                    assert!(((p.rotation * nalgebra::Vector3::x()).norm() - 1.0).abs() < 1e-12);
                }
                other => panic!("{other:?}"),
            },
            p => panic!("{p:?}"),
        }
        let e = parse(&fixed("[0.0, 0.0, nan, 1.0, 0.0, 0.0, 0.0]")).unwrap_err();
        assert!(
            e.contains("rigs/test.toml") && e.contains("head.base_from_head[2]"),
            "{e}"
        );
    }

    #[test]
    fn combinations_that_are_not_one_rig_are_named() {
        let cases = [
            (
                with(SIM, "rgbd", "replay"),
                "[rgbd] driver",
                "rides on the arm",
            ),
            (
                with(&with(SIM, "arm", "replay"), "rgbd", "replay"),
                "[eyes] driver",
                "replays the whole rig",
            ),
            (
                with(SIM, "head", "replay"),
                "[head] driver",
                "simulated eyes",
            ),
            (
                format!("{SIM}[scene]\ndriver = \"replay\"\n"),
                "[scene] driver",
                "simulated eyes",
            ),
            (
                with(SIM, "head", "hardware"),
                "[head] driver",
                "no head-tracker",
            ),
            (with(SIM, "eyes", "fixed"), "[eyes] driver", "not a driver"),
            (
                format!("{SIM}[scene]\ndriver = \"fixed\"\n"),
                "[scene] driver",
                "not a driver",
            ),
        ];
        for (text, field, why) in cases {
            let e = parse(&text).unwrap_err();
            assert!(e.contains(field) && e.contains(why), "{field}: {e}");
        }
        let hw_arm = with(&with(SIM, "arm", "hardware"), "rgbd", "hardware");
        let e = parse(&hw_arm).unwrap_err();
        assert!(
            e.contains("[eyes] driver") && e.contains("simulated world"),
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
        let e = parse(&with(SIM, "eyes", "usb")).unwrap_err();
        assert!(e.contains("usb"), "{e}");
    }

    const HW: &str = r#"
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

    /// The feature a full hardware rig lacks in this build, if any.
    fn missing() -> Option<&'static str> {
        if !cfg!(feature = "franka") {
            Some("franka")
        } else if !cfg!(feature = "realsense") {
            Some("realsense")
        } else if !cfg!(feature = "v4l") {
            Some("v4l")
        } else {
            None
        }
    }

    #[test]
    fn hardware_needs_its_features_and_fields() {
        match (parse(HW), missing()) {
            (Ok(RigPlan::Hardware(p)), None) => {
                assert!(matches!(&p.headset.eyes, EyesPlan::Hardware(e) if e.width == 400));
                assert!(matches!(p.headset.scene, ScenePlan::None));
            }
            (Err(e), Some(f)) => assert!(e.contains(&format!("cargo feature `{f}`")), "{e}"),
            (p, f) => panic!("{p:?} with {f:?} missing"),
        }
        let three = HW.replace(", \"/dev/video3\"", "");
        let e = parse(&three).unwrap_err();
        assert!(e.contains("[eyes] devices: 3 device(s)"), "{e}");
        let bad_pose = HW.replace("0.45, 1.0,", "0.45, 2.0,");
        let e = parse(&bad_pose).unwrap_err();
        assert!(e.contains("[head] base_from_head"), "{e}");
        let no_franka = HW.replace("[arm.franka]\nhost = \"172.16.0.2\"\n", "");
        let e = parse(&no_franka).unwrap_err();
        assert!(e.contains("[arm.franka]"), "{e}");
        let scene = format!("{HW}[scene]\ndriver = \"hardware\"\n");
        let e = parse(&scene).unwrap_err();
        assert!(e.contains("[scene] device"), "{e}");
        let scene = format!(
            "{HW}[scene]\ndriver = \"hardware\"\ndevice = \"/dev/video8\"\nintrinsics = [0.0, 1.0, 2.0, 3.0]\n"
        );
        let e = parse(&scene).unwrap_err();
        assert!(e.contains("[scene] intrinsics"), "{e}");
        // A recorded person's gaze driving the real arm.
        let replayed =
            with(&with(HW, "eyes", "replay"), "head", "replay") + "[replay]\ndir = \"s\"\n";
        let franka_and_realsense = cfg!(all(feature = "franka", feature = "realsense"));
        match parse(&replayed) {
            Ok(RigPlan::Hardware(p)) => {
                assert!(franka_and_realsense);
                assert!(matches!(p.headset.eyes, EyesPlan::Replay));
                assert!(matches!(p.headset.scene, ScenePlan::Replay));
            }
            Err(e) => assert!(!franka_and_realsense && e.contains("cargo feature"), "{e}"),
            Ok(p) => panic!("{p:?}"),
        }
    }

    #[test]
    fn the_shipped_rig_files_parse() {
        let load = |name: &str, text: &str| RigFile::parse(text, Path::new(name)).map(|(_, p)| p);
        let sim = include_str!("../../assets/rig/sim.toml");
        assert!(matches!(
            load("sim.toml", sim),
            Ok(RigPlan::Sim { scene_camera: true })
        ));
        let replay = include_str!("../../assets/rig/replay-example.toml");
        assert!(matches!(
            load("replay.toml", replay),
            Ok(RigPlan::Replay { .. })
        ));
        let gaze = include_str!("../../assets/rig/replay-gaze-example.toml");
        assert!(matches!(
            load("replay-gaze.toml", gaze),
            Ok(RigPlan::SimHand(_))
        ));
        let lab = include_str!("../../assets/rig/lab-example.toml");
        match load("lab.toml", lab) {
            Ok(RigPlan::Hardware(p)) => {
                assert!(matches!(p.headset.eyes, EyesPlan::Hardware(ref e) if e.devices.len() == 4))
            }
            Ok(p) => panic!("{p:?}"),
            Err(e) => assert!(e.message.contains("cargo feature"), "{e}"),
        }
    }
}
