//! Loading a URDF laid out like the official franka_description one, whose
//! meshes are mostly not on disk: the loader falls back to simple collision
//! shapes with warnings, and the kinematics and the world still work.

use gazegrasp::math::pose_error;
use gazegrasp::robot::kinematics::{panda_dh_flange, Chain, IkConfig, PANDA_HOME};
use gazegrasp::robot::model::{RobotModel, Shape};
use gazegrasp::scene::Scene;
use gazegrasp::sim::{SimConfig, SimWorld};
use std::path::Path;

fn fixture() -> RobotModel {
    RobotModel::from_file(Path::new(
        "tests/data/franka_description/robots/panda_arm_hand.urdf",
    ))
    .expect("loads")
}

#[test]
fn official_layout_loads_with_fallbacks_and_warnings() {
    let m = fixture();
    // link0's collision mesh exists and becomes a convex hull of its vertices.
    let link0 = &m.links[m.link_index("panda_link0").expect("link0")];
    assert!(
        matches!(link0.collision[0].shape, Shape::ConvexHull { ref points } if points.len() == 36)
    );
    // Missing meshes are warned about, per link, and replaced.
    assert!(
        m.warnings
            .iter()
            .any(|w| w.contains("panda_link3") && w.contains("link3.stl")),
        "{:?}",
        m.warnings
    );
    assert!(
        m.warnings.iter().any(|w| w.contains(".dae")),
        "{:?}",
        m.warnings
    );
    for l in &m.links {
        if l.name != "panda_link8" {
            assert!(!l.collision.is_empty(), "{} has no collision shape", l.name);
        }
    }
}

#[test]
fn official_layout_gives_the_same_kinematics() {
    let m = fixture();
    let flange =
        Chain::new(&m, "panda_link0", "panda_link8", Default::default(), None).expect("chain");
    let q = [0.3, -0.5, 0.4, -2.0, 0.2, 1.9, -0.6];
    let (dp, dr) = pose_error(&flange.forward(&q).expect("fk"), &panda_dh_flange(&q));
    assert!(dp < 1e-9 && dr < 1e-9);
    let ours = Chain::panda_arm(&RobotModel::panda()).expect("ours");
    let theirs = Chain::panda_arm(&m).expect("theirs");
    let target = ours.forward(&q).expect("fk");
    let sol = theirs
        .inverse(&target, &PANDA_HOME, &IkConfig::default())
        .expect("ik");
    let (dp, _) = pose_error(&ours.forward(&sol).expect("fk"), &target);
    assert!(dp < 1e-3);
}

#[test]
fn official_layout_builds_a_world_that_steps() {
    let scene = Scene::from_str("name='e'\n", Path::new("e.toml"), None).expect("scene");
    let mut w = SimWorld::new(&scene, fixture(), SimConfig::default()).expect("world");
    let q0 = w.arm_state().0;
    for _ in 0..200 {
        w.step();
    }
    let (q, _) = w.arm_state();
    let drift = q
        .iter()
        .zip(&q0)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f64::max);
    assert!(drift < 0.01, "arm drifted {drift} rad holding still");
}
