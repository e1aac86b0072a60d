//! The gaze-guided grasp, one code path for the simulated and the hardware rig:
//! near-eye images -> pupil and glints -> gaze ray (head) -> base frame through the
//! reported head pose -> gaze point on the D435i's point cloud -> a close view above it
//! -> GraspFormer maps -> fusion with the attention map on the gazed surface -> the
//! grasp in the base -> IK, approach, descend, close, lift.
//!
//! It sees only what the drivers give: images, depth, intrinsics, joint states, the head
//! pose, and the calibrations (hand-eye, headset, the user's kappa). Which object the
//! user meant is not known here; evaluation code judges that.

use std::f64::consts::FRAC_PI_2;
use std::time::Instant;

use candle_core::{Device, Tensor};
use nalgebra::{Point3, Translation3, Unit, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use crate::camera::Intrinsics;
use crate::eye::gaze::Kappa;
use crate::eye::image::Gray;
use crate::eye::pupil::{detect_all, PupilConfig, PupilObs};
use crate::eye::tracker::{
    calibrate_cornea_radii, estimate_eye, gaze_ray, intersect_cloud, FixationConfig,
    FixationFilter, GazeMode, GazeRay, TrackerCalib,
};
use crate::fusion::{
    choose, grasp_in_base, not_table, support_plane, surface_region, AngleSource, Choice,
    FusionConfig, FusionError, GazeInImage, GraspInBase, RgbdView,
};
use crate::grasp::crop::{input_from, CropSpec};
use crate::grasp::decode::MapSet;
use crate::grasp::evaluate::map_set;
use crate::grasp::rect::GraspRect;
use crate::grasp::{GraspFormer, ModelError};
use crate::math::Pose;
use crate::robot::driver::{ArmDriver, DriverError};
use crate::robot::kinematics::Chain;
use crate::robot::motion::{
    pre_grasp, top_down_both, Grasp, Motion, MotionConfig, MotionError, PAD_LENGTH_M,
    PANDA_MAX_WIDTH_M, TCP_TO_TIP_M,
};
use crate::robot::trajectory::cartesian_line;

/// How far over the gripper's stroke a measured opening may be and still be the stroke.
const WIDTH_ROUNDING_M: f64 = 0.001;

/// One aligned RGB-D frame as the camera driver gives it.
#[derive(Clone, Debug)]
pub struct RgbdFrame {
    pub width: usize,
    pub height: usize,
    /// RGB8, row-major.
    pub rgb: Vec<u8>,
    /// Metres along the optical axis; 0 where there is no depth.
    pub depth_m: Vec<f32>,
    pub intrinsics: Intrinsics,
    /// Milliseconds the driver spent simulating the device for this frame (the twin's
    /// rendering and D435i depth model): work a real camera does in its own hardware
    /// before the host is handed the frame. Kept out of the image acquisition the
    /// pipeline times; 0 from real and recorded devices.
    pub simulated_ms: f64,
    /// Milliseconds a [`crate::session::Recorder`] wrapping the driver spent writing this
    /// frame to its session: host work a plain pick does not do, kept out of the image
    /// acquisition as `simulated_ms` is; 0 where nothing records.
    pub recorded_ms: f64,
}

/// The near-eye images of one instant, ordered as the tracker calibration's eyes and
/// cameras (eye 0 camera 0, eye 0 camera 1, eye 1 camera 0, eye 1 camera 1).
#[derive(Clone, Debug)]
pub struct EyeFrame {
    pub images: Vec<Gray>,
    pub time_s: f64,
    /// Milliseconds the driver spent simulating the cameras for these images (the twin's
    /// rendering), as [`RgbdFrame::simulated_ms`]; 0 from real and recorded devices.
    pub simulated_ms: f64,
    /// Milliseconds spent recording them, as [`RgbdFrame::recorded_ms`].
    pub recorded_ms: f64,
}

/// A frame of the head's scene camera (the user's view), with the calibration a driver
/// publishes with it.
#[derive(Clone, Debug)]
pub struct SceneFrame {
    pub width: usize,
    pub height: usize,
    /// RGB8, row-major.
    pub rgb: Vec<u8>,
    pub intrinsics: Intrinsics,
    /// The camera's optical frame in the head frame (the headset's geometry).
    pub head_from_camera: Pose,
}

/// The sensors of a rig, simulated or real.
pub trait Sensors {
    /// The hand camera's colour with depth aligned to it.
    fn rgbd(&mut self) -> Result<RgbdFrame, DriverError>;
    /// The next frame of the near-eye cameras.
    fn eyes(&mut self) -> Result<EyeFrame, DriverError>;
    /// The head frame in the robot base, as the head tracker reports it.
    fn base_from_head(&mut self) -> Result<Pose, DriverError>;
    /// Shows the user a calibration target at a point of the base frame (`None` ends
    /// the calibration).
    fn show_target(&mut self, target_base: Option<Point3<f64>>) -> Result<(), DriverError>;
    /// A frame of the head's scene camera, or `None` where the rig has none.
    fn scene(&mut self) -> Result<Option<SceneFrame>, DriverError>;
}

/// Sees what the pipeline sees and decides, as it happens (for logging and viewers).
/// Every method does nothing unless overridden.
pub trait PickObserver {
    /// An RGB-D frame of the hand camera (`view`: "overview" or "grasp").
    fn rgbd(&mut self, _view: &str, _frame: &RgbdFrame, _base_from_camera: &Pose) {}
    /// One instant of the near-eye cameras, what the detector found in each image and
    /// the gaze ray it gave (base frame), if any.
    fn eyes(&mut self, _frame: &EyeFrame, _obs: &[PupilObs], _ray_base: Option<&GazeRay>) {}
    /// The confirmed fixation (base frame) and where it meets the cloud.
    fn gaze_point(&mut self, _ray: &GazeRay, _point: &Point3<f64>) {}
    /// The scene camera's frame at the fixation and where the gaze point falls in it.
    fn scene(&mut self, _frame: &SceneFrame, _gaze_px: Option<[f64; 2]>) {}
    /// The network's maps over its crop, and the gaze in the grasp view.
    fn maps(&mut self, _maps: &MapSet, _spec: &CropSpec, _gaze: &GazeInImage) {}
    /// The chosen grasp, in the grasp view and in the base.
    fn grasp(&mut self, _rect: &GraspRect, _grasp: &GraspInBase) {}
}

/// An observer that ignores everything.
pub struct NoObserver;

impl PickObserver for NoObserver {}

/// The calibrations the pipeline needs.
#[derive(Clone, Debug)]
pub struct Calibration {
    pub tracker: TrackerCalib,
    /// Hand-eye: the colour camera's optical frame in the TCP frame.
    pub tcp_from_camera: Pose,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PipelineConfig {
    /// Where the hand camera looks over the table from (camera centre, base frame),
    /// straight down.
    pub overview_camera_m: [f64; 3],
    /// Height of the camera above the gaze point for the grasp view (the grasp
    /// dataset's eye-in-hand views are 0.32-0.50 m).
    pub close_height_m: f64,
    pub mode: GazeMode,
    pub fixation: FixationConfig,
    /// How long to wait for a confirmed fixation (seconds of eye frames).
    pub fixation_timeout_s: f64,
    /// Cloud points kept for the gaze intersection (every n-th pixel each way).
    pub cloud_stride: usize,
    pub pupil: PupilConfig,
    pub fusion: FusionConfig,
    /// The crop's side for models that do not record the one they were trained at
    /// (`GraspFormerConfig::crop_px`).
    pub crop_px: usize,
    /// Where the grasp view shows no grasp above threshold on the gazed surface, take it
    /// again with the camera turned a quarter turn about its axis, then the other way
    /// (a turn the wrist cannot take is skipped).
    pub second_view: bool,
    pub motion: MotionConfig,
    pub lift_m: f64,
    /// Calibration targets on the table (base frame).
    pub calibration_targets: Vec<[f64; 3]>,
    /// Eye frames per calibration target, and how many of the first to skip (the
    /// saccade to it).
    pub calibration_frames: usize,
    pub calibration_skip: usize,
}

impl Default for PipelineConfig {
    fn default() -> Self {
        // The table's centre and four corners of the workspace.
        let targets = vec![
            [0.5, 0.0, 0.0],
            [0.4, -0.2, 0.0],
            [0.4, 0.2, 0.0],
            [0.6, -0.2, 0.0],
            [0.6, 0.2, 0.0],
        ];
        PipelineConfig {
            overview_camera_m: [0.5, 0.0, 0.75],
            close_height_m: 0.40,
            mode: GazeMode::Refraction,
            fixation: FixationConfig::default(),
            fixation_timeout_s: 4.0,
            cloud_stride: 4,
            pupil: PupilConfig::default(),
            fusion: FusionConfig::default(),
            crop_px: 224,
            second_view: true,
            motion: MotionConfig::default(),
            lift_m: 0.10,
            calibration_targets: targets,
            calibration_frames: 5,
            calibration_skip: 2,
        }
    }
}

#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum PipelineError {
    #[error("driver: {0}")]
    Driver(#[from] DriverError),
    #[error("no fixation confirmed within {seconds:.1} s of eye frames ({frames} frames, {with_gaze} with a gaze ray)")]
    NoFixation {
        seconds: f64,
        frames: usize,
        with_gaze: usize,
    },
    #[error("the gaze ray meets no surface the depth camera sees")]
    GazeOffScene,
    #[error("the gaze point is outside the grasp view")]
    GazeOffView,
    #[error("fusion: {0}")]
    Fusion(#[from] FusionError),
    #[error("grasp model: {0}")]
    Model(#[from] ModelError),
    #[error("motion: {0}")]
    Motion(#[from] MotionError),
    #[error("the grasp is {width_m:.3} m wide, more than the gripper opens ({max_m} m)")]
    TooWide { width_m: f64, max_m: f64 },
    #[error("calibration: {0}")]
    Calibration(String),
    #[error("the place looked at is not free table: a surface {height_m:.3} m above it")]
    PlaceNotFree { height_m: f64 },
    #[error("an eye frame has {got} images; the head rig's {eyes} eye(s) need {} (two cameras an eye)", 2 * eyes)]
    EyeImages { got: usize, eyes: usize },
}

impl PipelineError {
    /// A short, stable name for reports.
    pub fn kind(&self) -> &'static str {
        match self {
            PipelineError::Driver(_) | PipelineError::EyeImages { .. } => "driver error",
            PipelineError::NoFixation { .. } => "no fixation",
            PipelineError::GazeOffScene | PipelineError::GazeOffView => "gaze off the scene",
            PipelineError::Fusion(FusionError::NoGrasp { .. }) => "no grasp above threshold",
            PipelineError::Fusion(_) => "no gazed surface",
            PipelineError::Model(_) => "grasp model error",
            PipelineError::Motion(MotionError::Kinematics(_)) => "IK unreachable",
            PipelineError::Motion(MotionError::EmptyGrasp { .. }) => "missed: gripper closed empty",
            PipelineError::Motion(_) | PipelineError::TooWide { .. } => "motion error",
            PipelineError::Calibration(_) => "calibration failed",
            PipelineError::PlaceNotFree { .. } => "place not free",
        }
    }
}

/// Milliseconds spent in each stage of one decision (the paper's Table III).
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct Latency {
    /// Waiting for the drivers: an eye frame (four images; the mean over the fixation's
    /// frames) and each grasp view's RGB-D frame, less the time a simulated device spent
    /// making them (`sensor_simulation`).
    pub image_acquisition: f64,
    /// Crop and normalisation of the network's input.
    pub preprocessing: f64,
    /// Four near-eye images to one gaze ray, plus the gaze point on the cloud.
    pub gaze_estimation: f64,
    /// GraspFormer's forward pass, decoding and fusion.
    pub grasp_detection: f64,
    /// Acquisition, preprocessing, gaze estimation and grasp detection.
    pub total: f64,
    /// What the twin spent simulating the same frames (rendering, the depth model), counted
    /// as `image_acquisition` is: in hardware that is the cameras' own work, so it is in no
    /// stage above nor in the total. 0 on real and recorded devices.
    #[serde(default)]
    pub sensor_simulation: f64,
    /// What a recorder (`record`, `pick --record`) spent writing the same frames to disk,
    /// counted as `sensor_simulation` is and likewise in no stage; 0 where nothing records.
    #[serde(default)]
    pub recording: f64,
}

/// What the pipeline saw and decided in one pick.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
pub struct PickLog {
    pub eye_frames: usize,
    /// Grasp views taken (more than one where the first showed no grasp above threshold).
    #[serde(default)]
    pub views: usize,
    pub fixation_s: Option<f64>,
    /// Gaze ray in the base frame.
    pub gaze_origin_base: Option<[f64; 3]>,
    pub gaze_direction_base: Option<[f64; 3]>,
    pub gaze_sigma_deg: Option<f64>,
    pub gaze_point_base: Option<[f64; 3]>,
    /// The gaze point in the head's scene camera (where the rig has one), as an eye
    /// tracker's world view shows it.
    #[serde(default)]
    pub gaze_scene_px: Option<[f64; 2]>,
    /// The gaze in the grasp view.
    pub gaze_px: Option<[f64; 3]>,
    /// Chosen grasp rectangle in the grasp view (x, y, angle rad, width px, jaw px).
    pub rect: Option<[f64; 5]>,
    pub quality: Option<f32>,
    /// Whether the grasp's angle and opening came from the network, from the gazed
    /// surface's shape (the network's angle uncertain), or from the shape's line near the
    /// network's angle (`refined`); and the network's certainty.
    #[serde(default)]
    pub angle_source: Option<AngleSource>,
    #[serde(default)]
    pub angle_confidence: Option<f32>,
    pub grasp: Option<GraspInBase>,
    pub latency: Latency,
}

/// The pipeline: its config, calibration and model.
pub struct Pipeline<'m> {
    pub cfg: PipelineConfig,
    pub calib: Calibration,
    pub model: &'m GraspFormer,
    pub chain: Chain,
    pub device: Device,
}

/// Milliseconds since `start` that were the driver's own (the device's simulation, if any,
/// taken out).
fn driver_ms(start: Instant, simulated_ms: f64) -> f64 {
    (start.elapsed().as_secs_f64() * 1e3 - simulated_ms).max(0.0)
}

fn arr(p: &Point3<f64>) -> [f64; 3] {
    [p.x, p.y, p.z]
}

/// Where a gaze ray meets a cloud. An object the ray itself meets (within half a
/// standard deviation, standing over a centimetre above the table, the cloud's median
/// height) is taken: a ray that passes just over one object and meets another behind it
/// looks at the one behind (a gaze at a screwdriver behind an apple met the apple, 5 mm
/// under the ray, when the wide cone came first). So is an object the ray goes into
/// (`enter_objects`; [`enter_height_field`]): through a side the camera above does not
/// see, as a ray through a duck's middle enters its flank under the head. Of a tight-cone
/// hit and an entry, the entry when it is more than 1.5 cm nearer along the ray, else the
/// hit. Otherwise the first surface within two standard deviations (a ray just over a
/// round object's top meets the table behind it); where the camera sees nothing there
/// either (a thin shaft without depth, the stereo shadow beside an object, a miss by a
/// hair), within three times that.
fn gaze_hit(
    ray: &GazeRay,
    cloud: &[Point3<f64>],
    enter_objects: bool,
) -> Option<(Point3<f64>, f64)> {
    let mut z: Vec<f64> = cloud.iter().map(|p| p.z).collect();
    if z.is_empty() {
        return None;
    }
    let mid = z.len() / 2;
    let table = *z.select_nth_unstable_by(mid, f64::total_cmp).1;
    let tight = (0.5 * ray.sigma_rad).max(0.15f64.to_radians());
    let met = intersect_cloud(&ray.origin, &ray.direction, tight, cloud)
        .filter(|(p, _)| p.z > table + OBJECT_HEIGHT_M);
    let entered = enter_objects
        .then(|| enter_height_field(ray, cloud, table, OBJECT_HEIGHT_M))
        .flatten();
    match (met, entered) {
        (Some(m), Some(e)) => return Some(if e.1 < m.1 - 0.015 { e } else { m }),
        (Some(hit), None) | (None, Some(hit)) => return Some(hit),
        (None, None) => {}
    }
    let cone = (2.0 * ray.sigma_rad).max(0.3f64.to_radians());
    [cone, 3.0 * cone]
        .into_iter()
        .find_map(|c| intersect_cloud(&ray.origin, &ray.direction, c, cloud))
}

/// How far above the table (the cloud's median height) a point is taken as an object's;
/// a place spot whose surface stands higher is not free.
pub const OBJECT_HEIGHT_M: f64 = 0.01;

/// How near (horizontally) a point of the cloud must be to the ray for the ray to be
/// under it. The overview's cloud (every fourth pixel, `cloud_stride`) has a point every
/// 4.9 mm on the table 0.75 m below the camera, so every place is within 3.5 mm of one.
const HEIGHT_FIELD_RADIUS_M: f64 = 0.004;

/// Where a gaze ray first passes under the surface of an object (the cloud's points more
/// than `object_m` above `table_z`), the cloud taken as a height field (what a camera
/// above sees, the space under each seen point solid, as it is under a tabletop object's
/// top). The ray is under such a point where, above the table, it passes within
/// [`HEIGHT_FIELD_RADIUS_M`] of it horizontally and not above it; it has entered the
/// object at the first of two such places within one point's disc of each other along
/// the ray (`2 r / |d_xy|`; a lone stray point is not an object). Returns the ray's point
/// there and its distance along the ray; `None` for a ray that stays above every object
/// until it meets the table, or looks straight down (the cones do those).
fn enter_height_field(
    ray: &GazeRay,
    cloud: &[Point3<f64>],
    table_z: f64,
    object_m: f64,
) -> Option<(Point3<f64>, f64)> {
    let d = ray.direction.into_inner();
    let h2 = d.x * d.x + d.y * d.y;
    if h2 < 1e-6 {
        return None;
    }
    let mut ts: Vec<f64> = cloud
        .iter()
        .filter(|p| p.z > table_z + object_m)
        .filter_map(|p| {
            let w = p - ray.origin;
            // Where the ray, seen from above, passes nearest the point.
            let t = (w.x * d.x + w.y * d.y) / h2;
            let q = ray.origin + d * t;
            let off = (p.x - q.x).hypot(p.y - q.y);
            // Past the table the ray is under everything: only its way down counts.
            let under = (table_z..=p.z).contains(&q.z);
            (t > 0.05 && off <= HEIGHT_FIELD_RADIUS_M && under).then_some(t)
        })
        .collect();
    ts.sort_by(f64::total_cmp);
    // Along the ray, the length over which its track crosses one point's disc.
    let disc = 2.0 * HEIGHT_FIELD_RADIUS_M / h2.sqrt();
    let t = ts.windows(2).find(|w| w[1] - w[0] <= disc)?[0];
    Some((ray.origin + d * t, t))
}

/// A camera at `centre` looking straight down (optical z along base -z), its image x
/// the horizontal part of `current`'s, so the wrist turns as little as it can.
fn down_camera(centre: &Point3<f64>, current: &Pose) -> Pose {
    let x0 = current.rotation * Vector3::x();
    let x = Vector3::new(x0.x, x0.y, 0.0)
        .try_normalize(1e-6)
        .unwrap_or(-Vector3::y());
    let z = -Vector3::z();
    let y = z.cross(&x);
    let r = UnitQuaternion::from_rotation_matrix(&nalgebra::Rotation3::from_matrix_unchecked(
        nalgebra::Matrix3::from_columns(&[x, y, z]),
    ));
    Pose::from_parts(Translation3::from(centre.coords), r)
}

impl<'m> Pipeline<'m> {
    /// The hand camera's pose from the measured joints and the hand-eye calibration.
    fn base_from_camera<R: ArmDriver>(&self, rig: &R) -> Result<Pose, PipelineError> {
        let q = rig.state().q;
        let tcp = self
            .chain
            .forward(&q)
            .map_err(|e| PipelineError::Motion(e.into()))?;
        Ok(tcp * self.calib.tcp_from_camera)
    }

    /// Moves the hand so the camera sits at `camera` (base frame).
    fn move_camera<R: ArmDriver>(&self, rig: &mut R, camera: &Pose) -> Result<(), PipelineError> {
        let tcp = camera * self.calib.tcp_from_camera.inverse();
        let mut m = Motion::new(rig, &self.chain, self.cfg.motion.clone());
        m.move_to(&tcp)?;
        m.hold(0.2)?;
        Ok(())
    }

    /// An eye frame must hold both cameras' images of each of the rig's eyes: a frame
    /// with any other count would pair the wrong images.
    fn check_eye_frame(&self, frame: &EyeFrame) -> Result<(), PipelineError> {
        let eyes = self.calib.tracker.eyes.len();
        if frame.images.len() != 2 * eyes {
            return Err(PipelineError::EyeImages {
                got: frame.images.len(),
                eyes,
            });
        }
        Ok(())
    }

    /// Detects pupils in one eye frame.
    fn observe(&self, frame: &EyeFrame) -> Result<Vec<PupilObs>, PipelineError> {
        self.check_eye_frame(frame)?;
        Ok(detect_all(&frame.images, &self.cfg.pupil))
    }

    /// The user's calibration: fixating each target, the glints give each eye's corneal
    /// radius, and then, per eye and mode, the optical axes and cornea centres give kappa.
    pub fn calibrate<R: Sensors>(&mut self, rig: &mut R) -> Result<(), PipelineError> {
        let base_from_head = rig.base_from_head()?;
        let head_from_base = base_from_head.inverse();
        let n_eyes = self.calib.tracker.eyes.len();
        // The fixation frames' observations and targets, then each eye's corneal radius
        // from all of them, then kappa (samples[eye][mode]).
        let mut frames = Vec::new();
        for t in &self.cfg.calibration_targets {
            let target = Point3::from(*t);
            rig.show_target(Some(target))?;
            let target_head = head_from_base * target;
            for f in 0..self.cfg.calibration_frames {
                let frame = rig.eyes()?;
                self.check_eye_frame(&frame)?;
                if f < self.cfg.calibration_skip {
                    continue;
                }
                frames.push((detect_all(&frame.images, &self.cfg.pupil), target_head));
            }
        }
        rig.show_target(None)?;
        let all: Vec<&[PupilObs]> = frames.iter().map(|(o, _)| o.as_slice()).collect();
        calibrate_cornea_radii(&mut self.calib.tracker, &all);
        let mut samples = vec![[Vec::new(), Vec::new()]; n_eyes];
        for (obs, target_head) in &frames {
            for (i, e) in self.calib.tracker.eyes.iter().enumerate() {
                let (Some(a), Some(b)) = (obs.get(2 * i), obs.get(2 * i + 1)) else {
                    continue;
                };
                for (m, mode) in [GazeMode::Paper, GazeMode::Refraction].iter().enumerate() {
                    if let Some(g) = estimate_eye(e, &self.calib.tracker, [a, b], *mode) {
                        samples[i][m].push((
                            g.optical_axis.into_inner(),
                            g.cornea_center,
                            *target_head,
                        ));
                    }
                }
            }
        }
        for (i, s) in samples.iter().enumerate() {
            let k = |m: usize| -> Result<Kappa, PipelineError> {
                if s[m].len() < 3 {
                    return Err(PipelineError::Calibration(format!(
                        "eye {i}: only {} usable fixation frames",
                        s[m].len()
                    )));
                }
                Kappa::calibrate(&s[m])
                    .ok_or_else(|| PipelineError::Calibration(format!("eye {i}: no kappa")))
            };
            let (kp, kr) = (k(0)?, k(1)?);
            self.calib.tracker.eyes[i].kappa_paper = kp;
            self.calib.tracker.eyes[i].kappa_refraction = kr;
        }
        Ok(())
    }

    /// The top-down grasp at `centre` closing along `yaw`: the wrist turn nearer to
    /// `reference`, unless only the other (half a turn away, the same grasp for a
    /// two-finger hand) has a joint path for the approach, the straight descent and the
    /// rise of `rise_m` after it (near the base, the descent can take the first past
    /// joint 7's limits).
    fn reachable_top_down(
        &self,
        centre: &Vector3<f64>,
        yaw: f64,
        reference: &Pose,
        rise_m: f64,
        q: &[f64],
        dt: f64,
    ) -> Pose {
        let m = &self.cfg.motion;
        let line = |q0: &[f64], to: &Pose| {
            cartesian_line(
                &self.chain,
                q0,
                to,
                m.cartesian_speed_mps,
                m.speed_scale,
                dt,
                &m.ik,
            )
            .ok()
            .and_then(|t| t.last().map(<[f64]>::to_vec))
        };
        let plans = |tcp: &Pose| {
            let g = Grasp {
                base_from_tcp: *tcp,
                width_m: 0.0,
            };
            let q_pre = self
                .chain
                .inverse(&pre_grasp(&g, m.approach_height_m), q, &m.ik)
                .ok()?;
            let q_grasp = line(&q_pre, tcp)?;
            line(&q_grasp, &(Translation3::new(0.0, 0.0, rise_m) * tcp))
        };
        let both = top_down_both(centre, yaw, reference);
        both.into_iter()
            .find(|t| plans(t).is_some())
            .unwrap_or(both[0])
    }

    /// The point cloud of one frame in the base frame.
    fn cloud(&self, f: &RgbdFrame, base_from_camera: &Pose) -> Vec<Point3<f64>> {
        let s = self.cfg.cloud_stride.max(1);
        let mut out = Vec::new();
        for v in (0..f.height).step_by(s) {
            for u in (0..f.width).step_by(s) {
                let d = f.depth_m[v * f.width + u];
                if d > 0.0 && d.is_finite() {
                    // Pixel (u, v)'s centre is at (u, v) in OpenCV's convention.
                    let p = f.intrinsics.deproject(u as f64, v as f64, d as f64);
                    out.push(base_from_camera * p);
                }
            }
        }
        out
    }

    /// Waits for a dwell-confirmed fixation and returns its ray in the base frame, the
    /// head's pose, and the mean time per eye frame of acquisition, sensor simulation and
    /// gaze estimation.
    fn fixate<R: Sensors>(
        &self,
        rig: &mut R,
        log: &mut PickLog,
        observer: &mut dyn PickObserver,
    ) -> Result<(GazeRay, Pose, Latency), PipelineError> {
        let base_from_head = rig.base_from_head()?;
        let mut filter = FixationFilter::new(self.cfg.fixation.clone());
        let (mut frames, mut with_gaze) = (0usize, 0usize);
        let (mut acq, mut sim, mut rec, mut est) = (0.0, 0.0, 0.0, 0.0);
        let mut t0 = None;
        loop {
            let a = Instant::now();
            let frame = rig.eyes()?;
            acq += driver_ms(a, frame.simulated_ms + frame.recorded_ms);
            sim += frame.simulated_ms;
            rec += frame.recorded_ms;
            let start = *t0.get_or_insert(frame.time_s);
            frames += 1;
            let b = Instant::now();
            let obs = self.observe(&frame)?;
            let ray = gaze_ray(&obs, &self.calib.tracker, self.cfg.mode);
            est += b.elapsed().as_secs_f64() * 1e3;
            with_gaze += ray.is_some() as usize;
            let to_base = |r: GazeRay| GazeRay {
                origin: base_from_head * r.origin,
                direction: Unit::new_normalize(base_from_head.rotation * r.direction.into_inner()),
                ..r
            };
            observer.eyes(&frame, &obs, ray.map(to_base).as_ref());
            if let Some(f) = filter.push(frame.time_s, ray) {
                log.eye_frames = frames;
                log.fixation_s = Some(f.end_s - start);
                let ray = to_base(f.ray);
                let n = frames as f64;
                let times = Latency {
                    image_acquisition: acq / n,
                    sensor_simulation: sim / n,
                    recording: rec / n,
                    gaze_estimation: est / n,
                    ..Latency::default()
                };
                return Ok((ray, base_from_head, times));
            }
            if frame.time_s - start > self.cfg.fixation_timeout_s {
                log.eye_frames = frames;
                return Err(PipelineError::NoFixation {
                    seconds: frame.time_s - start,
                    frames,
                    with_gaze,
                });
            }
        }
    }

    /// One gaze-guided pick: overview, fixation, gaze point, grasp view, grasp, lift.
    /// The log is filled as far as the pick got. What it returns lets [`Pipeline::place`]
    /// put the object down.
    pub fn pick<R: ArmDriver + Sensors>(
        &self,
        rig: &mut R,
        log: &mut PickLog,
        observer: &mut dyn PickObserver,
    ) -> Result<Held, PipelineError> {
        // The table from above.
        let now = self.base_from_camera(rig)?;
        let overview = down_camera(&Point3::from(self.cfg.overview_camera_m), &now);
        self.move_camera(rig, &overview)?;
        let frame = rig.rgbd()?;
        let base_from_camera = self.base_from_camera(rig)?;
        observer.rgbd("overview", &frame, &base_from_camera);
        let cloud = self.cloud(&frame, &base_from_camera);

        // The user's choice.
        let (ray, base_from_head, eye_times) = self.fixate(rig, log, observer)?;
        log.gaze_origin_base = Some(arr(&ray.origin));
        log.gaze_direction_base = Some(ray.direction.into_inner().into());
        log.gaze_sigma_deg = Some(ray.sigma_rad.to_degrees());
        let g = Instant::now();
        let (point, dist) = gaze_hit(&ray, &cloud, true).ok_or(PipelineError::GazeOffScene)?;
        let intersect_ms = g.elapsed().as_secs_f64() * 1e3;
        log.gaze_point_base = Some(arr(&point));
        observer.gaze_point(&ray, &point);
        if let Some(scene) = rig.scene()? {
            let pc = (base_from_head * scene.head_from_camera).inverse() * point;
            let px = scene
                .intrinsics
                .project(&pc)
                .filter(|(u, v)| {
                    (0.0..scene.width as f64).contains(u) && (0.0..scene.height as f64).contains(v)
                })
                .map(|(u, v)| [u, v]);
            log.gaze_scene_px = px;
            observer.scene(&scene, px);
        }

        // Look at it from above. Where the network sees no grasp above threshold on the
        // gazed surface, look again with the camera turned a quarter turn (either way,
        // whichever the wrist can take): the network is not invariant to the turn.
        let mut times = Latency::default();
        let mut look = |turn: f64, times: &mut Latency, log: &mut PickLog| {
            let hit = (dist, ray.sigma_rad);
            self.grasp_view(
                rig,
                &point,
                hit,
                &base_from_camera,
                turn,
                times,
                log,
                observer,
            )
        };
        let no_grasp = |r: &Result<GraspInBase, PipelineError>| {
            matches!(r, Err(PipelineError::Fusion(FusionError::NoGrasp { .. })))
        };
        let mut found = look(0.0, &mut times, log);
        for turn in [FRAC_PI_2, -FRAC_PI_2] {
            if !self.cfg.second_view || !no_grasp(&found) {
                break;
            }
            // A turn the wrist cannot take leaves the last view's answer.
            match look(turn, &mut times, log) {
                Err(PipelineError::Motion(_)) => {}
                r => found = r,
            }
        }
        let grasp = found?;
        let gaze_estimation = eye_times.gaze_estimation + intersect_ms;
        let image_acquisition = eye_times.image_acquisition + times.image_acquisition;
        log.latency = Latency {
            image_acquisition,
            gaze_estimation,
            total: image_acquisition
                + times.preprocessing
                + gaze_estimation
                + times.grasp_detection,
            sensor_simulation: eye_times.sensor_simulation + times.sensor_simulation,
            recording: eye_times.recording + times.recording,
            ..times
        };

        // Execute: fingertips a pad's length below the top, but clear of the table. An opening
        // capped at the stroke in pixels comes back a hair over it in metres (the depth
        // under the centre is not the plane's): within a millimetre it is the stroke.
        if grasp.width_m > PANDA_MAX_WIDTH_M + WIDTH_ROUNDING_M {
            return Err(PipelineError::TooWide {
                width_m: grasp.width_m,
                max_m: PANDA_MAX_WIDTH_M,
            });
        }
        let [x, y, top] = grasp.surface_point_base;
        let tip_z = (grasp.table_z_base + TIP_CLEARANCE_M).max(top - PAD_LENGTH_M);
        let q = rig.state().q;
        let reference = self
            .chain
            .forward(&q)
            .map_err(|e| PipelineError::Motion(e.into()))?;
        let tcp = self.reachable_top_down(
            &Vector3::new(x, y, tip_z + TCP_TO_TIP_M),
            grasp.yaw_rad,
            &reference,
            self.cfg.lift_m,
            &q,
            rig.control_period_s(),
        );
        let g = Grasp {
            base_from_tcp: tcp,
            width_m: grasp.width_m.min(PANDA_MAX_WIDTH_M),
        };
        let mut m = Motion::new(rig, &self.chain, self.cfg.motion.clone());
        m.pick(&g)?;
        m.lift(self.cfg.lift_m)?;
        Ok(Held {
            base_from_tcp: g.base_from_tcp,
            table_z_base: grasp.table_z_base,
            overview: cloud,
        })
    }

    /// The grasp view: the hand camera `close_height_m` above the gaze point, looking
    /// straight down, its image turned `turn_rad` about the optical axis from the way
    /// `from`'s points; the network on the crop around the gaze, fused with the attention
    /// on the gazed surface; the grasp in the base. Adds its stages' times to `times`.
    #[allow(clippy::too_many_arguments)]
    fn grasp_view<R: ArmDriver + Sensors>(
        &self,
        rig: &mut R,
        point: &Point3<f64>,
        (dist, sigma_rad): (f64, f64),
        from: &Pose,
        turn_rad: f64,
        times: &mut Latency,
        log: &mut PickLog,
        observer: &mut dyn PickObserver,
    ) -> Result<GraspInBase, PipelineError> {
        // Look at it from above.
        let mut close = down_camera(
            &(point + Vector3::new(0.0, 0.0, self.cfg.close_height_m)),
            from,
        );
        close.rotation *= UnitQuaternion::from_axis_angle(&Vector3::z_axis(), turn_rad);
        self.move_camera(rig, &close)?;
        let a = Instant::now();
        let frame = rig.rgbd()?;
        times.image_acquisition += driver_ms(a, frame.simulated_ms + frame.recorded_ms);
        times.sensor_simulation += frame.simulated_ms;
        times.recording += frame.recorded_ms;
        log.views += 1;
        let base_from_camera = self.base_from_camera(rig)?;
        observer.rgbd("grasp", &frame, &base_from_camera);
        let k = frame.intrinsics;
        let pc = base_from_camera.inverse() * point;
        let (u, v) = k.project(&pc).ok_or(PipelineError::GazeOffView)?;
        if u < 0.0 || v < 0.0 || u >= frame.width as f64 || v >= frame.height as f64 {
            return Err(PipelineError::GazeOffView);
        }
        let sigma_px = k.fx * dist * sigma_rad / pc.z.max(0.05);
        let gaze = GazeInImage { u, v, sigma_px };
        log.gaze_px = Some([u, v, sigma_px]);

        // The network's input: a crop around the gaze, inside the image.
        let p = Instant::now();
        // Its half side in image pixels, at the zoom the model was trained at.
        let scale = self.model.config.input_scale;
        let side = self.model.config.crop_px.unwrap_or(self.cfg.crop_px);
        let half = (side as f64 / 2.0 / scale)
            .min(frame.width as f64 / 2.0)
            .min(frame.height as f64 / 2.0);
        let cx = u.round().clamp(half, frame.width as f64 - half);
        let cy = v.round().clamp(half, frame.height as f64 - half);
        let spec = CropSpec::centred(cx, cy, side).zoomed(scale);
        let image = (
            frame.width,
            frame.height,
            &frame.rgb[..],
            &frame.depth_m[..],
        );
        let kind = self.model.config.input;
        let x = Tensor::from_vec(
            input_from(image, &spec, kind),
            (1, kind.channels(), spec.size, spec.size),
            &self.device,
        )
        .map_err(ModelError::from)?;
        times.preprocessing += p.elapsed().as_secs_f64() * 1e3;

        let d = Instant::now();
        let chosen = self.fuse(&x, &frame, &spec, &gaze, &base_from_camera, log);
        times.grasp_detection += d.elapsed().as_secs_f64() * 1e3;
        let (rect, grasp, set) = chosen?;
        observer.maps(&set, &spec, &gaze);
        observer.grasp(&rect, &grasp);
        Ok(grasp)
    }

    /// The network's maps for `x` (the crop `spec` of `frame`), fused with the gaze on the
    /// gazed surface: the chosen rectangle, the grasp in the base, and the maps.
    fn fuse(
        &self,
        x: &Tensor,
        frame: &RgbdFrame,
        spec: &CropSpec,
        gaze: &GazeInImage,
        base_from_camera: &Pose,
        log: &mut PickLog,
    ) -> Result<(GraspRect, GraspInBase, MapSet), PipelineError> {
        let k = frame.intrinsics;
        let maps = self.model.predict(x)?;
        let set = map_set(&maps, 0).map_err(ModelError::from)?;
        let view = RgbdView {
            width: frame.width,
            height: frame.height,
            rgb: &frame.rgb,
            depth_m: &frame.depth_m,
            intrinsics: &k,
        };
        let fc = &self.cfg.fusion;
        let plane = support_plane(&view, fc.plane_tolerance_m, 7).ok_or(FusionError::NoPlane)?;
        // The surface within three standard deviations of the gaze; where nothing stands
        // off the table there (the gaze on a knife's flat blade, or just beside a thin
        // object), within twice that.
        let radius = (3.0 * gaze.sigma_px).max(12.0);
        let region = match surface_region(&view, &plane, gaze, radius, fc) {
            Err(FusionError::NoSurface { .. }) => {
                surface_region(&view, &plane, gaze, 2.0 * radius, fc)?
            }
            r => r?,
        };
        let Choice {
            rect,
            quality,
            angle_confidence,
            angle_source,
            ..
        } = choose(
            &set,
            spec,
            &region,
            &|i| not_table(&view, &plane, fc, i),
            &view,
            gaze,
            fc,
        )?;
        let grasp = grasp_in_base(&rect, &view, &plane, base_from_camera)?;
        log.rect = Some([rect.x, rect.y, rect.angle_rad, rect.width_px, rect.jaw_px]);
        log.quality = Some(quality);
        log.angle_source = Some(angle_source);
        log.angle_confidence = Some(angle_confidence);
        log.grasp = Some(grasp);
        Ok((rect, grasp, set))
    }

    /// Pick-and-place's second step: the user looks where the held object should go
    /// (a second dwell-confirmed fixation); the gaze ray meets the table there, seen in
    /// the pick's overview (the object in the hand would hide part of a new view); the
    /// object goes down as it was held, the fingers open and the hand rises.
    pub fn place<R: ArmDriver + Sensors>(
        &self,
        rig: &mut R,
        held: &Held,
        log: &mut PlaceLog,
        observer: &mut dyn PickObserver,
    ) -> Result<(), PipelineError> {
        let mut fix = PickLog::default();
        let fixed = self.fixate(rig, &mut fix, observer);
        log.eye_frames = fix.eye_frames;
        log.fixation_s = fix.fixation_s;
        let (ray, ..) = fixed?;
        // The overview is from before the pick, the held object in it where it stood: no
        // height field, so that a ray through that place is not taken into the object.
        let hit = gaze_hit(&ray, &held.overview, false);
        let table = held.table_z_base;
        // What the ray meets first: a surface standing off the table there (the median
        // height of the overview within 1.5 cm of the hit: a grazing ray's hit on a noisy
        // table at 0.75 m is a centimetre high, an object's top is not noise) is no place.
        // Otherwise the spot is where the ray meets the table.
        if let Some((p, _)) = hit {
            let mut near: Vec<f64> = held
                .overview
                .iter()
                .filter(|q| (q.xy() - p.xy()).norm() < 0.015)
                .map(|q| q.z - table)
                .collect();
            near.sort_by(f64::total_cmp);
            let height = near.get(near.len() / 2).copied().unwrap_or(p.z - table);
            if height > OBJECT_HEIGHT_M {
                log.place_point_base = Some(arr(&p));
                return Err(PipelineError::PlaceNotFree { height_m: height });
            }
        }
        if ray.direction.z > -1e-3 {
            return Err(PipelineError::GazeOffScene);
        }
        let t = (table - ray.origin.z) / ray.direction.z;
        let point = ray.origin + ray.direction.into_inner() * t;
        log.place_point_base = Some(arr(&point));
        observer.gaze_point(&ray, &point);
        // The TCP as it was at the grasp, moved over the spot, the object a few
        // millimetres above the table when the fingers open.
        let y = held.base_from_tcp.rotation * Vector3::y();
        let centre = Vector3::new(
            point.x,
            point.y,
            held.base_from_tcp.translation.z + PLACE_RELEASE_HEIGHT_M,
        );
        let reference = held.base_from_tcp;
        let q = rig.state().q;
        // Motion::place retreats by the approach height after letting go.
        let tcp = self.reachable_top_down(
            &centre,
            y.y.atan2(y.x),
            &reference,
            self.cfg.motion.approach_height_m,
            &q,
            rig.control_period_s(),
        );
        let mut m = Motion::new(rig, &self.chain, self.cfg.motion.clone());
        m.place(&tcp)?;
        Ok(())
    }
}

/// What [`Pipeline::pick`] leaves for [`Pipeline::place`]: how the object is held and
/// the table it came from.
#[derive(Clone, Debug)]
pub struct Held {
    /// The TCP at the grasp, base frame.
    pub base_from_tcp: Pose,
    /// The table's height under the grasp (base z).
    pub table_z_base: f64,
    /// The overview's point cloud (base frame), taken before the pick.
    pub overview: Vec<Point3<f64>>,
}

/// What the pipeline saw and decided in a place.
#[derive(Clone, Debug, Default, Serialize, Deserialize, PartialEq)]
pub struct PlaceLog {
    pub eye_frames: usize,
    pub fixation_s: Option<f64>,
    /// Where the gaze ray met the scene (base frame).
    pub place_point_base: Option<[f64; 3]>,
}

/// The fingertips' height above the table for objects lower than a finger pad. A
/// hexagonal pencil's widest edges are 3 mm up: at 2.5 mm the pads met them with their
/// lower edge and squeezed it into the table or rode over it (4 of a study's 15 pencil
/// trials).
pub const TIP_CLEARANCE_M: f64 = 0.0012;

/// The held object is let go this far above where it was taken from the table.
pub const PLACE_RELEASE_HEIGHT_M: f64 = 0.004;

#[cfg(test)]
mod tests {
    use super::*;

    /// A table at z = 0 seen from above every 4.4 mm over x 0.3-0.7 m, y +-0.2 m, with a
    /// 6 cm cube standing on it at x 0.47-0.53, y +-0.03: only its top is in the cloud
    /// (a camera above sees no sides), and the table under it is hidden.
    fn table_with_cube() -> Vec<Point3<f64>> {
        let step = 0.0044;
        let mut cloud = Vec::new();
        for i in 0..=(0.4 / step) as usize {
            for j in 0..=(0.4 / step) as usize {
                let (x, y) = (0.3 + i as f64 * step, -0.2 + j as f64 * step);
                let on_cube = (0.47..=0.53).contains(&x) && (-0.03..=0.03).contains(&y);
                cloud.push(Point3::new(x, y, if on_cube { 0.06 } else { 0.0 }));
            }
        }
        cloud
    }

    fn ray_at(target: Point3<f64>) -> GazeRay {
        let origin = Point3::new(1.15, 0.0, 0.45);
        GazeRay {
            origin,
            direction: Unit::new_normalize(target - origin),
            sigma_rad: 0.2f64.to_radians(),
            eyes: 2,
        }
    }

    #[test]
    fn a_ray_into_an_objects_unseen_side_meets_the_object() {
        let cloud = table_with_cube();
        // Aimed at the cube's middle, the ray goes in through the side facing the user,
        // 11 mm under the top's edge: no point of the top is within the tight cone or the
        // one of two standard deviations, which finds the table behind the cube.
        let ray = ray_at(Point3::new(0.5, 0.0, 0.03));
        let (p, t) = gaze_hit(&ray, &cloud, true).expect("a hit");
        assert!(
            (0.465..=0.535).contains(&p.x) && p.y.abs() <= 0.035,
            "the hit {p} is not on the cube"
        );
        assert!((0.0..=0.061).contains(&p.z), "{p}");
        assert!(((ray.origin + ray.direction.into_inner() * t) - p).norm() < 1e-9);
        // Without the height field (as for a place) the table behind it.
        let (table, _) = gaze_hit(&ray, &cloud, false).expect("a hit");
        assert!(table.z < 0.005 && table.x < 0.47, "{table}");
        let (behind, _) = intersect_cloud(&ray.origin, &ray.direction, 2.0 * ray.sigma_rad, &cloud)
            .expect("table");
        assert!(behind.z < 0.005 && behind.x < 0.47, "{behind}");
    }

    #[test]
    fn a_ray_over_beside_or_before_an_object_meets_the_table() {
        let cloud = table_with_cube();
        for target in [
            // Over the cube's top by 2 cm or more, down to the table behind.
            Point3::new(0.32, 0.0, 0.0),
            // Beside the cube, 1.9 cm clear of its side.
            Point3::new(0.45, 0.055, 0.0),
            // In front of it: carried on under the table, the ray would pass under the
            // cube's top.
            Point3::new(0.6, 0.0, 0.0),
        ] {
            let ray = ray_at(target);
            assert_eq!(
                enter_height_field(&ray, &cloud, 0.0, 0.01),
                None,
                "{target}"
            );
            let (p, _) = gaze_hit(&ray, &cloud, true).expect("a hit");
            assert!((p - target).norm() < 0.01, "{p} for {target}");
        }
    }

    #[test]
    fn a_lone_stray_point_is_not_an_object() {
        let mut cloud: Vec<Point3<f64>> = table_with_cube()
            .into_iter()
            .filter(|p| p.z == 0.0)
            .collect();
        // Over the ray's way down to the table at x 0.45 m, 3 cm above it.
        let ray = ray_at(Point3::new(0.45, 0.0, 0.0));
        cloud.push(Point3::new(0.5, 0.0, 0.06));
        assert_eq!(enter_height_field(&ray, &cloud, 0.0, 0.01), None);
        // Two side by side are the top of something.
        cloud.push(Point3::new(0.5, 0.003, 0.06));
        let (p, _) = enter_height_field(&ray, &cloud, 0.0, 0.01).expect("entered");
        assert!((p.x - 0.5).abs() < 0.005 && p.z < 0.06, "{p}");
    }

    #[test]
    fn the_height_field_needs_a_ray_that_moves_across_it() {
        let cloud = table_with_cube();
        let ray = GazeRay {
            origin: Point3::new(0.5, 0.0, 0.5),
            direction: -Vector3::z_axis(),
            sigma_rad: 0.01,
            eyes: 2,
        };
        assert_eq!(enter_height_field(&ray, &cloud, 0.0, 0.01), None);
        // The cones still meet the cube's top.
        let (p, _) = gaze_hit(&ray, &cloud, true).expect("a hit");
        assert!((p.z - 0.06).abs() < 1e-9, "{p}");
        assert_eq!(gaze_hit(&ray, &[], true), None);
    }
}
