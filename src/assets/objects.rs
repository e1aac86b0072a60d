use super::mesh::{convex_decomposition, cylinder_outline, signed_area, TriMesh};
use super::{parse_toml, ConfigError};
use crate::math::{pose_xyz_rpy, Pose};
use nalgebra::{Point3, Vector3};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

/// Where an object stands with respect to the grasp detector's training set.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Category {
    /// In the paper's study and in the training set.
    Seen,
    /// In the study, similar to training objects, never trained on.
    Familiar,
    /// In the study, unlike anything trained on.
    Unseen,
    /// Only in the training set.
    Training,
}

impl Category {
    pub const ALL: [Category; 4] = [
        Category::Seen,
        Category::Familiar,
        Category::Unseen,
        Category::Training,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            Category::Seen => "seen",
            Category::Familiar => "familiar",
            Category::Unseen => "unseen",
            Category::Training => "training",
        }
    }
}

/// Surface appearance, used by the renderer and the depth model.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Material {
    #[default]
    Matte,
    Glossy,
    /// Very dark: a stereo depth camera loses it.
    Dark,
    /// Transparent: no depth.
    Transparent,
}

/// An axis in the object frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Axis {
    X,
    Y,
    #[default]
    Z,
}

impl Axis {
    /// Rotation taking local z onto this axis.
    fn rotation_from_z(self) -> Pose {
        use std::f64::consts::FRAC_PI_2;
        match self {
            Axis::X => pose_xyz_rpy([0.0; 3], [0.0, FRAC_PI_2, 0.0]),
            Axis::Y => pose_xyz_rpy([0.0; 3], [-FRAC_PI_2, 0.0, 0.0]),
            Axis::Z => Pose::identity(),
        }
    }
}

/// A parametric shape, in metres, in the object frame.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum ShapeDef {
    /// Centred on the origin.
    Box {
        size: [f64; 3],
    },
    Sphere {
        radius: f64,
    },
    Ellipsoid {
        radii: [f64; 3],
    },
    /// Centred on the origin along `axis`.
    Cylinder {
        radius: f64,
        length: f64,
        #[serde(default)]
        axis: Axis,
        #[serde(default = "default_segments")]
        segments: usize,
    },
    /// Centred on the origin along `axis`; `length` excludes the caps.
    Capsule {
        radius: f64,
        length: f64,
        #[serde(default)]
        axis: Axis,
    },
    /// A (possibly concave) outline in the xy plane extruded from z = 0 to
    /// `height`; its collision shape is a convex decomposition.
    Extrusion {
        outline: Vec<[f64; 2]>,
        height: f64,
    },
    /// Convex parts placed in the object frame (a union).
    Compound {
        parts: Vec<Part>,
    },
}

fn default_segments() -> usize {
    24
}

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Part {
    pub shape: ShapeDef,
    #[serde(default)]
    pub offset: [f64; 3],
    /// Roll, pitch, yaw in degrees.
    #[serde(default)]
    pub rpy_deg: [f64; 3],
}

/// A convex collision primitive.
#[derive(Clone, Debug)]
pub enum ConvexShape {
    Cuboid {
        half_extents: Vector3<f64>,
    },
    Ball {
        radius: f64,
    },
    /// Along local z.
    Capsule {
        radius: f64,
        half_length: f64,
    },
    Hull {
        points: Vec<Point3<f64>>,
    },
}

#[derive(Clone, Debug)]
pub struct CollisionPart {
    pub object_from_part: Pose,
    pub shape: ConvexShape,
    pub volume_m3: f64,
}

/// An object as written in its file.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct ObjectFile {
    name: String,
    category: Category,
    #[serde(default)]
    description: String,
    mass_kg: f64,
    #[serde(default = "default_friction")]
    friction: f64,
    /// Linear RGB in [0, 1].
    color: [f32; 3],
    #[serde(default)]
    material: Material,
    shape: ShapeDef,
}

fn default_friction() -> f64 {
    0.8
}

/// A checked object with its generated geometry. The object frame is the
/// shape's frame; the object rests on its lowest point.
#[derive(Clone, Debug)]
pub struct ObjectDef {
    pub name: String,
    pub category: Category,
    pub description: String,
    pub mass_kg: f64,
    pub friction: f64,
    pub color: [f32; 3],
    pub material: Material,
    pub shape: ShapeDef,
    pub mesh: TriMesh,
    pub collision: Vec<CollisionPart>,
    /// Where it came from (a file path, or `builtin:NAME`).
    pub source: PathBuf,
}

impl ObjectDef {
    pub fn from_toml(text: &str, path: &Path) -> Result<Self, ConfigError> {
        let f: ObjectFile = parse_toml(text, path)?;
        let bad = |m: String| ConfigError::invalid(path, m);
        if f.name.is_empty()
            || !f
                .name
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '_' || c == '-')
        {
            return Err(bad(format!(
                "name `{}`: use letters, digits, `_` and `-` only",
                f.name
            )));
        }
        if !(f.mass_kg > 0.0 && f.mass_kg < 50.0) {
            return Err(bad(format!("mass_kg = {}: must be in (0, 50)", f.mass_kg)));
        }
        if !(f.friction >= 0.0 && f.friction <= 3.0) {
            return Err(bad(format!("friction = {}: must be in [0, 3]", f.friction)));
        }
        if f.color.iter().any(|c| !(0.0..=1.0).contains(c)) {
            return Err(bad(format!(
                "color = {:?}: components must be in [0, 1]",
                f.color
            )));
        }
        let mut mesh = TriMesh::default();
        let mut collision = Vec::new();
        generate(
            &f.shape,
            &Pose::identity(),
            &mut mesh,
            &mut collision,
            "shape",
            false,
        )
        .map_err(bad)?;
        Ok(ObjectDef {
            name: f.name,
            category: f.category,
            description: f.description,
            mass_kg: f.mass_kg,
            friction: f.friction,
            color: f.color,
            material: f.material,
            shape: f.shape,
            mesh,
            collision,
            source: path.to_owned(),
        })
    }

    /// Total volume of the collision parts.
    pub fn volume_m3(&self) -> f64 {
        self.collision.iter().map(|p| p.volume_m3).sum()
    }

    /// Height of the object frame's origin above the surface it rests on.
    pub fn rest_height(&self) -> f64 {
        -self.mesh.min_z()
    }

    /// Axis-aligned bounds of the mesh in the object frame.
    pub fn bounds(&self) -> (Point3<f64>, Point3<f64>) {
        let mut lo = Point3::new(f64::INFINITY, f64::INFINITY, f64::INFINITY);
        let mut hi = -lo;
        for p in &self.mesh.positions {
            lo = lo.inf(p);
            hi = hi.sup(p);
        }
        (lo, hi)
    }
}

fn positive(field: &str, v: f64) -> Result<f64, String> {
    if v > 0.0 && v.is_finite() && v < 5.0 {
        Ok(v)
    } else {
        Err(format!("{field} = {v}: must be positive and below 5 m"))
    }
}

/// A convex polygon (counter-clockwise) cut into pieces of at most four corners: quads
/// fanned from its first corner, and a last triangle where the count is odd. parry's
/// contacts take at most four corners of a face (the first four, in its
/// `PolygonalFeatureMap` for convex polyhedra), so a prism whose end has more stood on a
/// sliver of it: a standing cylinder rocked and walked across the table by itself and a
/// tall one fell over, untouched.
/// Corners where the outline runs straight on (a convex piece of a decomposition may
/// have them) are dropped first, so that no piece is flat.
fn prism_pieces(poly: &[[f64; 2]]) -> Vec<Vec<[f64; 2]>> {
    let n = poly.len();
    let poly: Vec<[f64; 2]> = (0..n)
        .filter(|&i| {
            let (a, b, c) = (poly[(i + n - 1) % n], poly[i], poly[(i + 1) % n]);
            let cross = (b[0] - a[0]) * (c[1] - b[1]) - (b[1] - a[1]) * (c[0] - b[0]);
            let scale = (b[0] - a[0]).hypot(b[1] - a[1]) * (c[0] - b[0]).hypot(c[1] - b[1]);
            cross.abs() > 1e-9 * scale
        })
        .map(|i| poly[i])
        .collect();
    if poly.len() <= 4 {
        return vec![poly];
    }
    let mut pieces = Vec::new();
    let mut i = 1;
    while i + 1 < poly.len() {
        let end = (i + 3).min(poly.len());
        let mut piece = vec![poly[0]];
        piece.extend_from_slice(&poly[i..end]);
        pieces.push(piece);
        i = end - 1;
    }
    pieces
}

/// The corners of the prism over `poly` from `z0` to `z1`.
fn prism_points(poly: &[[f64; 2]], z0: f64, z1: f64) -> Vec<Point3<f64>> {
    poly.iter()
        .flat_map(|p| [Point3::new(p[0], p[1], z0), Point3::new(p[0], p[1], z1)])
        .collect()
}

/// Adds the shape's mesh and collision parts, transformed by `object_from_shape`.
fn generate(
    shape: &ShapeDef,
    object_from_shape: &Pose,
    mesh: &mut TriMesh,
    parts: &mut Vec<CollisionPart>,
    field: &str,
    nested: bool,
) -> Result<(), String> {
    use std::f64::consts::PI;
    let mut add = |m: TriMesh, local: Pose, shape: ConvexShape, volume: f64| {
        mesh.append(&m, &(object_from_shape * local));
        parts.push(CollisionPart {
            object_from_part: object_from_shape * local,
            shape,
            volume_m3: volume,
        });
    };
    match shape {
        ShapeDef::Box { size } => {
            let s = Vector3::new(
                positive(&format!("{field}.size[0]"), size[0])?,
                positive(&format!("{field}.size[1]"), size[1])?,
                positive(&format!("{field}.size[2]"), size[2])?,
            );
            add(
                TriMesh::cuboid(s),
                Pose::identity(),
                ConvexShape::Cuboid {
                    half_extents: s * 0.5,
                },
                s.x * s.y * s.z,
            );
        }
        ShapeDef::Sphere { radius } => {
            let r = positive(&format!("{field}.radius"), *radius)?;
            add(
                TriMesh::ellipsoid(Vector3::repeat(r), 24, 16),
                Pose::identity(),
                ConvexShape::Ball { radius: r },
                4.0 / 3.0 * PI * r * r * r,
            );
        }
        ShapeDef::Ellipsoid { radii } => {
            let r = Vector3::new(
                positive(&format!("{field}.radii[0]"), radii[0])?,
                positive(&format!("{field}.radii[1]"), radii[1])?,
                positive(&format!("{field}.radii[2]"), radii[2])?,
            );
            let m = TriMesh::ellipsoid(r, 24, 16);
            let hull = ConvexShape::Hull {
                points: m.positions.clone(),
            };
            add(m, Pose::identity(), hull, 4.0 / 3.0 * PI * r.x * r.y * r.z);
        }
        ShapeDef::Cylinder {
            radius,
            length,
            axis,
            segments,
        } => {
            let r = positive(&format!("{field}.radius"), *radius)?;
            let l = positive(&format!("{field}.length"), *length)?;
            if !(6..=128).contains(segments) {
                return Err(format!("{field}.segments = {segments}: must be in 6..=128"));
            }
            // The collision shape is the prism itself, so a hexagonal pencil
            // lies on a face instead of rolling. Standing (its axis within 26 degrees
            // of the object's z, a compound's part turned as placed), it is cut in
            // quadrilateral pieces (see `prism_pieces`), so that it stands on its
            // whole end. Lying, it is one hull: the pieces' cuts meet the side edges
            // the fingers squeeze, and a lying pencil's edges split that way let the
            // closing fingers through.
            let m = TriMesh::cylinder(r, l, *segments);
            let local = axis.rotation_from_z();
            mesh.append(&m, &(object_from_shape * local));
            let outline = cylinder_outline(r, *segments);
            let along = (object_from_shape * local).rotation * Vector3::z();
            let pieces = if along.z.abs() > 0.9 {
                prism_pieces(&outline)
            } else {
                vec![outline]
            };
            for piece in pieces {
                parts.push(CollisionPart {
                    object_from_part: object_from_shape * local,
                    volume_m3: signed_area(&piece) * l,
                    shape: ConvexShape::Hull {
                        points: prism_points(&piece, -0.5 * l, 0.5 * l),
                    },
                });
            }
        }
        ShapeDef::Capsule {
            radius,
            length,
            axis,
        } => {
            let r = positive(&format!("{field}.radius"), *radius)?;
            let l = positive(&format!("{field}.length"), *length)?;
            add(
                TriMesh::capsule(r, l, 20, 12),
                axis.rotation_from_z(),
                ConvexShape::Capsule {
                    radius: r,
                    half_length: 0.5 * l,
                },
                PI * r * r * l + 4.0 / 3.0 * PI * r * r * r,
            );
        }
        ShapeDef::Extrusion { outline, height } => {
            let h = positive(&format!("{field}.height"), *height)?;
            // The decomposition's time grows as the cube of the points (5000 took minutes).
            if !(3..=256).contains(&outline.len()) {
                return Err(format!(
                    "{field}.outline: needs 3 to 256 points, got {}",
                    outline.len()
                ));
            }
            let mut poly = outline.clone();
            if signed_area(&poly) < 0.0 {
                poly.reverse();
            }
            if self_intersects(&poly) {
                return Err(format!(
                    "{field}.outline: edges cross; the outline must be a simple polygon"
                ));
            }
            if signed_area(&poly).abs() < 1e-8 {
                return Err(format!("{field}.outline: encloses no area"));
            }
            let m = TriMesh::extrusion(&poly, h);
            mesh.append(&m, object_from_shape);
            for piece in convex_decomposition(&poly) {
                let pts: Vec<[f64; 2]> = piece.iter().map(|&i| poly[i]).collect();
                for quad in prism_pieces(&pts) {
                    parts.push(CollisionPart {
                        object_from_part: *object_from_shape,
                        volume_m3: signed_area(&quad) * h,
                        shape: ConvexShape::Hull {
                            points: prism_points(&quad, 0.0, h),
                        },
                    });
                }
            }
        }
        ShapeDef::Compound { parts: list } => {
            if nested {
                return Err(format!(
                    "{field}: a compound cannot contain another compound"
                ));
            }
            if list.is_empty() || list.len() > 64 {
                return Err(format!(
                    "{field}.parts: needs 1 to 64 parts, got {}",
                    list.len()
                ));
            }
            for (i, p) in list.iter().enumerate() {
                let r = p.rpy_deg.map(f64::to_radians);
                let local = pose_xyz_rpy(p.offset, r);
                generate(
                    &p.shape,
                    &(object_from_shape * local),
                    mesh,
                    parts,
                    &format!("{field}.parts[{i}].shape"),
                    true,
                )?;
            }
        }
    }
    Ok(())
}

fn self_intersects(poly: &[[f64; 2]]) -> bool {
    let n = poly.len();
    let seg = |i: usize| (poly[i], poly[(i + 1) % n]);
    let orient = |a: [f64; 2], b: [f64; 2], c: [f64; 2]| {
        ((b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0])).signum()
    };
    for i in 0..n {
        for j in (i + 1)..n {
            if j == i + 1 || (i == 0 && j == n - 1) {
                continue;
            }
            let ((a, b), (c, d)) = (seg(i), seg(j));
            if orient(a, b, c) * orient(a, b, d) < 0.0 && orient(c, d, a) * orient(c, d, b) < 0.0 {
                return true;
            }
        }
    }
    false
}

/// The shipped objects as `(name, file text)`, embedded from `assets/objects/NAME.toml`.
macro_rules! embedded_objects {
    ($($name:literal),* $(,)?) => {
        &[$(($name, include_str!(concat!("../../assets/objects/", $name, ".toml")))),*]
    };
}

/// The objects shipped with gazegrasp, embedded so the binary runs anywhere: the paper's
/// twelve study objects, the training objects, and (from 2026-12-21) the extra training
/// objects, more shapes for the grasp detector to learn from.
const BUILTIN: &[(&str, &str)] = embedded_objects![
    "apple",
    "mouse",
    "remote_control",
    "pencil",
    "orange",
    "staples_box",
    "knife",
    "screwdriver",
    "scissors",
    "toothpaste_box",
    "razor",
    "toy",
    "mug",
    "bottle",
    "soda_can",
    "cube",
    "soap_bar",
    "sponge",
    "banana",
    "lemon",
    "tennis_ball",
    "marker",
    "spoon",
    "wrench",
    "glue_stick",
    "tape_roll",
    "battery",
    "brush",
    "cucumber",
    "egg",
    "eraser",
    "flashlight",
    "food_tin",
    "fork",
    "hammer",
    "jenga_block",
    "key",
    "l_bracket",
    "matchbox",
    "paper_cup",
    "pill_bottle",
    "plum",
    "ruler",
    "spatula",
    "spray_can",
    "star",
    "toothbrush",
    "usb_stick",
    "hand_mirror",
    "set_square",
    "coaster",
    "garden_trowel",
    "pancake_turner",
];

/// Object definitions by name.
#[derive(Clone, Debug, Default)]
pub struct ObjectLibrary {
    objects: BTreeMap<String, Arc<ObjectDef>>,
}

impl ObjectLibrary {
    /// The shipped objects.
    pub fn builtin() -> Result<Self, ConfigError> {
        let mut lib = ObjectLibrary::default();
        for (name, text) in BUILTIN {
            let path = PathBuf::from(format!("assets/objects/{name}.toml"));
            let def = ObjectDef::from_toml(text, &path)?;
            if def.name != *name {
                return Err(ConfigError::invalid(
                    path,
                    format!("name `{}` differs from the file name", def.name),
                ));
            }
            lib.insert(def)?;
        }
        Ok(lib)
    }

    fn insert(&mut self, def: ObjectDef) -> Result<(), ConfigError> {
        if let Some(old) = self.objects.get(&def.name) {
            return Err(ConfigError::invalid(
                &def.source,
                format!(
                    "object `{}` is already defined in {}",
                    def.name,
                    old.source.display()
                ),
            ));
        }
        self.objects.insert(def.name.clone(), Arc::new(def));
        Ok(())
    }

    /// Adds every `*.toml` in `dir` (in name order).
    pub fn load_dir(&mut self, dir: &Path) -> Result<usize, ConfigError> {
        let read = |source| ConfigError::Read {
            path: dir.to_owned(),
            source,
        };
        let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
            .map_err(read)?
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().map(|e| e == "toml").unwrap_or(false))
            .collect();
        files.sort();
        for f in &files {
            let text = std::fs::read_to_string(f).map_err(|source| ConfigError::Read {
                path: f.clone(),
                source,
            })?;
            self.insert(ObjectDef::from_toml(&text, f)?)?;
        }
        Ok(files.len())
    }

    pub fn get(&self, name: &str) -> Result<Arc<ObjectDef>, ConfigError> {
        self.objects
            .get(name)
            .cloned()
            .ok_or_else(|| ConfigError::UnknownObject {
                name: name.to_owned(),
                known: self.objects.keys().cloned().collect(),
            })
    }

    pub fn iter(&self) -> impl Iterator<Item = &Arc<ObjectDef>> {
        self.objects.values()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtin_objects_load_with_sane_sizes() {
        let lib = ObjectLibrary::builtin().expect("builtin objects are valid");
        let count = |c| lib.iter().filter(|o| o.category == c).count();
        assert_eq!(count(Category::Seen), 4);
        assert_eq!(count(Category::Familiar), 4);
        assert_eq!(count(Category::Unseen), 4);
        assert!(count(Category::Training) >= 12);
        for o in lib.iter() {
            let (lo, hi) = o.bounds();
            let ext = hi - lo;
            assert!(ext.max() < 0.3 && ext.min() > 0.003, "{}: {ext:?}", o.name);
            assert!(!o.collision.is_empty() && o.volume_m3() > 0.0);
            let density = o.mass_kg / o.volume_m3();
            assert!(
                (30.0..8000.0).contains(&density),
                "{}: density {density}",
                o.name
            );
        }
        let apple = lib.get("apple").expect("apple");
        let (lo, hi) = apple.bounds();
        assert!((0.07..=0.085).contains(&(hi.x - lo.x)));
        let pencil = lib.get("pencil").expect("pencil");
        let (lo, hi) = pencil.bounds();
        assert!(((hi - lo).max() - 0.175).abs() < 0.002);
    }

    #[test]
    fn prism_ends_are_cut_in_pieces_of_at_most_four_corners() {
        for n in 3..=13 {
            let poly = cylinder_outline(0.02, n);
            let pieces = prism_pieces(&poly);
            assert!(
                pieces.iter().all(|p| (3..=4).contains(&p.len())),
                "{n}: {pieces:?}"
            );
            assert!(
                pieces.iter().all(|p| signed_area(p) > 0.0),
                "{n}: clockwise piece"
            );
            let sum: f64 = pieces.iter().map(|p| signed_area(p)).sum();
            assert!((sum - signed_area(&poly)).abs() < 1e-12, "{n}: {sum}");
        }
        // Straight-on corners (a T's bar meets its stem on one line) give no flat piece.
        let bar = [
            [0.04, 0.03],
            [0.04, 0.04],
            [-0.02, 0.04],
            [-0.02, 0.03],
            [0.0, 0.03],
            [0.02, 0.03],
        ];
        let pieces = prism_pieces(&bar);
        assert!(pieces.iter().all(|p| signed_area(p) > 1e-6), "{pieces:?}");
        let t = "name='t'\ncategory='training'\nmass_kg=0.05\ncolor=[1,1,1]\nshape={kind='extrusion', height=0.01, outline=[[0.0,0.03],[0.0,0.0],[0.02,0.0],[0.02,0.03],[0.04,0.03],[0.04,0.04],[-0.02,0.04],[-0.02,0.03]]}\n";
        let def = ObjectDef::from_toml(t, Path::new("t.toml")).expect("a T");
        assert!(
            def.collision.iter().all(|p| p.volume_m3 > 1e-8),
            "{:?}",
            def.collision
        );
        assert!((def.volume_m3() - (0.02 * 0.03 + 0.06 * 0.01) * 0.01).abs() < 1e-12);
        let lib = ObjectLibrary::builtin().expect("builtin");
        let can = lib.get("soda_can").expect("can");
        assert!(can.collision.len() > 1);
        let pencil = lib.get("pencil").expect("pencil");
        assert_eq!(pencil.collision.len(), 1, "a lying prism stays one hull");
    }

    #[test]
    fn concave_objects_are_decomposed() {
        let lib = ObjectLibrary::builtin().expect("builtin");
        for name in ["scissors", "toy", "mouse"] {
            assert!(lib.get(name).expect(name).collision.len() > 1, "{name}");
        }
    }

    #[test]
    fn bad_object_files_name_the_field() {
        let p = Path::new("x.toml");
        let e = ObjectDef::from_toml("name='a'\ncategory='seen'\nmass_kg=-1\ncolor=[1,1,1]\nshape={kind='sphere', radius=0.1}\n", p)
            .expect_err("negative mass");
        assert!(
            e.to_string().contains("x.toml") && e.to_string().contains("mass_kg"),
            "{e}"
        );
        let e = ObjectDef::from_toml("name='a'\ncategory='seen'\nmass_kg=1\ncolor=[1,1,1]\nshape={kind='sphere', radius=0.1}\nsize=3\n", p)
            .expect_err("unknown key");
        assert!(e.to_string().contains("size"), "{e}");
        let e = ObjectDef::from_toml("name='a'\ncategory='seen'\nmass_kg=1\ncolor=[1,1,1]\nshape={kind='box', size=[0.1,0,0.1]}\n", p)
            .expect_err("zero size");
        assert!(e.to_string().contains("shape.size[1]"), "{e}");
        let e = ObjectDef::from_toml(
            "name='a'\ncategory='seen'\nmass_kg=1\ncolor=[1,1,1]\nshape={kind='extrusion', height=0.01, outline=[[0,0],[1,1],[1,0],[0,1]]}\n",
            p,
        )
        .expect_err("bow tie");
        assert!(e.to_string().contains("cross"), "{e}");
        let lib = ObjectLibrary::builtin().expect("builtin");
        let e = lib.get("banan").expect_err("unknown");
        assert!(
            e.to_string().contains("banana") && e.to_string().contains("apple"),
            "{e}"
        );
    }
}
