//! What the cameras see of the simulated world: meshes for the table, the
//! objects and the robot's links at their current poses, and the cameras'
//! poses (the D435i on the hand, the scene camera on the head).

use super::gpu::Instance;
use super::{Camera, Intrinsics, Light};
use crate::assets::mesh::TriMesh;
use crate::assets::Material;
use crate::math::Pose;
use crate::robot::model::Shape;
use crate::scene::Scene;
use crate::sim::SimWorld;
use nalgebra::{Translation3, UnitQuaternion, Vector3};
use std::sync::Arc;

/// Id of the table in id images; objects are 1 + their index, robot links
/// start at `ROBOT_ID_BASE`.
pub const TABLE_ID: u32 = 1000;
pub const ROBOT_ID_BASE: u32 = 2000;

/// Meshes that do not change between frames, built once per world.
pub struct SceneMeshes {
    /// The table's mesh, pose in the world and colour.
    pub table: (Arc<TriMesh>, Pose, [f32; 3]),
    /// Per object, its mesh in the object frame.
    pub objects: Vec<Arc<TriMesh>>,
    /// Per robot link: its visual meshes in the link frame.
    pub links: Vec<Vec<(Arc<TriMesh>, [f32; 3])>>,
}

fn link_mesh(shape: &Shape) -> TriMesh {
    match shape {
        Shape::Box { size } => TriMesh::cuboid(*size),
        Shape::Cylinder { radius, length } => TriMesh::cylinder(*radius, *length, 24),
        Shape::Capsule { radius, length } => TriMesh::capsule(*radius, *length, 20, 12),
        Shape::Sphere { radius } => TriMesh::ellipsoid(Vector3::repeat(*radius), 20, 12),
        Shape::ConvexHull { points } => {
            let pts: Vec<_> = points
                .iter()
                .map(|p| rapier3d::math::Vector::new(p.x as f32, p.y as f32, p.z as f32))
                .collect();
            let (v, idx) = rapier3d::parry::transformation::convex_hull(&pts);
            let mut m = TriMesh::default();
            let centre = v.iter().fold(Vector3::zeros(), |a, p| {
                a + Vector3::new(p.x as f64, p.y as f64, p.z as f64)
            }) / v.len().max(1) as f64;
            for t in idx {
                let [a, mut b, mut c] = t.map(|i| {
                    let p = v[i as usize];
                    nalgebra::Point3::new(p.x as f64, p.y as f64, p.z as f64)
                });
                // Counter-clockwise seen from outside, as the renderer, which draws no
                // back faces, wants.
                let mut n = (b - a).cross(&(c - a));
                if n.dot(&(a.coords - centre)) < 0.0 {
                    std::mem::swap(&mut b, &mut c);
                    n = -n;
                }
                let n = n.try_normalize(1e-12).unwrap_or(Vector3::z());
                let base = m.positions.len() as u32;
                m.positions.extend([a, b, c]);
                m.normals.extend([n, n, n]);
                m.triangles.push([base, base + 1, base + 2]);
            }
            m
        }
    }
}

impl SceneMeshes {
    pub fn new(scene: &Scene, world: &SimWorld) -> Self {
        let t = &scene.file.table;
        let table = (
            Arc::new(TriMesh::cuboid(Vector3::from(t.size))),
            Pose::from_parts(
                Translation3::new(t.center[0], t.center[1], t.top_z - 0.5 * t.size[2]),
                UnitQuaternion::identity(),
            ),
            t.color,
        );
        let objects = world
            .objects
            .iter()
            .map(|o| Arc::new(o.def.mesh.clone()))
            .collect();
        let links = world
            .model
            .links
            .iter()
            .map(|l| {
                l.visual
                    .iter()
                    .map(|g| {
                        let mut m = TriMesh::default();
                        m.append(&link_mesh(&g.shape), &g.link_from_shape);
                        (Arc::new(m), [g.rgba[0], g.rgba[1], g.rgba[2]])
                    })
                    .collect()
            })
            .collect();
        SceneMeshes {
            table,
            objects,
            links,
        }
    }

    /// Every mesh at its pose in the world now.
    pub fn instances(&self, world: &SimWorld) -> Vec<Instance> {
        let mut out = vec![Instance {
            mesh: self.table.0.clone(),
            world_from_mesh: self.table.1,
            color: self.table.2,
            id: TABLE_ID,
            material: Material::Matte,
            texture_seed: 7,
        }];
        for (i, o) in world.objects.iter().enumerate() {
            out.push(Instance {
                mesh: self.objects[i].clone(),
                world_from_mesh: world.object_pose(i),
                color: o.def.color,
                id: 1 + i as u32,
                material: o.def.material,
                texture_seed: 101 + 37 * i as u32,
            });
        }
        for (l, meshes) in self.links.iter().enumerate() {
            let pose = world.link_pose(l);
            for (m, color) in meshes {
                out.push(Instance {
                    mesh: m.clone(),
                    world_from_mesh: pose,
                    color: *color,
                    id: ROBOT_ID_BASE + l as u32,
                    material: Material::Glossy,
                    texture_seed: 0,
                });
            }
        }
        out
    }
}

/// The D435i colour camera on the hand, at the link
/// `camera_color_optical_frame` (or the hand, if the robot has no camera).
pub fn hand_camera(world: &SimWorld) -> Camera {
    let m = &world.model;
    let link = m
        .link_index("camera_color_optical_frame")
        .or_else(|| m.link_index("panda_hand"))
        .unwrap_or(m.links.len() - 1);
    Camera {
        intrinsics: Intrinsics::d435i_color(),
        world_from_camera: world.link_pose(link),
    }
}

/// The D435i's depth origin (its left IR imager): 15 mm to the left of the
/// colour camera, 848x480 over 87 deg, as the raw (unaligned) depth stream.
pub fn hand_depth_camera(world: &SimWorld) -> Camera {
    let colour = hand_camera(world);
    Camera {
        intrinsics: Intrinsics::from_hfov(848, 480, 87.0),
        world_from_camera: colour.world_from_camera * Translation3::new(-0.015, 0.0, 0.0),
    }
}

/// The head's scene camera of `rig`, with the head where the scene puts it.
pub fn scene_camera(scene: &Scene, rig: &super::rig::Rig) -> Camera {
    Camera {
        intrinsics: rig.scene_intrinsics,
        world_from_camera: scene.file.user.head.pose() * rig.head_from_scene_camera,
    }
}

/// The material under instance id `id` (objects are ids 1..; the table, the robot and
/// nothing read as the default material), for the depth model.
pub fn material_of(world: &SimWorld, id: u32) -> crate::assets::Material {
    world
        .objects
        .get((id as usize).wrapping_sub(1))
        .map(|o| o.def.material)
        .unwrap_or_default()
}

pub fn light(scene: &Scene) -> Light {
    let l = &scene.file.lighting;
    Light {
        direction: l.direction,
        intensity: l.intensity,
        ambient: l.ambient,
    }
}

/// Fails if a camera sits inside the table or an object (a config mistake:
/// its image would be black).
pub fn check_camera_clear(
    scene: &Scene,
    world: &SimWorld,
    camera: &str,
    world_from_camera: &Pose,
) -> Result<(), String> {
    let p = world_from_camera.translation.vector;
    let t = &scene.file.table;
    let inside_table = (p.x - t.center[0]).abs() < 0.5 * t.size[0]
        && (p.y - t.center[1]).abs() < 0.5 * t.size[1]
        && p.z < t.top_z
        && p.z > t.top_z - t.size[2];
    if inside_table {
        return Err(format!(
            "{camera} at [{:.3}, {:.3}, {:.3}] is inside the table of {}",
            p.x,
            p.y,
            p.z,
            scene.source.display()
        ));
    }
    for (i, o) in world.objects.iter().enumerate() {
        let (lo, hi) = o.def.bounds();
        let local = world.object_pose(i).inverse() * nalgebra::Point3::from(p);
        if local.x > lo.x
            && local.y > lo.y
            && local.z > lo.z
            && local.x < hi.x
            && local.y < hi.y
            && local.z < hi.z
        {
            return Err(format!(
                "{camera} at [{:.3}, {:.3}, {:.3}] is inside object `{}`",
                p.x, p.y, p.z, o.name
            ));
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::model::RobotModel;
    use std::collections::HashMap;

    /// Why `mesh` is not closed and wound counter-clockwise seen from outside (each
    /// edge, found by its ends' positions, met once each way; every face turned the
    /// way its vertices' normals point; positive volume), or None.
    fn closed_and_outward(mesh: &TriMesh) -> Option<String> {
        let key = |i: u32| {
            let p = mesh.positions[i as usize];
            [p.x, p.y, p.z].map(|c| (c * 1e7).round() as i64)
        };
        let mut edges: HashMap<([i64; 3], [i64; 3]), i32> = HashMap::new();
        let mut volume = 0.0;
        for (f, t) in mesh.triangles.iter().enumerate() {
            let k = t.map(key);
            if k[0] == k[1] || k[1] == k[2] || k[2] == k[0] {
                continue;
            }
            for j in 0..3 {
                *edges.entry((k[j], k[(j + 1) % 3])).or_default() += 1;
            }
            let [a, b, c] = t.map(|i| mesh.positions[i as usize]);
            let n = (b - a).cross(&(c - a));
            volume += a.coords.dot(&n) / 6.0;
            let normals: Vector3<f64> = t.iter().map(|&i| mesh.normals[i as usize]).sum();
            if n.norm() > 1e-12 && n.dot(&normals) <= 0.0 {
                return Some(format!("face {f} turns against its normals"));
            }
        }
        if let Some(((a, b), n)) = edges
            .iter()
            .find(|(&(a, b), &n)| edges.get(&(b, a)).copied().unwrap_or(0) != n)
        {
            return Some(format!(
                "edge {a:?} -> {b:?} is met {n} times, its reverse not as often"
            ));
        }
        (volume <= 0.0).then(|| format!("volume {volume}"))
    }

    #[test]
    fn every_mesh_the_cameras_see_is_closed_and_wound_outward() {
        // The camera passes cull back faces: an open or inside-out mesh would show
        // holes. The check itself finds a turned face.
        let mut cube = TriMesh::cuboid(Vector3::new(0.1, 0.2, 0.3));
        assert!(closed_and_outward(&cube).is_none());
        cube.triangles[3].swap(1, 2);
        assert!(closed_and_outward(&cube).is_some());
        cube.triangles.remove(3);
        assert!(closed_and_outward(&cube).is_some());

        let lib = crate::assets::ObjectLibrary::builtin().expect("builtin objects");
        let mut checked = 0;
        for o in lib.iter() {
            assert_eq!(closed_and_outward(&o.mesh), None, "object {}", o.name);
            checked += 1;
        }
        let model = RobotModel::panda();
        for l in &model.links {
            for g in &l.visual {
                assert_eq!(
                    closed_and_outward(&link_mesh(&g.shape)),
                    None,
                    "link {}",
                    l.name
                );
                checked += 1;
            }
        }
        assert!(checked > 40, "{checked} meshes");
        // The convex hulls a URDF's mesh files become.
        let points = vec![
            nalgebra::Point3::new(0.0, 0.0, 0.0),
            nalgebra::Point3::new(0.1, 0.0, 0.0),
            nalgebra::Point3::new(0.0, 0.1, 0.0),
            nalgebra::Point3::new(0.0, 0.0, 0.1),
            nalgebra::Point3::new(0.05, 0.05, 0.05),
        ];
        assert_eq!(
            closed_and_outward(&link_mesh(&Shape::ConvexHull { points })),
            None
        );
    }
}
