//! The simulated rig: the pipeline's drivers over the physics world and the renderer.
//! The arm is [`SimArm`]; the RealSense renders the world from the hand camera through
//! the D435i depth model; the near-eye cameras render the simulated user's eyes; the head
//! tracker reports the scene's head pose; the scene camera renders the world from the
//! head. What the drivers give is what hardware gives.
//!
//! A rig file may put other drivers on the user's side (replayed or real near-eye
//! cameras with the simulated arm): [`SimRig::headset`] then answers for the eyes, the
//! head pose, the scene camera and the calibration targets instead of the simulated user.

use crate::eye::image::Gray;
use crate::hw::Headset;
use crate::math::Pose;
use crate::pipeline::{EyeFrame, RgbdFrame, SceneFrame, Sensors};
use crate::render::depth_model::DepthModel;
use crate::render::near_eye::NearEyeSettings;
use crate::render::rig::Rig;
use crate::render::scene::{hand_camera, light, material_of, SceneMeshes};
use crate::render::{Camera, Light, Renderer};
use crate::robot::driver::{delegate_arm_driver, ArmDriver, DriverError};
use crate::robot::kinematics::Chain;
use crate::scene::Scene;
use crate::sim::{SimArm, SimWorld};
use nalgebra::Point3;
use std::time::Instant;

use super::user::SimUser;

pub struct SimRig<'r> {
    pub arm: SimArm,
    pub renderer: &'r mut Renderer,
    pub user: SimUser,
    pub rig: Rig,
    pub near_eye: NearEyeSettings,
    meshes: SceneMeshes,
    light: Light,
    depth_model: DepthModel,
    world_from_head: Pose,
    seed: u64,
    frames: u64,
    rgbd_frames: u64,
    /// Whether the head's scene camera renders (on by default; a headset's own scene
    /// camera takes its place).
    pub scene_camera: bool,
    /// Other drivers for the user's side, in place of the simulated user.
    pub headset: Option<Headset<'static>>,
    /// Instance ids of the last RGB-D frame (for evaluation only).
    pub last_ids: Vec<u32>,
}

fn device(what: &str, e: impl std::fmt::Display) -> DriverError {
    DriverError::Device {
        device: what.into(),
        message: e.to_string(),
    }
}

impl<'r> SimRig<'r> {
    pub fn new(
        scene: &Scene,
        world: SimWorld,
        renderer: &'r mut Renderer,
        rig: Rig,
        user: SimUser,
        seed: u64,
    ) -> Self {
        SimRig {
            meshes: SceneMeshes::new(scene, &world),
            light: light(scene),
            depth_model: DepthModel::default(),
            world_from_head: scene.file.user.head.pose(),
            arm: SimArm::new(world),
            renderer,
            user,
            rig,
            near_eye: NearEyeSettings::default(),
            seed,
            frames: 0,
            rgbd_frames: 0,
            scene_camera: true,
            headset: None,
            last_ids: Vec::new(),
        }
    }

    /// The meshes the renderer draws (for loggers).
    pub fn meshes(&self) -> &SceneMeshes {
        &self.meshes
    }

    pub fn world(&self) -> &SimWorld {
        &self.arm.world
    }

    /// The hand-eye calibration of the simulated robot: the colour camera in the TCP frame.
    pub fn tcp_from_camera(world: &SimWorld) -> Result<Pose, String> {
        let chain = Chain::panda_arm(&world.model).map_err(|e| e.to_string())?;
        let tcp = chain
            .forward(&world.arm_state().0)
            .map_err(|e| e.to_string())?;
        let cam = world.world_from_base.inverse() * hand_camera(world).world_from_camera;
        Ok(tcp.inverse() * cam)
    }
}

impl Sensors for SimRig<'_> {
    fn rgbd(&mut self) -> Result<RgbdFrame, DriverError> {
        // The camera's own work: the image and the depth the D435i computes on board.
        let simulating = Instant::now();
        let world = &self.arm.world;
        let camera = hand_camera(world);
        let instances = self.meshes.instances(world);
        let frame = self
            .renderer
            .render(&camera, &instances, &self.light)
            .map_err(|e| device("simulated D435i", e))?;
        let k = camera.intrinsics;
        // The depth noise has its own stream, so it does not depend on how many eye
        // frames were rendered (or replayed in their place).
        self.rgbd_frames += 1;
        let stream = crate::rng::Rng::derive(self.seed, 0x7267_6264).next_u64();
        let seed = crate::rng::Rng::derive(stream, self.rgbd_frames).next_u64();
        let world = &self.arm.world;
        let mm = self
            .depth_model
            .apply_to(&frame, &k, |id| material_of(world, id), seed);
        let simulated_ms = simulating.elapsed().as_secs_f64() * 1e3;
        // The driver's: its frames' formats to the pipeline's.
        let rgb: Vec<u8> = frame
            .color
            .chunks_exact(4)
            .flat_map(|p| [p[0], p[1], p[2]])
            .collect();
        self.last_ids = frame.ids;
        Ok(RgbdFrame {
            width: frame.width as usize,
            height: frame.height as usize,
            rgb,
            depth_m: mm.iter().map(|&d| d as f32 / 1000.0).collect(),
            intrinsics: k,
            simulated_ms,
            recorded_ms: 0.0,
        })
    }

    fn eyes(&mut self) -> Result<EyeFrame, DriverError> {
        if let Some(h) = &mut self.headset {
            return h.eyes.frame();
        }
        let (t, states) = self.user.frame(&self.world_from_head);
        let mut images = Vec::new();
        let mut simulated_ms = 0.0;
        for (e, (_, _, cams)) in self.rig.eyes.iter().enumerate() {
            let Some(state) = states.get(e) else {
                continue;
            };
            for (_, cam) in cams {
                self.frames += 1;
                let noise = crate::rng::Rng::derive(self.seed, self.frames).next_u64();
                let settings = NearEyeSettings {
                    noise_seed: (noise & 0x7fff_ffff) as u32,
                    ..self.near_eye.clone()
                };
                // The camera's own work: its 8-bit image.
                let simulating = Instant::now();
                let img = self
                    .renderer
                    .render_near_eye(cam, state, &settings)
                    .map_err(|e| device("simulated near-eye camera", e))?;
                let bytes = img.to_u8();
                simulated_ms += simulating.elapsed().as_secs_f64() * 1e3;
                images.push(
                    Gray::from_u8(img.width as usize, img.height as usize, &bytes)
                        .map_err(|e| device("simulated near-eye camera", e))?,
                );
            }
        }
        Ok(EyeFrame {
            images,
            time_s: t,
            simulated_ms,
            recorded_ms: 0.0,
        })
    }

    fn base_from_head(&mut self) -> Result<Pose, DriverError> {
        if let Some(h) = self.headset.as_mut().and_then(|h| h.head.as_mut()) {
            return h.base_from_head();
        }
        Ok(self.arm.world.world_from_base.inverse() * self.world_from_head)
    }

    fn show_target(&mut self, target_base: Option<Point3<f64>>) -> Result<(), DriverError> {
        if let Some(h) = &mut self.headset {
            return h.targets.show(target_base);
        }
        match target_base {
            Some(p) => {
                let w = self.arm.world.world_from_base * p;
                self.user.look(&[(w, f64::INFINITY)]);
            }
            None => self.user.look(&[]),
        }
        Ok(())
    }

    fn scene(&mut self) -> Result<Option<SceneFrame>, DriverError> {
        if let Some(s) = self.headset.as_mut().and_then(|h| h.scene.as_mut()) {
            return s.frame().map(Some);
        }
        if !self.scene_camera {
            return Ok(None);
        }
        let camera = Camera {
            intrinsics: self.rig.scene_intrinsics,
            world_from_camera: self.world_from_head * self.rig.head_from_scene_camera,
        };
        let instances = self.meshes.instances(&self.arm.world);
        let frame = self
            .renderer
            .render(&camera, &instances, &self.light)
            .map_err(|e| device("simulated scene camera", e))?;
        Ok(Some(SceneFrame {
            width: frame.width as usize,
            height: frame.height as usize,
            rgb: frame
                .color
                .chunks_exact(4)
                .flat_map(|p| [p[0], p[1], p[2]])
                .collect(),
            intrinsics: camera.intrinsics,
            head_from_camera: self.rig.head_from_scene_camera,
        }))
    }
}

impl ArmDriver for SimRig<'_> {
    delegate_arm_driver!(arm);
}
