//! Grasp rectangles in image pixels and the rectangle metric (Jiang, Moseson and Saxena
//! 2011, as used on Cornell and Jacquard): a predicted grasp is correct when its angle is
//! within 30 degrees of a labelled rectangle's and their Jaccard index (IoU of the
//! rotated rectangles) exceeds 0.25.
//!
//! Conventions: x to the right, y down. `angle_rad` is the direction of the opening (the
//! line the fingers close along) from +x towards +y, in [-π/2, π/2); `width_px` is the
//! opening along it and `jaw_px` the size of the jaws across it.

use serde::{Deserialize, Serialize};

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GraspRect {
    pub x: f64,
    pub y: f64,
    pub angle_rad: f64,
    pub width_px: f64,
    pub jaw_px: f64,
}

/// Wraps an angle of an undirected line into [-π/2, π/2).
pub fn wrap_half_turn(a: f64) -> f64 {
    let pi = std::f64::consts::PI;
    (a + pi / 2.0).rem_euclid(pi) - pi / 2.0
}

/// The smallest difference between two line directions, in [0, π/2].
pub fn angle_between_lines(a: f64, b: f64) -> f64 {
    wrap_half_turn(a - b).abs()
}

impl GraspRect {
    pub fn new(x: f64, y: f64, angle_rad: f64, width_px: f64, jaw_px: f64) -> Self {
        Self {
            x,
            y,
            angle_rad: wrap_half_turn(angle_rad),
            width_px,
            jaw_px,
        }
    }

    /// Corners in Cornell's order: p0 -> p1 along the opening, p1 -> p2 along the jaw.
    pub fn corners(&self) -> [[f64; 2]; 4] {
        let (s, c) = self.angle_rad.sin_cos();
        let (ux, uy) = (c * self.width_px / 2.0, s * self.width_px / 2.0);
        let (vx, vy) = (-s * self.jaw_px / 2.0, c * self.jaw_px / 2.0);
        [
            [self.x - ux - vx, self.y - uy - vy],
            [self.x + ux - vx, self.y + uy - vy],
            [self.x + ux + vx, self.y + uy + vy],
            [self.x - ux + vx, self.y - uy + vy],
        ]
    }

    /// From four corners in Cornell's order. `None` when degenerate or not finite.
    pub fn from_corners(p: &[[f64; 2]; 4]) -> Option<Self> {
        if p.iter().flatten().any(|v| !v.is_finite()) {
            return None;
        }
        let x = p.iter().map(|q| q[0]).sum::<f64>() / 4.0;
        let y = p.iter().map(|q| q[1]).sum::<f64>() / 4.0;
        let (dx, dy) = (p[1][0] - p[0][0], p[1][1] - p[0][1]);
        let width = dx.hypot(dy);
        let jaw = (p[2][0] - p[1][0]).hypot(p[2][1] - p[1][1]);
        if width < 1e-9 || jaw < 1e-9 {
            return None;
        }
        Some(Self::new(x, y, dy.atan2(dx), width, jaw))
    }

    pub fn area(&self) -> f64 {
        self.width_px * self.jaw_px
    }

    /// Jaccard index of the two rotated rectangles.
    pub fn iou(&self, other: &GraspRect) -> f64 {
        let a = self.corners();
        let b = other.corners();
        let inter = polygon_area(&clip_convex(&a, &b));
        let union = self.area() + other.area() - inter;
        if union <= 0.0 {
            0.0
        } else {
            inter / union
        }
    }

    /// The rectangle metric against one labelled rectangle.
    pub fn matches(&self, label: &GraspRect) -> bool {
        angle_between_lines(self.angle_rad, label.angle_rad) < 30f64.to_radians()
            && self.iou(label) > 0.25
    }

    /// The rectangle metric against a set: correct if it matches any of them.
    pub fn matches_any(&self, labels: &[GraspRect]) -> bool {
        labels.iter().any(|t| self.matches(t))
    }
}

/// Sutherland-Hodgman: the part of convex polygon `subject` inside convex polygon `clip`
/// (both counter-clockwise or both clockwise).
fn clip_convex(subject: &[[f64; 2]], clip: &[[f64; 2]]) -> Vec<[f64; 2]> {
    let orient = polygon_signed_area(clip).signum();
    let mut out: Vec<[f64; 2]> = subject.to_vec();
    for i in 0..clip.len() {
        if out.is_empty() {
            break;
        }
        let a = clip[i];
        let b = clip[(i + 1) % clip.len()];
        let side =
            |p: &[f64; 2]| orient * ((b[0] - a[0]) * (p[1] - a[1]) - (b[1] - a[1]) * (p[0] - a[0]));
        let input = std::mem::take(&mut out);
        for j in 0..input.len() {
            let p = input[j];
            let q = input[(j + 1) % input.len()];
            let (sp, sq) = (side(&p), side(&q));
            if sp >= 0.0 {
                out.push(p);
            }
            if (sp >= 0.0) != (sq >= 0.0) {
                let t = sp / (sp - sq);
                out.push([p[0] + t * (q[0] - p[0]), p[1] + t * (q[1] - p[1])]);
            }
        }
    }
    out
}

fn polygon_signed_area(p: &[[f64; 2]]) -> f64 {
    let mut s = 0.0;
    for i in 0..p.len() {
        let (a, b) = (p[i], p[(i + 1) % p.len()]);
        s += a[0] * b[1] - b[0] * a[1];
    }
    s / 2.0
}

fn polygon_area(p: &[[f64; 2]]) -> f64 {
    if p.len() < 3 {
        0.0
    } else {
        polygon_signed_area(p).abs()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    #[test]
    fn iou_known_cases() {
        let a = GraspRect::new(0.0, 0.0, 0.0, 4.0, 2.0);
        assert!((a.iou(&a) - 1.0).abs() < 1e-12);
        // Shifted by half the width: overlap 2x2 = 4, union 8 + 8 - 4 = 12.
        let b = GraspRect::new(2.0, 0.0, 0.0, 4.0, 2.0);
        assert!((a.iou(&b) - 4.0 / 12.0).abs() < 1e-12);
        // Disjoint.
        let c = GraspRect::new(10.0, 0.0, 0.0, 4.0, 2.0);
        assert_eq!(a.iou(&c), 0.0);
        // A square rotated 45 degrees over an equal square: the overlap is the regular
        // octagon of inradius 1, area 8 (sqrt 2 - 1); union 4 + 4 - that.
        let s = GraspRect::new(0.0, 0.0, 0.0, 2.0, 2.0);
        let r = GraspRect::new(0.0, 0.0, PI / 4.0, 2.0, 2.0);
        let oct = 8.0 * (2f64.sqrt() - 1.0);
        assert!((s.iou(&r) - oct / (8.0 - oct)).abs() < 1e-9);
        // Perpendicular 4x2 rectangles: overlap 2x2, union 12.
        let p = GraspRect::new(0.0, 0.0, PI / 2.0, 4.0, 2.0);
        assert!((a.iou(&p) - 4.0 / 12.0).abs() < 1e-9);
        // Symmetric.
        assert!((r.iou(&s) - s.iou(&r)).abs() < 1e-12);
    }

    #[test]
    fn metric_needs_both_angle_and_overlap() {
        let t = GraspRect::new(50.0, 50.0, 0.3, 40.0, 20.0);
        assert!(GraspRect::new(52.0, 49.0, 0.3 + 0.4, 40.0, 20.0).matches(&t));
        assert!(!GraspRect::new(50.0, 50.0, 0.3 + 0.6, 40.0, 20.0).matches(&t));
        assert!(!GraspRect::new(90.0, 50.0, 0.3, 40.0, 20.0).matches(&t));
        // Angles are of lines: +89 and -89 degrees are 2 degrees apart.
        let u = GraspRect::new(0.0, 0.0, 89f64.to_radians(), 40.0, 20.0);
        assert!(GraspRect::new(0.0, 0.0, -89f64.to_radians(), 40.0, 20.0).matches(&u));
    }

    #[test]
    fn corners_round_trip() {
        for a in [-1.5, -0.7, 0.0, 0.4, 1.2] {
            let g = GraspRect::new(10.0, -3.0, a, 33.0, 12.0);
            let h = GraspRect::from_corners(&g.corners()).unwrap();
            assert!((h.x - g.x).abs() < 1e-9 && (h.y - g.y).abs() < 1e-9);
            assert!(angle_between_lines(h.angle_rad, g.angle_rad) < 1e-9);
            assert!((h.width_px - 33.0).abs() < 1e-9 && (h.jaw_px - 12.0).abs() < 1e-9);
        }
        assert!(
            GraspRect::from_corners(&[[f64::NAN, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
                .is_none()
        );
    }
}
