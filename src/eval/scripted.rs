//! Scripted picks: for each object of a scene, a top-down grasp computed from
//! the object's own geometry (ground truth), executed in physics, lifted and
//! held. Success is decided by contact and friction alone.

use crate::math::convert::{pose_to_rapier, vec_to_rapier};
use crate::robot::kinematics::Chain;
use crate::robot::model::RobotModel;
use crate::robot::motion::{top_down, Grasp, Motion, MotionConfig, PANDA_MAX_WIDTH_M};
pub(crate) use crate::robot::motion::{PAD_HALF_WIDTH_M, PAD_LENGTH_M, TCP_TO_TIP_M};
use crate::scene::Scene;
use crate::sim::{shapes::object_compound, SimArm, SimConfig, SimWorld};
use nalgebra::Vector3;
use rapier3d::parry::query::Ray;
use serde::Serialize;

/// How a pick is scored.
#[derive(Clone, Debug, Serialize)]
pub struct PickCriteria {
    pub lift_m: f64,
    pub hold_s: f64,
    /// The object must have risen at least this much at the end of the hold.
    pub min_rise_m: f64,
    /// Contact force each finger must still press with (ManiSkill's 0.5 N).
    pub min_finger_force_n: f64,
}

impl Default for PickCriteria {
    fn default() -> Self {
        PickCriteria {
            lift_m: 0.10,
            hold_s: 2.0,
            min_rise_m: 0.09,
            min_finger_force_n: 0.5,
        }
    }
}

/// The result of one scripted pick.
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct PickResult {
    pub name: String,
    pub category: String,
    /// Rise of the object's centre of mass at the end of the hold.
    pub lifted_m: f64,
    pub held: bool,
    pub grasp_width_m: f64,
    pub grasp_yaw_deg: f64,
    /// How far the object slid down in the fingers during the hold.
    pub slip_m: f64,
    pub finger_force_n: [f64; 2],
    pub sim_time_s: f64,
    /// Why it failed, if it did.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub failure: Option<String>,
}

#[derive(Clone, Debug, Serialize)]
pub struct ScriptedReport {
    pub scene: String,
    pub objects: Vec<PickResult>,
    pub succeeded: usize,
    pub total: usize,
    pub criteria: PickCriteria,
}

/// A top-down grasp from the object's geometry: the closing direction with
/// the narrowest chord through the centre of mass, at a height that keeps the
/// fingertips just above the table.
pub fn plan_top_down(
    world: &SimWorld,
    object: usize,
    table_top_z: f64,
) -> Result<(Grasp, f64), String> {
    let shape = object_compound(&world.objects[object].def.collision)
        .ok_or("degenerate collision shape")?;
    let world_from_object = world.object_pose(object);
    let pose = pose_to_rapier(&world_from_object);
    let com = world.object_com(object);
    // Top of the object.
    let down = Ray::new(
        vec_to_rapier(&Vector3::new(com.x, com.y, com.z + 1.0)),
        vec_to_rapier(&-Vector3::z()),
    );
    let (lo, hi) = world_object_z_range(world, object);
    let top = shape
        .cast_ray(&pose, &down, 2.0, true)
        .map(|t| com.z + 1.0 - t as f64)
        .unwrap_or(hi);
    let tip_z = (table_top_z + 0.0025).max(top.min(hi) - PAD_LENGTH_M);
    let heights: Vec<f64> = (0..6)
        .map(|k| tip_z + 0.001 + (PAD_LENGTH_M - 0.002) * k as f64 / 5.0)
        .filter(|&z| z > lo && z < hi)
        .collect();
    if heights.is_empty() {
        return Err("object too flat for the finger pads".into());
    }
    // Candidates: closing directions every 5 deg, grasp centres on lines
    // across the closing direction near the centre of mass. Score: the chord
    // width plus a lever-arm penalty for grasping away from the COM.
    let mut best: Option<(f64, f64, Vector3<f64>, f64)> = None; // (score, yaw, centre, width)
    for step in 0..36 {
        let yaw = step as f64 * std::f64::consts::PI / 36.0;
        let d = Vector3::new(yaw.cos(), yaw.sin(), 0.0);
        let e = Vector3::new(-yaw.sin(), yaw.cos(), 0.0);
        for k in -4..=4 {
            let shift = 0.01 * k as f64;
            let line = Vector3::new(com.x, com.y, 0.0) + e * shift;
            let Some((near, far)) = extent(&shape, &pose, &line, &d, &e, &heights) else {
                continue;
            };
            let width = far - near;
            // Off the COM only where no chord through it fits the gripper.
            let fits = width <= PANDA_MAX_WIDTH_M - 0.004;
            let score = if fits {
                width + 2.0 * shift.abs()
            } else {
                1.0 + width
            };
            if best.as_ref().map(|b| score < b.0).unwrap_or(true) {
                best = Some((score, yaw, line + d * (0.5 * (near + far)), width));
            }
        }
    }
    let (_, yaw, line_centre, width) = best.ok_or("no chord near the centre of mass")?;
    if width > PANDA_MAX_WIDTH_M - 0.004 {
        return Err(format!(
            "narrowest chord is {width:.3} m, too wide for the gripper's {PANDA_MAX_WIDTH_M} m"
        ));
    }
    let centre = Vector3::new(line_centre.x, line_centre.y, tip_z + TCP_TO_TIP_M);
    Ok((
        top_down_grasp(world, &centre, yaw, width)?,
        yaw.to_degrees(),
    ))
}

/// A top-down grasp with the TCP at `centre_world` and the fingers closing along `yaw`
/// (world frame), in the robot base frame: hand z down, y along the closing direction,
/// with the sign of y that keeps the wrist nearer to its home orientation.
pub fn top_down_grasp(
    world: &SimWorld,
    centre_world: &Vector3<f64>,
    yaw: f64,
    width_m: f64,
) -> Result<Grasp, String> {
    let base_from_world = world.world_from_base.inverse();
    let chain = Chain::panda_arm(&world.model).map_err(|e| e.to_string())?;
    let home_tcp = chain
        .forward(&world.arm_state().0)
        .map_err(|e| e.to_string())?;
    let c = base_from_world * nalgebra::Point3::from(*centre_world);
    let yaw_base = {
        let d = base_from_world.rotation * Vector3::new(yaw.cos(), yaw.sin(), 0.0);
        d.y.atan2(d.x)
    };
    let pick = top_down(&c.coords, yaw_base, &home_tcp);
    Ok(Grasp {
        base_from_tcp: pick,
        width_m,
    })
}

/// Where the surface meets the line through `base` along `d`, cast from 0.3 m either
/// side: the offsets from `base` of the nearest and the farthest hit. `None` where the
/// line misses.
pub(crate) fn span_on_line(
    shape: &rapier3d::prelude::SharedShape,
    pose: &rapier3d::math::Pose,
    base: &Vector3<f64>,
    d: &Vector3<f64>,
) -> Option<(f64, f64)> {
    let r1 = Ray::new(vec_to_rapier(&(base - d * 0.3)), vec_to_rapier(d));
    let r2 = Ray::new(vec_to_rapier(&(base + d * 0.3)), vec_to_rapier(&-d));
    let t1 = shape.cast_ray(pose, &r1, 0.6, true)?;
    let t2 = shape.cast_ray(pose, &r2, 0.6, true)?;
    Some((t1 as f64 - 0.3, 0.3 - t2 as f64))
}

/// The object's extent along `d` on the line through `line` (and on the two
/// lines a pad half-width to each side), over the pad's heights: offsets of
/// the nearest and farthest surface from `line`. `None` unless the centre
/// line hits at some height.
pub(crate) fn extent(
    shape: &rapier3d::prelude::SharedShape,
    pose: &rapier3d::math::Pose,
    line: &Vector3<f64>,
    d: &Vector3<f64>,
    e: &Vector3<f64>,
    heights: &[f64],
) -> Option<(f64, f64)> {
    let (mut near, mut far, mut centre_hit) = (f64::INFINITY, f64::NEG_INFINITY, false);
    for s in [0.0, -PAD_HALF_WIDTH_M, PAD_HALF_WIDTH_M] {
        for &z in heights {
            let base = Vector3::new(line.x, line.y, z) + e * s;
            if let Some((n, f)) = span_on_line(shape, pose, &base, d) {
                near = near.min(n);
                far = far.max(f);
                centre_hit |= s == 0.0;
            }
        }
    }
    centre_hit.then_some((near, far))
}

fn world_object_z_range(world: &SimWorld, object: usize) -> (f64, f64) {
    let body = &world.physics.bodies[world.objects[object].body];
    let mut lo = f64::INFINITY;
    let mut hi = f64::NEG_INFINITY;
    for &c in body.colliders() {
        let aabb = world.physics.colliders[c].compute_aabb();
        lo = lo.min(aabb.mins.z as f64);
        hi = hi.max(aabb.maxs.z as f64);
    }
    (lo, hi)
}

/// Picks object `index` of the scene in a fresh world.
pub fn pick_one(
    scene: &Scene,
    model: &RobotModel,
    index: usize,
    sim: &SimConfig,
    motion: &MotionConfig,
    criteria: &PickCriteria,
) -> PickResult {
    let table_z = scene.file.table.top_z;
    pick_with(scene, model, index, sim, motion, criteria, |w| {
        plan_top_down(w, index, table_z)
    })
}

/// Picks object `index` in a fresh world with the grasp `plan` makes once everything has
/// come to rest (a grasp and its yaw in degrees, or why there is none).
pub fn pick_with(
    scene: &Scene,
    model: &RobotModel,
    index: usize,
    sim: &SimConfig,
    motion: &MotionConfig,
    criteria: &PickCriteria,
    plan: impl FnOnce(&SimWorld) -> Result<(Grasp, f64), String>,
) -> PickResult {
    let o = &scene.objects[index];
    let mut result = PickResult {
        name: o.def.name.clone(),
        category: o.def.category.as_str().to_owned(),
        lifted_m: 0.0,
        held: false,
        grasp_width_m: 0.0,
        grasp_yaw_deg: 0.0,
        slip_m: 0.0,
        finger_force_n: [0.0; 2],
        sim_time_s: 0.0,
        failure: None,
    };
    let world = match SimWorld::new(scene, model.clone(), sim.clone()) {
        Ok(w) => w,
        Err(e) => {
            result.failure = Some(e.to_string());
            return result;
        }
    };
    let chain = match Chain::panda_arm(model) {
        Ok(c) => c,
        Err(e) => {
            result.failure = Some(format!("kinematics: {e}"));
            return result;
        }
    };
    let mut arm = SimArm::new(world);
    arm.world.settle();
    let z0 = arm.world.object_com(index).z;
    let planned = plan(&arm.world);
    let (grasp, yaw) = match planned {
        Ok(g) => g,
        Err(e) => {
            result.failure = Some(format!("no grasp: {e}"));
            return result;
        }
    };
    result.grasp_width_m = grasp.width_m;
    result.grasp_yaw_deg = yaw;
    let mut m = Motion::new(&mut arm, &chain, motion.clone());
    let run = (|| {
        m.pick(&grasp)?;
        m.lift(criteria.lift_m)?;
        Ok::<_, crate::robot::motion::MotionError>(())
    })();
    if let Err(e) = run {
        result.failure = Some(format!("motion: {e}"));
        result.lifted_m = arm.world.object_com(index).z - z0;
        result.sim_time_s = arm.world.time_s();
        return result;
    }
    let z_hold = arm.world.object_com(index).z;
    if let Err(e) = Motion::new(&mut arm, &chain, motion.clone()).hold(criteria.hold_s) {
        result.failure = Some(format!("motion: {e}"));
        return result;
    }
    let z1 = arm.world.object_com(index).z;
    let c = arm.world.contacts(index);
    result.lifted_m = z1 - z0;
    result.slip_m = (z_hold - z1).max(0.0);
    result.finger_force_n = [c.left_finger_n, c.right_finger_n];
    result.sim_time_s = arm.world.time_s();
    let fingers_ok = c.left_finger_n >= criteria.min_finger_force_n
        && c.right_finger_n >= criteria.min_finger_force_n;
    let free = c.table_n == 0.0;
    result.held = result.lifted_m >= criteria.min_rise_m && fingers_ok && free;
    if !result.held {
        result.failure = Some(if !fingers_ok {
            format!(
                "dropped: finger contact forces {:.2} N and {:.2} N after the hold",
                c.left_finger_n, c.right_finger_n
            )
        } else if !free {
            "still touching the table after the lift".to_owned()
        } else {
            format!(
                "slipped: rose only {:.3} m (needs {:.3} m)",
                result.lifted_m, criteria.min_rise_m
            )
        });
    }
    result
}

/// Picks every object (or the named ones) of a scene, each in its own world.
pub fn run(
    scene: &Scene,
    model: &RobotModel,
    only: &[String],
    sim: &SimConfig,
    motion: &MotionConfig,
    criteria: &PickCriteria,
    threads: usize,
) -> ScriptedReport {
    let indices: Vec<usize> = (0..scene.objects.len())
        .filter(|&i| only.is_empty() || only.iter().any(|n| *n == scene.objects[i].def.name))
        .collect();
    let mut results: Vec<Option<PickResult>> = vec![None; indices.len()];
    let next = std::sync::atomic::AtomicUsize::new(0);
    let slots = std::sync::Mutex::new(&mut results);
    std::thread::scope(|s| {
        for _ in 0..threads.max(1) {
            s.spawn(|| loop {
                let k = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                if k >= indices.len() {
                    break;
                }
                let r = pick_one(scene, model, indices[k], sim, motion, criteria);
                slots.lock().expect("no panics while holding the lock")[k] = Some(r);
            });
        }
    });
    let objects: Vec<PickResult> = results.into_iter().flatten().collect();
    ScriptedReport {
        scene: scene.file.name.clone(),
        succeeded: objects.iter().filter(|r| r.held).count(),
        total: objects.len(),
        objects,
        criteria: criteria.clone(),
    }
}
