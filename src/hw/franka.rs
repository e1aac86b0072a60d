//! A Franka arm (FR3 over FCI v10, or a Panda / FER over FCI v5) and its hand, behind
//! [`ArmDriver`], through franka-rs (Franka's network protocol in Rust, no libfranka).
//!
//! The motion code sends joint set-points at its own rate ([`FrankaArm::control_period_s`]);
//! franka-rs's joint target control runs the 1 kHz loop on its own thread, planning a
//! smooth, limit-respecting path to the latest set-point with the robot's own joint
//! impedance controller. Gripper commands run on a worker thread (the protocol's commands
//! block until the fingers stop) and a reader thread keeps the finger width current.
//!
//! Safety: any error from the robot ends the motion (the loop stops the robot), the
//! driver reports it naming the robot's address and the robot's error flags, and every
//! later command fails until [`FrankaArm::recover`] has run the robot's automatic error
//! recovery. Dropping the driver stops motion and the gripper.

use crate::robot::driver::{check_command, ArmDriver, ArmState, DriverError, GripperCommand};
use franka::{
    Backend, FciVersion, Gripper, JointTargetControl, JointTargetControlOptions, RealtimeConfig,
    Robot, RobotOptions, VersionPolicy,
};
use serde::{Deserialize, Serialize};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, Receiver, Sender};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// How to reach and drive the arm; the `[arm]` table of a rig file.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields)]
pub struct FrankaConfig {
    /// The robot's address (`host` or `host:port`; FCI's port 1337 by default).
    pub host: String,
    /// The gripper's address, when it is not `host` (franka-sim serves it on 1338 of the
    /// same host, as the robot does).
    #[serde(default)]
    pub gripper_host: Option<String>,
    /// `fr3` (FCI v10), `panda` (FER, FCI v5) or `auto`.
    #[serde(default = "default_model")]
    pub model: String,
    /// Require a realtime kernel and priority (true on the robot's control PC; false
    /// for simulators and tests).
    #[serde(default = "default_true")]
    pub realtime: bool,
    /// Whether a Franka Hand is attached.
    #[serde(default = "default_true")]
    pub gripper: bool,
    /// Rate of the set-points the motion code sends (Hz); the 1 kHz loop interpolates.
    #[serde(default = "default_rate")]
    pub command_rate_hz: f64,
    /// Outer grasp tolerance of the hand (m). The grasp closes towards width 0 (inner
    /// tolerance 0), so the hand reports it grasped wherever the fingers stop between 0
    /// and this: with the default, the hand's full stroke, any stop. The pipeline does not
    /// read that flag; the pick's success is the lift.
    #[serde(default = "default_epsilon")]
    pub grasp_epsilon_m: f64,
}

fn default_model() -> String {
    "auto".into()
}
fn default_true() -> bool {
    true
}
fn default_rate() -> f64 {
    100.0
}
/// `host` without a `:port` after it: `a.b.c.d:p` and `[v6]:p` lose the port (and the
/// brackets), a bare IPv6 address keeps its colons.
fn host_without_port(host: &str) -> &str {
    if let Some(rest) = host.strip_prefix('[') {
        return rest.split(']').next().unwrap_or(rest);
    }
    match host.rsplit_once(':') {
        Some((a, port)) if !a.contains(':') && port.parse::<u16>().is_ok() => a,
        _ => host,
    }
}

fn default_epsilon() -> f64 {
    0.08
}

impl FrankaConfig {
    /// A config for a robot at `host`, realtime off (simulators, tests).
    pub fn simulated(host: &str) -> Self {
        Self {
            host: host.into(),
            gripper_host: None,
            model: default_model(),
            realtime: false,
            gripper: true,
            command_rate_hz: default_rate(),
            grasp_epsilon_m: default_epsilon(),
        }
    }

    fn version(&self) -> Result<VersionPolicy, DriverError> {
        Ok(match self.model.as_str() {
            "auto" => VersionPolicy::Auto,
            "fr3" => VersionPolicy::Exact(FciVersion::V10),
            "panda" | "fer" => VersionPolicy::Exact(FciVersion::V5),
            other => {
                return Err(DriverError::Device {
                    device: format!("franka at {}", self.host),
                    message: format!("model `{other}`: expected fr3, panda or auto"),
                })
            }
        })
    }
}

/// What the gripper threads share.
#[derive(Debug, Default)]
struct GripperShared {
    width_m: f64,
    speed_mps: f64,
    time_s: f64,
    grasped: bool,
    error: Option<String>,
}

struct GripperWorker {
    commands: Sender<GripperCommand>,
    shared: Arc<Mutex<GripperShared>>,
    stop: Arc<AtomicBool>,
    threads: Vec<JoinHandle<()>>,
}

impl GripperWorker {
    fn start(gripper: Gripper, epsilon: f64) -> Self {
        let gripper = Arc::new(gripper);
        let shared = Arc::new(Mutex::new(GripperShared::default()));
        let stop = Arc::new(AtomicBool::new(false));
        let (tx, rx): (Sender<GripperCommand>, Receiver<GripperCommand>) = mpsc::channel();
        let reader = {
            let (g, shared, stop) = (gripper.clone(), shared.clone(), stop.clone());
            std::thread::spawn(move || {
                let mut last: Option<(f64, f64)> = None;
                while !stop.load(Ordering::Relaxed) {
                    match g.read_once() {
                        Ok(s) => {
                            let t = s.time.as_secs_f64();
                            let mut sh = shared.lock().unwrap_or_else(|e| e.into_inner());
                            if let Some((w0, t0)) = last {
                                if t > t0 {
                                    sh.speed_mps = (s.width - w0) / (t - t0);
                                }
                            }
                            sh.width_m = s.width;
                            sh.time_s = t;
                            sh.grasped = s.is_grasped;
                            last = Some((s.width, t));
                        }
                        Err(e) => {
                            let mut sh = shared.lock().unwrap_or_else(|e| e.into_inner());
                            sh.error = Some(format!("reading the gripper state: {e}"));
                            std::thread::sleep(Duration::from_millis(50));
                        }
                    }
                    std::thread::sleep(Duration::from_millis(10));
                }
            })
        };
        let worker = {
            let (g, shared) = (gripper, shared.clone());
            std::thread::spawn(move || {
                for cmd in rx {
                    let r = match cmd {
                        GripperCommand::Move { width_m, speed_mps } => {
                            g.move_gripper(width_m, speed_mps)
                        }
                        // Franka's grasp closes towards a width and holds the force;
                        // aiming at zero with a wide outer tolerance closes until blocked.
                        GripperCommand::Grasp { speed_mps, force_n } => {
                            g.grasp(0.0, speed_mps, force_n, 0.0, epsilon)
                        }
                    };
                    if let Err(e) = r {
                        let mut sh = shared.lock().unwrap_or_else(|e| e.into_inner());
                        sh.error = Some(format!("gripper command {cmd:?}: {e}"));
                    }
                }
            })
        };
        Self {
            commands: tx,
            shared,
            stop,
            threads: vec![reader, worker],
        }
    }
}

impl Drop for GripperWorker {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        // Closing the channel ends the worker after its current command.
        let (tx, _) = mpsc::channel();
        drop(std::mem::replace(&mut self.commands, tx));
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

/// A Franka arm with its hand; see the module documentation.
pub struct FrankaArm {
    config: FrankaConfig,
    robot: Arc<Robot>,
    control: Option<JointTargetControl>,
    gripper: Option<GripperWorker>,
    started: Instant,
    next_tick: Instant,
    /// Set after an error; cleared by [`FrankaArm::recover`].
    fault: Option<String>,
}

impl FrankaArm {
    /// Connects to the robot (and its hand), within the protocol's connection timeout.
    pub fn connect(config: FrankaConfig) -> Result<Self, DriverError> {
        let device = |m: String| DriverError::Device {
            device: format!("franka at {}", config.host),
            message: m,
        };
        if !(config.command_rate_hz > 0.0 && config.command_rate_hz <= 1000.0) {
            return Err(device(format!(
                "command_rate_hz {}: expected a rate in (0, 1000]",
                config.command_rate_hz
            )));
        }
        let realtime = if config.realtime {
            RealtimeConfig::Enforce
        } else {
            RealtimeConfig::Ignore
        };
        let options = RobotOptions::new(realtime).with_version(config.version()?);
        let robot = Robot::with_options(&config.host, options)
            .map_err(|e| device(format!("cannot connect: {e}")))?;
        let gripper = if config.gripper {
            let host = config.gripper_host.clone().unwrap_or_else(|| {
                // The hand answers on the robot's host.
                host_without_port(&config.host).to_owned()
            });
            let g = Gripper::new(&host).map_err(|e| DriverError::Device {
                device: format!("franka hand at {host}"),
                message: format!("cannot connect: {e}"),
            })?;
            Some(GripperWorker::start(g, config.grasp_epsilon_m))
        } else {
            None
        };
        let now = Instant::now();
        Ok(Self {
            config,
            robot: Arc::new(robot),
            control: None,
            gripper,
            started: now,
            next_tick: now,
            fault: None,
        })
    }

    fn device_error(&self, message: String) -> DriverError {
        DriverError::Device {
            device: format!("franka at {}", self.config.host),
            message,
        }
    }

    /// Clears a fault: stops any motion and runs the robot's automatic error recovery.
    pub fn recover(&mut self) -> Result<(), DriverError> {
        if let Some(c) = self.control.take() {
            let _ = c.stop();
        }
        self.robot
            .automatic_error_recovery()
            .map_err(|e| self.device_error(format!("error recovery failed: {e}")))?;
        self.fault = None;
        Ok(())
    }

    /// Ends the current motion, settling on the last set-point.
    pub fn finish_motion(&mut self) -> Result<(), DriverError> {
        if let Some(c) = self.control.take() {
            c.stop()
                .map_err(|e| self.device_error(format!("motion ended with an error: {e}")))?;
        }
        Ok(())
    }

    fn check_fault(&self) -> Result<(), DriverError> {
        match &self.fault {
            Some(f) => Err(self.device_error(format!(
                "stopped after an error ({f}); call recover() before commanding again"
            ))),
            None => Ok(()),
        }
    }

    fn fail(&mut self, message: String) -> DriverError {
        // The safety stop: end motion and remember why.
        if let Some(c) = self.control.take() {
            let _ = c.stop();
        }
        let _ = self.robot.stop();
        let errors = self
            .robot
            .read_once()
            .map(|s| format!("; robot errors: {}", s.last_motion_errors))
            .unwrap_or_default();
        let m = format!("{message}{errors}");
        self.fault = Some(m.clone());
        self.device_error(m)
    }
}

impl Drop for FrankaArm {
    fn drop(&mut self) {
        if let Some(c) = self.control.take() {
            let _ = c.stop();
        }
    }
}

impl ArmDriver for FrankaArm {
    fn dof(&self) -> usize {
        7
    }

    fn control_period_s(&self) -> f64 {
        1.0 / self.config.command_rate_hz
    }

    fn state(&self) -> ArmState {
        let s = match &self.control {
            Some(c) => Ok(c.state()),
            None => self.robot.read_once(),
        };
        let (q, dq) = match s {
            Ok(s) => (s.q.to_vec(), s.dq.to_vec()),
            Err(_) => (vec![f64::NAN; 7], vec![f64::NAN; 7]),
        };
        let (w, v) = self
            .gripper
            .as_ref()
            .map(|g| {
                let sh = g.shared.lock().unwrap_or_else(|e| e.into_inner());
                (sh.width_m, sh.speed_mps)
            })
            .unwrap_or((0.0, 0.0));
        ArmState {
            q,
            dq,
            gripper_width_m: w,
            gripper_speed_mps: v,
            time_s: self.started.elapsed().as_secs_f64(),
        }
    }

    fn command_joints(&mut self, q: &[f64], dq: &[f64]) -> Result<(), DriverError> {
        self.check_fault()?;
        check_command(7, q, dq)?;
        if self.control.as_ref().is_some_and(|c| !c.is_running()) {
            let c = self.control.take().expect("checked above");
            let why = c.stop().err().map(|e| e.to_string()).unwrap_or_default();
            return Err(self.fail(format!("the control loop ended: {why}")));
        }
        if self.control.is_none() {
            let options =
                JointTargetControlOptions::default().with_backend(Backend::RobotController);
            match self.robot.start_joint_target_control(options) {
                Ok(c) => self.control = Some(c),
                Err(e) => return Err(self.fail(format!("cannot start joint control: {e}"))),
            }
        }
        let target: [f64; 7] = q.try_into().expect("length checked");
        let r = self
            .control
            .as_ref()
            .expect("started above")
            .set_joints(target);
        r.map_err(|e| self.fail(format!("set-point {target:?} refused: {e}")))
    }

    fn command_gripper(&mut self, cmd: GripperCommand) -> Result<(), DriverError> {
        self.check_fault()?;
        let Some(g) = &self.gripper else {
            return Err(self.device_error("no gripper configured (gripper = false)".into()));
        };
        if let Some(e) = g
            .shared
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .error
            .take()
        {
            return Err(self.device_error(e));
        }
        g.commands
            .send(cmd)
            .map_err(|_| self.device_error("the gripper worker has stopped".into()))
    }

    fn tick(&mut self) -> Result<(), DriverError> {
        let period = Duration::from_secs_f64(self.control_period_s());
        self.next_tick += period;
        let now = Instant::now();
        if self.next_tick > now {
            std::thread::sleep(self.next_tick - now);
        } else {
            // Running late: do not try to catch up a backlog of periods.
            self.next_tick = now;
        }
        if let Some(c) = &self.control {
            if !c.is_running() {
                let c = self.control.take().expect("checked");
                let why = c.stop().err().map(|e| e.to_string()).unwrap_or_default();
                return Err(self.fail(format!("the control loop ended: {why}")));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_hands_host_is_the_robots_without_its_port() {
        for (host, hand) in [
            ("172.16.0.2", "172.16.0.2"),
            ("172.16.0.2:1337", "172.16.0.2"),
            ("robot.lab", "robot.lab"),
            ("fe80::1", "fe80::1"),
            ("[fe80::1]:1337", "fe80::1"),
            ("[fe80::1]", "fe80::1"),
        ] {
            assert_eq!(host_without_port(host), hand, "{host}");
        }
    }
}
