use super::shapes::{convex_part, link_shape};
use crate::assets::{Category, ObjectDef};
use crate::math::convert::{pose_from_rapier, pose_to_rapier, vec_from_rapier, vec_to_rapier};
use crate::math::{rotation_x_to, Pose};
use crate::robot::kinematics::Chain;
use crate::robot::model::{JointKind, RobotModel};
use crate::scene::Scene;
use nalgebra::{Translation3, UnitQuaternion, Vector3};
use rapier3d::prelude::*;
use serde::{Deserialize, Serialize};
use std::sync::Arc;

/// Physics settings. The defaults step at 1 kHz, the rate of Franka's own
/// control loop, which is also where rapier's multibody motors hold a payload
/// without sagging.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimConfig {
    pub dt_s: f64,
    pub solver_iterations: usize,
    pub gravity_mps2: f64,
    /// Position-motor gains of the arm joints (acceleration-based: 1/s^2, 1/s).
    pub arm_stiffness: f64,
    pub arm_damping: f64,
    /// Friction of the finger pads (Franka's Gazebo configs use 1.13).
    pub finger_friction: f64,
    pub robot_friction: f64,
    /// Finger position-motor gains for `Move` (N/m, N s/m) and its force cap (N).
    pub finger_stiffness: f64,
    pub finger_damping: f64,
    pub finger_move_force_n: f64,
    /// The arm's controller compensates gravity, as Franka's does.
    pub gravity_compensation: bool,
    /// Reflected inertia of the gripper drive on each finger joint (kg).
    /// Without it a 15 g finger squeezing with tens of newtons sinks into
    /// rapier's mass-scaled soft contacts.
    pub finger_armature_kg: f64,
    /// Contact stiffness, also against fixed bodies (rapier's defaults are
    /// 30 Hz and 60 Hz with damping ratio 10, which lets light objects sink
    /// millimetres into the table under a squeeze).
    pub contact_frequency_hz: f64,
    pub contact_damping_ratio: f64,
}

impl Default for SimConfig {
    fn default() -> Self {
        SimConfig {
            dt_s: 0.002,
            solver_iterations: 4,
            gravity_mps2: 9.81,
            arm_stiffness: 2.0e5,
            arm_damping: 1.0e3,
            finger_friction: 1.13,
            robot_friction: 0.5,
            finger_stiffness: 3000.0,
            finger_damping: 100.0,
            finger_move_force_n: 100.0,
            gravity_compensation: true,
            finger_armature_kg: 0.2,
            contact_frequency_hz: 200.0,
            contact_damping_ratio: 5.0,
        }
    }
}

/// An object in the world, with its ground-truth body.
#[derive(Clone, Debug)]
pub struct SimObject {
    pub name: String,
    pub category: Category,
    pub def: Arc<ObjectDef>,
    pub body: RigidBodyHandle,
    pub colliders: Vec<ColliderHandle>,
}

#[derive(Clone, Copy, Debug)]
struct JointRef {
    handle: MultibodyJointHandle,
    axis: JointAxis,
    coord: usize,
    max_effort: f64,
}

/// The robot's bodies and joints in the physics world.
#[derive(Debug)]
struct SimRobot {
    /// Per model link: its body and `body_from_link`.
    link_body: Vec<(RigidBodyHandle, Pose)>,
    arm: Vec<JointRef>,
    /// The driven finger and its mimic, if the robot has a gripper.
    fingers: Option<(JointRef, JointRef)>,
    finger_colliders: [Vec<ColliderHandle>; 2],
    finger_bodies: Vec<FingerBody>,
}

/// A finger's body and its opening direction in the body frame.
#[derive(Clone, Copy, Debug)]
struct FingerBody {
    body: RigidBodyHandle,
    axis_in_body: Vector3<f64>,
}

/// Filters contacts between robot bodies that are joined or that overlap in
/// the start posture (as MoveIt's SRDF does for "adjacent" and "default").
#[derive(Debug, Default)]
struct RobotPairFilter {
    disabled: Vec<(RigidBodyHandle, RigidBodyHandle)>,
}

impl PhysicsHooks for RobotPairFilter {
    fn filter_contact_pair(&self, c: &PairFilterContext) -> Option<SolverFlags> {
        if let (Some(a), Some(b)) = (c.rigid_body1, c.rigid_body2) {
            if self
                .disabled
                .iter()
                .any(|&(x, y)| (x == a && y == b) || (x == b && y == a))
            {
                return None;
            }
        }
        Some(SolverFlags::COMPUTE_RIGID_IMPULSES)
    }
}

/// Gripper command state inside the simulator.
#[derive(Clone, Copy, Debug)]
enum GripperMode {
    Position {
        target_m: f64,
        goal_m: f64,
        speed_mps: f64,
    },
    /// Closes like `Position` towards zero until the fingers are blocked,
    /// then squeezes with a constant force on each finger (force control,
    /// as the Franka hand's grasp does).
    Grasp {
        target_m: f64,
        speed_mps: f64,
        force_n: f64,
        squeezing: bool,
    },
}

/// Forces on one object from the fingers and the rest of the world.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize)]
pub struct ContactReport {
    pub left_finger_n: f64,
    pub right_finger_n: f64,
    /// Contact force with the table.
    pub table_n: f64,
    /// Contact force with other objects and non-finger robot links.
    pub other_n: f64,
}

/// Physics steps a freshly placed world gets to come to rest ([`SimWorld::settle`]).
pub const SETTLE_STEPS: usize = 200;

pub struct SimWorld {
    pub cfg: SimConfig,
    pub physics: PhysicsWorld,
    filter: RobotPairFilter,
    pub table: ColliderHandle,
    pub objects: Vec<SimObject>,
    robot: SimRobot,
    pub model: RobotModel,
    pub world_from_base: Pose,
    gripper: GripperMode,
    steps: u64,
}

#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum SimError {
    #[error("robot model `{model}`: {message}")]
    Robot { model: String, message: String },
    #[error("object `{name}`: {message}")]
    Object { name: String, message: String },
}

impl SimWorld {
    /// Builds the world of a scene with the robot at `home` (arm joints) and
    /// the gripper open.
    pub fn new(scene: &Scene, model: RobotModel, cfg: SimConfig) -> Result<Self, SimError> {
        let mut physics = PhysicsWorld::new();
        physics.gravity = Vector::new(0.0, 0.0, -cfg.gravity_mps2 as f32);
        physics.integration_parameters.dt = cfg.dt_s as f32;
        physics.integration_parameters.num_solver_iterations = cfg.solver_iterations.max(1);
        let softness = SpringCoefficients::new(
            cfg.contact_frequency_hz as f32,
            cfg.contact_damping_ratio as f32,
        );
        physics.integration_parameters.contact_softness = softness;
        physics.integration_parameters.static_contact_softness = softness;

        let t = &scene.file.table;
        let table_pose = Pose::from_parts(
            Translation3::new(t.center[0], t.center[1], t.top_z - 0.5 * t.size[2]),
            UnitQuaternion::identity(),
        );
        let (_, table) = physics.insert(
            RigidBodyBuilder::fixed().pose(pose_to_rapier(&table_pose)),
            ColliderBuilder::cuboid(
                0.5 * t.size[0] as f32,
                0.5 * t.size[1] as f32,
                0.5 * t.size[2] as f32,
            )
            .friction(t.friction as f32),
        );

        let mut objects = Vec::with_capacity(scene.objects.len());
        for o in &scene.objects {
            let def = &o.def;
            let body = physics.insert_body(
                RigidBodyBuilder::dynamic()
                    .pose(pose_to_rapier(&o.world_from_object))
                    .can_sleep(false),
            );
            let density = def.mass_kg / def.volume_m3();
            let mut colliders = Vec::new();
            for part in &def.collision {
                let (pose, shape) = convex_part(part).ok_or_else(|| SimError::Object {
                    name: def.name.clone(),
                    message: "a collision part is degenerate (no convex hull)".into(),
                })?;
                // Each part carries its share of the mass by volume.
                let part_density =
                    density * part.volume_m3 / shape.mass_properties(1.0).mass() as f64;
                let c = ColliderBuilder::new(shape)
                    .position(pose_to_rapier(&pose))
                    .density(part_density as f32)
                    .friction(def.friction as f32);
                colliders.push(physics.insert_collider(c, Some(body)));
            }
            objects.push(SimObject {
                name: def.name.clone(),
                category: def.category,
                def: def.clone(),
                body,
                colliders,
            });
        }

        let home = &scene.file.robot.home;
        let (robot, filter) =
            build_robot(&mut physics, &model, &scene.world_from_base, home, &cfg)?;
        let mut w = SimWorld {
            cfg,
            physics,
            filter,
            table,
            objects,
            robot,
            model,
            world_from_base: scene.world_from_base,
            gripper: GripperMode::Position {
                target_m: 0.08,
                goal_m: 0.08,
                speed_mps: 0.1,
            },
            steps: 0,
        };
        let q: Vec<f64> = home.clone();
        let zero = vec![0.0; q.len()];
        w.set_arm_targets(&q, &zero);
        Ok(w)
    }

    pub fn time_s(&self) -> f64 {
        self.steps as f64 * self.cfg.dt_s
    }

    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// Lets a freshly placed world come to rest: [`SETTLE_STEPS`] steps, the same for the
    /// study and the scripted picks (the grasp dataset's physics check).
    pub fn settle(&mut self) {
        for _ in 0..SETTLE_STEPS {
            self.step();
        }
    }

    /// Advances the world by one step.
    pub fn step(&mut self) {
        self.apply_gripper();
        self.physics.step_with_events(&self.filter, &());
        self.steps += 1;
    }

    fn joint_coord(&self, j: &JointRef) -> (f64, f64) {
        match self.physics.multibody_joints.get(j.handle) {
            Some((mb, id)) => match mb.link(id) {
                Some(link) => (
                    link.joint.coords()[j.coord] as f64,
                    mb.joint_velocity(link).get(0).copied().unwrap_or(0.0) as f64,
                ),
                None => (f64::NAN, f64::NAN),
            },
            None => (f64::NAN, f64::NAN),
        }
    }

    fn set_motor(&mut self, j: JointRef, f: impl FnOnce(&mut GenericJoint)) {
        if let Some((mb, id)) = self.physics.multibody_joints.get_mut(j.handle) {
            if let Some(link) = mb.link_mut(id) {
                f(&mut link.joint.data);
            }
        }
    }

    /// Arm joint positions and velocities.
    pub fn arm_state(&self) -> (Vec<f64>, Vec<f64>) {
        self.robot.arm.iter().map(|j| self.joint_coord(j)).unzip()
    }

    pub fn arm_dof(&self) -> usize {
        self.robot.arm.len()
    }

    /// Finger opening (m) and its rate (m/s).
    pub fn gripper_state(&self) -> (f64, f64) {
        match &self.robot.fingers {
            Some((a, b)) => {
                let (qa, va) = self.joint_coord(a);
                let (qb, vb) = self.joint_coord(b);
                (qa + qb, va + vb)
            }
            None => (0.0, 0.0),
        }
    }

    pub fn set_arm_targets(&mut self, q: &[f64], dq: &[f64]) {
        let (k, c) = (self.cfg.arm_stiffness as f32, self.cfg.arm_damping as f32);
        let arm = self.robot.arm.clone();
        for (i, j) in arm.into_iter().enumerate() {
            let (qi, vi) = (q[i] as f32, dq[i] as f32);
            self.set_motor(j, |d| {
                d.set_motor(j.axis, qi, vi, k, c);
                if j.max_effort > 0.0 {
                    d.set_motor_max_force(j.axis, j.max_effort as f32);
                }
            });
        }
    }

    /// Opens or closes to a width at a speed (position control).
    pub fn gripper_move(&mut self, width_m: f64, speed_mps: f64) {
        let (w, _) = self.gripper_state();
        self.gripper = GripperMode::Position {
            target_m: w,
            goal_m: width_m.clamp(0.0, 0.08),
            speed_mps: speed_mps.abs().max(1e-3),
        };
    }

    /// Closes at a speed with a bounded squeezing force.
    pub fn gripper_grasp(&mut self, speed_mps: f64, force_n: f64) {
        let (w, _) = self.gripper_state();
        self.gripper = GripperMode::Grasp {
            target_m: w,
            speed_mps: speed_mps.abs().max(1e-3),
            force_n: force_n.max(0.0),
            squeezing: false,
        };
    }

    fn apply_gripper(&mut self) {
        let Some((f1, _)) = self.robot.fingers else {
            return;
        };
        let cfg = self.cfg.clone();
        let dt = cfg.dt_s;
        let (width, _) = self.gripper_state();
        // Forces from the last step's squeeze do not carry over.
        for f in &self.robot.finger_bodies {
            self.physics.bodies[f.body].reset_forces(false);
        }
        let position = |target_m: &mut f64, goal_m: f64, speed_mps: f64, max_force: f64| {
            let stepm = speed_mps * dt;
            *target_m += (goal_m - *target_m).clamp(-stepm, stepm);
            let moving = (goal_m - *target_m).abs() > 1e-9;
            let tv = if moving {
                (goal_m - *target_m).signum() * speed_mps * 0.5
            } else {
                0.0
            };
            ((*target_m * 0.5) as f32, tv as f32, max_force as f32)
        };
        let motor = match &mut self.gripper {
            GripperMode::Position {
                target_m,
                goal_m,
                speed_mps,
            } => Some(position(
                target_m,
                *goal_m,
                *speed_mps,
                cfg.finger_move_force_n,
            )),
            GripperMode::Grasp {
                target_m,
                speed_mps,
                force_n,
                squeezing,
            } => {
                if !*squeezing && width - *target_m > 0.002 {
                    *squeezing = true;
                }
                if *squeezing {
                    None
                } else {
                    Some(position(target_m, 0.0, *speed_mps, 2.0 * *force_n))
                }
            }
        };
        match motor {
            Some((tq, tv, max_force)) => self.set_motor(f1, |d| {
                d.set_motor_model(f1.axis, MotorModel::ForceBased);
                d.set_motor(
                    f1.axis,
                    tq,
                    tv,
                    cfg.finger_stiffness as f32,
                    cfg.finger_damping as f32,
                );
                d.set_motor_max_force(f1.axis, max_force);
            }),
            None => {
                self.set_motor(f1, |d| {
                    d.set_motor(f1.axis, 0.0, 0.0, 0.0, 0.0);
                    d.set_motor_max_force(f1.axis, 0.0);
                });
                let GripperMode::Grasp { force_n, .. } = self.gripper else {
                    unreachable!()
                };
                for f in &self.robot.finger_bodies {
                    let rb = &mut self.physics.bodies[f.body];
                    let axis_in_world = rb.rotation() * vec_to_rapier(&f.axis_in_body);
                    rb.add_force(-axis_in_world * force_n as f32, true);
                }
            }
        }
    }

    /// Ground truth: an object's pose in the world.
    pub fn object_pose(&self, i: usize) -> Pose {
        pose_from_rapier(self.physics.bodies[self.objects[i].body].position())
    }

    /// Ground truth: a robot link's pose in the world.
    pub fn link_pose(&self, link: usize) -> Pose {
        let (b, body_from_link) = self.robot.link_body[link];
        pose_from_rapier(self.physics.bodies[b].position()) * body_from_link
    }

    /// Contact forces on object `i`.
    pub fn contacts(&self, i: usize) -> ContactReport {
        let dt = self.cfg.dt_s;
        let mut r = ContactReport::default();
        for &c in &self.objects[i].colliders {
            for pair in self.physics.narrow_phase.contact_pairs_with(c) {
                let other = if pair.collider1 == c {
                    pair.collider2
                } else {
                    pair.collider1
                };
                let f = pair.total_impulse().length() as f64 / dt;
                if self.robot.finger_colliders[0].contains(&other) {
                    r.left_finger_n += f;
                } else if self.robot.finger_colliders[1].contains(&other) {
                    r.right_finger_n += f;
                } else if other == self.table {
                    r.table_n += f;
                } else {
                    r.other_n += f;
                }
            }
        }
        r
    }

    /// World position of an object's centre of mass.
    pub fn object_com(&self, i: usize) -> Vector3<f64> {
        vec_from_rapier(self.physics.bodies[self.objects[i].body].center_of_mass())
    }
}

/// Builds the robot multibody: links joined by fixed joints share a body;
/// each movable joint becomes a multibody joint with its limits; a mimic
/// joint becomes a coupling between generalized coordinates.
fn build_robot(
    physics: &mut PhysicsWorld,
    model: &RobotModel,
    world_from_base: &Pose,
    home: &[f64],
    cfg: &SimConfig,
) -> Result<(SimRobot, RobotPairFilter), SimError> {
    let err = |message: String| SimError::Robot {
        model: model.name.clone(),
        message,
    };
    // Initial positions: the arm at `home` (in the order of the Panda chain if
    // present, else of the movable joints), fingers open.
    let arm_names: Vec<String> = match Chain::panda_arm(model) {
        Ok(c) => c.joint_names,
        Err(_) => model
            .joints
            .iter()
            .filter(|j| {
                j.is_movable()
                    && j.mimic.is_none()
                    && !matches!(j.kind, JointKind::Prismatic { .. })
            })
            .map(|j| j.name.clone())
            .collect(),
    };
    if home.len() != arm_names.len() {
        return Err(err(format!(
            "home posture has {} values; the arm has {} joints ({})",
            home.len(),
            arm_names.len(),
            arm_names.join(", ")
        )));
    }
    let mut q_joint = vec![0.0; model.joints.len()];
    for (name, &v) in arm_names.iter().zip(home) {
        let j = model
            .joint_index(name)
            .expect("chain joints are in the model");
        let (lo, hi) = model.joints[j].limits();
        if !(v >= lo && v <= hi) {
            return Err(err(format!(
                "home position {v} of `{name}` is outside [{lo}, {hi}]"
            )));
        }
        q_joint[j] = v;
    }
    let finger = model
        .joints
        .iter()
        .position(|j| matches!(j.kind, JointKind::Prismatic { .. }) && j.mimic.is_none());
    let mimic = finger.and_then(|f| {
        model
            .joints
            .iter()
            .position(|j| j.mimic.as_ref().map(|m| m.joint) == Some(f))
    });
    if let Some(f) = finger {
        q_joint[f] = model.joints[f].limits().1;
    }
    if let (Some(f), Some(m)) = (finger, mimic) {
        let mm = model.joints[m].mimic.as_ref().expect("is a mimic");
        q_joint[m] = mm.multiplier * q_joint[f] + mm.offset;
    }
    // Link poses in the world at those positions.
    let mut world_from_link = vec![*world_from_base; model.links.len()];
    for (ji, j) in model.joints.iter().enumerate() {
        let motion = match j.kind {
            JointKind::Fixed => Pose::identity(),
            JointKind::Revolute { .. } | JointKind::Continuous => Pose::from_parts(
                Translation3::identity(),
                UnitQuaternion::from_scaled_axis(j.axis * q_joint[ji]),
            ),
            JointKind::Prismatic { .. } => Pose::from_parts(
                Translation3::from(j.axis * q_joint[ji]),
                UnitQuaternion::identity(),
            ),
        };
        world_from_link[j.child] = world_from_link[j.parent] * j.origin * motion;
    }
    // Group links into bodies.
    let mut body_of: Vec<(usize, Pose)> = vec![(0, Pose::identity()); model.links.len()];
    let mut body_roots: Vec<usize> = vec![0];
    for j in &model.joints {
        if j.is_movable() {
            body_of[j.child] = (body_roots.len(), Pose::identity());
            body_roots.push(j.child);
        } else {
            let (b, body_from_parent) = body_of[j.parent];
            body_of[j.child] = (b, body_from_parent * j.origin);
        }
    }
    // Mass properties per body from the links' inertials.
    let mut handles = Vec::with_capacity(body_roots.len());
    for (b, &root) in body_roots.iter().enumerate() {
        let mut mass = 0.0;
        let mut com = Vector3::zeros();
        let mut inertia = Vector3::zeros();
        for (l, link) in model.links.iter().enumerate() {
            if body_of[l].0 != b {
                continue;
            }
            if let Some(i) = &link.inertial {
                let p = (body_of[l].1 * i.link_from_com).translation.vector;
                com += p * i.mass_kg;
                mass += i.mass_kg;
                inertia += i.inertia_diag;
            }
        }
        if mass <= 0.0 {
            // Massless links in a multibody make its mass matrix singular.
            mass = 0.01;
            inertia = Vector3::repeat(1e-5);
        } else {
            com /= mass;
        }
        let inertia = inertia.map(|v| v.max(1e-6));
        let mprops = MassProperties::new(
            Vector::new(com.x as f32, com.y as f32, com.z as f32),
            mass as f32,
            Vector::new(inertia.x as f32, inertia.y as f32, inertia.z as f32),
        );
        let builder = if b == 0 {
            RigidBodyBuilder::fixed()
        } else {
            RigidBodyBuilder::dynamic()
                .gravity_scale(if cfg.gravity_compensation { 0.0 } else { 1.0 })
                .additional_mass_properties(mprops)
        };
        handles.push(
            physics.insert_body(
                builder
                    .pose(pose_to_rapier(&world_from_link[root]))
                    .can_sleep(false),
            ),
        );
    }
    // Colliders.
    let finger_links: Vec<Option<usize>> = [finger, mimic]
        .iter()
        .map(|j| j.map(|j| model.joints[j].child))
        .collect();
    let mut finger_colliders = [Vec::new(), Vec::new()];
    for (l, link) in model.links.iter().enumerate() {
        let (b, body_from_link) = body_of[l];
        let fidx = finger_links.iter().position(|f| *f == Some(l));
        for g in &link.collision {
            let (extra, shape) = link_shape(&g.shape)
                .ok_or_else(|| err(format!("link `{}`: degenerate collision shape", link.name)))?;
            let friction = if fidx.is_some() {
                cfg.finger_friction
            } else {
                cfg.robot_friction
            };
            let c = ColliderBuilder::new(shape)
                .position(pose_to_rapier(
                    &(body_from_link * g.link_from_shape * extra),
                ))
                .density(0.0)
                .friction(friction as f32)
                .active_hooks(ActiveHooks::FILTER_CONTACT_PAIRS);
            let h = physics.insert_collider(c, Some(handles[b]));
            if let Some(k) = fidx {
                finger_colliders[k].push(h);
            }
        }
    }
    // Joints.
    let mut joint_ref = vec![None; model.joints.len()];
    for (ji, j) in model.joints.iter().enumerate() {
        if !j.is_movable() {
            continue;
        }
        let (pb, body_from_parent) = body_of[j.parent];
        let cb = body_of[j.child].0;
        let align = Pose::from_parts(Translation3::identity(), rotation_x_to(j.axis));
        let (locked, axis, coord) = match j.kind {
            JointKind::Prismatic { .. } => {
                (JointAxesMask::LOCKED_PRISMATIC_AXES, JointAxis::LinX, 0)
            }
            _ => (JointAxesMask::LOCKED_REVOLUTE_AXES, JointAxis::AngX, 3),
        };
        let mut builder = GenericJointBuilder::new(locked)
            .local_frame1(pose_to_rapier(&(body_from_parent * j.origin * align)))
            .local_frame2(pose_to_rapier(&align))
            .contacts_enabled(false);
        let (lo, hi) = j.limits();
        if lo.is_finite() && hi.is_finite() {
            builder = builder.limits(axis, [lo as f32, hi as f32]);
        }
        let handle = physics
            .insert_multibody_joint(handles[pb], handles[cb], builder.build())
            .ok_or_else(|| err(format!("joint `{}` could not join the multibody", j.name)))?;
        joint_ref[ji] = Some(JointRef {
            handle,
            axis,
            coord,
            max_effort: j.max_effort,
        });
    }
    let arm: Vec<JointRef> = arm_names
        .iter()
        .map(|n| joint_ref[model.joint_index(n).expect("in model")].expect("movable"))
        .collect();
    // Mimic couplings, and the initial generalized coordinates.
    let fingers = match (finger, mimic) {
        (Some(f), Some(m)) => Some((
            joint_ref[f].expect("movable"),
            joint_ref[m].expect("movable"),
        )),
        _ => None,
    };
    let any = arm
        .first()
        .map(|j| j.handle)
        .ok_or_else(|| err("the robot has no movable joints".into()))?;
    {
        let link_id =
            |h: MultibodyJointHandle, set: &MultibodyJointSet| set.get(h).map(|(_, id)| id);
        let mut disp_entries = Vec::new();
        for (ji, r) in joint_ref.iter().enumerate() {
            if let Some(r) = r {
                let id = link_id(r.handle, &physics.multibody_joints).expect("inserted");
                disp_entries.push((id, q_joint[ji]));
            }
        }
        let coupling = match (finger, mimic) {
            (Some(f), Some(m)) => {
                let mm = model.joints[m].mimic.as_ref().expect("is a mimic");
                Some(MultibodyDofCoupling {
                    link1: link_id(
                        joint_ref[f].expect("movable").handle,
                        &physics.multibody_joints,
                    )
                    .expect("inserted"),
                    dof1: 0,
                    axis1: 0,
                    link2: link_id(
                        joint_ref[m].expect("movable").handle,
                        &physics.multibody_joints,
                    )
                    .expect("inserted"),
                    dof2: 0,
                    axis2: 0,
                    coeff: mm.multiplier as f32,
                    offset: mm.offset as f32,
                })
            }
            _ => None,
        };
        let finger_ids: Vec<usize> = [finger, mimic]
            .iter()
            .flatten()
            .filter_map(|&f| {
                link_id(
                    joint_ref[f].expect("movable").handle,
                    &physics.multibody_joints,
                )
            })
            .collect();
        let (mb, _) = physics.multibody_joints.get_mut(any).expect("inserted");
        if let Some(c) = coupling {
            mb.add_dof_coupling(c);
        }
        let mut disp = vec![0.0f32; mb.ndofs()];
        for (id, v) in disp_entries {
            let a = mb.link(id).expect("link").assembly_id();
            disp[a] = v as f32;
        }
        for id in finger_ids {
            let a = mb.link(id).expect("link").assembly_id();
            mb.armature_mut()[a] = cfg.finger_armature_kg as f32;
        }
        mb.apply_displacements(&disp);
        mb.forward_kinematics(&physics.bodies, false);
        mb.update_rigid_bodies(&mut physics.bodies, false);
    }
    // Contact filter: joined bodies (already off through the joints) and
    // bodies overlapping in the start posture.
    let mut filter = RobotPairFilter::default();
    // (Shape tests, not `detect_collisions`: running the collision pipeline
    // before the first step leaves rapier 0.36's bodies out of the active
    // islands, so nothing would move.)
    for (i, &a) in handles.iter().enumerate() {
        for &b in &handles[i + 1..] {
            let touching = physics.bodies[a].colliders().iter().any(|&ca| {
                physics.bodies[b]
                    .colliders()
                    .iter()
                    .any(|&cb| intersects(&physics.colliders, ca, cb))
            });
            if touching {
                filter.disabled.push((a, b));
            }
        }
    }
    let finger_bodies = [finger, mimic]
        .iter()
        .flatten()
        .map(|&j| {
            let (b, body_from_link) = body_of[model.joints[j].child];
            FingerBody {
                body: handles[b],
                axis_in_body: body_from_link.rotation * model.joints[j].axis,
            }
        })
        .collect();
    let link_body = body_of.iter().map(|&(b, p)| (handles[b], p)).collect();
    Ok((
        SimRobot {
            link_body,
            arm,
            fingers,
            finger_colliders,
            finger_bodies,
        },
        filter,
    ))
}

fn intersects(colliders: &ColliderSet, a: ColliderHandle, b: ColliderHandle) -> bool {
    let (ca, cb) = (&colliders[a], &colliders[b]);
    rapier3d::parry::query::intersection_test(ca.position(), ca.shape(), cb.position(), cb.shape())
        .map(|i| i.intersecting)
        .unwrap_or(false)
}

impl SimWorld {
    /// Names of robot-link pairs, and robot links and other colliders, in
    /// contact now (for diagnosing motion failures).
    pub fn robot_contacts(&self) -> Vec<(String, String, f64)> {
        let name_of = |c: ColliderHandle| -> String {
            let Some(body) = self.physics.colliders[c].parent() else {
                return "?".into();
            };
            if let Some(l) = self.robot.link_body.iter().position(|(b, _)| *b == body) {
                return self.model.links[l].name.clone();
            }
            if c == self.table {
                return "table".into();
            }
            self.objects
                .iter()
                .find(|o| o.body == body)
                .map(|o| o.name.clone())
                .unwrap_or_else(|| "?".into())
        };
        let robot: Vec<RigidBodyHandle> = self.robot.link_body.iter().map(|(b, _)| *b).collect();
        let mut out = Vec::new();
        for pair in self.physics.narrow_phase.contact_pairs() {
            let f = pair.total_impulse_magnitude() as f64 / self.cfg.dt_s;
            if f <= 0.0 {
                continue;
            }
            let body = |c: ColliderHandle| self.physics.colliders[c].parent();
            let is_robot = |c| body(c).map(|b| robot.contains(&b)).unwrap_or(false);
            if is_robot(pair.collider1) || is_robot(pair.collider2) {
                out.push((name_of(pair.collider1), name_of(pair.collider2), f));
            }
        }
        out
    }
}
