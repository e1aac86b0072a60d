//! Joint trajectories that respect the velocity and acceleration limits:
//! rest-to-rest moves with a quintic time scaling, and Cartesian straight
//! lines through closely spaced IK waypoints joined by a C1 spline and timed
//! by the same scaling.

use super::kinematics::{Chain, IkConfig, JointLimits, KinematicsError};
use crate::math::Pose;

/// Peak of ds/dt and d2s/dt2 for s(t) = 10t^3 - 15t^4 + 6t^5 over unit time.
const QUINTIC_PEAK_VEL: f64 = 1.875;
const QUINTIC_PEAK_ACC: f64 = 5.773_502_691_896_258;

fn quintic(t: f64) -> (f64, f64, f64) {
    let t = t.clamp(0.0, 1.0);
    let (t2, t3) = (t * t, t * t * t);
    (
        t3 * (10.0 - 15.0 * t + 6.0 * t2),
        30.0 * t2 * (1.0 - t) * (1.0 - t),
        60.0 * t * (1.0 - t) * (1.0 - 2.0 * t),
    )
}

/// A trajectory sampled at the control period.
#[derive(Clone, Debug, Default)]
pub struct Trajectory {
    pub dt: f64,
    pub q: Vec<Vec<f64>>,
    pub dq: Vec<Vec<f64>>,
}

impl Trajectory {
    pub fn duration_s(&self) -> f64 {
        self.q.len().saturating_sub(1) as f64 * self.dt
    }

    pub fn last(&self) -> Option<&[f64]> {
        self.q.last().map(|v| v.as_slice())
    }
}

/// A joint path q(s), s in [0, 1], through waypoints (Catmull-Rom on
/// uniform knots, so q is C1).
struct Path {
    points: Vec<Vec<f64>>,
}

impl Path {
    fn eval(&self, s: f64) -> (Vec<f64>, Vec<f64>) {
        let n = self.points.len();
        if n == 1 {
            return (self.points[0].clone(), vec![0.0; self.points[0].len()]);
        }
        let segs = (n - 1) as f64;
        let x = s.clamp(0.0, 1.0) * segs;
        let k = (x.floor() as usize).min(n - 2);
        let u = x - k as f64;
        let p = |i: isize| &self.points[i.clamp(0, n as isize - 1) as usize];
        let (p0, p1, p2, p3) = (
            p(k as isize - 1),
            p(k as isize),
            p(k as isize + 1),
            p(k as isize + 2),
        );
        let (h00, h10, h01, h11) = (
            2.0 * u * u * u - 3.0 * u * u + 1.0,
            u * u * u - 2.0 * u * u + u,
            -2.0 * u * u * u + 3.0 * u * u,
            u * u * u - u * u,
        );
        let (d00, d10, d01, d11) = (
            6.0 * u * u - 6.0 * u,
            3.0 * u * u - 4.0 * u + 1.0,
            -6.0 * u * u + 6.0 * u,
            3.0 * u * u - 2.0 * u,
        );
        let dof = p1.len();
        let mut q = vec![0.0; dof];
        let mut dqds = vec![0.0; dof];
        for j in 0..dof {
            // Tangents in knot units; one-sided at the ends.
            let m1 = if k == 0 {
                p2[j] - p1[j]
            } else {
                0.5 * (p2[j] - p0[j])
            };
            let m2 = if k + 2 >= n {
                p2[j] - p1[j]
            } else {
                0.5 * (p3[j] - p1[j])
            };
            q[j] = h00 * p1[j] + h10 * m1 + h01 * p2[j] + h11 * m2;
            dqds[j] = (d00 * p1[j] + d10 * m1 + d01 * p2[j] + d11 * m2) * segs;
        }
        (q, dqds)
    }
}

/// Times a path with the quintic scaling so that every joint's velocity and
/// acceleration stay within `scale` times its limits, and `min_duration_s`.
fn time_path(
    path: &Path,
    limits: &JointLimits,
    scale: f64,
    min_duration_s: f64,
    dt: f64,
) -> Trajectory {
    let dof = path.points[0].len();
    // Bounds of |dq/ds| and |d2q/ds2| along the path, from dense samples.
    let samples = 200 * path.points.len().max(2);
    let mut d1 = vec![0.0f64; dof];
    let mut d2 = vec![0.0f64; dof];
    let h = 1.0 / samples as f64;
    let mut prev = path.eval(0.0).1;
    for i in 1..=samples {
        let (_, d) = path.eval(i as f64 * h);
        for j in 0..dof {
            d1[j] = d1[j].max(d[j].abs());
            d2[j] = d2[j].max(((d[j] - prev[j]) / h).abs());
        }
        prev = d;
    }
    let mut t = min_duration_s.max(dt);
    for j in 0..dof {
        let v = limits.max_velocity[j] * scale;
        let a = limits.max_acceleration[j] * scale;
        t = t.max(QUINTIC_PEAK_VEL * d1[j] / v);
        // |q''| <= |q_s| s'' + |q_ss| s'^2 <= (|q_s| 5.77 + |q_ss| 1.875^2) / T^2
        t = t.max(
            ((QUINTIC_PEAK_ACC * d1[j] + QUINTIC_PEAK_VEL * QUINTIC_PEAK_VEL * d2[j]) / a).sqrt(),
        );
    }
    let steps = (t / dt).ceil() as usize;
    let t = steps as f64 * dt;
    let mut traj = Trajectory {
        dt,
        q: Vec::with_capacity(steps + 1),
        dq: Vec::with_capacity(steps + 1),
    };
    for i in 0..=steps {
        let (s, sd, _) = quintic(i as f64 / steps as f64);
        let (q, dqds) = path.eval(s);
        traj.dq.push(dqds.iter().map(|d| d * sd / t).collect());
        traj.q.push(q);
    }
    traj
}

/// A rest-to-rest joint move.
pub fn joint_move(q0: &[f64], q1: &[f64], limits: &JointLimits, scale: f64, dt: f64) -> Trajectory {
    time_path(
        &Path {
            points: vec![q0.to_vec(), q1.to_vec()],
        },
        limits,
        scale,
        0.05,
        dt,
    )
}

/// A straight TCP line from the pose at `q0` to `target`, at most
/// `max_speed_mps`, with IK every `step_m`. Fails if a waypoint is
/// unreachable or the joint path jumps (a configuration change).
pub fn cartesian_line(
    chain: &Chain,
    q0: &[f64],
    target: &Pose,
    max_speed_mps: f64,
    scale: f64,
    dt: f64,
    ik: &IkConfig,
) -> Result<Trajectory, KinematicsError> {
    let start = chain.forward(q0)?;
    let dist = (target.translation.vector - start.translation.vector).norm();
    let angle = start.rotation.angle_to(&target.rotation);
    let n = ((dist / 0.005).max(angle / 0.05).ceil() as usize).max(1);
    let mut points = vec![q0.to_vec()];
    let tight = IkConfig {
        restarts: 0,
        position_tolerance_m: ik.position_tolerance_m.min(1e-4),
        ..ik.clone()
    };
    for i in 1..=n {
        let u = i as f64 / n as f64;
        let pose = Pose::from_parts(
            start
                .translation
                .vector
                .lerp(&target.translation.vector, u)
                .into(),
            start.rotation.slerp(&target.rotation, u),
        );
        let prev = points.last().expect("has a start").clone();
        let q = chain
            .inverse(&pose, &prev, &tight)
            .or_else(|_| chain.inverse(&pose, &prev, ik))?;
        let jump = q
            .iter()
            .zip(&prev)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max);
        if jump > 0.25 {
            return Err(KinematicsError::Unreachable {
                position_error_m: 0.0,
                orientation_error_deg: jump.to_degrees(),
            });
        }
        points.push(q);
    }
    let min_t = QUINTIC_PEAK_VEL * dist / max_speed_mps;
    Ok(time_path(&Path { points }, &chain.limits, scale, min_t, dt))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::kinematics::PANDA_HOME;
    use crate::robot::model::RobotModel;
    use nalgebra::Translation3;

    fn check_limits(traj: &Trajectory, limits: &JointLimits) {
        let dt = traj.dt;
        for (k, w) in traj.q.windows(3).enumerate() {
            for (j, ((a0, a1), a2)) in w[0].iter().zip(&w[1]).zip(&w[2]).enumerate() {
                let v = (a2 - a0) / (2.0 * dt);
                let a = (a2 - 2.0 * a1 + a0) / (dt * dt);
                assert!(
                    v.abs() <= limits.max_velocity[j] * 1.01,
                    "step {k} joint {j} v {v}"
                );
                assert!(
                    a.abs() <= limits.max_acceleration[j] * 1.02,
                    "step {k} joint {j} a {a}"
                );
            }
        }
        for (q, dq) in traj.q.iter().zip(&traj.dq) {
            for j in 0..q.len() {
                assert!(dq[j].abs() <= limits.max_velocity[j] * 1.001);
                assert!(q[j] >= limits.lower[j] - 1e-9 && q[j] <= limits.upper[j] + 1e-9);
            }
        }
    }

    #[test]
    fn joint_moves_respect_limits_and_end_at_rest() {
        let chain = Chain::panda_arm(&RobotModel::panda()).expect("chain");
        let q1 = [1.5, 0.3, -1.0, -1.2, 1.0, 2.5, -1.5];
        let t = joint_move(&PANDA_HOME, &q1, &chain.limits, 1.0, 0.001);
        check_limits(&t, &chain.limits);
        let last = t.last().expect("samples");
        assert!(last.iter().zip(&q1).all(|(a, b)| (a - b).abs() < 1e-12));
        assert!(t.dq.last().expect("samples").iter().all(|v| v.abs() < 1e-9));
        assert!(t.duration_s() > 0.5);
    }

    #[test]
    fn cartesian_lines_are_straight_and_within_limits() {
        let chain = Chain::panda_arm(&RobotModel::panda()).expect("chain");
        let start = chain.forward(&PANDA_HOME).expect("fk");
        let target = Translation3::new(0.05, 0.1, -0.25) * start;
        let t = cartesian_line(
            &chain,
            &PANDA_HOME,
            &target,
            0.2,
            1.0,
            0.001,
            &IkConfig::default(),
        )
        .expect("line");
        check_limits(&t, &chain.limits);
        let (a, b) = (start.translation.vector, target.translation.vector);
        let dir = (b - a).normalize();
        for q in t.q.iter().step_by(20) {
            let p = chain.forward(q).expect("fk").translation.vector - a;
            let off = (p - dir * p.dot(&dir)).norm();
            assert!(off < 1e-3, "off the line by {off}");
        }
        let end = chain.forward(t.last().expect("samples")).expect("fk");
        assert!((end.translation.vector - b).norm() < 5e-4);
        // At most the requested speed, so 0.28 m takes at least 0.28/0.2 s.
        assert!(t.duration_s() >= 0.27 / 0.2);
    }
}
