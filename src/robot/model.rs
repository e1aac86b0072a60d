//! The robot's description: links, joints, limits, geometry and inertia, read
//! from a URDF with `urdf-rs` and checked before anything uses it.
//!
//! This is the kinematic and dynamic model a real controller also has (it is
//! not the simulator's knowledge of the world): the simulator builds its multibody from
//! it and the kinematics solver builds its chain from it.

use crate::math::{pose_xyz_rpy, Pose};
use nalgebra::{Point3, Vector3};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// Errors from reading or checking a robot description.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ModelError {
    #[error("{path}: cannot read: {source}")]
    Read {
        path: PathBuf,
        source: std::io::Error,
    },
    #[error("{path}: malformed URDF: {message}")]
    Parse { path: PathBuf, message: String },
    #[error("{path}: joint `{joint}`: {message}")]
    Joint {
        path: PathBuf,
        joint: String,
        message: String,
    },
    #[error("{path}: link `{link}`: {message}")]
    Link {
        path: PathBuf,
        link: String,
        message: String,
    },
    #[error("{path}: {message}")]
    Structure { path: PathBuf, message: String },
}

/// The kind of a joint, with its limits where it moves.
#[derive(Clone, Debug, PartialEq)]
pub enum JointKind {
    Fixed,
    Revolute { lower: f64, upper: f64 },
    Continuous,
    Prismatic { lower: f64, upper: f64 },
}

/// `q = multiplier * q_joint + offset`.
#[derive(Clone, Debug, PartialEq)]
pub struct Mimic {
    pub joint: usize,
    pub multiplier: f64,
    pub offset: f64,
}

#[derive(Clone, Debug)]
pub struct JointModel {
    pub name: String,
    pub kind: JointKind,
    pub parent: usize,
    pub child: usize,
    /// `parent_from_joint` at zero joint position.
    pub origin: Pose,
    /// Unit axis in the joint frame.
    pub axis: Vector3<f64>,
    /// Maximum velocity (rad/s or m/s) and effort (Nm or N); 0 where unspecified.
    pub max_velocity: f64,
    pub max_effort: f64,
    pub mimic: Option<Mimic>,
}

impl JointModel {
    pub fn is_movable(&self) -> bool {
        !matches!(self.kind, JointKind::Fixed)
    }

    /// Position limits, `(-inf, inf)` for continuous joints.
    pub fn limits(&self) -> (f64, f64) {
        match self.kind {
            JointKind::Revolute { lower, upper } | JointKind::Prismatic { lower, upper } => {
                (lower, upper)
            }
            _ => (f64::NEG_INFINITY, f64::INFINITY),
        }
    }
}

/// Collision or visual geometry of a link, in the link frame.
#[derive(Clone, Debug)]
pub enum Shape {
    Box {
        size: Vector3<f64>,
    },
    /// Along the local z axis.
    Cylinder {
        radius: f64,
        length: f64,
    },
    /// Along the local z axis; `length` excludes the caps.
    Capsule {
        radius: f64,
        length: f64,
    },
    Sphere {
        radius: f64,
    },
    /// The convex hull of these points (from a mesh file).
    ConvexHull {
        points: Vec<Point3<f64>>,
    },
}

#[derive(Clone, Debug)]
pub struct Geometry {
    pub link_from_shape: Pose,
    pub shape: Shape,
    pub rgba: [f32; 4],
}

#[derive(Clone, Debug)]
pub struct Inertial {
    pub link_from_com: Pose,
    pub mass_kg: f64,
    /// Principal moments if the URDF's tensor is diagonal; otherwise the diagonal.
    pub inertia_diag: Vector3<f64>,
}

#[derive(Clone, Debug)]
pub struct LinkModel {
    pub name: String,
    pub inertial: Option<Inertial>,
    pub collision: Vec<Geometry>,
    pub visual: Vec<Geometry>,
    /// Index of the joint whose child this link is; `None` for the root.
    pub parent_joint: Option<usize>,
}

/// A checked robot description. Links and joints are in topological order:
/// a joint's parent link always comes before its child link.
#[derive(Clone, Debug)]
pub struct RobotModel {
    pub name: String,
    pub links: Vec<LinkModel>,
    pub joints: Vec<JointModel>,
    /// Things the loader worked around (missing meshes, ...), for the user to see.
    pub warnings: Vec<String>,
    pub source: PathBuf,
}

/// The URDF of our Panda with its hand camera, embedded so the binary runs anywhere.
pub const PANDA_URDF: &str = include_str!("../../urdf/panda.urdf");

impl RobotModel {
    /// The embedded Panda.
    pub fn panda() -> Self {
        Self::from_urdf_str(PANDA_URDF, Path::new("urdf/panda.urdf"), None)
            .expect("the embedded Panda URDF is valid (checked by tests)")
    }

    pub fn from_file(path: &Path) -> Result<Self, ModelError> {
        let text = std::fs::read_to_string(path).map_err(|source| ModelError::Read {
            path: path.to_owned(),
            source,
        })?;
        Self::from_urdf_str(&text, path, path.parent())
    }

    /// Parses a URDF. `mesh_dir` is where relative mesh paths are resolved.
    pub fn from_urdf_str(
        text: &str,
        path: &Path,
        mesh_dir: Option<&Path>,
    ) -> Result<Self, ModelError> {
        let robot = urdf_rs::read_from_string(text).map_err(|e| ModelError::Parse {
            path: path.to_owned(),
            message: locate_xml_error(text, &e.to_string()),
        })?;
        build(robot, path, mesh_dir)
    }

    pub fn link_index(&self, name: &str) -> Option<usize> {
        self.links.iter().position(|l| l.name == name)
    }

    pub fn joint_index(&self, name: &str) -> Option<usize> {
        self.joints.iter().position(|j| j.name == name)
    }

    /// Joints on the path from link `from` down to link `to` (in order), or
    /// `None` if `to` is not below `from`.
    pub fn joint_path(&self, from: usize, to: usize) -> Option<Vec<usize>> {
        let mut path = Vec::new();
        let mut link = to;
        while link != from {
            let j = self.links[link].parent_joint?;
            path.push(j);
            link = self.joints[j].parent;
        }
        path.reverse();
        Some(path)
    }

    /// Pairs of links joined by a joint, and links that share a parent through
    /// fixed joints: the pairs whose contacts are filtered out.
    pub fn adjacent_links(&self) -> Vec<(usize, usize)> {
        self.joints.iter().map(|j| (j.parent, j.child)).collect()
    }
}

/// urdf-rs reports XML errors without a position for some inputs: point at
/// the line where we can (a non-numeric value, a truncated file, or the
/// first line holding a token the message names).
fn locate_xml_error(text: &str, message: &str) -> String {
    if message.contains("line") {
        return message.to_owned();
    }
    if let Some(at) = first_non_numeric_attribute(text) {
        return format!("{message}: {at}");
    }
    if message.contains("No elements") || message.contains("EOF") || message.contains("eof") {
        return format!(
            "{message} (the XML is incomplete: it ends at line {})",
            text.lines().count()
        );
    }
    for token in message.split(['`', '"', '\'']) {
        let token = token.trim();
        if token.len() < 3 || token.contains(' ') {
            continue;
        }
        if let Some(n) = text.lines().position(|l| l.contains(token)) {
            return format!("{message} (near line {})", n + 1);
        }
    }
    message.to_owned()
}

/// The first attribute that URDF defines as numeric but whose value is not.
fn first_non_numeric_attribute(text: &str) -> Option<String> {
    const NUMERIC: &[&str] = &[
        "value",
        "xyz",
        "rpy",
        "lower",
        "upper",
        "effort",
        "velocity",
        "radius",
        "length",
        "size",
        "scale",
        "ixx",
        "ixy",
        "ixz",
        "iyy",
        "iyz",
        "izz",
        "multiplier",
        "offset",
        "damping",
        "friction",
        "rgba",
    ];
    for (n, line) in text.lines().enumerate() {
        for attr in NUMERIC {
            let key = format!(" {attr}=\"");
            let mut rest = line;
            while let Some(i) = rest.find(&key) {
                let v = &rest[i + key.len()..];
                let Some(end) = v.find('"') else { break };
                let value = &v[..end];
                if value.split_whitespace().any(|t| t.parse::<f64>().is_err()) {
                    return Some(format!(
                        "line {}: attribute `{attr}` = \"{value}\" is not a number",
                        n + 1
                    ));
                }
                rest = &v[end..];
            }
        }
    }
    None
}

fn build(
    robot: urdf_rs::Robot,
    path: &Path,
    mesh_dir: Option<&Path>,
) -> Result<RobotModel, ModelError> {
    let structure = |message: String| ModelError::Structure {
        path: path.to_owned(),
        message,
    };
    let mut warnings = Vec::new();
    if robot.links.is_empty() {
        return Err(structure("the robot has no links".into()));
    }
    let mut by_name: BTreeMap<&str, usize> = BTreeMap::new();
    for (i, l) in robot.links.iter().enumerate() {
        if by_name.insert(l.name.as_str(), i).is_some() {
            return Err(ModelError::Link {
                path: path.to_owned(),
                link: l.name.clone(),
                message: "defined twice".into(),
            });
        }
    }
    // Check joints and find each link's parent joint.
    let mut parent_joint: Vec<Option<usize>> = vec![None; robot.links.len()];
    for (ji, j) in robot.joints.iter().enumerate() {
        let err = |message: String| ModelError::Joint {
            path: path.to_owned(),
            joint: j.name.clone(),
            message,
        };
        let parent = *by_name
            .get(j.parent.link.as_str())
            .ok_or_else(|| err(format!("parent link `{}` is not defined", j.parent.link)))?;
        let child = *by_name
            .get(j.child.link.as_str())
            .ok_or_else(|| err(format!("child link `{}` is not defined", j.child.link)))?;
        if parent == child {
            return Err(err("parent and child are the same link".into()));
        }
        if let Some(other) = parent_joint[child] {
            return Err(err(format!(
                "link `{}` already has parent joint `{}`",
                j.child.link, robot.joints[other].name
            )));
        }
        parent_joint[child] = Some(ji);
    }
    let roots: Vec<usize> = (0..robot.links.len())
        .filter(|&i| parent_joint[i].is_none())
        .collect();
    if roots.len() != 1 {
        let names: Vec<&str> = roots
            .iter()
            .map(|&i| robot.links[i].name.as_str())
            .collect();
        return Err(structure(format!(
            "expected one root link, found {}: {}",
            names.len(),
            names.join(", ")
        )));
    }
    // Topological order by breadth-first walk from the root, in file order.
    let mut order = vec![roots[0]];
    let mut k = 0;
    while k < order.len() {
        let l = order[k];
        for (ji, j) in robot.joints.iter().enumerate() {
            if by_name[j.parent.link.as_str()] == l {
                let c = by_name[j.child.link.as_str()];
                if parent_joint[c] == Some(ji) {
                    order.push(c);
                }
            }
        }
        k += 1;
    }
    if order.len() != robot.links.len() {
        return Err(structure("the joints form a cycle".into()));
    }
    let mut new_link = vec![0usize; robot.links.len()];
    for (n, &old) in order.iter().enumerate() {
        new_link[old] = n;
    }
    // Joints in the order of their child links.
    let joint_order: Vec<usize> = order[1..]
        .iter()
        .map(|&l| parent_joint[l].expect("non-root link has a parent joint"))
        .collect();
    let mut new_joint = vec![0usize; robot.joints.len()];
    for (n, &old) in joint_order.iter().enumerate() {
        new_joint[old] = n;
    }

    let mut joints = Vec::with_capacity(joint_order.len());
    for &ji in &joint_order {
        let j = &robot.joints[ji];
        let err = |message: String| ModelError::Joint {
            path: path.to_owned(),
            joint: j.name.clone(),
            message,
        };
        let lim = &j.limit;
        let kind = match j.joint_type {
            urdf_rs::JointType::Fixed => JointKind::Fixed,
            urdf_rs::JointType::Revolute => JointKind::Revolute {
                lower: lim.lower,
                upper: lim.upper,
            },
            urdf_rs::JointType::Continuous => JointKind::Continuous,
            urdf_rs::JointType::Prismatic => JointKind::Prismatic {
                lower: lim.lower,
                upper: lim.upper,
            },
            ref other => return Err(err(format!("joint type {other:?} is not supported"))),
        };
        if let JointKind::Revolute { lower, upper } | JointKind::Prismatic { lower, upper } = kind {
            if !(lower.is_finite() && upper.is_finite() && lower <= upper) {
                return Err(err(format!(
                    "limit lower={lower} upper={upper}: lower must not exceed upper"
                )));
            }
        }
        for (what, v) in [("velocity", lim.velocity), ("effort", lim.effort)] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(err(format!(
                    "limit {what}={v}: must not be negative (0 leaves it unspecified)"
                )));
            }
        }
        let axis = Vector3::from(j.axis.xyz.0);
        let degenerate = axis.norm() <= 1e-9 || axis.iter().any(|v| !v.is_finite());
        if kind != JointKind::Fixed && degenerate {
            return Err(err("axis must be a non-zero vector".into()));
        }
        let mimic = match &j.mimic {
            None => None,
            Some(m) => {
                let target = robot
                    .joints
                    .iter()
                    .position(|o| o.name == m.joint)
                    .ok_or_else(|| err(format!("mimics unknown joint `{}`", m.joint)))?;
                Some(Mimic {
                    joint: new_joint[target],
                    multiplier: m.multiplier.unwrap_or(1.0),
                    offset: m.offset.unwrap_or(0.0),
                })
            }
        };
        joints.push(JointModel {
            name: j.name.clone(),
            kind,
            parent: new_link[by_name[j.parent.link.as_str()]],
            child: new_link[by_name[j.child.link.as_str()]],
            origin: pose_xyz_rpy(j.origin.xyz.0, j.origin.rpy.0),
            axis: if axis.norm() > 1e-9 {
                axis.normalize()
            } else {
                Vector3::z()
            },
            max_velocity: lim.velocity,
            max_effort: lim.effort,
            mimic,
        });
    }
    for j in &joints {
        if let Some(m) = &j.mimic {
            if !joints[m.joint].is_movable() || joints[m.joint].mimic.is_some() {
                return Err(ModelError::Joint {
                    path: path.to_owned(),
                    joint: j.name.clone(),
                    message: format!(
                        "mimics `{}`, which is fixed or a mimic itself",
                        joints[m.joint].name
                    ),
                });
            }
        }
    }

    let materials: BTreeMap<&str, [f32; 4]> = robot
        .materials
        .iter()
        .filter_map(|m| m.color.as_ref().map(|c| (m.name.as_str(), rgba(c.rgba.0))))
        .collect();
    let mut links = Vec::with_capacity(order.len());
    for &old in &order {
        let l = &robot.links[old];
        let i = &l.inertial.inertia;
        let m = l.inertial.mass.value;
        let bad_inertia = [i.ixx, i.iyy, i.izz]
            .iter()
            .any(|v| !(v.is_finite() && *v >= 0.0));
        if !(m.is_finite() && m >= 0.0) || (m > 0.0 && bad_inertia) {
            return Err(ModelError::Link {
                path: path.to_owned(),
                link: l.name.clone(),
                message: format!(
                    "inertial mass={m} ixx={} iyy={} izz={}: the mass and the inertia's \
                     diagonal must not be negative (a mass of 0 makes the link massless)",
                    i.ixx, i.iyy, i.izz
                ),
            });
        }
        let inertial = (m > 0.0).then(|| {
            let i = &l.inertial.inertia;
            Inertial {
                link_from_com: pose_xyz_rpy(l.inertial.origin.xyz.0, l.inertial.origin.rpy.0),
                mass_kg: l.inertial.mass.value,
                inertia_diag: Vector3::new(i.ixx, i.iyy, i.izz),
            }
        });
        let mut geometry = |origin: &urdf_rs::Pose, g: &urdf_rs::Geometry, color: [f32; 4]| {
            convert_geometry(l, origin, g, color, path, mesh_dir, &mut warnings)
        };
        let mut collision = Vec::new();
        for c in &l.collision {
            collision.extend(geometry(&c.origin, &c.geometry, [0.7, 0.7, 0.7, 1.0])?);
        }
        let mut visual = Vec::new();
        for v in &l.visual {
            let color = v
                .material
                .as_ref()
                .and_then(|m| {
                    m.color
                        .as_ref()
                        .map(|c| rgba(c.rgba.0))
                        .or_else(|| materials.get(m.name.as_str()).copied())
                })
                .unwrap_or([0.8, 0.8, 0.8, 1.0]);
            visual.extend(geometry(&v.origin, &v.geometry, color)?);
        }
        links.push(LinkModel {
            name: l.name.clone(),
            inertial,
            collision,
            visual,
            parent_joint: parent_joint[old].map(|j| new_joint[j]),
        });
    }
    let mut model = RobotModel {
        name: robot.name.clone(),
        links,
        joints,
        warnings: Vec::new(),
        source: path.to_owned(),
    };
    fill_missing_geometry(&mut model, &warnings);
    model.warnings = warnings;
    Ok(model)
}

fn rgba(c: [f64; 4]) -> [f32; 4] {
    [c[0] as f32, c[1] as f32, c[2] as f32, c[3] as f32]
}

/// One URDF geometry; `Ok(None)` where a mesh could not be loaded (a warning
/// is recorded and the link's geometry is filled in later).
fn convert_geometry(
    link: &urdf_rs::Link,
    origin: &urdf_rs::Pose,
    g: &urdf_rs::Geometry,
    rgba: [f32; 4],
    path: &Path,
    mesh_dir: Option<&Path>,
    warnings: &mut Vec<String>,
) -> Result<Option<Geometry>, ModelError> {
    let bad = |message: String| ModelError::Link {
        path: path.to_owned(),
        link: link.name.clone(),
        message,
    };
    let positive = |what: &str, v: f64| {
        if v > 0.0 && v.is_finite() {
            Ok(v)
        } else {
            Err(bad(format!("{what} must be positive, got {v}")))
        }
    };
    let shape = match g {
        urdf_rs::Geometry::Box { size } => {
            for &s in &size.0 {
                positive("box size", s)?;
            }
            Shape::Box {
                size: Vector3::from(size.0),
            }
        }
        urdf_rs::Geometry::Cylinder { radius, length } => Shape::Cylinder {
            radius: positive("cylinder radius", *radius)?,
            length: positive("cylinder length", *length)?,
        },
        urdf_rs::Geometry::Capsule { radius, length } => Shape::Capsule {
            radius: positive("capsule radius", *radius)?,
            length: positive("capsule length", *length)?,
        },
        urdf_rs::Geometry::Sphere { radius } => Shape::Sphere {
            radius: positive("sphere radius", *radius)?,
        },
        urdf_rs::Geometry::Mesh { filename, scale } => {
            let scale = scale
                .as_ref()
                .map(|s| Vector3::from(s.0))
                .unwrap_or(Vector3::new(1.0, 1.0, 1.0));
            match resolve_mesh(filename, mesh_dir).and_then(|p| load_mesh_points(&p)) {
                Ok(points) => Shape::ConvexHull {
                    points: points
                        .into_iter()
                        .map(|p| Point3::from(p.coords.component_mul(&scale)))
                        .collect(),
                },
                Err(why) => {
                    warnings.push(format!(
                        "link `{}`: mesh `{filename}` not used ({why}); using a simple collision shape instead",
                        link.name
                    ));
                    return Ok(None);
                }
            }
        }
    };
    Ok(Some(Geometry {
        link_from_shape: pose_xyz_rpy(origin.xyz.0, origin.rpy.0),
        shape,
        rgba,
    }))
}

/// Resolves `package://pkg/rest`, `file://...` and relative paths.
fn resolve_mesh(filename: &str, mesh_dir: Option<&Path>) -> Result<PathBuf, String> {
    let mut candidates = Vec::new();
    if let Some(rest) = filename.strip_prefix("package://") {
        let (pkg, rel) = rest.split_once('/').unwrap_or((rest, ""));
        let mut roots: Vec<PathBuf> = std::env::var("ROS_PACKAGE_PATH")
            .map(|v| std::env::split_paths(&v).collect())
            .unwrap_or_default();
        if let Some(d) = mesh_dir {
            // A URDF inside `pkg/urdf/` or `pkg/robots/` finds `pkg/` above it.
            for a in d.ancestors().take(4) {
                roots.push(a.to_owned());
                if a.file_name().map(|n| n == pkg).unwrap_or(false) {
                    candidates.push(a.join(rel));
                }
            }
        }
        for r in roots {
            candidates.push(r.join(pkg).join(rel));
        }
    } else if let Some(abs) = filename.strip_prefix("file://") {
        candidates.push(PathBuf::from(abs));
    } else {
        let p = PathBuf::from(filename);
        candidates.push(match mesh_dir {
            Some(d) if p.is_relative() => d.join(p),
            _ => p,
        });
    }
    candidates
        .into_iter()
        .find(|c| c.is_file())
        .ok_or_else(|| "file not found".to_owned())
}

/// Vertices of an STL (binary or ASCII) or OBJ file.
fn load_mesh_points(path: &Path) -> Result<Vec<Point3<f64>>, String> {
    let bytes = std::fs::read(path).map_err(|e| format!("{}: {e}", path.display()))?;
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    let points = match ext.as_str() {
        "stl" => parse_stl(&bytes),
        "obj" => parse_obj(&String::from_utf8_lossy(&bytes)),
        other => {
            return Err(format!(
                "mesh format `.{other}` is not supported (STL and OBJ are)"
            ))
        }
    }
    .ok_or_else(|| format!("{}: malformed mesh", path.display()))?;
    if points.len() < 4 {
        return Err(format!("{}: too few vertices", path.display()));
    }
    Ok(points)
}

fn parse_stl(bytes: &[u8]) -> Option<Vec<Point3<f64>>> {
    let ascii = bytes.starts_with(b"solid") && bytes.windows(6).any(|w| w == b"vertex");
    if ascii {
        let text = String::from_utf8_lossy(bytes);
        let mut out = Vec::new();
        for line in text.lines() {
            let mut it = line.split_whitespace();
            if it.next() == Some("vertex") {
                let v: Vec<f64> = it.filter_map(|t| t.parse().ok()).collect();
                if v.len() != 3 {
                    return None;
                }
                out.push(Point3::new(v[0], v[1], v[2]));
            }
        }
        return Some(out);
    }
    let n = u32::from_le_bytes(bytes.get(80..84)?.try_into().ok()?) as usize;
    if bytes.len() < 84 + n * 50 {
        return None;
    }
    let mut out = Vec::with_capacity(n * 3);
    for t in 0..n {
        let base = 84 + t * 50 + 12;
        for v in 0..3 {
            let f = |k: usize| {
                let o = base + v * 12 + k * 4;
                f32::from_le_bytes(bytes[o..o + 4].try_into().expect("4 bytes")) as f64
            };
            out.push(Point3::new(f(0), f(1), f(2)));
        }
    }
    Some(out)
}

fn parse_obj(text: &str) -> Option<Vec<Point3<f64>>> {
    let mut out = Vec::new();
    for line in text.lines() {
        if let Some(rest) = line.strip_prefix("v ") {
            let v: Vec<f64> = rest
                .split_whitespace()
                .take(3)
                .filter_map(|t| t.parse().ok())
                .collect();
            if v.len() != 3 {
                return None;
            }
            out.push(Point3::new(v[0], v[1], v[2]));
        }
    }
    Some(out)
}

/// Links with mass but no collision geometry (their meshes were missing) get
/// a capsule from the link origin towards their children, or a small sphere.
fn fill_missing_geometry(model: &mut RobotModel, warnings: &[String]) {
    let missing: Vec<usize> = (0..model.links.len())
        .filter(|&l| model.links[l].collision.is_empty())
        .filter(|&l| {
            warnings
                .iter()
                .any(|w| w.starts_with(&format!("link `{}`:", model.links[l].name)))
        })
        .collect();
    for l in missing {
        let ends: Vec<Vector3<f64>> = model
            .joints
            .iter()
            .filter(|j| j.parent == l)
            .map(|j| j.origin.translation.vector)
            .filter(|v| v.norm() > 0.02)
            .collect();
        let radius = 0.045;
        let geometry = if ends.is_empty() {
            Geometry {
                link_from_shape: Pose::identity(),
                shape: Shape::Sphere { radius },
                rgba: [0.8, 0.8, 0.8, 1.0],
            }
        } else {
            let end = ends.iter().sum::<Vector3<f64>>() / ends.len() as f64;
            let rot = nalgebra::UnitQuaternion::rotation_between(&Vector3::z(), &end)
                .unwrap_or_else(nalgebra::UnitQuaternion::identity);
            Geometry {
                link_from_shape: Pose::from_parts((end * 0.5).into(), rot),
                shape: Shape::Capsule {
                    radius,
                    length: end.norm(),
                },
                rgba: [0.8, 0.8, 0.8, 1.0],
            }
        };
        if model.links[l].visual.is_empty() {
            model.links[l].visual.push(geometry.clone());
        }
        model.links[l].collision.push(geometry);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn embedded_panda_loads_with_franka_names() {
        let m = RobotModel::panda();
        assert!(m.warnings.is_empty(), "{:?}", m.warnings);
        for i in 1..=7 {
            let j = m
                .joint_index(&format!("panda_joint{i}"))
                .expect("joint exists");
            assert!(matches!(m.joints[j].kind, JointKind::Revolute { .. }));
        }
        let f2 = m.joint_index("panda_finger_joint2").expect("finger 2");
        let f1 = m.joint_index("panda_finger_joint1").expect("finger 1");
        assert_eq!(m.joints[f2].mimic.as_ref().map(|mm| mm.joint), Some(f1));
        assert_eq!(m.joints[f1].limits(), (0.0, 0.04));
        assert_eq!(m.links[0].name, "panda_link0");
        for j in &m.joints {
            assert!(m.links[j.parent].parent_joint.is_none() || j.parent < j.child);
        }
    }

    #[test]
    fn negative_mass_inertia_velocity_or_effort_is_refused_by_name() {
        let cases = [
            (
                "<mass value=\"4.971\"/>",
                "<mass value=\"-4.971\"/>",
                "mass=-4.971",
            ),
            ("ixx=\"0.07\"", "ixx=\"-0.07\"", "ixx=-0.07"),
            (
                "velocity=\"2.175\"",
                "velocity=\"-2.175\"",
                "velocity=-2.175",
            ),
            ("effort=\"87\"", "effort=\"-87\"", "effort=-87"),
        ];
        for (from, to, named) in cases {
            assert!(PANDA_URDF.contains(from), "{from}");
            let text = PANDA_URDF.replacen(from, to, 1);
            let e = RobotModel::from_urdf_str(&text, Path::new("p.urdf"), None)
                .expect_err(named)
                .to_string();
            assert!(e.contains("p.urdf") && e.contains(named), "{e}");
        }
    }

    #[test]
    fn stl_and_obj_parse() {
        let mut stl = vec![0u8; 80];
        stl.extend(1u32.to_le_bytes());
        for v in [0.0f32; 3]
            .iter()
            .chain(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0])
        {
            stl.extend(v.to_le_bytes());
        }
        stl.extend([0u8, 0]);
        let p = parse_stl(&stl).expect("binary stl");
        assert_eq!(p.len(), 3);
        assert_eq!(p[2], Point3::new(7.0, 8.0, 9.0));
        let o = parse_obj("# c\nv 1 2 3\nvn 0 0 1\nv 4 5 6\nf 1 2 3\n").expect("obj");
        assert_eq!(o.len(), 2);
        assert!(parse_stl(&stl[..100]).is_none());
    }
}
