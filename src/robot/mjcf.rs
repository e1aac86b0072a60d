//! The robot description as a MuJoCo MJCF model, for protocol-level simulators of the
//! real arm: franka-sim (the Franka network protocol served from MuJoCo) loads an arm
//! model from `$FR3_MJCF`, and without network access it has no other. `gazegrasp
//! export-mjcf` writes ours, so the FCI driver can be tested against that server with
//! the same kinematics and inertia the twin uses.
//!
//! The arm's movable joints become hinges (or slides) with their limits; joints past
//! `arm_joints` movable ones (the fingers) are welded at their lower limit, because the
//! simulator drives only the arm and serves the gripper through its own protocol.
//! Collision shapes become geoms, named `LINK_collision` for the first of each link.

use super::model::{JointKind, RobotModel, Shape};
use crate::math::Pose;
use std::fmt::Write;

/// Joint damping (Nm s/rad) and rotor armature (kg m^2) written for every arm joint.
/// franka-sim's position servo applies its damping (up to 450 Nm s/rad) explicitly at a
/// 1 ms step, which is stable only above about 0.23 kg m^2 of inertia per joint; our
/// URDF's light links are far below that about the vertical axes (joints 1 and 3 then
/// limit-cycle at 0.4 rad/s), so the armature carries it. The damping is franka-sim's
/// calibrated FR3 default.
const DAMPING: f64 = 5.0;
const ARMATURE: f64 = 0.5;

fn pos_quat(p: &Pose) -> String {
    let t = p.translation.vector;
    let q = p.rotation.quaternion();
    format!(
        "pos=\"{:.6} {:.6} {:.6}\" quat=\"{:.9} {:.9} {:.9} {:.9}\"",
        t.x, t.y, t.z, q.w, q.i, q.j, q.k
    )
}

/// MJCF text of `model`, keeping its first `arm_joints` movable joints movable.
pub fn to_mjcf(model: &RobotModel, arm_joints: usize) -> String {
    let mut movable_seen = 0;
    let mut keep_movable = vec![false; model.joints.len()];
    for (i, j) in model.joints.iter().enumerate() {
        if j.is_movable() && movable_seen < arm_joints {
            keep_movable[i] = true;
            movable_seen += 1;
        }
    }
    let mut out = String::new();
    let _ = writeln!(
        out,
        "<mujoco model=\"{}\">\n  <!-- Written by gazegrasp export-mjcf from {} -->\n  \
         <compiler angle=\"radian\" autolimits=\"true\"/>\n  \
         <option integrator=\"implicitfast\"/>\n  <worldbody>",
        model.name,
        model.source.display()
    );
    let roots: Vec<usize> = (0..model.links.len())
        .filter(|&l| model.links[l].parent_joint.is_none())
        .collect();
    for root in roots {
        write_body(model, root, None, &keep_movable, 2, &mut out);
    }
    out.push_str("  </worldbody>\n</mujoco>\n");
    out
}

fn write_body(
    model: &RobotModel,
    link: usize,
    via: Option<usize>,
    keep_movable: &[bool],
    indent: usize,
    out: &mut String,
) {
    let pad = "  ".repeat(indent);
    let l = &model.links[link];
    let placement = match via {
        Some(j) => {
            let joint = &model.joints[j];
            let mut origin = joint.origin;
            // A welded movable joint sits at its lower limit (or zero if unlimited).
            if joint.is_movable() && !keep_movable[j] {
                let (lo, _) = joint.limits();
                let q = if lo.is_finite() { lo } else { 0.0 };
                let axis = nalgebra::Unit::new_normalize(joint.axis);
                let motion = match joint.kind {
                    JointKind::Prismatic { .. } => {
                        Pose::translation(axis.x * q, axis.y * q, axis.z * q)
                    }
                    _ => Pose::from_parts(
                        nalgebra::Translation3::identity(),
                        nalgebra::UnitQuaternion::from_axis_angle(&axis, q),
                    ),
                };
                origin *= motion;
            }
            pos_quat(&origin)
        }
        None => "pos=\"0 0 0\"".to_owned(),
    };
    let _ = writeln!(out, "{pad}<body name=\"{}\" {placement}>", l.name);
    if let Some(j) = via.filter(|&j| keep_movable[j]) {
        let joint = &model.joints[j];
        let kind = match joint.kind {
            JointKind::Prismatic { .. } => "slide",
            _ => "hinge",
        };
        let a = joint.axis;
        let range = match joint.kind {
            JointKind::Revolute { lower, upper } | JointKind::Prismatic { lower, upper } => {
                format!(" range=\"{lower:.6} {upper:.6}\"")
            }
            _ => String::new(),
        };
        let _ = writeln!(
            out,
            "{pad}  <joint name=\"{}\" type=\"{kind}\" axis=\"{:.6} {:.6} {:.6}\"{range} \
             damping=\"{DAMPING}\" armature=\"{ARMATURE}\"/>",
            joint.name, a.x, a.y, a.z
        );
    }
    if let Some(i) = &l.inertial {
        let d = i.inertia_diag;
        // MuJoCo refuses zero or degenerate inertia; keep a floor.
        let (m, fl) = (i.mass_kg.max(1e-4), 1e-6);
        let _ = writeln!(
            out,
            "{pad}  <inertial {} mass=\"{m:.6}\" diaginertia=\"{:.9} {:.9} {:.9}\"/>",
            pos_quat(&i.link_from_com),
            d.x.max(fl),
            d.y.max(fl),
            d.z.max(fl)
        );
    }
    for (k, g) in l.collision.iter().enumerate() {
        let (kind, size) = match &g.shape {
            Shape::Box { size } => (
                "box",
                format!(
                    "{:.6} {:.6} {:.6}",
                    size.x / 2.0,
                    size.y / 2.0,
                    size.z / 2.0
                ),
            ),
            Shape::Cylinder { radius, length } => {
                ("cylinder", format!("{radius:.6} {:.6}", length / 2.0))
            }
            Shape::Capsule { radius, length } => {
                ("capsule", format!("{radius:.6} {:.6}", length / 2.0))
            }
            Shape::Sphere { radius } => ("sphere", format!("{radius:.6}")),
            // Hulls would need a mesh asset; the simulator does not need them.
            Shape::ConvexHull { .. } => continue,
        };
        let name = if k == 0 {
            format!(" name=\"{}_collision\"", l.name)
        } else {
            String::new()
        };
        let [r, gr, b, a] = g.rgba;
        let _ = writeln!(
            out,
            "{pad}  <geom{name} type=\"{kind}\" size=\"{size}\" {} rgba=\"{r} {gr} {b} {a}\"/>",
            pos_quat(&g.link_from_shape)
        );
    }
    for (j, joint) in model.joints.iter().enumerate() {
        if joint.parent == link {
            write_body(model, joint.child, Some(j), keep_movable, indent + 1, out);
        }
    }
    let _ = writeln!(out, "{pad}</body>");
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn panda_mjcf_has_seven_hinges_and_welded_fingers() {
        let text = to_mjcf(&RobotModel::panda(), 7);
        assert_eq!(text.matches("type=\"hinge\"").count(), 7, "{text}");
        assert!(!text.contains("type=\"slide\""));
        for i in 1..=7 {
            assert!(text.contains(&format!("<joint name=\"panda_joint{i}\"")));
        }
        assert!(text.contains("<body name=\"panda_link8\""));
        assert!(text.contains("name=\"panda_link1_collision\""));
        assert!(text.contains("range=\"-2.897300 2.897300\""));
        // Balanced elements.
        assert_eq!(
            text.matches("<body ").count(),
            text.matches("</body>").count()
        );
        // Joint 1 sits 0.333 m above the base, as in the URDF.
        assert!(text.contains("<body name=\"panda_link1\" pos=\"0.000000 0.000000 0.333000\""));
    }
}
