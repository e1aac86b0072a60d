//! `gazegrasp grasp-dataset`: a Cornell-style grasp dataset made by the twin. Tabletop
//! scenes of one to three objects are rendered by the D435i as it would see them from the
//! Panda's hand (0.32-0.50 m above the table, tilted up to 15 degrees, any roll), and
//! labelled from the objects' geometry: top-down parallel-jaw grasps whose closing line has
//! antipodal contacts (both surface normals, or at an edge the faces either side of it,
//! within 20 degrees of it), whose opening fits the Panda's 8 cm, and whose open fingers
//! clear the table and the neighbours. Failed candidates become Cornell's negative
//! rectangles.
//!
//! The training set uses the seen and training objects only; `--set familiar` and `--set
//! unseen` make held-out sets of those categories (every image in both validation splits).

use std::path::{Path, PathBuf};

use nalgebra::{Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use rapier3d::parry::query::Ray;
use rapier3d::prelude::{Cuboid, SharedShape};
use serde::Serialize;

use super::scripted::{
    extent, pick_with, span_on_line, top_down_grasp, PickCriteria, PAD_LENGTH_M, TCP_TO_TIP_M,
};
use crate::assets::{Category, ObjectLibrary};
use crate::grasp::data::{write_cornell, write_jacquard, Format, Sample, Splits};
use crate::grasp::rect::GraspRect;
use crate::math::convert::{pose_to_rapier, vec_to_rapier};
use crate::math::Pose;
use crate::render::depth_model::DepthModel;
use crate::render::scene::{light, SceneMeshes, ROBOT_ID_BASE};
use crate::render::{Camera, Intrinsics, Renderer};
use crate::rng::Rng;
use crate::robot::model::RobotModel;
use crate::robot::motion::PANDA_MAX_WIDTH_M;
use crate::scene::Scene;
use crate::sim::shapes::object_compound;
use crate::sim::{SimConfig, SimWorld};

/// Which objects a dataset shows.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum ObjectSet {
    /// Seen and training objects.
    Train,
    Familiar,
    Unseen,
}

impl ObjectSet {
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "train" => Some(Self::Train),
            "familiar" => Some(Self::Familiar),
            "unseen" => Some(Self::Unseen),
            _ => None,
        }
    }

    fn includes(self, c: Category) -> bool {
        match self {
            Self::Train => matches!(c, Category::Seen | Category::Training),
            Self::Familiar => c == Category::Familiar,
            Self::Unseen => c == Category::Unseen,
        }
    }
}

#[derive(Debug, Clone)]
pub struct DatasetOptions {
    pub images: usize,
    pub seed: u64,
    pub set: ObjectSet,
    pub format: Format,
    /// Also write Cornell's ASCII PCD depth.
    pub pcd: bool,
    pub max_objects: usize,
    /// Labels of the target object checked by a physics trial (pick, lift 0.10 m, hold 2 s).
    pub confirm: usize,
}

/// Physics trials of a sample of the labels.
#[derive(Debug, Default, Serialize)]
pub struct Confirmation {
    pub trials: usize,
    pub held: usize,
    pub failures: Vec<String>,
}

/// The training set's objects held out for the object-wise split. Named, so that adding
/// training objects does not change it: these four were every fifth of the 18 seen and
/// training objects in name order before the extra training objects came.
pub const OBJECT_VAL: &[&str] = &["bottle", "mouse", "soda_can", "wrench"];

/// Opening beyond the object's chord when the fingers come down.
const OPENING_MARGIN_M: f64 = 0.02;
/// The least room left, both sides together, between the fully open fingers and the
/// object as they come down past it: a chord up to 7.5 cm is a grasp for the 8 cm jaw.
const DESCENT_CLEARANCE_M: f64 = 0.005;
/// Finger size across the closing line (the jaw edge of the rectangle).
const FINGER_WIDTH_M: f64 = 0.02;
const FINGER_THICKNESS_M: f64 = 0.012;
const FRICTION_CONE_DEG: f64 = 20.0;
/// How far below and above a contact the surface is probed for an edge.
const EDGE_PROBE_M: f64 = 0.001;
/// The step of the search for the pads' contact height.
const CONTACT_SEARCH_STEP_M: f64 = 5e-4;
/// How much wider than the middle height's chord the widest must be to be taken instead.
const WIDER_THAN_MID_M: f64 = 5e-4;

#[derive(Serialize)]
struct Manifest {
    generator: String,
    set: ObjectSet,
    seed: u64,
    images: usize,
    format: Format,
    intrinsics: Intrinsics,
    objects: Vec<String>,
    object_val: Vec<String>,
    positives: usize,
    negatives: usize,
    confirmed_by_physics: Confirmation,
}

fn scene_text(names: &[String], centre: [f64; 2], seed: u64) -> String {
    let mut s = format!(
        "name = \"grasp-dataset\"\n[table]\ncenter = [0.5, 0.0]\nsize = [1.2, 1.2, 0.05]\ntop_z = 0.0\nfriction = 0.5\ncolor = [0.55, 0.42, 0.3]\n[placement]\nseed = {seed}\nmin_gap = 0.03\nregion_min = [{:.3}, {:.3}]\nregion_max = [{:.3}, {:.3}]\n",
        centre[0] - 0.12,
        centre[1] - 0.12,
        centre[0] + 0.12,
        centre[1] + 0.12
    );
    for n in names {
        s.push_str(&format!("[[objects]]\nname = \"{n}\"\n"));
    }
    s
}

/// A camera looking at `target` from `height_m` above it, tilted and rolled.
fn camera_pose(target: &Point3<f64>, height_m: f64, tilt: f64, azimuth: f64, roll: f64) -> Pose {
    let offset = Vector3::new(
        tilt.sin() * azimuth.cos(),
        tilt.sin() * azimuth.sin(),
        tilt.cos(),
    ) * height_m;
    let eye = target + offset;
    let z = (target - eye).normalize();
    let helper = if z.x.abs() < 0.9 {
        Vector3::x()
    } else {
        Vector3::y()
    };
    let x0 = helper.cross(&z).normalize();
    let y0 = z.cross(&x0);
    let x = x0 * roll.cos() + y0 * roll.sin();
    let y = z.cross(&x);
    let r = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(
        Matrix3::from_columns(&[x, y, z]),
    ));
    Pose::from_parts(Translation3::from(eye.coords), r)
}

struct Labels {
    pos: Vec<GraspRect>,
    neg: Vec<GraspRect>,
    /// The positives as grasps in the world: TCP position, closing yaw, chord width.
    grasps: Vec<(Vector3<f64>, f64, f64)>,
}

fn top_at(
    shape: &SharedShape,
    pose: &rapier3d::math::Pose,
    x: f64,
    y: f64,
    hi: f64,
) -> Option<f64> {
    let ray = Ray::new(
        vec_to_rapier(&Vector3::new(x, y, hi + 0.05)),
        vec_to_rapier(&-Vector3::z()),
    );
    shape
        .cast_ray(pose, &ray, 1.0, true)
        .map(|t| hi + 0.05 - t as f64)
}

/// Up to four heights on the pads, from their tips at `tip_z` to the object's `top`, a
/// millimetre in from both, that lie within the object's heights `lo`-`hi`.
fn pad_heights(tip_z: f64, top: f64, lo: f64, hi: f64) -> Vec<f64> {
    (0..4)
        .map(|k| tip_z + 0.001 + (top - tip_z - 0.002).max(0.0) * k as f64 / 3.0)
        .filter(|&z| z > lo && z < hi)
        .collect()
}

/// The heights where the jaws closing along `d` on the line through `line` first touch
/// the object: where its chord on that line is widest, searched every half millimetre
/// from the pads' tips at `tip_z` up to the highest of `heights`. The first is the middle
/// of `heights` (the upper of two middle ones) where its chord is within half a
/// millimetre of the widest, else the widest; the second is always the widest. So a box,
/// as wide everywhere, is touched at mid-pad, a ball at its equator, and a hexagonal
/// prism lying on a face at the edge along its side.
fn contact_heights(
    shape: &SharedShape,
    pose: &rapier3d::math::Pose,
    line: &Vector3<f64>,
    d: &Vector3<f64>,
    tip_z: f64,
    heights: &[f64],
) -> [f64; 2] {
    let mid = heights[heights.len() / 2];
    let chord_at = |z: f64| {
        span_on_line(shape, pose, &Vector3::new(line.x, line.y, z), d)
            .map_or(f64::NEG_INFINITY, |(near, far)| far - near)
    };
    let hi = heights.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let lo = tip_z.min(hi);
    let steps = ((hi - lo) / CONTACT_SEARCH_STEP_M).ceil().max(0.0) as usize;
    let widest = (0..=steps)
        .map(|k| (lo + k as f64 * CONTACT_SEARCH_STEP_M).min(hi))
        .map(|z| (z, chord_at(z)))
        .fold(
            (mid, f64::NEG_INFINITY),
            |a, b| if b.1 > a.1 { b } else { a },
        );
    if chord_at(mid) + WIDER_THAN_MID_M >= widest.1 {
        [mid, widest.0]
    } else {
        [widest.0, widest.0]
    }
}

/// Where a ray along `dir` towards `base` (from 0.3 m before it) meets the surface: its
/// distance from the ray's start and parry's outward normal there. On a convex hull parry
/// takes the normal from its GJK search, which near an edge can be 15 degrees off the
/// face's (a pencil's faces, tilted 30 degrees, came back tilted 14); the hits' distances
/// are too coarse (about 0.1 mm) to take the normal from neighbouring hits instead.
fn surface_hit(
    shape: &SharedShape,
    pose: &rapier3d::math::Pose,
    base: &Vector3<f64>,
    dir: &Vector3<f64>,
) -> Option<(f64, Vector3<f64>)> {
    let ray = Ray::new(vec_to_rapier(&(base - dir * 0.3)), vec_to_rapier(dir));
    let hit = shape.cast_ray_and_get_normal(pose, &ray, 0.6, true)?;
    let n = &hit.normal;
    Some((
        hit.time_of_impact as f64,
        Vector3::new(n.x as f64, n.y as f64, n.z as f64),
    ))
}

/// Whether a flat pad closing along `dir` at `base` meets the surface within the friction
/// cone: the surface's normal there faces the pad, or the pad meets a convex edge (the
/// normal of the face a millimetre below points down, that of the face a millimetre above
/// up, both hit within 1.7 mm of the contact along the ray) whose faces both face the pad
/// seen from above, as at the side edges of a hexagonal pencil lying on a face. With
/// parry's normals (`surface_hit`) the cone is in practice looser than its 20 degrees
/// near a hull's edges.
fn pad_contact_holds(
    shape: &SharedShape,
    pose: &rapier3d::math::Pose,
    base: &Vector3<f64>,
    dir: &Vector3<f64>,
) -> bool {
    let cos_cone = FRICTION_CONE_DEG.to_radians().cos();
    let hit_at = |b: Vector3<f64>| surface_hit(shape, pose, &b, dir);
    let Some((t, n)) = hit_at(*base) else {
        return false;
    };
    if n.dot(&-dir) >= cos_cone {
        return true;
    }
    // The faces either side of an edge, hit within reach of the contact itself (a probe
    // that misses them and meets another part or the far wall is no edge).
    let reach = EDGE_PROBE_M * 60f64.to_radians().tan();
    let face = |(tp, np): (f64, Vector3<f64>)| {
        let flat = Vector3::new(np.x, np.y, 0.0);
        ((tp - t).abs() <= reach && flat.norm() > 1e-6 && flat.normalize().dot(&-dir) >= cos_cone)
            .then_some(np)
    };
    let dz = Vector3::z() * EDGE_PROBE_M;
    match (
        hit_at(base - dz).and_then(face),
        hit_at(base + dz).and_then(face),
    ) {
        (Some(below), Some(above)) => below.z <= 1e-6 && above.z >= -1e-6,
        _ => false,
    }
}

/// Geometric grasp labels of object `i`, projected into the camera.
fn label_object(
    world: &SimWorld,
    i: usize,
    table_z: f64,
    camera: &Camera,
    ids: &[u32],
    rng: &mut Rng,
) -> Labels {
    let mut labels = Labels {
        pos: Vec::new(),
        neg: Vec::new(),
        grasps: Vec::new(),
    };
    let Some(shape) = object_compound(&world.objects[i].def.collision) else {
        return labels;
    };
    let pose = pose_to_rapier(&world.object_pose(i));
    let aabb = shape.compute_aabb(&pose);
    let (lo, hi) = (aabb.mins.z as f64, aabb.maxs.z as f64);
    let c = Vector3::new(
        0.5 * (aabb.mins.x + aabb.maxs.x) as f64,
        0.5 * (aabb.mins.y + aabb.maxs.y) as f64,
        0.0,
    );
    let reach =
        0.5 * ((aabb.maxs.x - aabb.mins.x) as f64).hypot((aabb.maxs.y - aabb.mins.y) as f64);
    let others: Vec<(SharedShape, rapier3d::math::Pose)> = (0..world.objects.len())
        .filter(|&j| j != i)
        .filter_map(|j| {
            Some((
                object_compound(&world.objects[j].def.collision)?,
                pose_to_rapier(&world.object_pose(j)),
            ))
        })
        .collect();
    let camera_from_world = camera.world_from_camera.inverse();
    let k = camera.intrinsics;
    let project = |p: Vector3<f64>| k.project(&(camera_from_world * Point3::from(p)));
    let (w, h) = (k.width as usize, k.height as usize);
    let id = (i + 1) as u32;
    for step in 0..12 {
        let yaw = step as f64 * std::f64::consts::PI / 12.0 + rng.range(-0.05, 0.05);
        let d = Vector3::new(yaw.cos(), yaw.sin(), 0.0);
        let e = Vector3::new(-yaw.sin(), yaw.cos(), 0.0);
        let n_shift = (reach / 0.008).ceil() as i32;
        for s in -n_shift..=n_shift {
            let line = c + e * (s as f64 * 0.008);
            let Some(top) = top_at(&shape, &pose, line.x, line.y, hi) else {
                continue;
            };
            let tip_z = (table_z + 0.0025).max(top - PAD_LENGTH_M);
            let heights = pad_heights(tip_z, top, lo, hi);
            if heights.is_empty() {
                continue;
            }
            let Some((near, far)) = extent(&shape, &pose, &line, &d, &e, &heights) else {
                continue;
            };
            let chord = far - near;
            let mid = line + d * (0.5 * (near + far));
            let opening = (chord + OPENING_MARGIN_M).min(PANDA_MAX_WIDTH_M);
            let mut ok = chord <= PANDA_MAX_WIDTH_M - DESCENT_CLEARANCE_M;
            // Antipodal contacts on the centre line where the closing jaws touch: the
            // pads' height at which the object is widest (mid-pad where it is as wide
            // everywhere, as a box is; both are tried), a face or an edge within the
            // friction cone.
            if ok {
                ok = contact_heights(&shape, &pose, &line, &d, tip_z, &heights)
                    .iter()
                    .any(|&zc| {
                        let base = Vector3::new(mid.x, mid.y, zc);
                        [d, -d]
                            .iter()
                            .all(|dir| pad_contact_holds(&shape, &pose, &base, dir))
                    });
            }
            // Open fingers clear of the neighbours.
            if ok {
                let finger = Cuboid::new(vec_to_rapier(&Vector3::new(
                    FINGER_THICKNESS_M / 2.0,
                    FINGER_WIDTH_M / 2.0,
                    PAD_LENGTH_M / 2.0,
                )));
                for side in [-1.0, 1.0] {
                    let centre = mid + d * side * (opening / 2.0 + FINGER_THICKNESS_M / 2.0);
                    let fp = Pose::from_parts(
                        Translation3::new(centre.x, centre.y, tip_z + PAD_LENGTH_M / 2.0),
                        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw),
                    );
                    let fp = pose_to_rapier(&fp);
                    for (os, op) in &others {
                        if rapier3d::parry::query::intersection_test(&fp, &finger, op, os.as_ref())
                            .map(|r| r.intersecting)
                            .unwrap_or(true)
                        {
                            ok = false;
                        }
                    }
                }
            }
            // Into the image: the centre on the surface the camera sees.
            let surface_z = top_at(&shape, &pose, mid.x, mid.y, hi).unwrap_or(top);
            let centre = Vector3::new(mid.x, mid.y, surface_z);
            let (Some(pc), Some(p1), Some(p2), Some(j1), Some(j2)) = (
                project(centre),
                project(centre - d * (opening / 2.0)),
                project(centre + d * (opening / 2.0)),
                project(centre - e * (FINGER_WIDTH_M / 2.0)),
                project(centre + e * (FINGER_WIDTH_M / 2.0)),
            ) else {
                continue;
            };
            let (px, py) = (pc.0.round() as isize, pc.1.round() as isize);
            if px < 0
                || py < 0
                || px >= w as isize
                || py >= h as isize
                || ids[py as usize * w + px as usize] != id
            {
                continue;
            }
            let rect = GraspRect::new(
                pc.0,
                pc.1,
                (p2.1 - p1.1).atan2(p2.0 - p1.0),
                (p2.0 - p1.0).hypot(p2.1 - p1.1),
                (j2.0 - j1.0).hypot(j2.1 - j1.1),
            );
            if ok {
                labels.pos.push(rect);
                labels
                    .grasps
                    .push((Vector3::new(mid.x, mid.y, tip_z + TCP_TO_TIP_M), yaw, chord));
            } else {
                labels.neg.push(rect);
            }
        }
    }
    labels
}

fn subsample(v: Vec<GraspRect>, max: usize) -> Vec<GraspRect> {
    if v.len() <= max {
        return v;
    }
    let step = v.len() as f64 / max as f64;
    (0..max).map(|k| v[(k as f64 * step) as usize]).collect()
}

/// Renders and labels the dataset into `out`; returns the files written.
pub fn generate(out: &Path, opts: &DatasetOptions) -> anyhow::Result<Vec<PathBuf>> {
    use anyhow::Context;
    // Images written over another dataset's would leave a mix of the two, with one's
    // manifest and splits.
    let manifest = out.join("manifest.json");
    anyhow::ensure!(
        !manifest.exists(),
        "{}: a dataset is already there ({}); choose another folder or remove it",
        out.display(),
        manifest.display()
    );
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let lib = ObjectLibrary::builtin()?;
    let mut names: Vec<String> = lib
        .iter()
        .filter(|o| opts.set.includes(o.category))
        .map(|o| o.name.clone())
        .collect();
    names.sort();
    anyhow::ensure!(!names.is_empty(), "no objects in the {:?} set", opts.set);
    let object_val_names: Vec<String> = match opts.set {
        ObjectSet::Train => names
            .iter()
            .filter(|n| OBJECT_VAL.contains(&n.as_str()))
            .cloned()
            .collect(),
        _ => names.clone(),
    };
    let train_names: Vec<String> = names
        .iter()
        .filter(|n| !object_val_names.contains(n))
        .cloned()
        .collect();
    let mut renderer = Renderer::new()?;
    let model = RobotModel::panda();
    let depth_model = DepthModel::default();
    let mut splits = Splits::default();
    let mut written = Vec::new();
    let (mut npos, mut nneg) = (0, 0);
    let mut confirmation = Confirmation::default();
    let mut pending_checks = 0usize;
    let intrinsics = Intrinsics::d435i_color();
    for index in 0..opts.images {
        let mut rng = Rng::derive(opts.seed, index as u64);
        let held_out = opts.set != ObjectSet::Train || rng.f64() < 0.2;
        let pool = if held_out {
            &object_val_names
        } else {
            &train_names
        };
        let pool = if pool.is_empty() { &names } else { pool };
        let count = 1 + (rng.f64() * opts.max_objects.max(1) as f64) as usize;
        let mut chosen: Vec<String> = Vec::new();
        for _ in 0..count.min(pool.len()) {
            loop {
                let n = &pool[(rng.f64() * pool.len() as f64) as usize];
                if !chosen.contains(n) {
                    chosen.push(n.clone());
                    break;
                }
            }
        }
        let centre = [rng.range(0.40, 0.62), rng.range(-0.2, 0.2)];
        let placement_seed = rng.next_u64() >> 12;
        // Where the drawn objects do not all fit in the region (a large flat object beside
        // a banana), the last drawn stay out, down to the target alone; any other error is
        // reported.
        let scene = loop {
            let text = scene_text(&chosen, centre, placement_seed);
            match Scene::from_str(&text, Path::new("grasp-dataset.toml"), None) {
                Err(crate::assets::ConfigError::Invalid { message, .. })
                    if chosen.len() > 1 && message.contains("no free spot") =>
                {
                    chosen.pop();
                }
                r => break r.context("placing the dataset scene")?,
            }
        };
        let world = SimWorld::new(&scene, model.clone(), SimConfig::default())?;
        let table_z = scene.file.table.top_z;
        // Aim at the first object (the image's target) from a hand-like pose.
        let target = world.object_pose(0).translation.vector;
        let target = Point3::new(
            target.x + rng.range(-0.03, 0.03),
            target.y + rng.range(-0.03, 0.03),
            table_z,
        );
        let camera = Camera {
            intrinsics,
            world_from_camera: camera_pose(
                &target,
                rng.range(0.32, 0.50),
                rng.range(0.0, 15f64.to_radians()),
                rng.range(0.0, std::f64::consts::TAU),
                rng.range(0.0, std::f64::consts::TAU),
            ),
        };
        let meshes = SceneMeshes::new(&scene, &world);
        let instances: Vec<_> = meshes
            .instances(&world)
            .into_iter()
            .filter(|i| i.id < ROBOT_ID_BASE)
            .collect();
        let frame = renderer.render(&camera, &instances, &light(&scene))?;
        let material_of = |id: u32| crate::render::scene::material_of(&world, id);
        let depth_mm = depth_model.apply_to(&frame, &intrinsics, material_of, rng.next_u64());
        let mut pos = Vec::new();
        let mut neg = Vec::new();
        for i in 0..world.objects.len() {
            let l = label_object(&world, i, table_z, &camera, &frame.ids, &mut rng);
            // Every `images / confirm`-th image checks one of its target's labels in physics
            // (or the next image whose target has labels).
            let stride = opts.images.div_ceil(opts.confirm.max(1));
            if i == 0 && opts.confirm > 0 && index.is_multiple_of(stride) {
                pending_checks += 1;
            }
            if i == 0
                && pending_checks > 0
                && confirmation.trials < opts.confirm
                && !l.grasps.is_empty()
            {
                pending_checks -= 1;
                // Its own random stream, so that the images do not depend on --confirm.
                let mut pick_rng = Rng::derive(opts.seed ^ 0xC0_4F_1E, index as u64);
                let (centre, yaw, chord) =
                    l.grasps[(pick_rng.f64() * l.grasps.len() as f64) as usize];
                let r = pick_with(
                    &scene,
                    &model,
                    0,
                    &SimConfig::default(),
                    &crate::robot::motion::MotionConfig::default(),
                    &PickCriteria::default(),
                    |w| Ok((top_down_grasp(w, &centre, yaw, chord)?, yaw.to_degrees())),
                );
                confirmation.trials += 1;
                if r.held {
                    confirmation.held += 1;
                } else {
                    confirmation.failures.push(format!(
                        "{name}: {}",
                        r.failure.unwrap_or_default(),
                        name = chosen[0]
                    ));
                }
            }
            pos.extend(subsample(l.pos, 60));
            neg.extend(subsample(l.neg, 20));
        }
        npos += pos.len();
        nneg += neg.len();
        let name = match opts.format {
            Format::Cornell => format!("pcd{index:04}"),
            Format::Jacquard => format!("{index}_{}", chosen[0]),
        };
        let rgb: Vec<u8> = frame
            .color
            .chunks(4)
            .flat_map(|p| [p[0], p[1], p[2]])
            .collect();
        let sample = Sample {
            name: name.clone(),
            width: frame.width as usize,
            height: frame.height as usize,
            rgb,
            depth_m: depth_mm.iter().map(|&d| d as f32 / 1000.0).collect(),
            pos,
            neg,
        };
        written.extend(match opts.format {
            Format::Cornell => write_cornell(out, index, &sample, opts.pcd)?,
            Format::Jacquard => write_jacquard(out, &sample)?,
        });
        splits.targets.insert(name.clone(), chosen[0].clone());
        if held_out {
            splits.object_val.push(name.clone());
        }
        if opts.set != ObjectSet::Train || rng.f64() < 0.2 {
            splits.image_val.push(name.clone());
        }
        if (index + 1) % 50 == 0 || index + 1 == opts.images {
            eprintln!(
                "grasp-dataset: {}/{} images, {npos} grasps, {nneg} negatives",
                index + 1,
                opts.images
            );
        }
    }
    let sp = out.join("splits.json");
    crate::io::write_json(&sp, &splits)?;
    written.push(sp);
    let mp = out.join("manifest.json");
    crate::io::write_json(
        &mp,
        &Manifest {
            generator: format!("gazegrasp {}", env!("CARGO_PKG_VERSION")),
            set: opts.set,
            seed: opts.seed,
            images: opts.images,
            format: opts.format,
            intrinsics,
            objects: names,
            object_val: object_val_names,
            positives: npos,
            negatives: nneg,
            confirmed_by_physics: confirmation,
        },
    )?;
    written.push(mp);
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_object_wise_split_names_training_set_objects() {
        let lib = ObjectLibrary::builtin().expect("builtin");
        for n in OBJECT_VAL {
            let o = lib.get(n).unwrap_or_else(|e| panic!("{e}"));
            assert!(
                ObjectSet::Train.includes(o.category),
                "{n}: {:?}",
                o.category
            );
        }
        let train = lib
            .iter()
            .filter(|o| ObjectSet::Train.includes(o.category))
            .count();
        assert!(
            train >= 4 * OBJECT_VAL.len(),
            "{train} training-set objects"
        );
    }

    fn at(z: f64) -> rapier3d::math::Pose {
        pose_to_rapier(&Pose::from_parts(
            Translation3::new(0.5, 0.0, z),
            UnitQuaternion::identity(),
        ))
    }

    fn hull(points: &[[f64; 3]]) -> SharedShape {
        let p: Vec<_> = points
            .iter()
            .map(|q| rapier3d::math::Vector::new(q[0] as f32, q[1] as f32, q[2] as f32))
            .collect();
        SharedShape::convex_hull(&p).expect("a hull")
    }

    #[test]
    fn jaws_touch_a_ball_nearest_its_equator_and_a_box_at_mid_pad() {
        // The apple: a 7.5 cm ball on the table, pads from 2.7 cm up to its top, closing
        // along x through its centre.
        let heights = [0.028, 0.042, 0.057, 0.071];
        let (line, d) = (Vector3::new(0.5, 0.0, 0.0), Vector3::x());
        let ball = SharedShape::ball(0.0375);
        let [z, widest] = contact_heights(&ball, &at(0.0375), &line, &d, 0.027, &heights);
        assert!((z - 0.0375).abs() <= 5e-4 && z == widest, "{z} {widest}");
        // A box is as wide at every height: the middle one.
        let cube = SharedShape::cuboid(0.02, 0.02, 0.04);
        let [z, _] = contact_heights(&cube, &at(0.04), &line, &d, 0.027, &heights);
        assert_eq!(z, heights[2]);
    }

    #[test]
    fn a_hexagonal_handle_lying_on_a_face_is_held_at_its_side_edges() {
        // The screwdriver's handle (14 mm radius) and the pencil (3.5 mm): hexagons along
        // x lying on a face, so their sides are edges at half their height. The pads come
        // down to 2.5 mm above the table: the pencil's edges (3 mm up) are on the pads but
        // below the lowest of the four pad heights (3.5 mm).
        for r in [0.014_f64, 0.0035] {
            let points: Vec<[f64; 3]> = (0..6)
                .flat_map(|k| {
                    let a = k as f64 * std::f64::consts::FRAC_PI_3;
                    [-0.05, 0.05].map(|x| [x, r * a.cos(), r * a.sin()])
                })
                .collect();
            let hex = hull(&points);
            let half_flats = r * 30f64.to_radians().cos();
            let pose = at(half_flats);
            let (tip, top) = (0.0025, 2.0 * half_flats);
            let heights = pad_heights(tip, top, 0.0, top);
            let (line, d) = (Vector3::new(0.5, 0.0, 0.0), Vector3::y());
            let [z, _] = contact_heights(&hex, &pose, &line, &d, tip, &heights);
            assert!((z - half_flats).abs() <= 5e-4, "{r}: {z}");
            let base = Vector3::new(0.5, 0.0, z);
            for dir in [d, -d] {
                assert!(pad_contact_holds(&hex, &pose, &base, &dir), "{r}");
            }
            // Higher up the pads would meet the upper faces, 30 degrees off the line
            // (on the pencil parry's normal there is 14 degrees off: `surface_hit`).
            if r > 0.01 {
                let base = Vector3::new(0.5, 0.0, heights[heights.len() - 1]);
                assert!(!pad_contact_holds(&hex, &pose, &base, &d), "{r}");
            }
            // Closing 30 degrees across the handle's axis leaves the faces' friction cone.
            let oblique = Vector3::new(-(30f64.to_radians().sin()), 30f64.to_radians().cos(), 0.0);
            let base = Vector3::new(0.5, 0.0, half_flats);
            assert!(!pad_contact_holds(&hex, &pose, &base, &oblique), "{r}");
        }
    }

    #[test]
    fn a_waist_between_two_faces_is_no_edge_to_hold() {
        // An hourglass: a lower part narrowing upwards to a waist 2 cm up, an upper part
        // widening from it. The waist is no contact for a pad: the bulges above and below
        // it touch first, and its faces tilt the wrong ways for an edge.
        let square = |h: f64, z: f64| [[-h, -h, z], [h, -h, z], [h, h, z], [-h, h, z]];
        let lower = hull(&[square(0.03, 0.0), square(0.015, 0.02)].concat());
        let upper = hull(&[square(0.015, 0.02), square(0.03, 0.04)].concat());
        let identity = rapier3d::math::Pose::IDENTITY;
        let hourglass = SharedShape::compound(vec![(identity, lower), (identity, upper)]);
        let base = Vector3::new(0.5, 0.0, 0.02);
        for dir in [Vector3::x(), -Vector3::x()] {
            assert!(!pad_contact_holds(&hourglass, &at(0.0), &base, &dir));
        }
        // The same faces, the other way up, make a ridge, which an edge holds.
        let lower = hull(&[square(0.015, 0.0), square(0.03, 0.02)].concat());
        let upper = hull(&[square(0.03, 0.02), square(0.015, 0.04)].concat());
        let ridge = SharedShape::compound(vec![(identity, lower), (identity, upper)]);
        for dir in [Vector3::x(), -Vector3::x()] {
            assert!(pad_contact_holds(&ridge, &at(0.0), &base, &dir));
        }
    }
}
