//! Scenes: `scenes/*.toml` files that set out the table, the light, the
//! robot, the user's head and the objects (by name, at a pose or placed at
//! random with a seed, never overlapping).

use crate::assets::{parse_toml, ConfigError, ObjectDef, ObjectLibrary};
use crate::math::{pose_xyz_rpy, Pose};
use crate::rng::Rng;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// The scene that `demo` and the tests use when no file is named.
pub const PAPER_OBJECTS: &str = include_str!("../scenes/paper-objects.toml");
/// The study scene of the paper's Table I (embedded, the demo's default).
pub const PAPER_TABLE1: &str = include_str!("../scenes/paper-table1.toml");

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PoseDef {
    pub xyz: [f64; 3],
    /// Roll, pitch, yaw in degrees.
    #[serde(default)]
    pub rpy_deg: [f64; 3],
}

impl PoseDef {
    pub fn pose(&self) -> Pose {
        pose_xyz_rpy(self.xyz, self.rpy_deg.map(f64::to_radians))
    }
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TableDef {
    /// Centre of the top surface in the world (x, y).
    #[serde(default = "default_table_center")]
    pub center: [f64; 2],
    /// Length (x), width (y) and thickness (z).
    #[serde(default = "default_table_size")]
    pub size: [f64; 3],
    /// Height of the top surface (the robot base stands on z = 0 by default).
    #[serde(default)]
    pub top_z: f64,
    #[serde(default = "default_table_friction")]
    pub friction: f64,
    #[serde(default = "default_table_color")]
    pub color: [f32; 3],
}

fn default_table_center() -> [f64; 2] {
    [0.5, 0.0]
}
fn default_table_size() -> [f64; 3] {
    [1.2, 1.2, 0.05]
}
fn default_table_friction() -> f64 {
    0.5
}
fn default_table_color() -> [f32; 3] {
    [0.55, 0.42, 0.3]
}

impl Default for TableDef {
    fn default() -> Self {
        TableDef {
            center: default_table_center(),
            size: default_table_size(),
            top_z: 0.0,
            friction: default_table_friction(),
            color: default_table_color(),
        }
    }
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LightingDef {
    /// Direction the light travels, in the world.
    #[serde(default = "default_light_dir")]
    pub direction: [f64; 3],
    #[serde(default = "default_one")]
    pub intensity: f64,
    #[serde(default = "default_ambient")]
    pub ambient: f64,
}

fn default_light_dir() -> [f64; 3] {
    [0.3, 0.2, -1.0]
}
fn default_one() -> f64 {
    1.0
}
fn default_ambient() -> f64 {
    0.25
}

impl Default for LightingDef {
    fn default() -> Self {
        LightingDef {
            direction: default_light_dir(),
            intensity: 1.0,
            ambient: default_ambient(),
        }
    }
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RobotDef {
    /// A URDF file, relative to the scene file; the embedded Panda if absent.
    #[serde(default)]
    pub urdf: Option<PathBuf>,
    #[serde(default = "default_base")]
    pub base: PoseDef,
    /// Joint positions of the arm at the start (rad).
    #[serde(default = "default_home")]
    pub home: Vec<f64>,
}

fn default_base() -> PoseDef {
    PoseDef {
        xyz: [0.0; 3],
        rpy_deg: [0.0; 3],
    }
}
fn default_home() -> Vec<f64> {
    crate::robot::kinematics::PANDA_HOME.to_vec()
}

impl Default for RobotDef {
    fn default() -> Self {
        RobotDef {
            urdf: None,
            base: default_base(),
            home: default_home(),
        }
    }
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct UserDef {
    /// The head frame (x forward, y left, z up) in the world.
    #[serde(default = "default_head")]
    pub head: PoseDef,
}

fn default_head() -> PoseDef {
    // Seated across the table from the robot, looking down at it.
    PoseDef {
        xyz: [1.15, 0.0, 0.45],
        rpy_deg: [0.0, 20.0, 180.0],
    }
}

impl Default for UserDef {
    fn default() -> Self {
        UserDef {
            head: default_head(),
        }
    }
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlacementDef {
    #[serde(default)]
    pub seed: u64,
    /// Region (x/y min and max) for objects without a pose.
    #[serde(default = "default_region_min")]
    pub region_min: [f64; 2],
    #[serde(default = "default_region_max")]
    pub region_max: [f64; 2],
    /// Smallest gap between object footprints.
    #[serde(default = "default_gap")]
    pub min_gap: f64,
}

fn default_region_min() -> [f64; 2] {
    [0.35, -0.3]
}
fn default_region_max() -> [f64; 2] {
    [0.7, 0.3]
}
fn default_gap() -> f64 {
    0.02
}

impl Default for PlacementDef {
    fn default() -> Self {
        PlacementDef {
            seed: 0,
            region_min: default_region_min(),
            region_max: default_region_max(),
            min_gap: default_gap(),
        }
    }
}

/// One object in a scene: at `xy` (and `yaw_deg`), or placed at random.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObjectPlacement {
    pub name: String,
    #[serde(default)]
    pub xy: Option<[f64; 2]>,
    /// Yaw in degrees; random if the position is random and this is absent.
    #[serde(default)]
    pub yaw_deg: Option<f64>,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SceneFile {
    pub name: String,
    #[serde(default)]
    pub description: String,
    /// Extra object folders, relative to the scene file.
    #[serde(default)]
    pub object_dirs: Vec<PathBuf>,
    #[serde(default)]
    pub table: TableDef,
    #[serde(default)]
    pub lighting: LightingDef,
    #[serde(default)]
    pub robot: RobotDef,
    #[serde(default)]
    pub user: UserDef,
    #[serde(default)]
    pub placement: PlacementDef,
    #[serde(default)]
    pub objects: Vec<ObjectPlacement>,
}

/// An object at its resting pose on the table.
#[derive(Clone, Debug)]
pub struct PlacedObject {
    pub def: Arc<ObjectDef>,
    pub world_from_object: Pose,
}

/// A scene with every object resolved and placed.
#[derive(Clone, Debug)]
pub struct Scene {
    pub file: SceneFile,
    pub source: PathBuf,
    pub objects: Vec<PlacedObject>,
    pub world_from_base: Pose,
    pub urdf: Option<PathBuf>,
}

impl Scene {
    /// Reads and resolves a scene file.
    pub fn load(path: &Path, seed: Option<u64>) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_owned(),
            source,
        })?;
        Self::from_str(&text, path, seed)
    }

    /// The embedded paper-objects scene.
    pub fn paper_objects() -> Result<Self, ConfigError> {
        Self::from_str(PAPER_OBJECTS, Path::new("scenes/paper-objects.toml"), None)
    }

    /// Resolves scene text; `seed` overrides `placement.seed`.
    pub fn from_str(text: &str, path: &Path, seed: Option<u64>) -> Result<Self, ConfigError> {
        let mut file: SceneFile = parse_toml(text, path)?;
        if let Some(s) = seed {
            file.placement.seed = s;
        }
        let dir = path.parent().unwrap_or(Path::new("."));
        let mut lib = ObjectLibrary::builtin()?;
        for d in &file.object_dirs {
            lib.load_dir(&dir.join(d))?;
        }
        Self::resolve(file, path, &lib)
    }

    pub fn resolve(file: SceneFile, path: &Path, lib: &ObjectLibrary) -> Result<Self, ConfigError> {
        let bad = |m: String| ConfigError::invalid(path, m);
        let t = &file.table;
        if t.size.iter().any(|&s| !(s > 0.0 && s < 10.0)) {
            return Err(bad(format!(
                "table.size = {:?}: each must be in (0, 10) m",
                t.size
            )));
        }
        let within = |field: &str, v: f64, lo: f64, hi: f64| {
            if (lo..=hi).contains(&v) {
                Ok(())
            } else {
                Err(bad(format!("{field} = {v}: must be in [{lo}, {hi}]")))
            }
        };
        within("table.friction", t.friction, 0.0, 3.0)?;
        // The Panda reaches about 0.85 m from its base.
        let base_z = file.robot.base.xyz[2];
        if !(-1.0..=1.5).contains(&(t.top_z - base_z)) {
            return Err(bad(format!(
                "table.top_z = {} m: must be within 1 m below and 1.5 m above the robot's base (z = {base_z} m)",
                t.top_z
            )));
        }
        if t.color.iter().any(|v| !(0.0..=1.0).contains(v)) {
            return Err(bad(format!(
                "table.color = {:?}: each must be in [0, 1]",
                t.color
            )));
        }
        let l = &file.lighting;
        within("lighting.intensity", l.intensity, 0.0, 10.0)?;
        within("lighting.ambient", l.ambient, 0.0, 2.0)?;
        let norm2 = l.direction.iter().map(|v| v * v).sum::<f64>();
        if !(norm2.is_finite() && norm2 >= 1e-12) {
            return Err(bad(format!(
                "lighting.direction = {:?}: must not be zero",
                l.direction
            )));
        }
        let p = &file.placement;
        if !(p.region_min[0] < p.region_max[0] && p.region_min[1] < p.region_max[1]) {
            return Err(bad(
                "placement.region_min must be below placement.region_max".into(),
            ));
        }
        if p.min_gap.is_nan() || p.min_gap < 0.0 {
            return Err(bad(format!(
                "placement.min_gap = {}: must not be negative",
                p.min_gap
            )));
        }
        let half = [t.size[0] * 0.5, t.size[1] * 0.5];
        let on_table = |xy: [f64; 2]| {
            (xy[0] - t.center[0]).abs() <= half[0] && (xy[1] - t.center[1]).abs() <= half[1]
        };
        let mut rng = Rng::new(p.seed);
        let mut placed: Vec<(PlacedObject, Vec<[f64; 2]>)> = Vec::new();
        // Fixed poses first, so random ones avoid them.
        let order: Vec<usize> = (0..file.objects.len())
            .filter(|&i| file.objects[i].xy.is_some())
            .chain((0..file.objects.len()).filter(|&i| file.objects[i].xy.is_none()))
            .collect();
        let mut slots: Vec<Option<PlacedObject>> = vec![None; file.objects.len()];
        for i in order {
            let o = &file.objects[i];
            let def = lib.get(&o.name)?;
            let at = |xy: [f64; 2], yaw: f64| {
                pose_xyz_rpy([xy[0], xy[1], t.top_z + def.rest_height()], [0.0, 0.0, yaw])
            };
            let pose = match o.xy {
                Some(xy) => {
                    let pose = at(xy, o.yaw_deg.unwrap_or(0.0).to_radians());
                    let fp = footprint(&def, &pose);
                    if !fp.iter().all(|&q| on_table(q)) {
                        return Err(bad(format!(
                            "objects[{i}] `{}` at {xy:?} is not on the table",
                            o.name
                        )));
                    }
                    if let Some((other, _)) = placed
                        .iter()
                        .find(|(_, f)| polygons_closer_than(f, &fp, p.min_gap))
                    {
                        return Err(bad(format!(
                            "objects[{i}] `{}` at {xy:?} overlaps `{}` (or is within placement.min_gap = {} m)",
                            o.name, other.def.name, p.min_gap
                        )));
                    }
                    pose
                }
                None => {
                    let mut found = None;
                    for _ in 0..500 {
                        let xy = [
                            rng.range(p.region_min[0], p.region_max[0]),
                            rng.range(p.region_min[1], p.region_max[1]),
                        ];
                        let yaw = match o.yaw_deg {
                            Some(y) => y.to_radians(),
                            None => rng.range(-std::f64::consts::PI, std::f64::consts::PI),
                        };
                        let pose = at(xy, yaw);
                        let fp = footprint(&def, &pose);
                        if fp.iter().all(|&q| on_table(q))
                            && !placed
                                .iter()
                                .any(|(_, f)| polygons_closer_than(f, &fp, p.min_gap))
                        {
                            found = Some(pose);
                            break;
                        }
                    }
                    found.ok_or_else(|| {
                        bad(format!(
                            "objects[{i}] `{}`: no free spot in the placement region after 500 seeded tries; \
                             enlarge the region or use fewer objects",
                            o.name
                        ))
                    })?
                }
            };
            let po = PlacedObject {
                def: def.clone(),
                world_from_object: pose,
            };
            placed.push((po.clone(), footprint(&def, &pose)));
            slots[i] = Some(po);
        }
        let robot = &file.robot;
        Ok(Scene {
            objects: slots.into_iter().flatten().collect(),
            world_from_base: robot.base.pose(),
            urdf: robot
                .urdf
                .as_ref()
                .map(|u| path.parent().unwrap_or(Path::new(".")).join(u)),
            source: path.to_owned(),
            file,
        })
    }

    pub fn object(&self, name: &str) -> Option<(usize, &PlacedObject)> {
        self.objects
            .iter()
            .enumerate()
            .find(|(_, o)| o.def.name == name)
    }
}

/// Convex hull of the object's mesh projected on the table, in the world.
pub fn footprint(def: &ObjectDef, world_from_object: &Pose) -> Vec<[f64; 2]> {
    let pts: Vec<[f64; 2]> = def
        .mesh
        .positions
        .iter()
        .map(|p| {
            let w = world_from_object * p;
            [w.x, w.y]
        })
        .collect();
    convex_hull_2d(pts)
}

/// Andrew's monotone chain; counter-clockwise.
pub fn convex_hull_2d(mut pts: Vec<[f64; 2]>) -> Vec<[f64; 2]> {
    pts.sort_by(|a, b| a[0].total_cmp(&b[0]).then(a[1].total_cmp(&b[1])));
    pts.dedup();
    if pts.len() < 3 {
        return pts;
    }
    let cross = |o: [f64; 2], a: [f64; 2], b: [f64; 2]| {
        (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
    };
    let mut hull: Vec<[f64; 2]> = Vec::with_capacity(pts.len() * 2);
    for pass in 0..2 {
        let start = hull.len();
        let iter: Box<dyn Iterator<Item = &[f64; 2]>> = if pass == 0 {
            Box::new(pts.iter())
        } else {
            Box::new(pts.iter().rev())
        };
        for &p in iter {
            while hull.len() >= start + 2
                && cross(hull[hull.len() - 2], hull[hull.len() - 1], p) <= 0.0
            {
                hull.pop();
            }
            hull.push(p);
        }
        hull.pop();
    }
    hull
}

/// Whether two convex polygons are closer than `gap` (separating-axis test
/// with the gap added along every edge normal).
pub fn polygons_closer_than(a: &[[f64; 2]], b: &[[f64; 2]], gap: f64) -> bool {
    for poly in [a, b] {
        let n = poly.len();
        for i in 0..n {
            let (p, q) = (poly[i], poly[(i + 1) % n]);
            let (nx, ny) = (q[1] - p[1], p[0] - q[0]);
            let len = (nx * nx + ny * ny).sqrt();
            if len < 1e-12 {
                continue;
            }
            let proj = |s: &[[f64; 2]]| {
                s.iter()
                    .map(|v| (v[0] * nx + v[1] * ny) / len)
                    .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), x| {
                        (lo.min(x), hi.max(x))
                    })
            };
            let ((alo, ahi), (blo, bhi)) = (proj(a), proj(b));
            if alo > bhi + gap || blo > ahi + gap {
                return false;
            }
        }
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn paper_scene_has_the_twelve_objects_on_the_table() {
        let s = Scene::paper_objects().expect("embedded scene");
        assert_eq!(s.objects.len(), 12);
        for o in &s.objects {
            let z = o.world_from_object.translation.z - o.def.rest_height();
            assert!(z.abs() < 1e-9);
        }
    }

    #[test]
    fn overlapping_fixed_poses_are_rejected_with_both_names() {
        let text = "name='x'\n[[objects]]\nname='apple'\nxy=[0.5,0.0]\n[[objects]]\nname='orange'\nxy=[0.52,0.0]\n";
        let e = Scene::from_str(text, Path::new("s.toml"), None).expect_err("overlap");
        let m = e.to_string();
        assert!(
            m.contains("s.toml") && m.contains("orange") && m.contains("apple"),
            "{m}"
        );
    }

    #[test]
    fn random_placement_is_seeded_and_never_overlaps() {
        let text = "name='x'\n[placement]\nseed=4\n".to_owned()
            + &[
                "apple", "orange", "knife", "scissors", "toy", "mug", "pencil", "razor",
            ]
            .iter()
            .map(|n| format!("[[objects]]\nname='{n}'\n"))
            .collect::<String>();
        let a = Scene::from_str(&text, Path::new("s.toml"), None).expect("placed");
        let b = Scene::from_str(&text, Path::new("s.toml"), None).expect("placed");
        let c = Scene::from_str(&text, Path::new("s.toml"), Some(5)).expect("placed");
        let poses = |s: &Scene| {
            s.objects
                .iter()
                .map(|o| o.world_from_object.translation.vector)
                .collect::<Vec<_>>()
        };
        assert_eq!(poses(&a), poses(&b));
        assert_ne!(poses(&a), poses(&c));
        for (i, p) in a.objects.iter().enumerate() {
            for q in &a.objects[i + 1..] {
                let (fp, fq) = (
                    footprint(&p.def, &p.world_from_object),
                    footprint(&q.def, &q.world_from_object),
                );
                assert!(
                    !polygons_closer_than(&fp, &fq, 0.0),
                    "{} and {}",
                    p.def.name,
                    q.def.name
                );
            }
        }
    }

    #[test]
    fn bad_scenes_name_the_file_and_field() {
        let e = Scene::from_str("name='x'\n[table]\nsize=[1,1]\n", Path::new("t.toml"), None)
            .expect_err("short");
        assert!(
            e.to_string().contains("t.toml") && e.to_string().contains("size"),
            "{e}"
        );
        let e =
            Scene::from_str("name='x'\nbogus=1\n", Path::new("t.toml"), None).expect_err("unknown");
        assert!(e.to_string().contains("bogus"), "{e}");
        let e = Scene::from_str(
            "name='x'\n[[objects]]\nname='aple'\n",
            Path::new("t.toml"),
            None,
        )
        .expect_err("name");
        assert!(e.to_string().contains("apple"), "{e}");
        for (text, field) in [
            ("[table]\ntop_z=-5.0\n", "table.top_z"),
            ("[table]\ncolor=[0.5,2.0,0.1]\n", "table.color"),
            ("[lighting]\nintensity=-1.0\n", "lighting.intensity"),
            ("[lighting]\nambient=50.0\n", "lighting.ambient"),
            (
                "[lighting]\ndirection=[0.0,0.0,0.0]\n",
                "lighting.direction",
            ),
        ] {
            let e = Scene::from_str(&format!("name='x'\n{text}"), Path::new("t.toml"), None)
                .expect_err(field);
            assert!(
                e.to_string().contains(field) && e.to_string().contains("t.toml"),
                "{e}"
            );
        }
    }
}
