//! The Franka driver against a real implementation of Franka's network protocol:
//! franka-sim (PyPI), started here on 127.0.0.1 from its Python API, with the arm model
//! `gazegrasp export-mjcf` writes (through `FR3_MJCF`, so it runs offline). The test reads
//! the robot state, runs a joint motion through `ArmDriver` and drives the hand.
//!
//! `.ci/run` installs franka-sim. Where it is missing the test fails, saying how to install
//! it; `GAZEGRASP_SKIP_FRANKA_SIM=1` turns that into a loud skip for machines that cannot.
#![cfg(feature = "franka")]

mod common;

use gazegrasp::hw::franka::{FrankaArm, FrankaConfig};
use gazegrasp::robot::driver::{ArmDriver, GripperCommand};
use gazegrasp::robot::model::RobotModel;
use std::net::TcpStream;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const SERVER: &str = r#"
import logging, signal, sys
logging.basicConfig(level=logging.WARNING)
from franka_sim import FrankaSimServer
server = FrankaSimServer(host="127.0.0.1", enable_gripper=True)
signal.signal(signal.SIGTERM, lambda *a: sys.exit(0))
try:
    server.start()
finally:
    server.stop()
"#;

fn python() -> String {
    std::env::var("GAZEGRASP_PYTHON").unwrap_or_else(|_| "python3".into())
}

/// Kills the server when the test ends, however it ends.
struct Server(Child);

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn franka_sim_available() -> Result<(), String> {
    let out = Command::new(python())
        .args(["-c", "import franka_sim, mujoco; print(mujoco.__version__)"])
        .output()
        .map_err(|e| format!("cannot run {}: {e}", python()))?;
    if out.status.success() {
        Ok(())
    } else {
        Err(String::from_utf8_lossy(&out.stderr).into_owned())
    }
}

fn wait_for_port(server: &mut Server, addr: &str, log: &std::path::Path) {
    let deadline = Instant::now() + Duration::from_secs(120);
    loop {
        if let Ok(Some(status)) = server.0.try_wait() {
            panic!(
                "franka-sim exited ({status}) before listening:\n{}",
                std::fs::read_to_string(log).unwrap_or_default()
            );
        }
        if TcpStream::connect_timeout(&addr.parse().expect("address"), Duration::from_millis(200))
            .is_ok()
        {
            return;
        }
        assert!(
            Instant::now() < deadline,
            "franka-sim did not listen on {addr} within 120 s:\n{}",
            std::fs::read_to_string(log).unwrap_or_default()
        );
        std::thread::sleep(Duration::from_millis(200));
    }
}

/// Runs `arm` until `done` holds or `timeout_s` passes; returns whether it held.
fn run_until(
    arm: &mut FrankaArm,
    timeout_s: f64,
    mut each: impl FnMut(&mut FrankaArm),
    done: impl Fn(&FrankaArm) -> bool,
) -> bool {
    let t0 = Instant::now();
    while t0.elapsed().as_secs_f64() < timeout_s {
        each(arm);
        arm.tick().expect("tick");
        if done(arm) {
            return true;
        }
    }
    false
}

#[test]
fn franka_driver_reads_state_moves_joints_and_drives_the_hand_on_franka_sim() {
    if let Err(why) = franka_sim_available() {
        if std::env::var("GAZEGRASP_SKIP_FRANKA_SIM").as_deref() == Ok("1") {
            eprintln!(
                "\n*** SKIPPED: franka-sim is not installed ({}); the Franka driver is \
                 UNTESTED on this machine. `pip install franka-sim` to run it. ***\n",
                why.trim()
            );
            return;
        }
        panic!(
            "franka-sim is not installed, so the Franka driver cannot be tested: {why}\n\
             install it with `pip install franka-sim` (as .ci/run does), or set \
             GAZEGRASP_SKIP_FRANKA_SIM=1 to skip loudly"
        );
    }
    let dir = common::tmp("franka", "sim");
    let mjcf = dir.join("panda.xml");
    std::fs::write(
        &mjcf,
        gazegrasp::robot::mjcf::to_mjcf(&RobotModel::panda(), 7),
    )
    .unwrap();
    let log = dir.join("franka-sim.log");
    let log_file = std::fs::File::create(&log).unwrap();
    let child = Command::new(python())
        .args(["-c", SERVER])
        .env("FR3_MJCF", &mjcf)
        .stdin(Stdio::null())
        .stdout(log_file.try_clone().unwrap())
        .stderr(log_file)
        .spawn()
        .expect("starts python");
    let mut server = Server(child);
    wait_for_port(&mut server, "127.0.0.1:1337", &log);
    wait_for_port(&mut server, "127.0.0.1:1338", &log);
    let server_log = || std::fs::read_to_string(&log).unwrap_or_default();

    let mut arm = FrankaArm::connect(FrankaConfig::simulated("127.0.0.1"))
        .unwrap_or_else(|e| panic!("{e}\n{}", server_log()));

    // The state: seven finite joints, coming to rest after the server's start-up settle.
    let settled = run_until(
        &mut arm,
        10.0,
        |_| {},
        |a| {
            let s = a.state();
            s.q.iter().all(|v| v.is_finite()) && s.dq.iter().all(|v| v.abs() < 0.01)
        },
    );
    let s0 = arm.state();
    assert_eq!(s0.q.len(), 7);
    assert!(
        settled,
        "the arm did not come to rest: {s0:?}\n{}",
        server_log()
    );

    // A joint motion through the set-point interface the pick code uses.
    let mut target = s0.q.clone();
    target[0] += 0.25;
    target[3] -= 0.2;
    target[6] += 0.3;
    let zero = vec![0.0; 7];
    let t = target.clone();
    let reached = run_until(
        &mut arm,
        15.0,
        |a| a.command_joints(&t, &zero).expect("set-point accepted"),
        |a| {
            let s = a.state();
            s.q.iter().zip(&t).all(|(q, g)| (q - g).abs() < 0.02)
        },
    );
    let s1 = arm.state();
    assert!(
        reached,
        "the arm did not reach {target:?}: at {:?}\n{}",
        s1.q,
        server_log()
    );
    arm.finish_motion().expect("the motion ends cleanly");

    // Bad set-points are refused before they reach the robot.
    assert!(arm.command_joints(&[0.0; 6], &[0.0; 6]).is_err());
    assert!(arm.command_joints(&[f64::NAN; 7], &zero).is_err());

    // The hand: open to 6 cm, then close until blocked (on nothing, so fully).
    arm.command_gripper(GripperCommand::Move {
        width_m: 0.06,
        speed_mps: 0.1,
    })
    .expect("move accepted");
    let opened = run_until(
        &mut arm,
        10.0,
        |_| {},
        |a| (a.state().gripper_width_m - 0.06).abs() < 0.003,
    );
    assert!(
        opened,
        "width {} after move to 0.06",
        arm.state().gripper_width_m
    );
    arm.command_gripper(GripperCommand::Grasp {
        speed_mps: 0.1,
        force_n: 20.0,
    })
    .expect("grasp accepted");
    let closed = run_until(&mut arm, 10.0, |_| {}, |a| a.state().gripper_width_m < 0.01);
    assert!(closed, "width {} after grasp", arm.state().gripper_width_m);
    drop(arm);
    drop(server);
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn an_absent_robot_is_an_error_naming_it_not_a_hang() {
    let t0 = Instant::now();
    // Port 9 (discard) is closed on test machines: the connection is refused at once.
    let err = match FrankaArm::connect(FrankaConfig::simulated("127.0.0.1:9")) {
        Ok(_) => panic!("connected to nothing"),
        Err(e) => e.to_string(),
    };
    assert!(err.contains("franka at 127.0.0.1:9"), "{err}");
    assert!(err.contains("cannot connect"), "{err}");
    assert!(
        t0.elapsed() < Duration::from_secs(30),
        "took {:?}",
        t0.elapsed()
    );
    let mut bad = FrankaConfig::simulated("127.0.0.1:9");
    bad.model = "ur5".into();
    let err = FrankaArm::connect(bad)
        .err()
        .expect("bad model")
        .to_string();
    assert!(err.contains("model `ur5`"), "{err}");
}
