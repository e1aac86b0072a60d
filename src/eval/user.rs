//! A simulated user wearing the headset: a person (eye parameters drawn from documented
//! ranges) whose eyes follow a schedule of fixation targets, with the small movements of
//! real fixations (drift and microsaccades), saccades between targets, and blinks. The
//! schedule is the trial's ground truth; the pipeline only ever sees the rendered images.

use crate::math::Pose;
use crate::render::eye::{EyeParams, EyeState};
use crate::render::rig::Rig;
use crate::rng::Rng;
use nalgebra::{Point3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct UserConfig {
    /// Eye camera frame rate.
    pub rate_hz: f64,
    /// Drift per frame (deg, standard deviation of a random walk), bounded.
    pub drift_deg: f64,
    pub drift_max_deg: f64,
    /// Microsaccades: rate and size.
    pub microsaccade_hz: f64,
    pub microsaccade_deg: [f64; 2],
    /// Blinks: rate and duration.
    pub blink_hz: f64,
    pub blink_s: f64,
    /// How long the user glances at another object before looking at the one they want.
    pub glance_s: f64,
}

impl Default for UserConfig {
    fn default() -> Self {
        UserConfig {
            rate_hz: 30.0,
            drift_deg: 0.03,
            drift_max_deg: 0.3,
            microsaccade_hz: 1.5,
            microsaccade_deg: [0.1, 0.35],
            blink_hz: 0.25,
            blink_s: 0.15,
            glance_s: 0.2,
        }
    }
}

pub struct SimUser {
    pub cfg: UserConfig,
    /// Per eye: parameters, side (+1 left) and rotation centre (head frame).
    pub eyes: Vec<(EyeParams, f64, Point3<f64>)>,
    rng: Rng,
    pub t: f64,
    /// Fixation targets in the world, each held until its end time.
    schedule: Vec<(f64, Point3<f64>)>,
    /// Current offset of the gaze from the target (yaw, pitch; rad).
    offset: (f64, f64),
    blink_until: f64,
}

impl SimUser {
    /// A person drawn with `seed`, wearing `rig`.
    pub fn new(rig: &Rig, cfg: UserConfig, seed: u64) -> Self {
        let mut rng = Rng::derive(seed, 0x05e5);
        let person = EyeParams::sample(&mut rng);
        let eyes = rig
            .eyes
            .iter()
            .map(|(side, centre, _)| {
                let p = EyeParams {
                    kappa_alpha_deg: person.kappa_alpha_deg + rng.range(-0.5, 0.5),
                    kappa_beta_deg: person.kappa_beta_deg + rng.range(-0.3, 0.3),
                    iris_seed: (rng.next_u64() % 100_000) as u32,
                    ..person.clone()
                };
                (p, *side, *centre)
            })
            .collect();
        SimUser {
            cfg,
            eyes,
            rng,
            t: 0.0,
            schedule: Vec::new(),
            offset: (0.0, 0.0),
            blink_until: f64::NEG_INFINITY,
        }
    }

    /// Re-seeds the fixational movements and blinks (per trial, so a trial's eye frames
    /// depend on its own seed only).
    pub fn reseed(&mut self, seed: u64) {
        self.rng = Rng::derive(seed, 0xe7e);
        self.offset = (0.0, 0.0);
        self.blink_until = f64::NEG_INFINITY;
    }

    /// From now on, looks at each target (world frame) for its duration; the last is
    /// held until the next call.
    pub fn look(&mut self, targets: &[(Point3<f64>, f64)]) {
        self.schedule.clear();
        let mut end = self.t;
        for (i, (p, d)) in targets.iter().enumerate() {
            end += d;
            let until = if i + 1 == targets.len() {
                f64::INFINITY
            } else {
                end
            };
            self.schedule.push((until, *p));
        }
        self.offset = (0.0, 0.0);
    }

    /// The target looked at now.
    pub fn target(&self) -> Option<Point3<f64>> {
        self.schedule
            .iter()
            .find(|(until, _)| self.t < *until)
            .map(|(_, p)| *p)
    }

    /// Advances one frame; the eyes' states at the new time, head frame.
    pub fn frame(&mut self, world_from_head: &Pose) -> (f64, Vec<EyeState>) {
        let dt = 1.0 / self.cfg.rate_hz;
        let before = self.target();
        self.t += dt;
        let target = self.target();
        if before != target {
            self.offset = (0.0, 0.0);
        }
        // Fixational movement.
        let s = self.cfg.drift_deg.to_radians();
        let lim = self.cfg.drift_max_deg.to_radians();
        self.offset.0 = (self.offset.0 + self.rng.normal() * s).clamp(-lim, lim);
        self.offset.1 = (self.offset.1 + self.rng.normal() * s).clamp(-lim, lim);
        if self.rng.f64() < self.cfg.microsaccade_hz * dt {
            let a = self.rng.range(0.0, std::f64::consts::TAU);
            let m = self
                .rng
                .range(self.cfg.microsaccade_deg[0], self.cfg.microsaccade_deg[1])
                .to_radians();
            // Corrective: towards the target more often than away.
            self.offset = (
                (self.offset.0 * 0.3 + m * a.cos()).clamp(-lim, lim),
                (self.offset.1 * 0.3 + m * a.sin()).clamp(-lim, lim),
            );
        }
        if self.t >= self.blink_until && self.rng.f64() < self.cfg.blink_hz * dt {
            self.blink_until = self.t + self.cfg.blink_s;
        }
        let blink = self.t < self.blink_until;
        let head_from_world = world_from_head.inverse();
        let mid = self.eyes.iter().map(|e| e.2.coords).sum::<Vector3<f64>>()
            / self.eyes.len().max(1) as f64;
        let aim = target
            .map(|p| head_from_world * p)
            .unwrap_or(Point3::from(mid + Vector3::new(0.7, 0.0, -0.3)));
        let d = aim.coords - mid;
        let yaw = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), self.offset.0);
        let side = Vector3::z()
            .cross(&d)
            .try_normalize(1e-9)
            .unwrap_or(Vector3::y());
        let pitch =
            UnitQuaternion::from_axis_angle(&nalgebra::Unit::new_normalize(side), -self.offset.1);
        let aim = Point3::from(mid + yaw * (pitch * d));
        let states = self
            .eyes
            .iter()
            .map(|(p, side, c)| {
                let mut p = p.clone();
                if blink {
                    p.openness = 0.05;
                }
                EyeState::looking_at(p, *c, *side, &aim)
            })
            .collect();
        (self.t, states)
    }
}
