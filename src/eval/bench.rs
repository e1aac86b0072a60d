//! Benchmarks that print the figures recorded in the README.

use crate::robot::driver::ArmDriver;
use crate::robot::kinematics::{Chain, PANDA_HOME};
use crate::robot::model::RobotModel;
use crate::robot::trajectory::joint_move;
use crate::scene::Scene;
use crate::sim::{SimArm, SimConfig, SimWorld};
use serde::Serialize;

#[derive(Debug, Serialize)]
pub struct PhysicsBench {
    pub scene: String,
    pub objects: usize,
    pub dt_s: f64,
    pub simulated_s: f64,
    pub wall_s: f64,
    pub real_time_factor: f64,
    pub us_per_step: f64,
    pub threads: usize,
}

/// Steps the scene for `seconds` while the arm sweeps back and forth over
/// the table, on one thread.
pub fn physics(
    scene: &Scene,
    model: &RobotModel,
    cfg: &SimConfig,
    seconds: f64,
) -> anyhow::Result<PhysicsBench> {
    let chain = Chain::panda_arm(model)?;
    let mut arm = SimArm::new(SimWorld::new(scene, model.clone(), cfg.clone())?);
    let a = PANDA_HOME.to_vec();
    let mut b = a.clone();
    b[0] += 0.8;
    b[1] += 0.4;
    b[3] += 0.5;
    let out = joint_move(&a, &b, &chain.limits, 0.5, cfg.dt_s);
    let back = joint_move(&b, &a, &chain.limits, 0.5, cfg.dt_s);
    let steps = (seconds / cfg.dt_s).round() as usize;
    let start = std::time::Instant::now();
    let cycle: Vec<(&Vec<f64>, &Vec<f64>)> = out
        .q
        .iter()
        .zip(&out.dq)
        .chain(back.q.iter().zip(&back.dq))
        .collect();
    for k in 0..steps {
        let (q, dq) = cycle[k % cycle.len()];
        arm.command_joints(q, dq)?;
        arm.tick()?;
    }
    let wall = start.elapsed().as_secs_f64();
    let sim = steps as f64 * cfg.dt_s;
    Ok(PhysicsBench {
        scene: scene.file.name.clone(),
        objects: scene.objects.len(),
        dt_s: cfg.dt_s,
        simulated_s: sim,
        wall_s: wall,
        real_time_factor: sim / wall,
        us_per_step: wall / steps as f64 * 1e6,
        threads: 1,
    })
}
