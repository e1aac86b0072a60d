//! The head-mounted rig, from a config file (`assets/rig/headset.toml` is
//! the default): the scene camera and, per eye, near-eye IR cameras with
//! their LEDs. Checked so that no camera sits inside the eye or looks away
//! from it.

use super::eye::EyeCamera;
use super::Intrinsics;
use crate::assets::{parse_toml, ConfigError};
use crate::eye::gaze::{EyeCameraCalib, Kappa};
use crate::eye::tracker::{EyeCalib, TrackerCalib};
use crate::math::{pose_xyz_rpy, Pose};
use nalgebra::{Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};
use std::path::Path;

pub const DEFAULT_RIG: &str = include_str!("../../assets/rig/headset.toml");

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneCameraDef {
    pub position: [f64; 3],
    #[serde(default)]
    pub pitch_down_deg: f64,
    pub hfov_deg: f64,
    pub width: u32,
    pub height: u32,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EyeCameraDef {
    pub name: String,
    pub position: [f64; 3],
    #[serde(default)]
    pub look_at: Option<[f64; 3]>,
    #[serde(default = "default_eye_hfov")]
    pub hfov_deg: f64,
    #[serde(default = "default_eye_px")]
    pub width: u32,
    #[serde(default = "default_eye_px")]
    pub height: u32,
    pub leds: Vec<[f64; 3]>,
}

fn default_eye_hfov() -> f64 {
    38.0
}
fn default_eye_px() -> u32 {
    400
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Side {
    Left,
    Right,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EyeDef {
    pub side: Side,
    /// Rotation centre of the eye in the head frame.
    pub center: [f64; 3],
    pub cameras: Vec<EyeCameraDef>,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RigFile {
    pub name: String,
    pub scene_camera: SceneCameraDef,
    pub eyes: Vec<EyeDef>,
}

/// One eye of a rig: side (+1 left, -1 right), rotation centre in the head
/// frame, and its named cameras.
pub type RigEye = (f64, Point3<f64>, Vec<(String, EyeCamera)>);

/// A checked rig.
#[derive(Clone, Debug)]
pub struct Rig {
    pub file: RigFile,
    pub head_from_scene_camera: Pose,
    pub scene_intrinsics: Intrinsics,
    pub eyes: Vec<RigEye>,
}

/// Optical frame looking from `eye` at `target`, image x to the right.
pub fn look_at(eye: &Point3<f64>, target: &Point3<f64>) -> Option<Pose> {
    let z = (target - eye).try_normalize(1e-9)?;
    let x = z
        .cross(&Vector3::z())
        .try_normalize(1e-6)
        .or_else(|| z.cross(&Vector3::y()).try_normalize(1e-6))?;
    let y = z.cross(&x);
    let r = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(
        Matrix3::from_columns(&[x, y, z]),
    ));
    Some(Pose::from_parts(Translation3::from(eye.coords), r))
}

impl Rig {
    pub fn default_rig() -> Result<Self, ConfigError> {
        Self::from_str(DEFAULT_RIG, Path::new("assets/rig/headset.toml"))
    }

    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_owned(),
            source,
        })?;
        Self::from_str(&text, path)
    }

    pub fn from_str(text: &str, path: &Path) -> Result<Self, ConfigError> {
        let file: RigFile = parse_toml(text, path)?;
        let bad = |m: String| ConfigError::invalid(path, m);
        let sc = &file.scene_camera;
        if !(10.0..=170.0).contains(&sc.hfov_deg)
            || sc.width == 0
            || sc.height == 0
            || sc.width > 8192
            || sc.height > 8192
        {
            return Err(bad(format!(
                "scene_camera: hfov_deg {} must be in [10, 170] and the size ({}x{}) in 1..=8192 px",
                sc.hfov_deg, sc.width, sc.height
            )));
        }
        // The tracker pairs each eye's two cameras (its images 2i and 2i + 1), and the
        // binocular gaze takes a left and a right eye.
        if file.eyes.is_empty() || file.eyes.len() > 2 {
            return Err(bad(format!(
                "eyes: one or two eyes, got {}",
                file.eyes.len()
            )));
        }
        if file.eyes.len() == 2 && file.eyes[0].side == file.eyes[1].side {
            return Err(bad(format!(
                "eyes: both eyes are on the {:?} side",
                file.eyes[0].side
            )));
        }
        for (ei, e) in file.eyes.iter().enumerate() {
            if e.cameras.len() != 2 {
                return Err(bad(format!(
                    "eyes[{ei}]: needs exactly two cameras (the tracker's two views of the eye), got {}",
                    e.cameras.len()
                )));
            }
            if e.cameras[0].name == e.cameras[1].name {
                return Err(bad(format!(
                    "eyes[{ei}]: both cameras are named `{}`",
                    e.cameras[0].name
                )));
            }
        }
        // Optical frame: z along head x, pitched down; x to the head's right.
        let head_from_optical =
            pose_xyz_rpy(sc.position, [0.0, sc.pitch_down_deg.to_radians(), 0.0])
                * pose_xyz_rpy(
                    [0.0; 3],
                    [
                        -std::f64::consts::FRAC_PI_2,
                        0.0,
                        -std::f64::consts::FRAC_PI_2,
                    ],
                );
        let lid_clearance = super::eye::EyeParams::default().lid_radius_m + 0.004;
        const MIN_SEPARATION_M: f64 = 0.001;
        let mut eyes = Vec::new();
        for (ei, e) in file.eyes.iter().enumerate() {
            let centre = Point3::from(e.center);
            let mut cams = Vec::new();
            for (ci, c) in e.cameras.iter().enumerate() {
                let field = format!("eyes[{ei}].cameras[{ci}] `{}`", c.name);
                let pos = Point3::from(c.position);
                let dist = (pos - centre).norm();
                if dist < lid_clearance {
                    return Err(bad(format!(
                        "{field}: position is {:.1} mm from the eye centre, inside the eye and lids (needs at least {:.1} mm)",
                        dist * 1e3,
                        lid_clearance * 1e3
                    )));
                }
                if dist > 0.1 {
                    return Err(bad(format!("{field}: position is {:.0} mm from the eye; near-eye cameras sit within 100 mm", dist * 1e3)));
                }
                let target = c
                    .look_at
                    .map(Point3::from)
                    .unwrap_or(centre + Vector3::new(0.008, 0.0, 0.0));
                let pose = look_at(&pos, &target)
                    .ok_or_else(|| bad(format!("{field}: look_at equals position")))?;
                // The eye must be in the field of view.
                let to_eye = (centre - pos).normalize();
                let axis = pose.rotation * Vector3::z();
                let off = axis.dot(&to_eye).clamp(-1.0, 1.0).acos().to_degrees();
                if off > 0.5 * c.hfov_deg * 0.8 {
                    return Err(bad(format!(
                        "{field}: points {off:.0} deg away from the eye, outside its {} deg field of view",
                        c.hfov_deg
                    )));
                }
                if c.leds.is_empty() || c.leds.len() > 2 {
                    return Err(bad(format!(
                        "{field}: needs 1 or 2 LEDs, got {}",
                        c.leds.len()
                    )));
                }
                for (li, l) in c.leds.iter().enumerate() {
                    let d = (Point3::from(*l) - centre).norm();
                    if d < lid_clearance {
                        return Err(bad(format!(
                            "{field}.leds[{li}]: inside the eye ({:.1} mm from its centre)",
                            d * 1e3
                        )));
                    }
                }
                if !(10.0..=120.0).contains(&c.hfov_deg)
                    || c.width < 32
                    || c.height < 32
                    || c.width > 4096
                    || c.height > 4096
                {
                    return Err(bad(format!(
                        "{field}: hfov_deg must be in [10, 120] and the size in 32..=4096 px"
                    )));
                }
                cams.push((
                    c.name.clone(),
                    EyeCamera {
                        intrinsics: Intrinsics::from_hfov(c.width, c.height, c.hfov_deg),
                        head_from_camera: pose,
                        leds: Vec::new(),
                    },
                ));
            }
            // Every LED of the eye lights it, so each camera sees all glints.
            let led_names: Vec<(String, Point3<f64>)> = e
                .cameras
                .iter()
                .enumerate()
                .flat_map(|(ci, c)| {
                    c.leds.iter().enumerate().map(move |(li, l)| {
                        (
                            format!("eyes[{ei}].cameras[{ci}].leds[{li}]"),
                            Point3::from(*l),
                        )
                    })
                })
                .collect();
            let all_leds: Vec<Point3<f64>> = led_names.iter().map(|(_, p)| *p).collect();
            if all_leds.len() > 4 {
                return Err(bad(format!(
                    "eyes[{ei}]: at most 4 LEDs per eye, got {}",
                    all_leds.len()
                )));
            }
            // Two LEDs in one place make one glint of two, and an LED cannot sit
            // in a camera's lens.
            for (a, (name, p)) in led_names.iter().enumerate() {
                if let Some((other, _)) = led_names[a + 1..]
                    .iter()
                    .find(|(_, q)| (q - p).norm() < MIN_SEPARATION_M)
                {
                    return Err(bad(format!(
                        "{name} and {other} are less than 1 mm apart: each LED needs its own place"
                    )));
                }
                if let Some(c) = file
                    .eyes
                    .iter()
                    .flat_map(|e| &e.cameras)
                    .find(|c| (Point3::from(c.position) - p).norm() < MIN_SEPARATION_M)
                {
                    return Err(bad(format!(
                        "{name} is less than 1 mm from camera `{}`: an LED sits beside a camera, not in it",
                        c.name
                    )));
                }
            }
            for (_, c) in &mut cams {
                c.leds = all_leds.clone();
            }
            let side = if e.side == Side::Left { 1.0 } else { -1.0 };
            eyes.push((side, centre, cams));
        }
        Ok(Rig {
            scene_intrinsics: Intrinsics::from_hfov(sc.width, sc.height, sc.hfov_deg),
            head_from_scene_camera: head_from_optical,
            eyes,
            file,
        })
    }
}

impl Rig {
    /// The headset's calibration as the tracker takes it: each eye's cameras with all
    /// of its LEDs and the nominal rotation centre; kappa zero until the user calibrates.
    pub fn tracker_calib(&self) -> TrackerCalib {
        let eyes = self
            .eyes
            .iter()
            .filter(|(_, _, cams)| cams.len() >= 2)
            .map(|(_, centre, cams)| {
                let calib = |c: &EyeCamera| EyeCameraCalib {
                    fx: c.intrinsics.fx,
                    fy: c.intrinsics.fy,
                    cx: c.intrinsics.cx,
                    cy: c.intrinsics.cy,
                    head_from_camera: c.head_from_camera,
                    leds_head: c.leds.clone(),
                };
                EyeCalib {
                    cameras: [calib(&cams[0].1), calib(&cams[1].1)],
                    rotation_center_head: *centre,
                    kappa_paper: Kappa::default(),
                    kappa_refraction: Kappa::default(),
                    cornea_radius_m: None,
                }
            })
            .collect();
        TrackerCalib::new(eyes)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_rig_has_two_cameras_per_eye_with_four_leds() {
        let r = Rig::default_rig().expect("valid");
        assert_eq!(r.eyes.len(), 2);
        for (_, _, cams) in &r.eyes {
            assert_eq!(cams.len(), 2);
            assert!(cams
                .iter()
                .all(|(_, c)| c.leds.len() == 4 && c.intrinsics.width == 400));
        }
    }

    #[test]
    fn cameras_inside_the_eye_or_looking_away_are_rejected() {
        let bad = DEFAULT_RIG.replacen(
            "position = [0.040, 0.020, -0.015]",
            "position = [0.004, 0.030, -0.002]",
            1,
        );
        let e = Rig::from_str(&bad, Path::new("r.toml")).expect_err("inside");
        assert!(
            e.to_string().contains("r.toml")
                && e.to_string().contains("left_nasal")
                && e.to_string().contains("inside"),
            "{e}"
        );
        let away = DEFAULT_RIG.replacen(
            "position = [0.040, 0.020, -0.015]",
            "position = [0.040, 0.020, -0.015]\nlook_at = [0.040, 0.020, -0.5]",
            1,
        );
        let e = Rig::from_str(&away, Path::new("r.toml")).expect_err("away");
        assert!(e.to_string().contains("away from the eye"), "{e}");
    }

    #[test]
    fn leds_in_one_place_or_in_a_camera_are_rejected() {
        let twice = DEFAULT_RIG.replacen(
            "leds = [[0.041, 0.012, -0.012], [0.041, 0.028, -0.012]]",
            "leds = [[0.041, 0.012, -0.012], [0.041, 0.0123, -0.012]]",
            1,
        );
        let e = Rig::from_str(&twice, Path::new("r.toml")).expect_err("twice");
        assert!(
            e.to_string()
                .contains("eyes[0].cameras[0].leds[0] and eyes[0].cameras[0].leds[1]"),
            "{e}"
        );
        let in_camera = DEFAULT_RIG.replacen(
            "leds = [[0.041, 0.012, -0.012], [0.041, 0.028, -0.012]]",
            "leds = [[0.041, 0.012, -0.012], [0.040, 0.044, -0.015]]",
            1,
        );
        let e = Rig::from_str(&in_camera, Path::new("r.toml")).expect_err("in a camera");
        assert!(
            e.to_string()
                .contains("leds[1] is less than 1 mm from camera"),
            "{e}"
        );
    }

    #[test]
    fn eyes_need_two_cameras_each_and_a_side_each() {
        let parse = |text: &str| {
            Rig::from_str(text, Path::new("r.toml"))
                .err()
                .map(|e| e.to_string())
                .unwrap_or_default()
        };
        // A third camera on the left eye (a copy of its second).
        let i = DEFAULT_RIG
            .find("[[eyes.cameras]]\nname = \"left_temporal\"")
            .expect("left_temporal");
        let j = DEFAULT_RIG
            .find("[[eyes]]\nside = \"right\"")
            .expect("right eye");
        let three = format!(
            "{}{}{}",
            &DEFAULT_RIG[..j],
            DEFAULT_RIG[i..j].replace("left_temporal", "left_third"),
            &DEFAULT_RIG[j..]
        );
        let e = parse(&three);
        assert!(
            e.contains("eyes[0]") && e.contains("exactly two cameras") && e.contains("got 3"),
            "{e}"
        );
        let e = parse(&DEFAULT_RIG.replace("side = \"right\"", "side = \"left\""));
        assert!(e.contains("both eyes are on the Left side"), "{e}");
        let e = parse(&DEFAULT_RIG.replace("\"left_temporal\"", "\"left_nasal\""));
        assert!(e.contains("both cameras are named `left_nasal`"), "{e}");
    }
}
