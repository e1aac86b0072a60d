//! Benchmarks that print the figures recorded in the README.

use crate::robot::driver::ArmDriver;
use crate::robot::kinematics::{Chain, PANDA_HOME};
use crate::robot::model::RobotModel;
use crate::robot::trajectory::joint_move;
use crate::scene::Scene;
use crate::sim::{SimArm, SimConfig, SimWorld};
use serde::Serialize;
use std::path::Path;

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

#[derive(Debug, Serialize)]
pub struct RenderBench {
    pub scene: String,
    pub adapter: String,
    pub width: u32,
    pub height: u32,
    pub triangles: usize,
    pub frames: usize,
    /// Colour + depth render, readback and the D435i depth model, per frame.
    pub rgbd_ms: f64,
    /// The render and readback alone.
    pub render_ms: f64,
    pub depth_model_ms: f64,
    /// One 400x400 near-eye IR image (the default settings: 2x2 samples in pixels an
    /// edge crosses, noise), and at 192x192, including readback.
    pub near_eye_ms: f64,
    pub near_eye_192_ms: f64,
    /// The same at one sample a pixel everywhere.
    pub near_eye_1spp_ms: f64,
    /// The same with the 2x2 samples in every pixel (not adaptive).
    pub near_eye_full_ms: f64,
}

/// Renders the hand camera's RGB-D `frames` times (after one warm-up).
pub fn render(scene: &Scene, model: RobotModel, frames: usize) -> anyhow::Result<RenderBench> {
    use crate::render::depth_model::DepthModel;
    use crate::render::scene::{hand_camera, light, SceneMeshes};
    let world = SimWorld::new(scene, model, SimConfig::default())?;
    let mut r = crate::render::Renderer::new()?;
    let meshes = SceneMeshes::new(scene, &world);
    let inst = meshes.instances(&world);
    let cam = hand_camera(&world);
    let l = light(scene);
    let dm = DepthModel::default();
    r.render(&cam, &inst, &l)?;
    let (mut t_render, mut t_depth) = (0.0, 0.0);
    let k = cam.intrinsics;
    for _ in 0..frames {
        let t0 = std::time::Instant::now();
        let f = r.render(&cam, &inst, &l)?;
        let t1 = std::time::Instant::now();
        let d = dm.apply_to(&f, &k, |_| Default::default(), 0);
        std::hint::black_box(d);
        t_render += (t1 - t0).as_secs_f64();
        t_depth += t1.elapsed().as_secs_f64();
    }
    let n = frames as f64;
    let rig = crate::render::rig::Rig::default_rig()?;
    let (side, centre, cams) = &rig.eyes[0];
    let eye = crate::render::eye::EyeState::looking_at(
        Default::default(),
        *centre,
        *side,
        &nalgebra::Point3::new(0.6, 0.0, -0.1),
    );
    let mut time_eye = |size: u32, samples: u32, adaptive: bool| -> anyhow::Result<f64> {
        let mut cam = cams[0].1.clone();
        cam.intrinsics = crate::render::Intrinsics::from_hfov(size, size, 38.0);
        let s = crate::render::near_eye::NearEyeSettings {
            samples,
            adaptive,
            ..Default::default()
        };
        r.render_near_eye(&cam, &eye, &s)?;
        let t0 = std::time::Instant::now();
        for _ in 0..frames {
            std::hint::black_box(r.render_near_eye(&cam, &eye, &s)?);
        }
        Ok(t0.elapsed().as_secs_f64() / n * 1e3)
    };
    let near_eye_ms = time_eye(400, 2, true)?;
    let near_eye_192_ms = time_eye(192, 2, true)?;
    let near_eye_1spp_ms = time_eye(400, 1, true)?;
    let near_eye_full_ms = time_eye(400, 2, false)?;
    Ok(RenderBench {
        near_eye_ms,
        near_eye_192_ms,
        near_eye_1spp_ms,
        near_eye_full_ms,
        scene: scene.file.name.clone(),
        adapter: format!("{} ({})", r.adapter_name, r.backend),
        width: k.width,
        height: k.height,
        triangles: inst.iter().map(|i| i.mesh.triangles.len()).sum(),
        frames,
        rgbd_ms: (t_render + t_depth) / n * 1e3,
        render_ms: t_render / n * 1e3,
        depth_model_ms: t_depth / n * 1e3,
    })
}

/// One config and input of `bench grasp`.
#[derive(Debug, Serialize)]
pub struct GraspBenchRow {
    pub config: String,
    pub input: String,
    /// "random" (freshly initialised) or the trained weights' file.
    pub weights: String,
    pub parameters: usize,
    pub forward_ms_median: f64,
    pub forward_ms_min: f64,
    /// The process's peak resident memory after this row (monotone over rows).
    pub peak_rss_mb: f64,
    /// The paper's GPU latency of the same backbone size, where it gives one.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub paper_gpu_ms: Option<f64>,
}

/// The forward time of one model at 224x224, batch 1, on a fixed random input.
fn time_forward(
    m: &crate::grasp::GraspFormer,
    weights: &str,
    parameters: usize,
    runs: usize,
) -> anyhow::Result<GraspBenchRow> {
    use candle_core::{Device, Tensor};
    let input = m.config.input;
    let x = Tensor::randn(0f32, 1.0, (1, input.channels(), 224, 224), &Device::Cpu)?;
    for _ in 0..2 {
        m.predict(&x)?;
    }
    let mut ms = Vec::with_capacity(runs);
    for _ in 0..runs {
        let t = std::time::Instant::now();
        let maps = m.predict(&x)?;
        // Reading one value forces the whole graph on any device.
        maps.quality.flatten_all()?.get(0)?.to_scalar::<f32>()?;
        ms.push(t.elapsed().as_secs_f64() * 1e3);
    }
    ms.sort_by(f64::total_cmp);
    let name = m.config.name.clone();
    eprintln!(
        "bench grasp: {name} {} ({weights}) {:.1} ms",
        input.name(),
        ms[ms.len() / 2]
    );
    Ok(GraspBenchRow {
        paper_gpu_ms: match name.as_str() {
            "tiny" => Some(47.0),
            "small" => Some(56.0),
            "base" => Some(88.0),
            _ => None,
        },
        config: name,
        input: input.name().into(),
        weights: weights.into(),
        parameters,
        forward_ms_median: ms[ms.len() / 2],
        forward_ms_min: ms[0],
        peak_rss_mb: peak_rss_mb(),
    })
}

#[derive(Debug, Serialize)]
pub struct GraspBench {
    pub size: usize,
    pub batch: usize,
    pub threads: usize,
    pub rows: Vec<GraspBenchRow>,
}

/// Peak resident set size of this process (Linux; 0 elsewhere).
pub fn peak_rss_mb() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM:"))
                .and_then(|l| l.split_whitespace().nth(1)?.parse::<f64>().ok())
        })
        .map(|kb| kb / 1024.0)
        .unwrap_or(0.0)
}

/// Forward time of randomly initialised models at 224x224, batch 1, on the CPU, and of
/// trained weights where given (their activations, unlike random ones', are those the
/// pipeline runs into).
pub fn grasp(
    configs: &[String],
    trained: Option<&Path>,
    runs: usize,
) -> anyhow::Result<GraspBench> {
    use crate::grasp::{GraspFormer, GraspFormerConfig, InputKind};
    use candle_core::Device;
    let dev = Device::Cpu;
    // Weights that do not load fail before anything is timed.
    let trained_model = trained.map(|p| GraspFormer::load(p, &dev)).transpose()?;
    let mut rows = Vec::new();
    for name in configs {
        for input in InputKind::ALL {
            let cfg = GraspFormerConfig::preset(name, input)
                .ok_or_else(|| anyhow::anyhow!("unknown config {name}"))?;
            let vm = candle_nn::VarMap::new();
            let m = GraspFormer::init(&cfg, &vm, &dev)?;
            let parameters = vm.all_vars().iter().map(|v| v.elem_count()).sum();
            rows.push(time_forward(&m, "random", parameters, runs)?);
        }
    }
    if let (Some(path), Some(m)) = (trained, &trained_model) {
        // The same config freshly made has the same parameters.
        let vm = candle_nn::VarMap::new();
        GraspFormer::init(&m.config, &vm, &dev)?;
        let parameters = vm.all_vars().iter().map(|v| v.elem_count()).sum();
        rows.push(time_forward(
            m,
            &path.display().to_string(),
            parameters,
            runs,
        )?);
    }
    Ok(GraspBench {
        size: 224,
        batch: 1,
        threads: std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1),
        rows,
    })
}
