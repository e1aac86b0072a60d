//! Turns our geometry descriptions into rapier/parry shapes.

use crate::assets::{CollisionPart, ConvexShape};
use crate::math::convert::{pose_to_rapier, vec_to_rapier};
use crate::math::{pose_xyz_rpy, Pose};
use crate::robot::model::Shape;
use rapier3d::prelude::SharedShape;

/// parry's cylinders run along y; ours along z.
fn z_from_y() -> Pose {
    pose_xyz_rpy([0.0; 3], [std::f64::consts::FRAC_PI_2, 0.0, 0.0])
}

/// A convex object part: the shape and its pose in the object frame.
pub fn convex_part(part: &CollisionPart) -> Option<(Pose, SharedShape)> {
    let p = part.object_from_part;
    Some(match &part.shape {
        ConvexShape::Cuboid { half_extents: h } => {
            (p, SharedShape::cuboid(h.x as f32, h.y as f32, h.z as f32))
        }
        ConvexShape::Ball { radius } => (p, SharedShape::ball(*radius as f32)),
        ConvexShape::Capsule {
            radius,
            half_length,
        } => (
            p,
            SharedShape::capsule_z(*half_length as f32, *radius as f32),
        ),
        ConvexShape::Hull { points } => {
            let pts: Vec<_> = points.iter().map(|q| vec_to_rapier(&q.coords)).collect();
            (p, SharedShape::convex_hull(&pts)?)
        }
    })
}

/// A robot link shape, in the link frame (`link_from_shape` applied by the caller).
pub fn link_shape(shape: &Shape) -> Option<(Pose, SharedShape)> {
    Some(match shape {
        Shape::Box { size } => (
            Pose::identity(),
            SharedShape::cuboid(
                size.x as f32 * 0.5,
                size.y as f32 * 0.5,
                size.z as f32 * 0.5,
            ),
        ),
        Shape::Cylinder { radius, length } => (
            z_from_y(),
            SharedShape::cylinder(*length as f32 * 0.5, *radius as f32),
        ),
        Shape::Capsule { radius, length } => (
            Pose::identity(),
            SharedShape::capsule_z(*length as f32 * 0.5, *radius as f32),
        ),
        Shape::Sphere { radius } => (Pose::identity(), SharedShape::ball(*radius as f32)),
        Shape::ConvexHull { points } => {
            let pts: Vec<_> = points.iter().map(|q| vec_to_rapier(&q.coords)).collect();
            (Pose::identity(), SharedShape::convex_hull(&pts)?)
        }
    })
}

/// All of an object's convex parts as one compound shape (for queries).
pub fn object_compound(parts: &[CollisionPart]) -> Option<SharedShape> {
    let shapes: Vec<_> = parts
        .iter()
        .map(|p| convex_part(p).map(|(pose, s)| (pose_to_rapier(&pose), s)))
        .collect::<Option<_>>()?;
    Some(SharedShape::compound(shapes))
}
