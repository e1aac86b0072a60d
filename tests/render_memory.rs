//! Memory across many frames. Lavapipe compiles (and keeps, about 2 MB each) a shader
//! variant for every new value of a uniform that alone decides a branch or a loop's end;
//! `eye.wgsl` and `scene.wgsl` avoid such uniforms, and this test fails if one creeps back,
//! as a study's memory would otherwise grow frame by frame. One test in its own binary, so
//! that nothing else allocates while it reads the process's resident memory.

use gazegrasp::render::eye::{EyeParams, EyeState};
use gazegrasp::render::near_eye::NearEyeSettings;
use gazegrasp::render::rig::{look_at, Rig};
use gazegrasp::render::scene::{light, SceneMeshes};
use gazegrasp::render::{Camera, Intrinsics, Renderer};
use gazegrasp::rng::Rng;
use gazegrasp::robot::model::RobotModel;
use gazegrasp::scene::Scene;
use gazegrasp::sim::{SimConfig, SimWorld};
use nalgebra::Point3;

/// Resident memory of this process in MB, from `/proc/self/status` (Linux).
fn resident_mb() -> Option<f64> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = status.lines().find(|l| l.starts_with("VmRSS:"))?;
    let kb: f64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb / 1024.0)
}

/// Resident memory before 40 calls of `frame` (after six to warm up) and how much it grew.
fn growth_over_40_frames(frame: &mut impl FnMut(u32)) -> (f64, f64) {
    for i in 0..6 {
        frame(i);
    }
    let before = resident_mb().expect("read above");
    for i in 6..46 {
        frame(i);
    }
    (before, resident_mb().expect("read above") - before)
}

#[test]
fn frames_of_new_eyes_gazes_and_camera_poses_keep_memory_flat() {
    if resident_mb().is_none() {
        eprintln!("no /proc/self/status here: the resident memory cannot be read");
        return;
    }
    let rig = Rig::default_rig().expect("rig");
    let (side, centre, cams) = &rig.eyes[0];
    let cam = &cams[0].1;
    let mut r = Renderer::new().unwrap_or_else(|e| panic!("this test needs a GPU adapter: {e}"));
    let mut rng = Rng::new(11);
    let mut frame = |i: u32| {
        let params = EyeParams {
            openness: [1.0, 0.6, 0.0][i as usize % 3],
            ..EyeParams::sample(&mut rng)
        };
        let target = Point3::new(0.6, rng.range(-0.2, 0.2), rng.range(-0.3, 0.1));
        let eye = EyeState::looking_at(params, *centre, *side, &target);
        let s = NearEyeSettings {
            noise_seed: i,
            exposure: rng.range(1.2, 2.0),
            ..NearEyeSettings::default()
        };
        r.render_near_eye(cam, &eye, &s).expect("render");
    };
    let (before, grown) = growth_over_40_frames(&mut frame);
    // A variant per frame would add about 80 MB over these 40 frames.
    assert!(
        grown < 25.0,
        "resident memory grew {grown:.1} MB over 40 near-eye frames (from {before:.0} MB)"
    );

    let scene = Scene::paper_objects().expect("scene");
    let world = SimWorld::new(&scene, RobotModel::panda(), SimConfig::default()).expect("world");
    let inst = SceneMeshes::new(&scene, &world).instances(&world);
    let mut view = |_: u32| {
        let eye = Point3::new(
            rng.range(0.3, 0.6),
            rng.range(-0.2, 0.2),
            rng.range(0.3, 0.6),
        );
        let cam = Camera {
            intrinsics: Intrinsics::d435i_color(),
            world_from_camera: look_at(&eye, &Point3::new(0.5, 0.0, 0.0)).expect("pose"),
        };
        let mut l = light(&scene);
        l.direction[0] += rng.range(-0.3, 0.3);
        l.intensity *= rng.range(0.8, 1.2);
        l.ambient *= rng.range(0.8, 1.2);
        r.render(&cam, &inst, &l).expect("render");
    };
    let (before, grown) = growth_over_40_frames(&mut view);
    assert!(
        grown < 25.0,
        "resident memory grew {grown:.1} MB over 40 RGB-D frames (from {before:.0} MB)"
    );
}
