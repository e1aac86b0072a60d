//! Ellipses: the direct least-squares fit (Fitzgibbon, Pilu and Fisher 1999,
//! in Halir and Flusser's numerically stable form), and conversions between
//! the conic and the centre-axes-angle forms.

use nalgebra::{Matrix3, Vector3};
use serde::Serialize;

/// An ellipse by centre, semi-axes and the angle of the first axis from x.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Ellipse {
    pub cx: f64,
    pub cy: f64,
    pub a: f64,
    pub b: f64,
    pub angle_rad: f64,
}

/// A conic A x^2 + B x y + C y^2 + D x + E y + F = 0.
#[derive(Clone, Copy, Debug)]
pub struct Conic(pub [f64; 6]);

impl Conic {
    #[inline(always)]
    pub fn value(&self, x: f64, y: f64) -> f64 {
        let [a, b, c, d, e, f] = self.0;
        a * x * x + b * x * y + c * y * y + d * x + e * y + f
    }

    /// First-order distance of a point to the curve.
    pub fn sampson(&self, x: f64, y: f64) -> f64 {
        let [a, b, c, d, e, _] = self.0;
        let gx = 2.0 * a * x + b * y + d;
        let gy = b * x + 2.0 * c * y + e;
        self.value(x, y).abs() / (gx * gx + gy * gy).sqrt().max(1e-12)
    }

    /// Whether the point's [`Conic::sampson`] distance is below `tol`, without its
    /// square root and division (RANSAC asks this of every point for every model).
    #[inline(always)]
    pub fn within(&self, x: f64, y: f64, tol: f64) -> bool {
        let [a, b, c, d, e, _] = self.0;
        let gx = 2.0 * a * x + b * y + d;
        let gy = b * x + 2.0 * c * y + e;
        let v = self.value(x, y);
        v * v < tol * tol * (gx * gx + gy * gy).max(1e-24)
    }

    pub fn to_ellipse(&self) -> Option<Ellipse> {
        let (cx, cy, ra, rb) = self.centre_axes()?;
        let [a, b, c, ..] = self.0;
        // The axis of the smaller eigenvalue is the major axis.
        let theta = 0.5 * b.atan2(a - c);
        Some(Ellipse {
            cx,
            cy,
            a: ra,
            b: rb,
            angle_rad: theta + std::f64::consts::FRAC_PI_2,
        })
    }

    /// [`Conic::to_ellipse`]'s centre and semi-axes (major first), without its angle (an
    /// `atan2`, which RANSAC's checks of each sample's shape do not need).
    #[inline]
    pub fn centre_axes(&self) -> Option<(f64, f64, f64, f64)> {
        let [a, b, c, d, e, f] = self.0;
        let det = 4.0 * a * c - b * b;
        if det <= 0.0 {
            return None;
        }
        let cx = (b * e - 2.0 * c * d) / det;
        let cy = (b * d - 2.0 * a * e) / det;
        // Value at the centre, and the quadratic form's eigenvalues.
        let f0 = f + 0.5 * (d * cx + e * cy);
        let tr = a + c;
        let disc = ((a - c) * (a - c) + b * b).sqrt();
        let (l1, l2) = (0.5 * (tr + disc), 0.5 * (tr - disc));
        let (s1, s2) = (-f0 / l1, -f0 / l2);
        if s1 <= 0.0 || s2 <= 0.0 {
            return None;
        }
        Some((cx, cy, s2.sqrt(), s1.sqrt()))
    }
}

fn cubic_real_roots(c2: f64, c1: f64, c0: f64) -> Vec<f64> {
    // x^3 + c2 x^2 + c1 x + c0 = 0
    let q = (3.0 * c1 - c2 * c2) / 9.0;
    let r = (9.0 * c2 * c1 - 27.0 * c0 - 2.0 * c2 * c2 * c2) / 54.0;
    let disc = q * q * q + r * r;
    let shift = -c2 / 3.0;
    if disc > 0.0 {
        let s = (r + disc.sqrt()).cbrt();
        let t = (r - disc.sqrt()).cbrt();
        vec![shift + s + t]
    } else {
        let th = (r / (-q * q * q).sqrt().max(1e-300))
            .clamp(-1.0, 1.0)
            .acos();
        let m = 2.0 * (-q).sqrt();
        (0..3)
            .map(|k| shift + m * ((th + 2.0 * std::f64::consts::PI * k as f64) / 3.0).cos())
            .collect()
    }
}

/// Fits an ellipse to at least 5 points; `None` if they do not determine one.
pub fn fit(points: &[[f64; 2]]) -> Option<Conic> {
    if points.len() < 5 {
        return None;
    }
    let (mx, my, s) = normalisation(points);
    let mut s1 = Matrix3::zeros();
    let mut s2 = Matrix3::zeros();
    let mut s3 = Matrix3::zeros();
    for p in points {
        let (x, y) = ((p[0] - mx) / s, (p[1] - my) / s);
        let q = Vector3::new(x * x, x * y, y * y);
        let l = Vector3::new(x, y, 1.0);
        s1 += q * q.transpose();
        s2 += q * l.transpose();
        s3 += l * l.transpose();
    }
    let t = -s3.try_inverse()? * s2.transpose();
    let m = s1 + s2 * t;
    // Premultiply by the inverse of the constraint matrix.
    let mm = Matrix3::new(
        m[(2, 0)] / 2.0,
        m[(2, 1)] / 2.0,
        m[(2, 2)] / 2.0,
        -m[(1, 0)],
        -m[(1, 1)],
        -m[(1, 2)],
        m[(0, 0)] / 2.0,
        m[(0, 1)] / 2.0,
        m[(0, 2)] / 2.0,
    );
    // Characteristic polynomial of mm.
    let c2 = -mm.trace();
    let c1 = mm[(0, 0)] * mm[(1, 1)] - mm[(0, 1)] * mm[(1, 0)] + mm[(0, 0)] * mm[(2, 2)]
        - mm[(0, 2)] * mm[(2, 0)]
        + mm[(1, 1)] * mm[(2, 2)]
        - mm[(1, 2)] * mm[(2, 1)];
    let c0 = -mm.determinant();
    let mut best: Option<Vector3<f64>> = None;
    for lambda in cubic_real_roots(c2, c1, c0) {
        let a = mm - Matrix3::identity() * lambda;
        let rows = [
            a.row(0).transpose(),
            a.row(1).transpose(),
            a.row(2).transpose(),
        ];
        let cands = [
            rows[0].cross(&rows[1]),
            rows[0].cross(&rows[2]),
            rows[1].cross(&rows[2]),
        ];
        let v = cands.iter().max_by(|p, q| p.norm().total_cmp(&q.norm()))?;
        if v.norm() < 1e-300 {
            continue;
        }
        let v = v.normalize();
        if 4.0 * v[0] * v[2] - v[1] * v[1] > 0.0 {
            best = Some(v);
        }
    }
    let a1 = best?;
    let a2 = t * a1;
    Some(denormalised(
        [a1[0], a1[1], a1[2], a2[0], a2[1], a2[2]],
        (mx, my, s),
    ))
}

/// The points' centroid and RMS distance from it: the fits work in coordinates
/// `(X - mx) / s`, for conditioning.
fn normalisation(points: &[[f64; 2]]) -> (f64, f64, f64) {
    let n = points.len() as f64;
    let (mx, my) = (
        points.iter().map(|p| p[0]).sum::<f64>() / n,
        points.iter().map(|p| p[1]).sum::<f64>() / n,
    );
    let s = (points
        .iter()
        .map(|p| (p[0] - mx).powi(2) + (p[1] - my).powi(2))
        .sum::<f64>()
        / n)
        .sqrt()
        .max(1e-9);
    (mx, my, s)
}

/// The conic of normalised coefficients `[a, b, c, d, e, f]` in image coordinates.
fn denormalised([a, b, c, d, e, f]: [f64; 6], (mx, my, s): (f64, f64, f64)) -> Conic {
    // Undo the normalisation: x = (X - mx) / s.
    let is = 1.0 / s;
    let (a, b, c) = (a * is * is, b * is * is, c * is * is);
    let (d, e) = (d * is, e * is);
    let big_d = d - 2.0 * a * mx - b * my;
    let big_e = e - 2.0 * c * my - b * mx;
    let big_f = a * mx * mx + b * mx * my + c * my * my - d * mx - e * my + f;
    Conic([a, b, c, big_d, big_e, big_f])
}

/// The conic through five points, when it is an ellipse: what [`fit`] gives for them
/// (its least squares is exact then), found as the null vector of their 5 x 6 design
/// matrix by Gaussian elimination, with no scatter matrices or eigenproblem (RANSAC fits
/// hundreds of samples a frame). `None` when the points lie on no ellipse (a hyperbola, a parabola, a line
/// pair) or do not determine one conic.
pub fn through_five(points: &[[f64; 2]; 5]) -> Option<Conic> {
    let (mx, my, s) = normalisation(points);
    let mut m = [[0.0f64; 6]; 5];
    for (row, p) in m.iter_mut().zip(points) {
        let (x, y) = ((p[0] - mx) / s, (p[1] - my) / s);
        *row = [x * x, x * y, y * y, x, y, 1.0];
    }
    // Elimination over the first five columns with partial pivoting. The constant term
    // is the conic's value at the points' centroid, which lies inside an ellipse through
    // them, so it is not zero and the five columns before it are independent.
    for col in 0..5 {
        let pivot = (col..5)
            .max_by(|&i, &j| m[i][col].abs().total_cmp(&m[j][col].abs()))
            .unwrap_or(col);
        if m[pivot][col].abs() < 1e-10 {
            return None;
        }
        m.swap(col, pivot);
        let (done, below) = m.split_at_mut(col + 1);
        let p = &done[col];
        for row in below {
            let k = row[col] / p[col];
            for (v, &q) in row[col..].iter_mut().zip(&p[col..]) {
                *v -= k * q;
            }
        }
    }
    let mut v = [0.0f64; 6];
    v[5] = 1.0;
    for r in (0..5).rev() {
        let tail: f64 = (r + 1..6).map(|j| m[r][j] * v[j]).sum();
        v[r] = -tail / m[r][r];
    }
    if 4.0 * v[0] * v[2] - v[1] * v[1] <= 0.0 {
        return None;
    }
    // The sign that makes the quadratic form positive, as the least-squares fit's.
    if v[0] < 0.0 {
        v.iter_mut().for_each(|c| *c = -*c);
    }
    Some(denormalised(v, (mx, my, s)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recovers_a_rotated_ellipse_from_an_arc() {
        let (cx, cy, a, b, th) = (120.3, 80.7, 30.0, 18.0, 0.6f64);
        let pts: Vec<[f64; 2]> = (0..40)
            .map(|k| {
                let t = 0.2 + 4.0 * k as f64 / 40.0; // most of the way round
                let (x, y) = (a * t.cos(), b * t.sin());
                [
                    cx + x * th.cos() - y * th.sin(),
                    cy + x * th.sin() + y * th.cos(),
                ]
            })
            .collect();
        let e = fit(&pts).and_then(|c| c.to_ellipse()).expect("fits");
        assert!(
            (e.cx - cx).abs() < 1e-6 && (e.cy - cy).abs() < 1e-6,
            "{e:?}"
        );
        assert!((e.a - a).abs() < 1e-6 && (e.b - b).abs() < 1e-6, "{e:?}");
        let d = (e.angle_rad - th).rem_euclid(std::f64::consts::PI);
        assert!(d < 1e-6 || (std::f64::consts::PI - d) < 1e-6, "{e:?}");
        let c = fit(&pts).expect("fits");
        assert!(pts.iter().all(|p| c.sampson(p[0], p[1]) < 1e-6));
        assert!(pts.iter().all(|p| c.within(p[0], p[1], 1e-6)));
        // A point 0.5 off the curve along its normal is within 0.6 and not within 0.4.
        let e = c.to_ellipse().expect("an ellipse");
        let off = [
            e.cx + (e.a + 0.5) * e.angle_rad.cos(),
            e.cy + (e.a + 0.5) * e.angle_rad.sin(),
        ];
        assert!(c.within(off[0], off[1], 0.6) && !c.within(off[0], off[1], 0.4));
    }

    #[test]
    fn five_points_give_the_least_squares_ellipse_or_none() {
        let (cx, cy, a, b, th) = (210.4, 190.2, 41.0, 27.5, -0.4f64);
        let on = |t: f64| {
            let (x, y) = (a * t.cos(), b * t.sin());
            [
                cx + x * th.cos() - y * th.sin(),
                cy + x * th.sin() + y * th.cos(),
            ]
        };
        // Spread round the ellipse and bunched on one arc.
        for ts in [[0.1, 1.4, 2.9, 4.0, 5.5], [0.2, 0.5, 0.7, 1.0, 1.3]] {
            let pts = ts.map(on);
            let e = through_five(&pts)
                .and_then(|c| c.to_ellipse())
                .expect("an ellipse");
            let f = fit(&pts).and_then(|c| c.to_ellipse()).expect("an ellipse");
            for (u, v) in [(e.cx, f.cx), (e.cy, f.cy), (e.a, f.a), (e.b, f.b)] {
                assert!((u - v).abs() < 1e-6, "{e:?} vs {f:?}");
            }
            assert!((e.cx - cx).abs() < 1e-6 && (e.a - a).abs() < 1e-6, "{e:?}");
            let d = (e.angle_rad - f.angle_rad).rem_euclid(std::f64::consts::PI);
            assert!(
                d < 1e-6 || std::f64::consts::PI - d < 1e-6,
                "{e:?} vs {f:?}"
            );
        }
        // On a hyperbola x y = 100, and with two points the same: no ellipse.
        let hyp = [1.0, 2.0, 5.0, 10.0, 40.0].map(|x: f64| [x, 100.0 / x]);
        assert!(through_five(&hyp).is_none());
        let mut twice = [0.1, 1.4, 2.9, 4.0, 5.5].map(on);
        twice[4] = twice[0];
        assert!(through_five(&twice).is_none());
    }

    #[test]
    fn too_few_or_collinear_points_give_none() {
        assert!(fit(&[[0.0, 0.0]; 4]).is_none());
        let line: Vec<[f64; 2]> = (0..10).map(|i| [i as f64, 2.0 * i as f64]).collect();
        assert!(fit(&line).and_then(|c| c.to_ellipse()).is_none());
    }
}
