//! The seen/familiar/unseen study (the paper's Tables I and III for the twin): for each
//! object of a scene, trials with it among distractors in seeded random poses; the
//! simulated user looks at it, the pipeline picks what it reads from the gaze, physics
//! decides whether the intended object was lifted and held. Trials are independent (a
//! trial's seed depends on the base seed and its id only), so a study shards across
//! machines and merges back; rows are appended as they finish, so an interrupted study
//! resumes.

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use candle_core::Device;
use nalgebra::{Point3, Vector3};
use serde::{Deserialize, Serialize};

use crate::assets::{Category, ObjectLibrary};
use crate::eval::scripted::PickCriteria;
use crate::eval::simrig::SimRig;
use crate::eval::user::{SimUser, UserConfig};
use crate::grasp::GraspFormer;
use crate::pipeline::{Calibration, Latency, PickLog, Pipeline, PipelineConfig, PlaceLog};
use crate::render::rig::Rig;
use crate::render::Renderer;
use crate::rng::Rng;
use crate::robot::kinematics::Chain;
use crate::robot::model::RobotModel;
use crate::robot::motion::Motion;
use crate::scene::{ObjectPlacement, Scene};
use crate::session::{pose7, Recorder};
use crate::sim::{SimConfig, SimWorld};

/// Which trials this process runs: those whose id modulo `count` is `index`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Shard {
    pub index: usize,
    pub count: usize,
}

impl Shard {
    pub const ALL: Shard = Shard { index: 0, count: 1 };

    /// From the flags, else the array-job environment (Slurm's `SLURM_ARRAY_TASK_ID` /
    /// `SLURM_ARRAY_TASK_COUNT`, Kubernetes' `JOB_COMPLETION_INDEX` with
    /// `GAZEGRASP_SHARD_COUNT`), else the whole study.
    pub fn resolve(
        index: Option<usize>,
        count: Option<usize>,
        env: impl Fn(&str) -> Option<String>,
    ) -> Result<Shard> {
        let parse = |name: &str| -> Result<Option<usize>> {
            match env(name) {
                None => Ok(None),
                Some(v) => v.trim().parse::<usize>().map(Some).with_context(|| {
                    format!("environment variable {name}={v:?} is not a non-negative integer")
                }),
            }
        };
        let index = match index {
            Some(i) => Some(i),
            None => match parse("SLURM_ARRAY_TASK_ID")? {
                Some(i) => Some(i),
                None => parse("JOB_COMPLETION_INDEX")?,
            },
        };
        let count = match count {
            Some(c) => Some(c),
            None => match parse("SLURM_ARRAY_TASK_COUNT")? {
                Some(c) => Some(c),
                None => parse("GAZEGRASP_SHARD_COUNT")?,
            },
        };
        let s = match (index, count) {
            (None, None) => Shard::ALL,
            (Some(i), Some(c)) => Shard { index: i, count: c },
            (Some(i), None) => bail!(
                "shard index {i} given without a shard count (--shard-count, SLURM_ARRAY_TASK_COUNT or GAZEGRASP_SHARD_COUNT)"
            ),
            (None, Some(c)) => bail!(
                "shard count {c} given without a shard index (--shard-index, SLURM_ARRAY_TASK_ID or JOB_COMPLETION_INDEX)"
            ),
        };
        if s.count == 0 || s.index >= s.count {
            bail!(
                "shard {} of {}: the index must be below the count, and the count at least 1",
                s.index,
                s.count
            );
        }
        Ok(s)
    }

    pub fn includes(&self, trial: usize) -> bool {
        trial % self.count == self.index
    }
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct StudyOptions {
    pub trials_per_object: usize,
    pub seed: u64,
    pub distractors: usize,
    /// Only these objects (all of the scene's if empty).
    pub only: Vec<String>,
    pub pipeline: PipelineConfig,
    pub user: UserConfig,
    /// Extra GraspFormer configs whose forward time goes into the latency table
    /// (random weights; the shipped model is timed in every trial).
    pub latency_configs: Vec<String>,
    /// Pick and place: after the grasp is judged, the user looks at a free spot and the
    /// object is put down there. (Left out of the config hash when off, so pick-only
    /// folders keep their hash.)
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub place: bool,
}

impl Default for StudyOptions {
    fn default() -> Self {
        StudyOptions {
            trials_per_object: 15,
            seed: 1,
            distractors: 3,
            only: Vec::new(),
            pipeline: PipelineConfig::default(),
            user: UserConfig::default(),
            latency_configs: Vec::new(),
            place: false,
        }
    }
}

/// One trial's outcome, a row of `results.jsonl`.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct TrialRow {
    pub trial: usize,
    pub seed: u64,
    pub config_hash: String,
    pub object: String,
    pub category: String,
    pub distractors: Vec<String>,
    /// The object the pipeline chose to grasp (from the rendered ids under the grasp).
    pub selected: Option<String>,
    pub detected: bool,
    pub grasped: bool,
    /// `None` on success; otherwise one of the report's failure kinds.
    pub failure: Option<String>,
    pub failure_detail: Option<String>,
    /// Distance from the gaze point to the intended object's centre (its box's).
    pub gaze_point_error_m: Option<f64>,
    /// Angle between the fixation's gaze ray and the line from its origin to the intended
    /// object's centre (degrees): the ray's error on the trial, the user's own fixation
    /// jitter and the error of the ray's origin included.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gaze_error_deg: Option<f64>,
    pub lifted_m: f64,
    pub eye_frames: usize,
    pub sim_time_s: f64,
    pub latency_ms: Latency,
    pub log: PickLog,
    /// Pick and place only (after a grasp): whether the object rests on the table,
    /// released, its held point within [`PLACE_TOLERANCE_M`] of the spot the user looked at.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub placed: Option<bool>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub place_failure: Option<String>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub place_failure_detail: Option<String>,
    /// Distance (table plane) from the point of the object that was between the fingers
    /// to the spot the user looked at.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub place_error_m: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub place_log: Option<PlaceLog>,
}

/// A placed object's held point (between the fingers) is within this of the spot the
/// user looked at (the gaze point's own error is about 2 cm).
pub const PLACE_TOLERANCE_M: f64 = 0.05;

impl TrialRow {
    /// The fields that must agree between runs of the same trial (not the timings).
    pub fn outcome(&self) -> serde_json::Value {
        serde_json::json!({
            "trial": self.trial, "seed": self.seed, "config_hash": self.config_hash,
            "object": self.object, "distractors": self.distractors, "selected": self.selected,
            "detected": self.detected, "grasped": self.grasped, "failure": self.failure,
            "gaze_point": self.log.gaze_point_base, "rect": self.log.rect,
            "lifted_m": self.lifted_m, "placed": self.placed,
            "place_failure": self.place_failure,
        })
    }
}

/// A trial: which object, with which seed.
#[derive(Clone, Debug)]
pub struct TrialSpec {
    pub id: usize,
    pub object: usize,
    pub seed: u64,
}

/// Every trial of a study, in id order.
pub fn trials(scene: &Scene, opts: &StudyOptions) -> Result<Vec<TrialSpec>> {
    for n in &opts.only {
        if scene.object(n).is_none() {
            bail!(
                "--object {n}: not in scene {} (it has {})",
                scene.source.display(),
                scene
                    .objects
                    .iter()
                    .map(|o| o.def.name.as_str())
                    .collect::<Vec<_>>()
                    .join(", ")
            );
        }
    }
    let mut out = Vec::new();
    for (i, o) in scene.objects.iter().enumerate() {
        if !opts.only.is_empty() && !opts.only.contains(&o.def.name) {
            continue;
        }
        for k in 0..opts.trials_per_object {
            let id = i * opts.trials_per_object + k;
            out.push(TrialSpec {
                id,
                object: i,
                seed: Rng::derive(opts.seed, id as u64).next_u64(),
            });
        }
    }
    Ok(out)
}

/// FNV-1a, 64 bit.
fn fnv(bytes: &[u8], mut h: u64) -> u64 {
    for b in bytes {
        h ^= *b as u64;
        h = h.wrapping_mul(0x100_0000_01b3);
    }
    h
}

/// A hash of everything that decides a trial's outcome: the scene, the options (but not
/// the sharding or the latency configs) and the model's weights.
pub fn config_hash(scene: &Scene, opts: &StudyOptions, model_path: &Path) -> Result<String> {
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    h = fnv(serde_json::to_string(&scene.file)?.as_bytes(), h);
    let o = StudyOptions {
        latency_configs: Vec::new(),
        only: Vec::new(),
        ..opts.clone()
    };
    h = fnv(serde_json::to_string(&o)?.as_bytes(), h);
    let w = std::fs::read(model_path)
        .with_context(|| format!("cannot read the grasp model {}", model_path.display()))?;
    h = fnv(&w, h);
    Ok(format!("{h:016x}"))
}

/// The trial's scene: the object among distractors from the scene's other objects, all
/// placed at random (seeded) in the scene's placement region.
pub fn trial_scene(base: &Scene, spec: &TrialSpec, distractors: usize) -> Result<Scene> {
    let mut rng = Rng::derive(spec.seed, 1);
    let mut names = vec![base.objects[spec.object].def.name.clone()];
    let others: Vec<&str> = base
        .objects
        .iter()
        .map(|o| o.def.name.as_str())
        .filter(|n| *n != names[0])
        .collect();
    let mut pool = others.clone();
    while names.len() <= distractors && !pool.is_empty() {
        let k = (rng.f64() * pool.len() as f64) as usize;
        names.push(pool.remove(k.min(pool.len() - 1)).to_owned());
    }
    let mut file = base.file.clone();
    file.objects = names
        .into_iter()
        .map(|name| ObjectPlacement {
            name,
            xy: None,
            yaw_deg: None,
        })
        .collect();
    file.placement.seed = rng.next_u64() >> 12;
    let dir = base.source.parent().unwrap_or(Path::new("."));
    let mut lib = ObjectLibrary::builtin()?;
    for d in &file.object_dirs {
        lib.load_dir(&dir.join(d))?;
    }
    Ok(Scene::resolve(file, &base.source, &lib)?)
}

/// What a study needs across trials.
pub struct StudyContext {
    pub scene: Scene,
    pub opts: StudyOptions,
    pub model: GraspFormer,
    pub model_path: PathBuf,
    pub robot: RobotModel,
    pub rig: Rig,
    pub renderer: Renderer,
    pub sim: SimConfig,
    pub criteria: PickCriteria,
    /// The user's calibration, done before the first trial.
    pub calib: Option<Calibration>,
    /// Where the run is logged for rerun, if anywhere.
    pub rrd: Option<super::rrd::RrdLog>,
    pub config_hash: String,
    /// A session folder to record the rig into (`gazegrasp record`): the calibration,
    /// then each trial, through [`crate::session::Recorder`].
    pub record: Option<PathBuf>,
    /// What the pipeline logged in the last trial.
    pub last_pick: Option<PickLog>,
    /// The user's side from other drivers than the simulated user (a rig file's replayed
    /// or real headset), lent to each trial's rig in turn.
    pub headset: Option<crate::hw::Headset<'static>>,
    /// Whether the simulated head's scene camera renders.
    pub scene_camera: bool,
}

fn category_of(scene: &Scene, name: &str) -> Result<String> {
    match scene.object(name) {
        Some((_, o)) => Ok(o.def.category.as_str().to_owned()),
        None => bail!("the trial's object `{name}` is not in the study's scene"),
    }
}

/// An object's bounding box (world).
fn object_box(world: &SimWorld, i: usize) -> (Point3<f64>, Point3<f64>) {
    let body = &world.physics.bodies[world.objects[i].body];
    let mut lo = Point3::new(f64::MAX, f64::MAX, f64::MAX);
    let mut hi = Point3::new(f64::MIN, f64::MIN, f64::MIN);
    for &c in body.colliders() {
        let a = world.physics.colliders[c].compute_aabb();
        for k in 0..3 {
            lo[k] = lo[k].min(a.mins[k] as f64);
            hi[k] = hi[k].max(a.maxs[k] as f64);
        }
    }
    (lo, hi)
}

/// The centre of an object's bounding box (world), where the simulated user looks.
fn object_centre(world: &SimWorld, i: usize) -> Point3<f64> {
    let (lo, hi) = object_box(world, i);
    Point3::from((lo.coords + hi.coords) / 2.0)
}

fn settled_world(scene: &Scene, robot: &RobotModel, sim: &SimConfig) -> Result<SimWorld> {
    let mut w = SimWorld::new(scene, robot.clone(), sim.clone())?;
    w.settle();
    Ok(w)
}

impl StudyContext {
    /// Loads the model and starts the renderer.
    pub fn new(scene: Scene, opts: StudyOptions, model_path: &Path) -> Result<Self> {
        trials(&scene, &opts)?;
        let model = GraspFormer::load(model_path, &Device::Cpu)?;
        let config_hash = config_hash(&scene, &opts, model_path)?;
        let robot = match &scene.urdf {
            Some(p) => RobotModel::from_file(p)?,
            None => RobotModel::panda(),
        };
        let rig = Rig::default_rig()?;
        let renderer = Renderer::new()?;
        let sim = SimConfig::default();
        Ok(StudyContext {
            scene,
            opts,
            model,
            model_path: model_path.to_owned(),
            robot,
            rig,
            renderer,
            sim,
            criteria: PickCriteria::default(),
            calib: None,
            rrd: None,
            config_hash,
            record: None,
            last_pick: None,
            headset: None,
            scene_camera: true,
        })
    }

    /// Calibrates the simulated user on the bare table (the same person, calibrated the
    /// same way, in every shard).
    pub fn calibrate(&mut self) -> Result<&Calibration> {
        if self.calib.is_none() {
            let mut bare = self.scene.file.clone();
            bare.objects.clear();
            let bare = Scene::resolve(bare, &self.scene.source, &ObjectLibrary::builtin()?)?;
            let world = settled_world(&bare, &self.robot, &self.sim)?;
            let tcp_from_camera = SimRig::tcp_from_camera(&world).map_err(anyhow::Error::msg)?;
            let user = SimUser::new(&self.rig, self.opts.user.clone(), self.opts.seed);
            let mut simrig = SimRig::new(
                &bare,
                world,
                &mut self.renderer,
                self.rig.clone(),
                user,
                self.opts.seed,
            );
            simrig.headset = self.headset.take();
            simrig.scene_camera = self.scene_camera;
            let mut p = Pipeline {
                cfg: self.opts.pipeline.clone(),
                calib: Calibration {
                    tracker: self.rig.tracker_calib(),
                    tcp_from_camera,
                },
                model: &self.model,
                chain: Chain::panda_arm(&self.robot)?,
                device: Device::Cpu,
            };
            match &self.record {
                Some(dir) => {
                    let meta = serde_json::json!({
                        "scene": self.scene.source.display().to_string(),
                        "seed": self.opts.seed,
                        "tcp_from_camera": pose7(&tcp_from_camera),
                        "rig": "default",
                    });
                    let mut rec = Recorder::create(simrig, dir, meta, false)?;
                    let r = p.calibrate(&mut rec);
                    rec.flush()?;
                    simrig = rec.into_inner();
                    self.headset = simrig.headset.take();
                    r.context("calibrating the simulated user")?;
                }
                None => {
                    let r = p.calibrate(&mut simrig);
                    self.headset = simrig.headset.take();
                    r.context("calibrating the simulated user")?
                }
            }
            self.calib = Some(p.calib);
        }
        Ok(self.calib.as_ref().expect("just set"))
    }

    /// Runs one trial.
    pub fn run(&mut self, spec: &TrialSpec) -> Result<TrialRow> {
        let calib = self.calibrate()?.clone();
        let scene = trial_scene(&self.scene, spec, self.opts.distractors).with_context(|| {
            format!(
                "trial {} with --distractors {}",
                spec.id, self.opts.distractors
            )
        })?;
        let names: Vec<String> = scene.objects.iter().map(|o| o.def.name.clone()).collect();
        let world = settled_world(&scene, &self.robot, &self.sim)?;
        let target = 0usize;
        let spot = if self.opts.place {
            place_spot(&self.scene, &world, target, spec.seed)
        } else {
            None
        };
        let z0 = world.object_com(target).z;
        let mut user = SimUser::new(&self.rig, self.opts.user.clone(), self.opts.seed);
        user.reseed(spec.seed);
        // A glance at a distractor, then the object the user wants.
        let mut plan = Vec::new();
        if names.len() > 1 {
            let d = 1 + (Rng::derive(spec.seed, 2).f64() * (names.len() - 1) as f64) as usize;
            plan.push((
                object_centre(&world, d.min(names.len() - 1)),
                self.opts.user.glance_s,
            ));
        }
        let aim = object_centre(&world, target);
        plan.push((aim, f64::INFINITY));
        user.look(&plan);
        let mut rig = SimRig::new(
            &scene,
            world,
            &mut self.renderer,
            self.rig.clone(),
            user,
            spec.seed,
        );
        rig.headset = self.headset.take();
        rig.scene_camera = self.scene_camera;
        let pipeline = Pipeline {
            cfg: self.opts.pipeline.clone(),
            calib,
            model: &self.model,
            chain: Chain::panda_arm(&self.robot)?,
            device: Device::Cpu,
        };
        let mut log = PickLog::default();
        let mut none = crate::pipeline::NoObserver;
        let observer: &mut dyn crate::pipeline::PickObserver = match self.rrd.as_mut() {
            Some(r) => {
                rig.arm.observer = Some(r.begin_trial(spec.id, rig.world(), rig.meshes())?);
                r
            }
            None => &mut none,
        };
        let result = match &self.record {
            Some(dir) => {
                let mut rec = Recorder::create(rig, dir, serde_json::Value::Null, true)?;
                let r = pipeline.pick(&mut rec, &mut log, observer);
                rec.flush()?;
                rig = rec.into_inner();
                r
            }
            None => pipeline.pick(&mut rig, &mut log, observer),
        };
        self.headset = rig.headset.take();
        self.last_pick = Some(log.clone());
        // Judge: which object is under the chosen grasp, and is the intended one held?
        let selected = log.rect.and_then(|r| {
            let w = rig.world();
            let k = crate::camera::Intrinsics::d435i_color();
            let (u, v) = (r[0].round() as i64, r[1].round() as i64);
            let id = if u >= 0 && v >= 0 && (u as u32) < k.width && (v as u32) < k.height {
                rig.last_ids
                    .get(v as usize * k.width as usize + u as usize)
                    .copied()
                    .unwrap_or(0)
            } else {
                0
            };
            let idx = if id >= 1 && (id as usize) <= w.objects.len() {
                Some(id as usize - 1)
            } else {
                // Off every object: the nearest one to the grasp point, within 3 cm.
                log.grasp.and_then(|g| {
                    let p = w.world_from_base * Point3::from(g.surface_point_base);
                    (0..w.objects.len())
                        .map(|i| (i, (object_centre(w, i).xy() - p.xy()).norm()))
                        .filter(|(_, d)| *d < 0.03)
                        .min_by(|a, b| a.1.total_cmp(&b.1))
                        .map(|(i, _)| i)
                })
            };
            idx.map(|i| names[i].clone())
        });
        let detected = selected.as_deref() == Some(names[target].as_str());
        let gaze_point_error_m = log.gaze_point_base.map(|g| {
            let p = rig.world().world_from_base * Point3::from(g);
            (p - aim).norm()
        });
        let gaze_error_deg = log
            .gaze_origin_base
            .zip(log.gaze_direction_base)
            .map(|(o, d)| {
                let want = rig.world().world_from_base.inverse() * aim - Point3::from(o);
                Vector3::from(d).angle(&want).to_degrees()
            })
            .filter(|a| a.is_finite());
        let (mut failure, mut detail) = (None, None);
        let mut grasped = false;
        let mut place = PlaceOutcome::default();
        match result {
            Err(e) => {
                failure = Some(if log.rect.is_some() && !detected {
                    "wrong object selected".to_owned()
                } else {
                    e.kind().to_owned()
                });
                detail = Some(e.to_string());
            }
            Ok(held) => {
                let z_hold = rig.world().object_com(target).z;
                let chain = Chain::panda_arm(&self.robot)?;
                let held_ok = Motion::new(&mut rig, &chain, self.opts.pipeline.motion.clone())
                    .hold(self.criteria.hold_s);
                let w = rig.world();
                let z1 = w.object_com(target).z;
                let c = w.contacts(target);
                let fingers = c.left_finger_n >= self.criteria.min_finger_force_n
                    && c.right_finger_n >= self.criteria.min_finger_force_n;
                let lifted = z1 - z0;
                grasped = held_ok.is_ok()
                    && detected
                    && lifted >= self.criteria.min_rise_m
                    && fingers
                    && c.table_n == 0.0;
                if !grasped {
                    let collided = w
                        .robot_contacts()
                        .iter()
                        .any(|(a, b, _)| a == "table" || b == "table");
                    let (kind, why) = if !detected {
                        (
                            "wrong object selected",
                            format!("picked {}", selected.as_deref().unwrap_or("nothing")),
                        )
                    } else if let Err(e) = held_ok {
                        ("motion error", e.to_string())
                    } else if collided {
                        ("collision", "the arm touches the table".to_owned())
                    } else if z_hold - z0 < self.criteria.min_rise_m {
                        (
                            "slipped during lift",
                            format!("rose {:.3} m during the lift", z_hold - z0),
                        )
                    } else {
                        (
                            "dropped during hold",
                            format!(
                                "rose {lifted:.3} m; finger forces {:.2} N, {:.2} N",
                                c.left_finger_n, c.right_finger_n
                            ),
                        )
                    };
                    failure = Some(kind.to_owned());
                    detail = Some(why);
                } else if self.opts.place {
                    let motion = &self.opts.pipeline.motion;
                    place = place_step(spot, motion, &mut rig, &pipeline, &held, observer)?;
                }
            }
        }
        let w = rig.world();
        let row = TrialRow {
            trial: spec.id,
            seed: spec.seed,
            config_hash: self.config_hash.clone(),
            object: names[target].clone(),
            category: category_of(&self.scene, &names[target])?,
            distractors: names[1..].to_vec(),
            selected,
            detected,
            grasped,
            failure,
            failure_detail: detail,
            gaze_point_error_m,
            gaze_error_deg,
            lifted_m: w.object_com(target).z - z0,
            eye_frames: log.eye_frames,
            sim_time_s: w.time_s(),
            latency_ms: log.latency.clone(),
            log,
            placed: place.placed,
            place_failure: place.failure,
            place_failure_detail: place.detail,
            place_error_m: place.error_m,
            place_log: place.log,
        };
        drop(rig);
        if let Some(r) = self.rrd.as_mut() {
            r.end_trial(&row)?;
        }
        Ok(row)
    }
}

/// Pick and place's second step, after a held grasp: the user looks at a free spot on the
/// table (their intent, from the truth), the pipeline puts the object down where it sees
/// them look, and the truth judges where it came to rest.
fn place_step(
    spot: Option<Point3<f64>>,
    motion: &crate::robot::motion::MotionConfig,
    rig: &mut SimRig,
    pipeline: &Pipeline,
    held: &crate::pipeline::Held,
    observer: &mut dyn crate::pipeline::PickObserver,
) -> Result<PlaceOutcome> {
    let target = 0usize;
    let Some(spot) = spot else {
        return Ok(PlaceOutcome {
            placed: Some(false),
            failure: Some("no free spot".into()),
            detail: Some("no free spot on the table for the place".into()),
            ..PlaceOutcome::default()
        });
    };
    // The point of the object between the fingers (object frame): it is what goes to
    // the spot, wherever on the object the grasp is.
    let chain = &pipeline.chain;
    let tcp = {
        let w = rig.world();
        w.world_from_base * chain.forward(&w.arm_state().0)?
    };
    let held_point =
        rig.world().object_pose(target).inverse() * Point3::from(tcp.translation.vector);
    rig.user.look(&[(spot, f64::INFINITY)]);
    let mut log = PlaceLog::default();
    let r = pipeline.place(rig, held, &mut log, observer);
    // Let the object come to rest.
    let settled = Motion::new(rig, chain, motion.clone()).hold(0.5);
    let w = rig.world();
    let c = w.contacts(target);
    let error_m = ((w.object_pose(target) * held_point).xy() - spot.xy()).norm();
    let (failure, detail) = match (r, settled) {
        (Err(e), _) => (Some(e.kind().to_owned()), Some(e.to_string())),
        (Ok(()), Err(e)) => (Some("motion error".to_owned()), Some(e.to_string())),
        (Ok(()), Ok(())) => {
            if c.left_finger_n > 0.0 || c.right_finger_n > 0.0 {
                (
                    Some("not released".to_owned()),
                    Some(format!(
                        "finger forces {:.2} N, {:.2} N",
                        c.left_finger_n, c.right_finger_n
                    )),
                )
            } else if c.table_n <= 0.0 {
                (
                    Some("not on the table".to_owned()),
                    Some("the object does not touch the table".to_owned()),
                )
            } else if error_m > PLACE_TOLERANCE_M {
                (
                    Some("placed off target".to_owned()),
                    Some(format!("{error_m:.3} m from the spot looked at")),
                )
            } else {
                (None, None)
            }
        }
    };
    Ok(PlaceOutcome {
        placed: Some(failure.is_none()),
        failure,
        detail,
        error_m: Some(error_m),
        log: Some(log),
    })
}

/// A trial's place step, as it goes into its row.
#[derive(Default)]
struct PlaceOutcome {
    placed: Option<bool>,
    failure: Option<String>,
    detail: Option<String>,
    error_m: Option<f64>,
    log: Option<PlaceLog>,
}

/// A free spot on the table (world frame) for putting object `target` down, chosen in
/// the trial's starting world (the pipeline's overview shows that table): in the scene's
/// placement region; the object, set down there as it lies now, 1.5 cm clear of every
/// other object's box; the spot itself 2 cm clear of the object's own box (which the
/// overview shows occupied); and in the user's view, not behind an object (its own
/// included: the overview has it where it was).
fn place_spot(scene: &Scene, world: &SimWorld, target: usize, seed: u64) -> Option<Point3<f64>> {
    let p = &scene.file.placement;
    let mut rng = Rng::derive(seed, 3);
    let boxes: Vec<_> = (0..world.objects.len())
        .map(|i| object_box(world, i))
        .collect();
    let own = boxes[target];
    let half = 0.5 * (own.1.xy() - own.0.xy());
    let gap = |(lo, hi): &(Point3<f64>, Point3<f64>), x: f64, y: f64| {
        nalgebra::Vector2::new(
            (lo.x - x).max(x - hi.x).max(0.0),
            (lo.y - y).max(y - hi.y).max(0.0),
        )
        .norm()
    };
    let head = Point3::from(scene.file.user.head.xyz);
    let z = scene.file.table.top_z;
    (0..1000).find_map(|_| {
        let x = p.region_min[0] + rng.f64() * (p.region_max[0] - p.region_min[0]);
        let y = p.region_min[1] + rng.f64() * (p.region_max[1] - p.region_min[1]);
        let spot = Point3::new(x, y, z);
        let room = boxes.iter().enumerate().all(|(i, (lo, hi))| {
            if i == target {
                return gap(&own, x, y) >= 0.02;
            }
            // The footprint moved to the spot, against this box grown by it.
            let lo = Point3::new(lo.x - half.x, lo.y - half.y, lo.z);
            let hi = Point3::new(hi.x + half.x, hi.y + half.y, hi.z);
            gap(&(lo, hi), x, y) >= 0.015
        });
        let seen = (1..100).all(|k| {
            let q = head + (spot - head) * (k as f64 / 100.0);
            boxes.iter().all(|(lo, hi)| {
                !(lo.x - 0.005..=hi.x + 0.005).contains(&q.x)
                    || !(lo.y - 0.005..=hi.y + 0.005).contains(&q.y)
                    || !(lo.z..=hi.z + 0.005).contains(&q.z)
            })
        });
        (room && seen).then_some(spot)
    })
}

/// Rows of a `results.jsonl`; a torn last line (an interrupted write) is dropped, with a
/// warning.
pub fn read_rows(path: &Path) -> Result<Vec<TrialRow>> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
        Err(e) => return Err(e).with_context(|| format!("cannot read {}", path.display())),
    };
    // (line number, text) of the rows, blank lines left out but counted.
    let lines: Vec<(usize, &str)> = text
        .lines()
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| (i + 1, l))
        .collect();
    let mut rows = Vec::new();
    for (k, &(line, l)) in lines.iter().enumerate() {
        match serde_json::from_str::<TrialRow>(l) {
            Ok(r) if !Category::ALL.iter().any(|c| c.as_str() == r.category) => bail!(
                "{}:{line}: trial {} has category `{}`, not one of {}",
                path.display(),
                r.trial,
                r.category,
                Category::ALL.map(|c| c.as_str()).join(", ")
            ),
            Ok(r) => rows.push(r),
            Err(_) if k + 1 == lines.len() && !text.ends_with('\n') => {
                eprintln!(
                    "warning: {}:{line}: a torn last row (an interrupted write), left out",
                    path.display()
                );
                break;
            }
            Err(e) => bail!("{}:{line}: not a trial row: {e}", path.display()),
        }
    }
    Ok(rows)
}

fn write_rows(path: &Path, rows: &[TrialRow]) -> Result<()> {
    let mut s = String::new();
    for r in rows {
        s.push_str(&serde_json::to_string(r)?);
        s.push('\n');
    }
    crate::io::write_atomic(path, s.as_bytes())
        .with_context(|| format!("cannot write {}", path.display()))
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct ObjectStats {
    pub name: String,
    pub category: String,
    pub trials: usize,
    pub detected: usize,
    pub grasped: usize,
    /// Pick and place: trials whose object was put down on the spot looked at.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub placed: Option<usize>,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct CategoryStats {
    pub trials: usize,
    pub detected_rate: f64,
    pub grasp_rate: f64,
    /// Pick and place: placed over all trials (the whole task done).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub place_rate: Option<f64>,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct LatencyTable {
    pub image_acquisition: f64,
    pub preprocessing: f64,
    pub gaze_estimation: f64,
    /// Forward pass, decoding and fusion per model config (the shipped one measured in
    /// the trials, others with random weights at the same input size).
    pub grasp_detection: BTreeMap<String, f64>,
    /// With the shipped model.
    pub total: f64,
    /// The twin's simulation of the same frames (rendering, the D435i model), which real
    /// cameras do in their own hardware: in no stage and not in `total`.
    #[serde(default)]
    pub sensor_simulation: f64,
    /// `total` with the sensor simulation added (each decision's sum, then the median).
    #[serde(default)]
    pub total_with_sensor_simulation: f64,
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Report {
    pub scene: String,
    pub config_hash: String,
    pub model: String,
    pub trials: usize,
    pub per_object: Vec<ObjectStats>,
    pub per_category: BTreeMap<String, CategoryStats>,
    pub failures: BTreeMap<String, usize>,
    /// Medians over the trials that reached each stage.
    pub latency_ms: LatencyTable,
    pub gaze_point_error_m_median: Option<f64>,
    /// The trials' gaze error (`TrialRow::gaze_error_deg`): median and 95th percentile over
    /// the trials that have one (rows from before it was recorded have none).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub gaze_error_deg: Option<Percentiles>,
}

/// A median and a 95th percentile, of `n` values.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Percentiles {
    pub median: f64,
    pub p95: f64,
    pub n: usize,
}

fn median(mut v: Vec<f64>) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// The median (as [`median`] takes it) and the 95th percentile (nearest rank) of `v`;
/// `None` when it is empty.
fn percentiles(mut v: Vec<f64>) -> Option<Percentiles> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    Some(Percentiles {
        median: v[n / 2],
        p95: v[((0.95 * n as f64).ceil() as usize).clamp(1, n) - 1],
        n,
    })
}

/// The report of a set of rows.
pub fn report(
    scene: &str,
    model: &str,
    model_config: &str,
    rows: &[TrialRow],
    extra_latency: &BTreeMap<String, f64>,
) -> Report {
    let mut per_object: Vec<ObjectStats> = Vec::new();
    for r in rows {
        let i = match per_object.iter().position(|o| o.name == r.object) {
            Some(i) => i,
            None => {
                per_object.push(ObjectStats {
                    name: r.object.clone(),
                    category: r.category.clone(),
                    trials: 0,
                    detected: 0,
                    grasped: 0,
                    placed: None,
                });
                per_object.len() - 1
            }
        };
        let o = &mut per_object[i];
        o.trials += 1;
        o.detected += r.detected as usize;
        o.grasped += r.grasped as usize;
        if let Some(p) = r.placed {
            *o.placed.get_or_insert(0) += p as usize;
        }
    }
    let mut per_category = BTreeMap::new();
    for cat in ["seen", "familiar", "unseen"] {
        let rs: Vec<&TrialRow> = rows.iter().filter(|r| r.category == cat).collect();
        if rs.is_empty() {
            continue;
        }
        let n = rs.len() as f64;
        per_category.insert(
            cat.to_owned(),
            CategoryStats {
                trials: rs.len(),
                detected_rate: rs.iter().filter(|r| r.detected).count() as f64 / n,
                grasp_rate: rs.iter().filter(|r| r.grasped).count() as f64 / n,
                place_rate: rs
                    .iter()
                    .any(|r| r.placed.is_some())
                    .then(|| rs.iter().filter(|r| r.placed == Some(true)).count() as f64 / n),
            },
        );
    }
    let mut failures = BTreeMap::new();
    for r in rows {
        if let Some(f) = &r.failure {
            *failures.entry(f.clone()).or_insert(0) += 1;
        }
        if let Some(f) = &r.place_failure {
            *failures.entry(format!("place: {f}")).or_insert(0) += 1;
        }
    }
    let timed: Vec<&Latency> = rows
        .iter()
        .map(|r| &r.latency_ms)
        .filter(|l| l.total > 0.0)
        .collect();
    let m = |f: fn(&Latency) -> f64| median(timed.iter().map(|l| f(l)).collect());
    let mut grasp_detection = extra_latency.clone();
    grasp_detection.insert(model_config.to_owned(), m(|l| l.grasp_detection));
    let errs: Vec<f64> = rows.iter().filter_map(|r| r.gaze_point_error_m).collect();
    let config_hash = rows
        .first()
        .map(|r| r.config_hash.clone())
        .unwrap_or_default();
    Report {
        scene: scene.to_owned(),
        config_hash,
        model: model.to_owned(),
        trials: rows.len(),
        per_object,
        per_category,
        failures,
        latency_ms: LatencyTable {
            image_acquisition: m(|l| l.image_acquisition),
            preprocessing: m(|l| l.preprocessing),
            gaze_estimation: m(|l| l.gaze_estimation),
            grasp_detection,
            total: m(|l| l.total),
            sensor_simulation: m(|l| l.sensor_simulation),
            total_with_sensor_simulation: m(|l| l.total + l.sensor_simulation),
        },
        gaze_point_error_m_median: (!errs.is_empty()).then(|| median(errs)),
        gaze_error_deg: percentiles(rows.iter().filter_map(|r| r.gaze_error_deg).collect()),
    }
}

/// The paper's Table I (real robot, 15 trials each): detected and grasped.
const PAPER_TABLE1: [(&str, usize, usize); 12] = [
    ("mouse", 15, 13),
    ("remote_control", 15, 13),
    ("apple", 14, 12),
    ("pencil", 14, 13),
    ("orange", 14, 12),
    ("staples_box", 15, 12),
    ("knife", 12, 11),
    ("screwdriver", 12, 14),
    ("scissors", 12, 11),
    ("toothpaste_box", 12, 12),
    ("razor", 13, 11),
    ("toy", 12, 9),
];
const PAPER_CATEGORIES: [(&str, f64, f64); 3] = [
    ("seen", 0.96, 0.85),
    ("familiar", 0.88, 0.816),
    ("unseen", 0.816, 0.716),
];

/// `report.md`: the tables beside the paper's.
pub fn markdown(r: &Report) -> String {
    let mut s = format!(
        "# Study on `{}`\n\n{} trials, model `{}`, config hash `{}`.\n\n## Table I: per object\n\n| object | category | detected | grasped | paper detected | paper grasped |\n|---|---|---|---|---|---|\n",
        r.scene, r.trials, r.model, r.config_hash
    );
    for o in &r.per_object {
        let paper = PAPER_TABLE1.iter().find(|p| p.0 == o.name);
        let (pd, pg) = paper
            .map(|p| (format!("{}/15", p.1), format!("{}/15", p.2)))
            .unwrap_or(("-".into(), "-".into()));
        s += &format!(
            "| {} | {} | {}/{} | {}/{} | {pd} | {pg} |\n",
            o.name, o.category, o.detected, o.trials, o.grasped, o.trials
        );
    }
    s += "\n## Per category\n\n| category | trials | detected | grasped | paper detected | paper grasped |\n|---|---|---|---|---|---|\n";
    for (cat, pd, pg) in PAPER_CATEGORIES {
        if let Some(c) = r.per_category.get(cat) {
            s += &format!(
                "| {cat} | {} | {:.1}% | {:.1}% | {:.1}% | {:.1}% |\n",
                c.trials,
                100.0 * c.detected_rate,
                100.0 * c.grasp_rate,
                100.0 * pd,
                100.0 * pg
            );
        }
    }
    if r.per_category.values().any(|c| c.place_rate.is_some()) {
        s += "\n## Pick and place\n\nThe point of the object between the fingers put down within 5 cm of the spot the user looked at next, released on the table.\n\n| object | category | grasped | placed |\n|---|---|---|---|\n";
        for o in &r.per_object {
            s += &format!(
                "| {} | {} | {}/{} | {}/{} |\n",
                o.name,
                o.category,
                o.grasped,
                o.trials,
                o.placed.unwrap_or(0),
                o.trials
            );
        }
        s += "\n| category | grasped | placed |\n|---|---|---|\n";
        for (cat, c) in PAPER_CATEGORIES
            .iter()
            .filter_map(|(cat, ..)| Some((cat, r.per_category.get(*cat)?)))
        {
            s += &format!(
                "| {cat} | {:.1}% | {:.1}% |\n",
                100.0 * c.grasp_rate,
                100.0 * c.place_rate.unwrap_or(0.0)
            );
        }
    }
    if let Some(g) = &r.gaze_error_deg {
        s += &format!(
            "\nGaze error (the fixation's ray against the line to the intended object's centre, {} trials): median {:.2} deg, 95th percentile {:.2} deg.\n",
            g.n, g.median, g.p95
        );
    }
    s += "\n## Failures\n\n";
    if r.failures.is_empty() {
        s += "none\n";
    }
    for (k, n) in &r.failures {
        s += &format!("- {k}: {n}\n");
    }
    let l = &r.latency_ms;
    s += &format!(
        "\n## Table III: latency (ms, median per decision)\n\n| stage | twin | paper |\n|---|---|---|\n| image acquisition (frames from the drivers) | {:.2} | 0.01 |\n| image preprocessing | {:.2} | 0.2 |\n| gaze point estimation | {:.2} | 3 |\n",
        l.image_acquisition, l.preprocessing, l.gaze_estimation
    );
    let paper_gd = [("tiny", "47"), ("small", "56"), ("base", "88")];
    for (cfg, ms) in &l.grasp_detection {
        let p = paper_gd
            .iter()
            .find(|p| p.0 == cfg)
            .map(|p| p.1)
            .unwrap_or("-");
        s += &format!("| grasp detection, GraspFormer {cfg} | {ms:.1} | {p} |\n");
    }
    s += &format!(
        "| total, shipped model | {:.1} | 50.21 (tiny, GPU) |\n\nNot in the total: the twin's simulation of the cameras (rendering, the D435i \
         model), which real cameras do in their own hardware, {:.1} ms; the total with it {:.1} ms.\n",
        l.total, l.sensor_simulation, l.total_with_sensor_simulation
    );
    s
}

/// Forward time (ms, median of 3 after a warm-up) of a config with random weights.
pub fn forward_ms(config: &str, input: crate::grasp::InputKind, size: usize) -> Result<f64> {
    use candle_core::Tensor;
    let cfg = crate::grasp::GraspFormerConfig::preset(config, input)
        .with_context(|| format!("unknown GraspFormer config {config:?}"))?;
    let varmap = candle_nn::VarMap::new();
    let vb = candle_nn::VarBuilder::from_varmap(&varmap, candle_core::DType::F32, &Device::Cpu);
    let m = GraspFormer::new(&cfg, vb)?;
    let x = Tensor::zeros(
        (1, input.channels(), size, size),
        candle_core::DType::F32,
        &Device::Cpu,
    )?;
    let mut t = Vec::new();
    for i in 0..4 {
        let a = std::time::Instant::now();
        m.predict(&x)?;
        if i > 0 {
            t.push(a.elapsed().as_secs_f64() * 1e3);
        }
    }
    Ok(median(t))
}

/// Writes `report.json` and `report.md` for the rows in `dir`.
pub fn write_report(dir: &Path, r: &Report) -> Result<()> {
    crate::io::write_json(&dir.join("report.json"), r)?;
    crate::io::write_atomic(&dir.join("report.md"), markdown(r).as_bytes())?;
    Ok(())
}

/// Runs the study's trials of `shard` into `out`, skipping those already there; calls
/// `progress` after each trial with the rows so far and the number to do.
pub fn run(
    ctx: &mut StudyContext,
    shard: Shard,
    out: &Path,
    mut progress: impl FnMut(&[TrialRow], usize),
) -> Result<Report> {
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let path = out.join("results.jsonl");
    let mut rows = read_rows(&path)?;
    if let Some(r) = rows.iter().find(|r| r.config_hash != ctx.config_hash) {
        bail!(
            "{} holds trials of another configuration (config hash {}, this study {}): use a new --out",
            path.display(),
            r.config_hash,
            ctx.config_hash
        );
    }
    // Rewrite without a torn line, then append.
    write_rows(&path, &rows)?;
    let todo: Vec<TrialSpec> = trials(&ctx.scene, &ctx.opts)?
        .into_iter()
        .filter(|t| shard.includes(t.id) && !rows.iter().any(|r| r.trial == t.id))
        .collect();
    let total = rows.len() + todo.len();
    let kept = rows.iter().filter(|r| shard.includes(r.trial)).count();
    if kept > 0 {
        // A rerun into the same folder resumes; say so, or a finished run looks instant.
        eprintln!(
            "{kept} trial(s) already in {} (same configuration) are kept, {} to run; use a new --out to run them all again",
            path.display(),
            todo.len()
        );
    }
    let mut file = std::fs::OpenOptions::new()
        .append(true)
        .open(&path)
        .with_context(|| format!("cannot append to {}", path.display()))?;
    for spec in &todo {
        let row = ctx.run(spec)?;
        let line = serde_json::to_string(&row)? + "\n";
        file.write_all(line.as_bytes())
            .and_then(|_| file.sync_data())
            .with_context(|| format!("cannot append to {}", path.display()))?;
        rows.push(row);
        progress(&rows, total);
    }
    rows.sort_by_key(|r| r.trial);
    write_rows(&path, &rows)?;
    let mut extra = BTreeMap::new();
    for c in &ctx.opts.latency_configs {
        extra.insert(
            c.clone(),
            forward_ms(c, ctx.model.config.input, ctx.opts.pipeline.crop_px)?,
        );
    }
    let r = report(
        &ctx.scene.file.name,
        &ctx.model_path.display().to_string(),
        &ctx.model.config.name,
        &rows,
        &extra,
    );
    write_report(out, &r)?;
    Ok(r)
}

/// Merges study directories: rows de-duplicated by trial id, all of one configuration.
pub fn merge(dirs: &[PathBuf], out: &Path) -> Result<Report> {
    let mut rows: BTreeMap<usize, TrialRow> = BTreeMap::new();
    let mut base: Option<Report> = None;
    for d in dirs {
        let p = d.join("results.jsonl");
        if !p.exists() {
            bail!("{}: no results.jsonl (not a study directory)", d.display());
        }
        for r in read_rows(&p)? {
            if let Some(first) = rows.values().next() {
                if first.config_hash != r.config_hash {
                    bail!(
                        "{}: trial {} has config hash {}, others {}: these are different studies",
                        p.display(),
                        r.trial,
                        r.config_hash,
                        first.config_hash
                    );
                }
            }
            match rows.entry(r.trial) {
                std::collections::btree_map::Entry::Vacant(v) => {
                    v.insert(r);
                }
                std::collections::btree_map::Entry::Occupied(o) => {
                    // Timings differ between any two runs of a trial; the outcome must not.
                    let outcome = |row: &TrialRow| {
                        let mut v = serde_json::to_value(row).ok();
                        if let Some(m) = v.as_mut().and_then(|v| v.as_object_mut()) {
                            m.remove("latency_ms");
                            if let Some(log) = m.get_mut("log").and_then(|l| l.as_object_mut()) {
                                log.remove("latency");
                            }
                        }
                        v
                    };
                    let same = outcome(o.get()) == outcome(&r);
                    if !same {
                        eprintln!(
                            "warning: trial {} of {} differs from the row read first; the first is kept",
                            r.trial,
                            p.display()
                        );
                    }
                }
            }
        }
        if base.is_none() {
            let rp = d.join("report.json");
            if let Ok(t) = std::fs::read_to_string(&rp) {
                base = serde_json::from_str(&t).ok();
            }
        }
    }
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let rows: Vec<TrialRow> = rows.into_values().collect();
    write_rows(&out.join("results.jsonl"), &rows)?;
    let (scene, model, extra, config) = match &base {
        Some(b) => {
            let mut extra = b.latency_ms.grasp_detection.clone();
            let shipped = b
                .latency_ms
                .grasp_detection
                .keys()
                .find(|k| !["tiny", "small", "base"].contains(&k.as_str()))
                .cloned()
                .unwrap_or_else(|| "compact".into());
            extra.remove(&shipped);
            (b.scene.clone(), b.model.clone(), extra, shipped)
        }
        None => (
            String::new(),
            String::new(),
            BTreeMap::new(),
            "compact".into(),
        ),
    };
    let r = report(&scene, &model, &config, &rows, &extra);
    write_report(out, &r)?;
    Ok(r)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_bad_row_is_named_by_its_line_blank_lines_counted() {
        let p = std::env::temp_dir().join(format!("gg-rows-{}.jsonl", std::process::id()));
        std::fs::write(&p, "\n\n{\"trial\": 1}\n").unwrap();
        let e = read_rows(&p).unwrap_err().to_string();
        assert!(
            e.contains(&format!("{}:3: not a trial row", p.display())),
            "{e}"
        );
        std::fs::remove_file(&p).unwrap();
    }
}
