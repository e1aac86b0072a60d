//! Behaviour of the simulated world through the public API: scripted picks
//! by friction, determinism, joint limits and the finger mimic.

use gazegrasp::eval::scripted::{self, PickCriteria};
use gazegrasp::robot::driver::ArmDriver;
use gazegrasp::robot::kinematics::{Chain, PANDA_HOME};
use gazegrasp::robot::model::RobotModel;
use gazegrasp::robot::motion::{Motion, MotionConfig};
use gazegrasp::scene::Scene;
use gazegrasp::sim::{SimArm, SimConfig, SimWorld};
use std::cell::RefCell;
use std::path::Path;
use std::rc::Rc;

fn threads() -> usize {
    std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1)
        .min(4)
}

/// Scripted picks of every object of `scene`, with the default settings.
fn scripted_picks(scene: &Scene, model: &RobotModel) -> scripted::ScriptedReport {
    scripted::run(
        scene,
        model,
        &[],
        &SimConfig::default(),
        &MotionConfig::default(),
        &PickCriteria::default(),
        threads(),
    )
}

#[test]
fn scripted_picks_lift_at_least_eleven_of_the_twelve_paper_objects() {
    let scene = Scene::paper_objects().expect("scene");
    let model = RobotModel::panda();
    let r = scripted_picks(&scene, &model);
    assert_eq!(r.total, 12);
    for o in &r.objects {
        eprintln!(
            "{:<16} lifted {:.4} held {} {:?}",
            o.name, o.lifted_m, o.held, o.failure
        );
        // Success and its stated reason agree.
        assert_eq!(o.held, o.failure.is_none(), "{}", o.name);
        if o.held {
            assert!(
                o.lifted_m >= 0.09 && o.finger_force_n.iter().all(|&f| f >= 0.5),
                "{}",
                o.name
            );
        }
    }
    assert!(r.succeeded >= 11, "only {} of 12 held", r.succeeded);
    let cats = ["seen", "familiar", "unseen"];
    for c in cats {
        assert_eq!(r.objects.iter().filter(|o| o.category == c).count(), 4);
    }
}

#[test]
fn an_empty_grasp_fails_honestly() {
    // Closing on air must not count: move the grasp 15 cm away from the apple.
    let scene = Scene::paper_objects().expect("scene");
    let model = RobotModel::panda();
    let chain = Chain::panda_arm(&model).expect("chain");
    let (apple, _) = scene.object("apple").expect("apple");
    let mut arm = SimArm::new(SimWorld::new(&scene, model, SimConfig::default()).expect("world"));
    let (mut grasp, _) = scripted::plan_top_down(&arm.world, apple, 0.0).expect("plan");
    grasp.base_from_tcp.translation.vector.y += 0.07;
    let mut m = Motion::new(&mut arm, &chain, MotionConfig::default());
    let err = m.pick(&grasp).expect_err("nothing to hold");
    assert!(
        err.to_string().contains("nothing between the fingers"),
        "{err}"
    );
}

/// Object poses, as raw bits, every 10 steps of a pick.
fn pick_trajectory(scene: &Scene, object: &str) -> Vec<u32> {
    let model = RobotModel::panda();
    let chain = Chain::panda_arm(&model).expect("chain");
    let (i, _) = scene.object(object).expect("object");
    let mut arm = SimArm::new(SimWorld::new(scene, model, SimConfig::default()).expect("world"));
    let log = Rc::new(RefCell::new(Vec::new()));
    let sink = log.clone();
    arm.observer = Some(Box::new(move |w: &SimWorld| {
        if w.steps().is_multiple_of(10) {
            let mut l = sink.borrow_mut();
            for k in 0..w.objects.len() {
                let p = w.physics.bodies[w.objects[k].body].position();
                l.extend([p.translation.x, p.translation.y, p.translation.z].map(f32::to_bits));
                l.extend(
                    [p.rotation.x, p.rotation.y, p.rotation.z, p.rotation.w].map(f32::to_bits),
                );
            }
        }
    }));
    let (grasp, _) = scripted::plan_top_down(&arm.world, i, 0.0).expect("plan");
    let mut m = Motion::new(&mut arm, &chain, MotionConfig::default());
    m.pick(&grasp).expect("pick");
    m.lift(0.1).expect("lift");
    drop(m);
    let out = log.borrow().clone();
    out
}

#[test]
fn one_seed_gives_bit_identical_object_trajectories() {
    // Random placement from a seed, then a pick: twice, bit for bit.
    let text = "name='d'\n[placement]\nseed=21\n[[objects]]\nname='toy'\n[[objects]]\nname='knife'\n[[objects]]\nname='apple'\n";
    let a = Scene::from_str(text, Path::new("d.toml"), None).expect("scene");
    let b = Scene::from_str(text, Path::new("d.toml"), None).expect("scene");
    let ta = pick_trajectory(&a, "toy");
    let tb = pick_trajectory(&b, "toy");
    assert!(ta.len() > 1000);
    assert!(ta == tb, "trajectories differ");
    // A different seed places the objects elsewhere.
    let c = Scene::from_str(text, Path::new("d.toml"), Some(22)).expect("scene");
    assert_ne!(pick_trajectory(&c, "toy")[..7], ta[..7]);
}

#[test]
fn physics_honours_joint_limits_and_the_finger_mimic() {
    let scene = Scene::from_str("name='e'\n", Path::new("e.toml"), None).expect("scene");
    let model = RobotModel::panda();
    let chain = Chain::panda_arm(&model).expect("chain");
    let mut arm = SimArm::new(SimWorld::new(&scene, model, SimConfig::default()).expect("world"));
    // Ask joint 4 for far past its upper limit (-0.0698) and joint 1 past +2.8973.
    let mut q = PANDA_HOME.to_vec();
    q[3] = 0.5;
    q[0] = 3.5;
    let zero = vec![0.0; 7];
    for _ in 0..1500 {
        arm.command_joints(&q, &zero).expect("command");
        arm.tick().expect("tick");
    }
    let s = arm.state();
    assert!(
        s.q[3] <= chain.limits.upper[3] + 0.01,
        "joint 4 at {}",
        s.q[3]
    );
    assert!(
        s.q[0] <= chain.limits.upper[0] + 0.01,
        "joint 1 at {}",
        s.q[0]
    );
    // The fingers move together: close halfway, check both joints.
    arm.command_gripper(gazegrasp::robot::driver::GripperCommand::Move {
        width_m: 0.03,
        speed_mps: 0.1,
    })
    .expect("gripper");
    for _ in 0..1000 {
        arm.tick().expect("tick");
    }
    let s = arm.state();
    assert!(
        (s.gripper_width_m - 0.03).abs() < 1e-3,
        "width {}",
        s.gripper_width_m
    );
    let tcp = arm.world.model.link_index("panda_hand").expect("hand");
    let l = arm
        .world
        .model
        .link_index("panda_leftfinger")
        .expect("left");
    let r = arm
        .world
        .model
        .link_index("panda_rightfinger")
        .expect("right");
    let hand = arm.world.link_pose(tcp);
    let yl = (hand.inverse() * arm.world.link_pose(l)).translation.y;
    let yr = (hand.inverse() * arm.world.link_pose(r)).translation.y;
    assert!(
        (yl + yr).abs() < 1e-4 && (yl - 0.015).abs() < 1e-3,
        "fingers at {yl} and {yr}"
    );
    // The arm at rest touches nothing but the base it stands on.
    assert!(
        arm.world.robot_contacts().is_empty(),
        "{:?}",
        arm.world.robot_contacts()
    );
}

#[test]
fn picks_also_hold_at_franka_control_rate_of_1khz() {
    let scene = Scene::paper_objects().expect("scene");
    let model = RobotModel::panda();
    let sim = SimConfig {
        dt_s: 0.001,
        ..SimConfig::default()
    };
    let only: Vec<String> = ["pencil", "apple", "scissors"].map(String::from).to_vec();
    let r = scripted::run(
        &scene,
        &model,
        &only,
        &sim,
        &MotionConfig::default(),
        &PickCriteria::default(),
        threads(),
    );
    assert_eq!(r.total, 3);
    assert_eq!(r.succeeded, 3, "{:?}", r.objects);
}

#[test]
fn place_puts_a_held_object_down_where_asked_and_lets_go() {
    let scene = Scene::paper_objects().expect("scene");
    let model = RobotModel::panda();
    let chain = Chain::panda_arm(&model).expect("chain");
    let (i, _) = scene.object("staples_box").expect("box");
    let mut arm = SimArm::new(SimWorld::new(&scene, model, SimConfig::default()).expect("world"));
    let (grasp, _) = scripted::plan_top_down(&arm.world, i, 0.0).expect("plan");
    let mut m = Motion::new(&mut arm, &chain, MotionConfig::default());
    m.pick(&grasp).expect("pick");
    m.lift(0.1).expect("lift");
    // Put it down 12 cm further from the robot, between the rows.
    let mut target = grasp.base_from_tcp;
    target.translation.vector.x += 0.12;
    target.translation.vector.z += 0.002;
    m.place(&target).expect("place");
    m.hold(0.5).expect("settle");
    drop(m);
    let p = arm.world.object_pose(i).translation;
    let start = scene.objects[i].world_from_object.translation;
    assert!(
        (p.x - (start.x + 0.12)).abs() < 0.01 && (p.y - start.y).abs() < 0.01,
        "at {p:?}"
    );
    assert!(
        (p.z - start.z).abs() < 0.003,
        "not resting on the table: z {}",
        p.z
    );
    let c = arm.world.contacts(i);
    assert!(
        c.left_finger_n == 0.0 && c.right_finger_n == 0.0 && c.table_n > 0.5,
        "{c:?}"
    );
}

#[test]
fn standing_cylinders_stay_put_and_are_picked() {
    // A cylinder's end has more than the four corners parry's contacts take from a face;
    // as one hull the glue stick rocked and walked and, after about two seconds, fell over.
    let text =
        "name = \"standing\"\n[table]\ncenter = [0.5, 0.0]\nsize = [1.2, 1.2, 0.05]\ntop_z = 0.0\n\
        [[objects]]\nname = \"glue_stick\"\nxy = [0.5, 0.0]\n\
        [[objects]]\nname = \"food_tin\"\nxy = [0.5, 0.15]\n\
        [[objects]]\nname = \"soda_can\"\nxy = [0.45, -0.15]\n";
    let scene = Scene::from_str(text, Path::new("standing.toml"), None).expect("scene");
    let model = RobotModel::panda();
    let mut world = SimWorld::new(&scene, model.clone(), SimConfig::default()).expect("world");
    let start: Vec<_> = (0..3).map(|i| world.object_pose(i)).collect();
    for _ in 0..1500 {
        world.step();
    }
    for (i, s) in start.iter().enumerate() {
        let p = world.object_pose(i);
        let moved = (p.translation.vector - s.translation.vector).norm();
        let tilt = (p.rotation * nalgebra::Vector3::z()).angle(&nalgebra::Vector3::z());
        assert!(
            moved < 1e-3 && tilt < 0.5f64.to_radians(),
            "{}: moved {moved} m, tilted {} deg",
            scene.objects[i].def.name,
            tilt.to_degrees()
        );
    }
    let r = scripted_picks(&scene, &model);
    assert_eq!(r.succeeded, 3, "{:?}", r.objects);
}
