//! Triangle meshes generated from parametric shapes, and the 2D polygon tools
//! (ear clipping, Hertel-Mehlhorn convex decomposition) that extruded shapes use.

use nalgebra::{Point3, Vector3};

/// An indexed triangle mesh with per-vertex normals, counter-clockwise
/// triangles seen from outside.
#[derive(Clone, Debug, Default)]
pub struct TriMesh {
    pub positions: Vec<Point3<f64>>,
    pub normals: Vec<Vector3<f64>>,
    pub triangles: Vec<[u32; 3]>,
}

impl TriMesh {
    pub fn append(&mut self, other: &TriMesh, transform: &crate::math::Pose) {
        let base = self.positions.len() as u32;
        self.positions
            .extend(other.positions.iter().map(|p| transform * p));
        self.normals
            .extend(other.normals.iter().map(|n| transform.rotation * n));
        self.triangles.extend(
            other
                .triangles
                .iter()
                .map(|t| [t[0] + base, t[1] + base, t[2] + base]),
        );
    }

    fn push(&mut self, p: Point3<f64>, n: Vector3<f64>) -> u32 {
        self.positions.push(p);
        self.normals.push(n);
        self.positions.len() as u32 - 1
    }

    /// An axis-aligned box centred on the origin.
    pub fn cuboid(size: Vector3<f64>) -> Self {
        let h = size * 0.5;
        let mut m = TriMesh::default();
        for axis in 0..3 {
            for sign in [-1.0, 1.0] {
                let mut n = Vector3::zeros();
                n[axis] = sign;
                let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
                let corner = |a: f64, b: f64| {
                    let mut p = Vector3::zeros();
                    p[axis] = sign * h[axis];
                    p[u] = a * h[u];
                    p[v] = b * h[v];
                    Point3::from(p)
                };
                let i0 = m.push(corner(-1.0, -1.0), n);
                let i1 = m.push(corner(1.0, -1.0), n);
                let i2 = m.push(corner(1.0, 1.0), n);
                let i3 = m.push(corner(-1.0, 1.0), n);
                if sign > 0.0 {
                    m.triangles.extend([[i0, i1, i2], [i0, i2, i3]]);
                } else {
                    m.triangles.extend([[i0, i2, i1], [i0, i3, i2]]);
                }
            }
        }
        m
    }

    /// An ellipsoid with semi-axes `radii`, as a UV sphere.
    pub fn ellipsoid(radii: Vector3<f64>, slices: usize, stacks: usize) -> Self {
        let mut m = TriMesh::default();
        for i in 0..=stacks {
            let phi = std::f64::consts::PI * i as f64 / stacks as f64;
            for j in 0..=slices {
                let th = std::f64::consts::TAU * j as f64 / slices as f64;
                let u = Vector3::new(phi.sin() * th.cos(), phi.sin() * th.sin(), phi.cos());
                let p = Point3::from(u.component_mul(&radii));
                let n = u.component_div(&radii).normalize();
                m.push(p, n);
            }
        }
        let w = slices as u32 + 1;
        for i in 0..stacks as u32 {
            for j in 0..slices as u32 {
                let (a, b, c, d) = (
                    i * w + j,
                    i * w + j + 1,
                    (i + 1) * w + j,
                    (i + 1) * w + j + 1,
                );
                if i != 0 {
                    m.triangles.push([a, c, b]);
                }
                if i + 1 != stacks as u32 {
                    m.triangles.push([b, c, d]);
                }
            }
        }
        m
    }

    /// A prism over a convex or concave outline (counter-clockwise, in the xy
    /// plane), from z = 0 to z = height, with flat caps.
    pub fn extrusion(outline: &[[f64; 2]], height: f64) -> Self {
        let mut m = TriMesh::default();
        let tris = triangulate(outline);
        for (z, nz) in [(0.0, -1.0), (height, 1.0)] {
            let base = m.positions.len() as u32;
            for p in outline {
                m.push(Point3::new(p[0], p[1], z), Vector3::new(0.0, 0.0, nz));
            }
            for t in &tris {
                let t = [t[0] as u32 + base, t[1] as u32 + base, t[2] as u32 + base];
                m.triangles
                    .push(if nz > 0.0 { t } else { [t[0], t[2], t[1]] });
            }
        }
        let n = outline.len();
        for i in 0..n {
            let (a, b) = (outline[i], outline[(i + 1) % n]);
            let e = Vector3::new(b[0] - a[0], b[1] - a[1], 0.0);
            let normal = Vector3::new(e.y, -e.x, 0.0).normalize();
            let i0 = m.push(Point3::new(a[0], a[1], 0.0), normal);
            let i1 = m.push(Point3::new(b[0], b[1], 0.0), normal);
            let i2 = m.push(Point3::new(b[0], b[1], height), normal);
            let i3 = m.push(Point3::new(a[0], a[1], height), normal);
            m.triangles.extend([[i0, i1, i2], [i0, i2, i3]]);
        }
        m
    }

    /// A cylinder along z from -length/2 to length/2, as a regular prism
    /// with a flat face (not an edge) towards local +x and -x.
    pub fn cylinder(radius: f64, length: f64, segments: usize) -> Self {
        let mut m = TriMesh::extrusion(&cylinder_outline(radius, segments), length);
        for p in &mut m.positions {
            p.z -= 0.5 * length;
        }
        // Smooth side normals.
        for (p, n) in m.positions.iter().zip(m.normals.iter_mut()) {
            if n.z.abs() < 0.5 {
                *n = Vector3::new(p.x, p.y, 0.0).normalize();
            }
        }
        m
    }

    /// A capsule along z: a cylinder of `length` with hemispherical caps.
    pub fn capsule(radius: f64, length: f64, slices: usize, stacks: usize) -> Self {
        let mut m = TriMesh::ellipsoid(Vector3::repeat(radius), slices, stacks);
        for p in &mut m.positions {
            p.z += if p.z >= 0.0 {
                0.5 * length
            } else {
                -0.5 * length
            };
        }
        m
    }

    /// Lowest z of any vertex.
    pub fn min_z(&self) -> f64 {
        self.positions
            .iter()
            .map(|p| p.z)
            .fold(f64::INFINITY, f64::min)
    }
}

/// A cylinder's cross-section: a regular polygon of `segments` corners on a circle of
/// `radius`, counter-clockwise, the first at half a segment's angle from +x (so an edge,
/// not a corner, crosses +x).
pub fn cylinder_outline(radius: f64, segments: usize) -> Vec<[f64; 2]> {
    (0..segments)
        .map(|i| {
            let a = std::f64::consts::PI * (2 * i + 1) as f64 / segments as f64;
            [radius * a.cos(), radius * a.sin()]
        })
        .collect()
}

/// Signed area of a polygon (positive if counter-clockwise).
pub fn signed_area(poly: &[[f64; 2]]) -> f64 {
    let n = poly.len();
    (0..n)
        .map(|i| {
            let (a, b) = (poly[i], poly[(i + 1) % n]);
            a[0] * b[1] - b[0] * a[1]
        })
        .sum::<f64>()
        * 0.5
}

fn cross(o: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
}

fn in_triangle(p: [f64; 2], a: [f64; 2], b: [f64; 2], c: [f64; 2]) -> bool {
    cross(a, b, p) >= 0.0 && cross(b, c, p) >= 0.0 && cross(c, a, p) >= 0.0
}

/// Ear-clipping triangulation of a simple counter-clockwise polygon.
pub fn triangulate(poly: &[[f64; 2]]) -> Vec<[usize; 3]> {
    let mut idx: Vec<usize> = (0..poly.len()).collect();
    let mut out = Vec::new();
    let mut guard = 0;
    while idx.len() > 3 && guard < 10 * poly.len() * poly.len() {
        guard += 1;
        let n = idx.len();
        let mut clipped = false;
        for k in 0..n {
            let (i0, i1, i2) = (idx[(k + n - 1) % n], idx[k], idx[(k + 1) % n]);
            let (a, b, c) = (poly[i0], poly[i1], poly[i2]);
            if cross(a, b, c) <= 1e-15 {
                continue;
            }
            let blocked = idx
                .iter()
                .any(|&j| j != i0 && j != i1 && j != i2 && in_triangle(poly[j], a, b, c));
            if !blocked {
                out.push([i0, i1, i2]);
                idx.remove(k);
                clipped = true;
                break;
            }
        }
        if !clipped {
            break;
        }
    }
    if idx.len() == 3 {
        out.push([idx[0], idx[1], idx[2]]);
    }
    out
}

fn is_convex(poly: &[usize], pts: &[[f64; 2]]) -> bool {
    let n = poly.len();
    (0..n).all(|i| cross(pts[poly[i]], pts[poly[(i + 1) % n]], pts[poly[(i + 2) % n]]) >= -1e-12)
}

/// Hertel-Mehlhorn: merge the triangles of an ear-clipping triangulation
/// across their shared diagonals while the union stays convex. Returns
/// convex polygons as vertex-index loops (counter-clockwise).
pub fn convex_decomposition(poly: &[[f64; 2]]) -> Vec<Vec<usize>> {
    let mut parts: Vec<Vec<usize>> = triangulate(poly).into_iter().map(|t| t.to_vec()).collect();
    loop {
        let mut merged = false;
        'outer: for a in 0..parts.len() {
            for b in (a + 1)..parts.len() {
                if let Some(u) = merge(&parts[a], &parts[b]) {
                    if is_convex(&u, poly) {
                        parts[a] = u;
                        parts.remove(b);
                        merged = true;
                        break 'outer;
                    }
                }
            }
        }
        if !merged {
            return parts;
        }
    }
}

/// The union of two loops that share exactly one edge (in opposite directions).
fn merge(a: &[usize], b: &[usize]) -> Option<Vec<usize>> {
    let (na, nb) = (a.len(), b.len());
    for i in 0..na {
        let (p, q) = (a[i], a[(i + 1) % na]);
        for j in 0..nb {
            if b[j] == q && b[(j + 1) % nb] == p {
                // Walk a from q round to p, then b from p round to q (exclusive).
                let mut out = Vec::with_capacity(na + nb - 2);
                for k in 0..na {
                    out.push(a[(i + 1 + k) % na]);
                }
                for k in 2..nb {
                    out.push(b[(j + k) % nb]);
                }
                return Some(out);
            }
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    fn l_shape() -> Vec<[f64; 2]> {
        vec![
            [0.0, 0.0],
            [2.0, 0.0],
            [2.0, 1.0],
            [1.0, 1.0],
            [1.0, 2.0],
            [0.0, 2.0],
        ]
    }

    #[test]
    fn triangulation_covers_the_area() {
        let p = l_shape();
        let t = triangulate(&p);
        assert_eq!(t.len(), p.len() - 2);
        let area: f64 = t
            .iter()
            .map(|t| signed_area(&[p[t[0]], p[t[1]], p[t[2]]]))
            .sum();
        assert!((area - 3.0).abs() < 1e-12);
    }

    #[test]
    fn decomposition_of_concave_outline_is_convex_and_complete() {
        let p = l_shape();
        let parts = convex_decomposition(&p);
        assert!(parts.len() >= 2 && parts.len() <= 3, "{parts:?}");
        let mut area = 0.0;
        for part in &parts {
            assert!(is_convex(part, &p));
            area += signed_area(&part.iter().map(|&i| p[i]).collect::<Vec<_>>());
        }
        assert!((area - 3.0).abs() < 1e-12);
    }

    #[test]
    fn meshes_are_closed_with_outward_normals() {
        use crate::math::Pose;
        for m in [
            TriMesh::cuboid(Vector3::new(1.0, 2.0, 3.0)),
            TriMesh::ellipsoid(Vector3::new(1.0, 1.0, 0.5), 16, 8),
            TriMesh::extrusion(&l_shape(), 0.5),
            TriMesh::cylinder(0.5, 1.0, 12),
        ] {
            // Divergence theorem: the signed volume is positive when triangles face out.
            let vol: f64 = m
                .triangles
                .iter()
                .map(|t| {
                    let [a, b, c] = t.map(|i| m.positions[i as usize].coords);
                    a.dot(&b.cross(&c)) / 6.0
                })
                .sum();
            assert!(vol > 0.0, "volume {vol}");
            let mut all = TriMesh::default();
            all.append(&m, &Pose::identity());
            assert_eq!(all.triangles.len(), m.triangles.len());
        }
    }
}
