//! Logging a run for the rerun viewer (`--rrd FILE`): the 3D world (table, objects, robot
//! links, the hand camera and its images), the near-eye images with the detected ellipses
//! and glints, the gaze rays and gaze point, the network's quality map and the attention
//! over the grasp view, the chosen grasp, the TCP's path and each trial's outcome, on the
//! `sim_time` timeline (trials one after another) with eye frames also on `eye_time`.
//!
//! Every entity path is in [`paths`]. The file is written beside its final name and
//! renamed when the run ends, so an interrupted run leaves no half-written `.rrd`.

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use anyhow::{Context, Result};
use nalgebra::Point3;
use rerun::RecordingStream;

use crate::assets::mesh::TriMesh;
use crate::eye::pupil::PupilObs;
use crate::eye::tracker::GazeRay;
use crate::fusion::{attention_at, FusionConfig, GazeInImage, GraspInBase};
use crate::grasp::crop::CropSpec;
use crate::grasp::decode::MapSet;
use crate::grasp::rect::GraspRect;
use crate::math::Pose;
use crate::pipeline::{EyeFrame, PickObserver, RgbdFrame, SceneFrame};
use crate::render::scene::SceneMeshes;
use crate::sim::SimWorld;

use super::study::TrialRow;

/// The entity paths, in one place.
pub mod paths {
    pub const TABLE: &str = "world/table";
    pub const OBJECTS: &str = "world/objects";
    pub const ROBOT: &str = "world/robot";
    pub const TCP_PATH: &str = "world/robot/tcp_path";
    pub const HAND_CAMERA: &str = "world/hand_camera";
    pub const HAND_COLOR: &str = "world/hand_camera/image/color";
    pub const HAND_DEPTH: &str = "world/hand_camera/image/depth";
    pub const HAND_GRASP: &str = "world/hand_camera/image/grasp";
    pub const HAND_GAZE: &str = "world/hand_camera/image/gaze";
    pub const GAZE_RAYS: &str = "world/gaze/rays";
    pub const GAZE_FIXATION: &str = "world/gaze/fixation";
    pub const GAZE_POINT: &str = "world/gaze/point";
    pub const GRASP: &str = "world/grasp";
    pub const EYES: &str = "eyes";
    /// The head's scene camera (the user's view) and the gaze point in it.
    pub const SCENE_IMAGE: &str = "scene_camera/image";
    pub const SCENE_GAZE: &str = "scene_camera/image/gaze";
    pub const QUALITY: &str = "maps/quality";
    pub const ATTENTION: &str = "maps/attention";
    pub const OUTCOME: &str = "trials/outcome";
}

fn translation_rotation(p: &Pose) -> rerun::Transform3D {
    let t = p.translation.vector;
    let q = p.rotation;
    rerun::Transform3D::from_translation_rotation(
        [t.x as f32, t.y as f32, t.z as f32],
        rerun::Quaternion::from_xyzw([q.i as f32, q.j as f32, q.k as f32, q.w as f32]),
    )
}

fn mesh(m: &TriMesh, color: [f32; 3]) -> rerun::Mesh3D {
    let pos: Vec<[f32; 3]> = m
        .positions
        .iter()
        .map(|p| [p.x as f32, p.y as f32, p.z as f32])
        .collect();
    let mut out = rerun::Mesh3D::new(pos)
        .with_triangle_indices(m.triangles.iter().map(|t| rerun::TriangleIndices::from(*t)))
        .with_albedo_factor(rerun::Rgba32::from_linear_unmultiplied_rgba_f32(
            color[0], color[1], color[2], 1.0,
        ));
    if m.normals.len() == m.positions.len() {
        out = out.with_vertex_normals(
            m.normals
                .iter()
                .map(|n| [n.x as f32, n.y as f32, n.z as f32]),
        );
    }
    out
}

fn f3(p: &Point3<f64>) -> [f32; 3] {
    [p.x as f32, p.y as f32, p.z as f32]
}

/// A rerun recording of a demo or study.
pub struct RrdLog {
    rec: RecordingStream,
    part: PathBuf,
    path: PathBuf,
    /// Sim time of the trials before this one.
    offset_s: f64,
    /// The current trial's sim time so far (set by the world observer).
    now_s: Arc<Mutex<f64>>,
    world_from_base: Pose,
    link_names: Vec<String>,
    tcp_path: Arc<Mutex<Vec<[f32; 3]>>>,
    fusion: FusionConfig,
}

impl RrdLog {
    /// Starts a recording that becomes `path` when [`RrdLog::finish`] is called.
    pub fn create(path: &Path) -> Result<Self> {
        let dir = path
            .parent()
            .filter(|d| !d.as_os_str().is_empty())
            .unwrap_or(Path::new("."));
        anyhow::ensure!(
            dir.is_dir(),
            "{}: the directory {} does not exist",
            path.display(),
            dir.display()
        );
        anyhow::ensure!(!path.is_dir(), "{}: is a directory", path.display());
        let part = path.with_extension("rrd.part");
        let rec = rerun::RecordingStreamBuilder::new("gazegrasp")
            .save(&part)
            .with_context(|| format!("{}: cannot start the recording", part.display()))?;
        rec.log_static("world", &rerun::ViewCoordinates::RIGHT_HAND_Z_UP())?;
        Ok(RrdLog {
            rec,
            part,
            path: path.to_owned(),
            offset_s: 0.0,
            now_s: Arc::new(Mutex::new(0.0)),
            world_from_base: Pose::identity(),
            link_names: Vec::new(),
            tcp_path: Arc::new(Mutex::new(Vec::new())),
            fusion: FusionConfig::default(),
        })
    }

    /// Flushes and moves the recording into place.
    pub fn finish(self) -> Result<()> {
        self.rec
            .flush_blocking()
            .map_err(|e| anyhow::anyhow!("{}: {e}", self.part.display()))?;
        drop(self.rec);
        let moved = std::fs::rename(&self.part, &self.path)
            .with_context(|| format!("cannot move the recording to {}", self.path.display()));
        if moved.is_err() {
            let _ = std::fs::remove_file(&self.part);
        }
        moved
    }

    fn set_time(&self) {
        let t = self.offset_s + *self.now_s.lock().expect("not poisoned");
        self.rec.set_duration_secs("sim_time", t);
    }

    /// A new trial: the table, the objects' and robot links' meshes, and an observer that
    /// logs the link and object poses at 30 Hz of sim time.
    pub fn begin_trial(
        &mut self,
        trial: usize,
        world: &SimWorld,
        meshes: &SceneMeshes,
    ) -> Result<crate::sim::Observer> {
        *self.now_s.lock().expect("not poisoned") = world.time_s();
        self.world_from_base = world.world_from_base;
        self.rec.set_time_sequence("trial", trial as i64);
        self.set_time();
        self.rec.log(paths::OBJECTS, &rerun::Clear::recursive())?;
        let (tm, tpose, tcol) = &meshes.table;
        self.rec.log(paths::TABLE, &translation_rotation(tpose))?;
        self.rec
            .log(format!("{}/mesh", paths::TABLE), &mesh(tm, *tcol))?;
        for (i, o) in world.objects.iter().enumerate() {
            let e = format!("{}/{}", paths::OBJECTS, o.name);
            self.rec
                .log(e.clone(), &translation_rotation(&world.object_pose(i)))?;
            self.rec
                .log(format!("{e}/mesh"), &mesh(&meshes.objects[i], o.def.color))?;
        }
        self.link_names = world.model.links.iter().map(|l| l.name.clone()).collect();
        for (l, ms) in meshes.links.iter().enumerate() {
            let e = format!("{}/{}", paths::ROBOT, self.link_names[l]);
            self.rec
                .log(e.clone(), &translation_rotation(&world.link_pose(l)))?;
            for (k, (m, c)) in ms.iter().enumerate() {
                self.rec.log(format!("{e}/mesh_{k}"), &mesh(m, *c))?;
            }
        }
        self.tcp_path.lock().expect("not poisoned").clear();
        let rec = self.rec.clone();
        let offset = self.offset_s;
        let now = self.now_s.clone();
        let path = self.tcp_path.clone();
        let names = self.link_names.clone();
        let objects: Vec<String> = world.objects.iter().map(|o| o.name.clone()).collect();
        let tcp_link = world.model.link_index("panda_hand");
        let mut last = f64::NEG_INFINITY;
        Ok(Box::new(move |w: &SimWorld| {
            let t = w.time_s();
            *now.lock().expect("not poisoned") = t;
            if t - last < 1.0 / 30.0 {
                return;
            }
            last = t;
            rec.set_duration_secs("sim_time", offset + t);
            for (l, n) in names.iter().enumerate() {
                let _ = rec.log(
                    format!("{}/{n}", paths::ROBOT),
                    &translation_rotation(&w.link_pose(l)),
                );
            }
            for (i, n) in objects.iter().enumerate() {
                let _ = rec.log(
                    format!("{}/{n}", paths::OBJECTS),
                    &translation_rotation(&w.object_pose(i)),
                );
            }
            if let Some(h) = tcp_link {
                let p = w.link_pose(h).translation.vector;
                let mut path = path.lock().expect("not poisoned");
                path.push([p.x as f32, p.y as f32, p.z as f32]);
                let _ = rec.log(paths::TCP_PATH, &rerun::LineStrips3D::new([path.clone()]));
            }
        }))
    }

    /// The trial's outcome, and the timeline moves on past it.
    pub fn end_trial(&mut self, row: &TrialRow) -> Result<()> {
        self.set_time();
        let text = format!(
            "trial {} {} ({}): {}{}",
            row.trial,
            row.object,
            row.category,
            if row.grasped {
                "grasped"
            } else if row.detected {
                "detected, not grasped"
            } else {
                "not detected"
            },
            row.failure
                .as_ref()
                .map(|f| format!(" - {f}"))
                .unwrap_or_default()
        );
        let level = if row.grasped {
            rerun::TextLogLevel::INFO
        } else {
            rerun::TextLogLevel::WARN
        };
        self.rec
            .log(paths::OUTCOME, &rerun::TextLog::new(text).with_level(level))?;
        self.offset_s += *self.now_s.lock().expect("not poisoned") + 1.0;
        *self.now_s.lock().expect("not poisoned") = 0.0;
        Ok(())
    }

    fn base_to_world(&self, p: &Point3<f64>) -> Point3<f64> {
        self.world_from_base * p
    }
}

fn ellipse_strip(e: &crate::eye::ellipse::Ellipse) -> Vec<[f32; 2]> {
    let (s, c) = e.angle_rad.sin_cos();
    (0..=48)
        .map(|k| {
            let t = k as f64 / 48.0 * std::f64::consts::TAU;
            let (x, y) = (e.a * t.cos(), e.b * t.sin());
            [(e.cx + c * x - s * y) as f32, (e.cy + s * x + c * y) as f32]
        })
        .collect()
}

fn rect_strip(r: &GraspRect) -> Vec<[f32; 2]> {
    let mut pts: Vec<[f32; 2]> = r
        .corners()
        .iter()
        .map(|p| [p[0] as f32, p[1] as f32])
        .collect();
    pts.push(pts[0]);
    pts
}

/// Logs failures are not worth stopping a study for; they are reported once.
fn warn(r: rerun::RecordingStreamResult<()>) {
    if let Err(e) = r {
        eprintln!("warning: rerun log: {e}");
    }
}

impl PickObserver for RrdLog {
    fn rgbd(&mut self, _view: &str, frame: &RgbdFrame, base_from_camera: &Pose) {
        self.set_time();
        let k = frame.intrinsics;
        let (w, h) = (frame.width as u32, frame.height as u32);
        warn(self.rec.log(
            paths::HAND_CAMERA,
            &translation_rotation(&(self.world_from_base * base_from_camera)),
        ));
        warn(
            self.rec.log(
                format!("{}/image", paths::HAND_CAMERA),
                &rerun::Pinhole::from_focal_length_and_resolution(
                    [k.fx as f32, k.fy as f32],
                    [w as f32, h as f32],
                )
                .with_principal_point([k.cx as f32, k.cy as f32]),
            ),
        );
        warn(self.rec.log(
            paths::HAND_COLOR,
            &rerun::Image::from_rgb24(frame.rgb.clone(), [w, h]),
        ));
        let mm: Vec<u16> = frame
            .depth_m
            .iter()
            .map(|d| (d * 1000.0).round().clamp(0.0, 65535.0) as u16)
            .collect();
        warn(
            self.rec.log(
                paths::HAND_DEPTH,
                &rerun::DepthImage::from_gray16(
                    bytemuck::cast_slice::<u16, u8>(&mm).to_vec(),
                    [w, h],
                )
                .with_meter(1000.0),
            ),
        );
    }

    fn eyes(&mut self, frame: &EyeFrame, obs: &[PupilObs], ray_base: Option<&GazeRay>) {
        self.set_time();
        self.rec
            .set_duration_secs("eye_time", self.offset_s + frame.time_s);
        for (i, (img, o)) in frame.images.iter().zip(obs).enumerate() {
            let e = format!("{}/camera_{i}", paths::EYES);
            let px = img.to_u8();
            warn(self.rec.log(
                format!("{e}/image"),
                &rerun::Image::from_l8(px, [img.width as u32, img.height as u32]),
            ));
            match &o.ellipse {
                Some(el) => warn(
                    self.rec.log(
                        format!("{e}/pupil"),
                        &rerun::LineStrips2D::new([ellipse_strip(el)])
                            .with_colors([rerun::Color::from_rgb(0, 255, 0)]),
                    ),
                ),
                None => warn(self.rec.log(format!("{e}/pupil"), &rerun::Clear::flat())),
            }
            warn(
                self.rec.log(
                    format!("{e}/glints"),
                    &rerun::Points2D::new(o.glints.iter().map(|g| [g.x as f32, g.y as f32]))
                        .with_colors([rerun::Color::from_rgb(255, 60, 60)])
                        .with_radii([2.0]),
                ),
            );
        }
        match ray_base {
            Some(r) => {
                let o = self.base_to_world(&r.origin);
                let d = self.world_from_base.rotation * r.direction.into_inner() * 1.2;
                warn(
                    self.rec.log(
                        paths::GAZE_RAYS,
                        &rerun::Arrows3D::from_vectors([[d.x as f32, d.y as f32, d.z as f32]])
                            .with_origins([f3(&o)])
                            .with_colors([rerun::Color::from_rgb(255, 200, 0)]),
                    ),
                )
            }
            None => warn(self.rec.log(paths::GAZE_RAYS, &rerun::Clear::flat())),
        }
    }

    fn gaze_point(&mut self, ray: &GazeRay, point: &Point3<f64>) {
        self.set_time();
        let o = self.base_to_world(&ray.origin);
        let p = self.base_to_world(point);
        warn(
            self.rec.log(
                paths::GAZE_FIXATION,
                &rerun::LineStrips3D::new([[f3(&o), f3(&p)]])
                    .with_colors([rerun::Color::from_rgb(255, 120, 0)]),
            ),
        );
        let radius = ((p - o).norm() * ray.sigma_rad).max(0.003);
        warn(
            self.rec.log(
                paths::GAZE_POINT,
                &rerun::Points3D::new([f3(&p)])
                    .with_radii([radius as f32])
                    .with_colors([rerun::Color::from_rgb(255, 120, 0)]),
            ),
        );
    }

    fn scene(&mut self, frame: &SceneFrame, gaze_px: Option<[f64; 2]>) {
        self.set_time();
        let (w, h) = (frame.width as u32, frame.height as u32);
        warn(self.rec.log(
            paths::SCENE_IMAGE,
            &rerun::Image::from_rgb24(frame.rgb.clone(), [w, h]),
        ));
        match gaze_px {
            Some([u, v]) => warn(
                self.rec.log(
                    paths::SCENE_GAZE,
                    &rerun::Points2D::new([[u as f32, v as f32]])
                        .with_radii([8.0])
                        .with_colors([rerun::Color::from_rgb(255, 120, 0)]),
                ),
            ),
            None => warn(self.rec.log(paths::SCENE_GAZE, &rerun::Clear::flat())),
        }
    }

    fn maps(&mut self, maps: &MapSet, spec: &CropSpec, gaze: &GazeInImage) {
        self.set_time();
        let (w, h) = (maps.w as u32, maps.h as u32);
        warn(self.rec.log(
            paths::QUALITY,
            &rerun::Image::from_elements(&maps.quality, [w, h], rerun::ColorModel::L),
        ));
        let att: Vec<f32> = (0..maps.h * maps.w)
            .map(|i| {
                let (u, v) = spec.to_source((i % maps.w) as f64 + 0.5, (i / maps.w) as f64 + 0.5);
                attention_at(gaze, u, v, &self.fusion) as f32
            })
            .collect();
        warn(self.rec.log(
            paths::ATTENTION,
            &rerun::Image::from_elements(&att, [w, h], rerun::ColorModel::L),
        ));
        warn(
            self.rec.log(
                paths::HAND_GAZE,
                &rerun::Points2D::new([[gaze.u as f32, gaze.v as f32]])
                    .with_radii([gaze.sigma_px.max(2.0) as f32])
                    .with_colors([rerun::Color::from_rgb(255, 120, 0)]),
            ),
        );
    }

    fn grasp(&mut self, rect: &GraspRect, grasp: &GraspInBase) {
        self.set_time();
        warn(
            self.rec.log(
                paths::HAND_GRASP,
                &rerun::LineStrips2D::new([rect_strip(rect)])
                    .with_colors([rerun::Color::from_rgb(0, 200, 255)]),
            ),
        );
        let c = self.base_to_world(&Point3::from(grasp.surface_point_base));
        let (s, co) = grasp.yaw_rad.sin_cos();
        let half = grasp.width_m / 2.0;
        let d = self.world_from_base.rotation * nalgebra::Vector3::new(co * half, s * half, 0.0);
        warn(
            self.rec.log(
                paths::GRASP,
                &rerun::LineStrips3D::new([[f3(&(c - d)), f3(&(c + d))]])
                    .with_colors([rerun::Color::from_rgb(0, 200, 255)]),
            ),
        );
    }
}
