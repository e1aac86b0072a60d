//! `gazegrasp render`: the hand camera's colour and D435i depth, the head's
//! scene camera, and the ground truth that evaluation code may read.

use crate::math::Pose;
use crate::render::depth_model::DepthModel;
use crate::render::eye::{ApparentPupil, EyeParams, EyeState, Glint};
use crate::render::near_eye::NearEyeSettings;
use crate::render::output::{depth_vis, write_rgba, write_u16};
use crate::render::rig::Rig;
use crate::render::scene::{
    check_camera_clear, hand_camera, hand_depth_camera, light, scene_camera, SceneMeshes,
    ROBOT_ID_BASE, TABLE_ID,
};
use crate::render::{Intrinsics, Renderer};
use crate::rng::Rng;
use crate::robot::model::RobotModel;
use crate::scene::Scene;
use crate::sim::{SimConfig, SimWorld};
use serde::Serialize;
use std::path::{Path, PathBuf};

#[derive(Serialize)]
struct PoseJson {
    xyz: [f64; 3],
    /// Quaternion (x, y, z, w).
    quat_xyzw: [f64; 4],
}

impl From<&Pose> for PoseJson {
    fn from(p: &Pose) -> Self {
        let t = p.translation.vector;
        let q = p.rotation.coords;
        PoseJson {
            xyz: [t.x, t.y, t.z],
            quat_xyzw: [q.x, q.y, q.z, q.w],
        }
    }
}

#[derive(Serialize)]
struct CameraJson {
    intrinsics: Intrinsics,
    world_from_camera: PoseJson,
    base_from_camera: PoseJson,
}

#[derive(Serialize)]
struct ObjectJson {
    id: u32,
    name: String,
    category: String,
    world_from_object: PoseJson,
}

#[derive(Serialize)]
struct Truth {
    scene: String,
    seed: u64,
    adapter: String,
    hand_camera: CameraJson,
    /// The raw depth stream (`depth_raw.png`): the left IR imager.
    depth_camera: CameraJson,
    scene_camera: CameraJson,
    /// Ids in `ids.png` and `scene_ids.png`: 0 nothing, objects as listed,
    /// the table, robot links from `robot_id_base` in link order.
    objects: Vec<ObjectJson>,
    table_id: u32,
    robot_id_base: u32,
    robot_links: Vec<String>,
    depth_model: DepthModel,
    /// The true gaze target (world) and each eye's state.
    gaze_target_world: [f64; 3],
    gaze_target_object: String,
    eyes: Vec<EyeTruth>,
}

#[derive(Serialize)]
struct EyeTruth {
    side: String,
    params: EyeParams,
    blink: bool,
    /// Head frame (x forward, y left, z up), metres.
    rotation_center_head: [f64; 3],
    cornea_center_head: [f64; 3],
    pupil_center_head: [f64; 3],
    optical_axis_head: [f64; 3],
    visual_axis_head: [f64; 3],
    visual_axis_world: [f64; 3],
    cameras: Vec<EyeCameraTruth>,
}

#[derive(Serialize)]
struct EyeCameraTruth {
    name: String,
    image: String,
    intrinsics: Intrinsics,
    head_from_camera: PoseJson,
    leds_head: Vec<[f64; 3]>,
    apparent_pupil: Option<ApparentPupil>,
    glints: Vec<Glint>,
}

fn arr(p: &nalgebra::Point3<f64>) -> [f64; 3] {
    [p.x, p.y, p.z]
}

fn varr(v: &nalgebra::Vector3<f64>) -> [f64; 3] {
    [v.x, v.y, v.z]
}

pub fn write(
    scene: &Scene,
    model: RobotModel,
    rig: &Rig,
    gaze_at: Option<&str>,
    out: &Path,
    seed: u64,
) -> anyhow::Result<Vec<PathBuf>> {
    let world = SimWorld::new(scene, model, SimConfig::default())?;
    let mut renderer = Renderer::new()?;
    let meshes = SceneMeshes::new(scene, &world);
    let instances = meshes.instances(&world);
    let light = light(scene);
    let hand = hand_camera(&world);
    let head = scene_camera(scene, rig);
    check_camera_clear(scene, &world, "the hand camera", &hand.world_from_camera)
        .map_err(anyhow::Error::msg)?;
    check_camera_clear(
        scene,
        &world,
        "the scene camera (user.head with the rig's scene_camera)",
        &head.world_from_camera,
    )
    .map_err(anyhow::Error::msg)?;
    let frame = renderer.render(&hand, &instances, &light)?;
    let model_d = DepthModel::default();
    let material_of = |id: u32| crate::render::scene::material_of(&world, id);
    let k = hand.intrinsics;
    let depth_mm = model_d.apply_to(&frame, &k, material_of, seed);
    // The raw depth stream in the left imager's frame, where the band along
    // the left edge shows.
    let raw = hand_depth_camera(&world);
    let raw_frame = renderer.render(&raw, &instances, &light)?;
    let rk = raw.intrinsics;
    let raw_mm = model_d.apply_to(&raw_frame, &rk, material_of, seed ^ 0x5eed);
    let head_frame = renderer.render(&head, &instances, &light)?;
    let mut written = Vec::new();
    let mut put = |name: &str| {
        let p = out.join(name);
        written.push(p.clone());
        p
    };
    write_rgba(&put("color.png"), k.width, k.height, &frame.color)?;
    write_u16(&put("depth.png"), k.width, k.height, &depth_mm)?;
    write_rgba(
        &put("depth_vis.png"),
        k.width,
        k.height,
        &depth_vis(&depth_mm),
    )?;
    write_u16(&put("depth_raw.png"), rk.width, rk.height, &raw_mm)?;
    write_rgba(
        &put("depth_raw_vis.png"),
        rk.width,
        rk.height,
        &depth_vis(&raw_mm),
    )?;
    let ids16: Vec<u16> = frame
        .ids
        .iter()
        .map(|&i| i.min(u16::MAX as u32) as u16)
        .collect();
    write_u16(&put("ids.png"), k.width, k.height, &ids16)?;
    let hk = head.intrinsics;
    write_rgba(&put("scene.png"), hk.width, hk.height, &head_frame.color)?;
    let hids: Vec<u16> = head_frame
        .ids
        .iter()
        .map(|&i| i.min(u16::MAX as u32) as u16)
        .collect();
    write_u16(&put("scene_ids.png"), hk.width, hk.height, &hids)?;
    // The eyes, looking at the target object's centre.
    let target_index = match gaze_at {
        Some(name) => scene.object(name).map(|(i, _)| i).ok_or_else(|| {
            anyhow::anyhow!("--gaze-at: `{name}` is not in scene `{}`", scene.file.name)
        })?,
        None => 0,
    };
    let world_from_head = scene.file.user.head.pose();
    let target_world = world
        .objects
        .get(target_index)
        .map(|_| world.object_com(target_index))
        .unwrap_or(nalgebra::Vector3::new(0.5, 0.0, 0.0));
    let target_head = world_from_head.inverse() * nalgebra::Point3::from(target_world);
    let mut rng = Rng::derive(seed, 7);
    let mut eyes = Vec::new();
    let settings = NearEyeSettings {
        noise_seed: seed as u32,
        ..NearEyeSettings::default()
    };
    for (side, centre, cams) in &rig.eyes {
        let eye = EyeState::looking_at(EyeParams::sample(&mut rng), *centre, *side, &target_head);
        let mut cams_truth = Vec::new();
        for (name, cam) in cams {
            let img = renderer.render_near_eye(cam, &eye, &settings)?;
            let file = format!("eye_{name}.png");
            let grey = img.to_u8();
            let rgba: Vec<u8> = grey.iter().flat_map(|&v| [v, v, v, 255]).collect();
            write_rgba(&put(&file), img.width, img.height, &rgba)?;
            cams_truth.push(EyeCameraTruth {
                name: name.clone(),
                image: file,
                intrinsics: cam.intrinsics,
                head_from_camera: (&cam.head_from_camera).into(),
                leds_head: cam.leds.iter().map(arr).collect(),
                apparent_pupil: if eye.is_blink() {
                    None
                } else {
                    cam.apparent_pupil(&eye)
                },
                glints: cam.glints(&eye),
            });
        }
        eyes.push(EyeTruth {
            side: if *side > 0.0 { "left" } else { "right" }.into(),
            blink: eye.is_blink(),
            rotation_center_head: arr(&eye.center),
            cornea_center_head: arr(&eye.cornea_center()),
            pupil_center_head: arr(&eye.pupil_center()),
            optical_axis_head: varr(&eye.optical_axis),
            visual_axis_head: varr(&eye.visual_axis()),
            visual_axis_world: varr(&(world_from_head.rotation * eye.visual_axis().into_inner())),
            params: eye.params.clone(),
            cameras: cams_truth,
        });
    }
    let base_from_world = world.world_from_base.inverse();
    let cam = |c: &crate::render::Camera| CameraJson {
        intrinsics: c.intrinsics,
        world_from_camera: (&c.world_from_camera).into(),
        base_from_camera: (&(base_from_world * c.world_from_camera)).into(),
    };
    let truth = Truth {
        scene: scene.file.name.clone(),
        seed,
        adapter: format!("{} ({})", renderer.adapter_name, renderer.backend),
        hand_camera: cam(&hand),
        depth_camera: cam(&raw),
        scene_camera: cam(&head),
        objects: world
            .objects
            .iter()
            .enumerate()
            .map(|(i, o)| ObjectJson {
                id: 1 + i as u32,
                name: o.name.clone(),
                category: o.category.as_str().into(),
                world_from_object: (&world.object_pose(i)).into(),
            })
            .collect(),
        table_id: TABLE_ID,
        robot_id_base: ROBOT_ID_BASE,
        robot_links: world.model.links.iter().map(|l| l.name.clone()).collect(),
        depth_model: model_d,
        gaze_target_world: [target_world.x, target_world.y, target_world.z],
        gaze_target_object: world
            .objects
            .get(target_index)
            .map(|o| o.name.clone())
            .unwrap_or_default(),
        eyes,
    };
    crate::io::write_json(&put("truth.json"), &truth)?;
    Ok(written)
}
