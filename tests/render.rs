//! Renders checked against geometry: depth of known planes, object ids,
//! glints and the refracted pupil against the analytic eye, blinks, and a
//! golden near-eye image with a perceptual tolerance.

use gazegrasp::render::depth_model::DepthModel;
use gazegrasp::render::eye::{EyeParams, EyeState};
use gazegrasp::render::near_eye::NearEyeSettings;
use gazegrasp::render::rig::{look_at, Rig};
use gazegrasp::render::scene::{light, SceneMeshes, TABLE_ID};
use gazegrasp::render::{Camera, Intrinsics, Renderer};
use gazegrasp::robot::model::RobotModel;
use gazegrasp::scene::Scene;
use gazegrasp::sim::{SimConfig, SimWorld};
use nalgebra::{Point3, Vector3};
use std::path::Path;

fn renderer() -> Renderer {
    Renderer::new().unwrap_or_else(|e| panic!("the render tests need a GPU adapter: {e}"))
}

/// An empty scene's table, alone (no robot in view).
fn table_only() -> (Scene, Vec<gazegrasp::render::Instance>) {
    let scene = Scene::from_str("name='plane'\n", Path::new("plane.toml"), None).expect("scene");
    let world = SimWorld::new(&scene, RobotModel::panda(), SimConfig::default()).expect("world");
    let table = SceneMeshes::new(&scene, &world)
        .instances(&world)
        .into_iter()
        .filter(|i| i.id == TABLE_ID)
        .collect();
    (scene, table)
}

#[test]
fn depth_of_a_tilted_plane_matches_its_analytic_distance() {
    let (scene, table) = table_only();
    let mut r = renderer();
    for (eye, target) in [
        (Point3::new(0.5, 0.0, 0.5), Point3::new(0.5001, 0.0, 0.0)),
        (Point3::new(0.3, 0.1, 0.45), Point3::new(0.65, -0.05, 0.0)),
    ] {
        let cam = Camera {
            intrinsics: Intrinsics::d435i_color(),
            world_from_camera: look_at(&eye, &target).expect("pose"),
        };
        let f = r.render(&cam, &table, &light(&scene)).expect("render");
        let k = cam.intrinsics;
        let rot = cam.world_from_camera.rotation;
        let mut truth = vec![0.0f64; f.depth_m.len()];
        let mut worst = 0.0f64;
        for v in 0..k.height as usize {
            for u in 0..k.width as usize {
                let d = rot * Vector3::new((u as f64 - k.cx) / k.fx, (v as f64 - k.cy) / k.fy, 1.0);
                let z = -eye.z / d.z; // ray hits the table top z = 0 at depth z
                let hit = eye + d * z;
                let i = v * k.width as usize + u;
                if (hit.x - 0.5).abs() > 0.59 || hit.y.abs() > 0.59 {
                    continue; // past the table's edge
                }
                truth[i] = z;
                assert_eq!(f.ids[i], TABLE_ID, "pixel {u},{v} missed the table");
                worst = worst.max((f.depth_m[i] as f64 - z).abs() / z);
            }
        }
        assert!(worst < 2e-4, "noise-free depth off by {worst} of Z");
        // With the D435i model: residuals have the RMS the model states.
        let dm = DepthModel {
            edge_dropout: 0.0,
            ..DepthModel::default()
        };
        let mm = dm.apply_to(&f, &k, |_| Default::default(), 3);
        let (mut n, mut sum, mut sum2, mut expect2) = (0.0, 0.0, 0.0, 0.0);
        let on_table = truth.iter().filter(|&&z| z > 0.0).count() as f64;
        for (i, &d) in mm.iter().enumerate() {
            if d == 0 || truth[i] == 0.0 {
                continue;
            }
            let e = d as f64 / 1000.0 - truth[i];
            n += 1.0;
            sum += e;
            sum2 += e * e;
            expect2 += dm.rms_m(truth[i]).powi(2) + (0.001f64).powi(2) / 12.0;
        }
        assert!(
            n > 0.9 * on_table,
            "too many holes on a plane: {n} of {on_table}"
        );
        let (mean, rms, want) = (sum / n, (sum2 / n).sqrt(), (expect2 / n).sqrt());
        assert!(mean.abs() < 1e-4, "bias {mean}");
        assert!((rms / want - 1.0).abs() < 0.1, "rms {rms} vs model {want}");
    }
}

#[test]
fn object_ids_land_where_the_objects_project() {
    let scene = Scene::paper_objects().expect("scene");
    let world = SimWorld::new(&scene, RobotModel::panda(), SimConfig::default()).expect("world");
    let inst = SceneMeshes::new(&scene, &world).instances(&world);
    let cam = Camera {
        intrinsics: Intrinsics::d435i_color(),
        world_from_camera: look_at(&Point3::new(0.5, 0.0, 0.75), &Point3::new(0.5001, 0.0, 0.0))
            .expect("pose"),
    };
    let f = renderer()
        .render(&cam, &inst, &light(&scene))
        .expect("render");
    let mut seen = 0;
    for (i, o) in world.objects.iter().enumerate() {
        let top = world.object_com(i) + Vector3::new(0.0, 0.0, 0.5 * o.def.rest_height());
        let p = cam.world_from_camera.inverse() * Point3::from(top);
        if let Some((u, v)) = cam.intrinsics.project(&p) {
            if u >= 0.0 && v >= 0.0 && u < 640.0 && v < 480.0 {
                let id = f.ids[v as usize * 640 + u as usize];
                if o.name != "scissors" && o.name != "toy" {
                    assert_eq!(id, 1 + i as u32, "{} at ({u:.0}, {v:.0})", o.name);
                }
                seen += 1;
            }
        }
    }
    assert!(seen >= 8, "only {seen} objects in view");
}

fn quiet() -> NearEyeSettings {
    NearEyeSettings {
        noise_sigma: 0.0,
        ..NearEyeSettings::default()
    }
}

fn weighted_centroid(
    w: &[f32],
    width: usize,
    window: Option<([f64; 2], usize)>,
) -> Option<[f64; 2]> {
    let (mut sx, mut sy, mut sw) = (0.0, 0.0, 0.0);
    for (i, &v) in w.iter().enumerate() {
        let (x, y) = ((i % width) as f64, (i / width) as f64);
        if let Some((c, r)) = window {
            if (x - c[0]).abs() > r as f64 || (y - c[1]).abs() > r as f64 {
                continue;
            }
        }
        sx += v as f64 * x;
        sy += v as f64 * y;
        sw += v as f64;
    }
    (sw > 0.0).then(|| [sx / sw, sy / sw])
}

/// Adaptive sampling (2x2 samples only where an edge crosses the pixel, and the iris
/// fibres' mean texture where only fine fibres do) against 2x2 samples in every pixel:
/// the pupil's and glints' coverage must be the same, and the grey levels must differ
/// only by the shading's curvature across a pixel. An edge the test misses would show
/// as a pixel off by a large part of the step across it.
#[test]
fn adaptive_sampling_matches_sampling_every_pixel() {
    let rig = Rig::default_rig().expect("rig");
    let mut r = renderer();
    let mut rng = gazegrasp::rng::Rng::new(5);
    let mut people = vec![
        EyeParams::default(),
        EyeParams {
            openness: 0.5,
            ..EyeParams::default()
        },
    ];
    people.extend((0..4).map(|_| EyeParams::sample(&mut rng)));
    let mut worst: f32 = 0.0;
    for (p, params) in people.iter().enumerate() {
        for target in [Point3::new(0.6, -0.15, -0.1), Point3::new(0.5, 0.2, 0.1)] {
            for (side, centre, cams) in &rig.eyes {
                let eye = EyeState::looking_at(params.clone(), *centre, *side, &target);
                for (name, cam) in cams {
                    let full = NearEyeSettings {
                        adaptive: false,
                        ..quiet()
                    };
                    let a = r.render_near_eye(cam, &eye, &quiet()).expect("render");
                    let b = r.render_near_eye(cam, &eye, &full).expect("render");
                    let max = |x: &[f32], y: &[f32]| {
                        x.iter()
                            .zip(y)
                            .map(|(u, v)| (u - v).abs())
                            .fold(0.0, f32::max)
                    };
                    let what = format!("person {p}, {name}, gaze at {target:?}");
                    assert_eq!(
                        max(&a.pupil_coverage, &b.pupil_coverage),
                        0.0,
                        "{what}: pupil"
                    );
                    assert_eq!(
                        max(&a.glint_coverage, &b.glint_coverage),
                        0.0,
                        "{what}: glints"
                    );
                    let d = max(&a.intensity, &b.intensity);
                    worst = worst.max(d);
                }
            }
        }
    }
    // Here at most 0.020 (5 of 255 levels); a missed lash tip or limbus was 0.05-0.2,
    // a glint's tail over the iris 0.03, and the iris fibres' texture across its seam 0.05.
    assert!(worst < 0.03, "grey levels differ by up to {worst}");
}

#[test]
fn rendered_pupil_and_glints_match_the_analytic_eye() {
    let rig = Rig::default_rig().expect("rig");
    let mut r = renderer();
    let mut checked_pupils = 0;
    let mut checked_glints = 0;
    for (gx, gz) in [(0.6, -0.1), (0.6, 0.1), (0.5, -0.25)] {
        for gy in [-0.15, 0.0, 0.2] {
            for (side, centre, cams) in &rig.eyes {
                let target = Point3::new(gx, gy, gz);
                let eye = EyeState::looking_at(EyeParams::default(), *centre, *side, &target);
                for (name, cam) in cams {
                    let img = r.render_near_eye(cam, &eye, &quiet()).expect("render");
                    let w = img.width as usize;
                    let ap = cam.apparent_pupil(&eye).expect("pupil outline");
                    if ap.occluded_fraction == 0.0 {
                        let c = weighted_centroid(&img.pupil_coverage, w, None)
                            .expect("pupil rendered");
                        let e = ((c[0] - ap.center_px[0]).powi(2)
                            + (c[1] - ap.center_px[1]).powi(2))
                        .sqrt();
                        assert!(
                            e < 0.5,
                            "{name} gaze {target:?}: pupil centre off by {e:.3} px"
                        );
                        checked_pupils += 1;
                    }
                    for g in cam.glints(&eye).iter().filter(|g| g.visible) {
                        // Glints near the pupil edge or each other are not
                        // separable; check the isolated ones.
                        let near_pupil = ap
                            .outline_px
                            .iter()
                            .any(|p| (p[0] - g.image_px[0]).hypot(p[1] - g.image_px[1]) < 3.0);
                        if near_pupil {
                            continue;
                        }
                        let Some(c) =
                            weighted_centroid(&img.glint_coverage, w, Some((g.image_px, 3)))
                        else {
                            panic!(
                                "{name}: glint of LED {} not rendered near {:?}",
                                g.led, g.image_px
                            )
                        };
                        let e = ((c[0] - g.image_px[0]).powi(2) + (c[1] - g.image_px[1]).powi(2))
                            .sqrt();
                        assert!(e < 0.5, "{name}: glint {} off by {e:.3} px", g.led);
                        checked_glints += 1;
                    }
                }
            }
        }
    }
    assert!(
        checked_pupils >= 12 && checked_glints >= 40,
        "pupils {checked_pupils}, glints {checked_glints}"
    );
}

#[test]
fn blink_frames_show_no_pupil_or_glints() {
    let rig = Rig::default_rig().expect("rig");
    let (side, centre, cams) = &rig.eyes[0];
    let params = EyeParams {
        openness: 0.0,
        ..EyeParams::default()
    };
    let eye = EyeState::looking_at(params, *centre, *side, &Point3::new(0.6, 0.0, -0.1));
    assert!(eye.is_blink());
    let mut r = renderer();
    for (name, cam) in cams {
        let img = r.render_near_eye(cam, &eye, &quiet()).expect("render");
        assert!(
            img.pupil_coverage.iter().all(|&v| v == 0.0),
            "{name}: pupil visible in a blink"
        );
        assert!(
            img.glint_coverage.iter().all(|&v| v == 0.0),
            "{name}: glint in a blink"
        );
        assert!(cam.glints(&eye).iter().all(|g| !g.visible));
    }
}

/// Compares RGBA pixels with a stored image; on failure writes
/// `-actual.png` and `-difference.png` into `target/golden/`.
fn check_golden(name: &str, width: u32, height: u32, rgba: &[u8]) {
    let path = Path::new("tests/golden").join(format!("{name}.png"));
    if std::env::var("GAZEGRASP_BLESS").is_ok() {
        gazegrasp::render::output::write_rgba(&path, width, height, rgba).expect("bless");
        return;
    }
    let want = image::open(&path)
        .unwrap_or_else(|e| panic!("{}: {e} (GAZEGRASP_BLESS=1 writes it)", path.display()))
        .to_rgba8();
    assert_eq!((want.width(), want.height()), (width, height));
    let diff: Vec<u8> = want
        .as_raw()
        .iter()
        .zip(rgba)
        .map(|(a, b)| a.abs_diff(*b))
        .collect();
    let mean = diff.iter().map(|&d| d as f64).sum::<f64>() / diff.len() as f64;
    let mut sorted = diff.clone();
    sorted.sort_unstable();
    let p999 = sorted[sorted.len() * 999 / 1000];
    if mean > 1.5 || p999 > 24 {
        let out = Path::new("target/golden");
        std::fs::create_dir_all(out).expect("dir");
        gazegrasp::render::output::write_rgba(
            &out.join(format!("{name}-actual.png")),
            width,
            height,
            rgba,
        )
        .expect("actual");
        let d: Vec<u8> = diff
            .chunks(4)
            .flat_map(|c| [c[0].max(c[1]).max(c[2]).saturating_mul(8), 0, 0, 255])
            .collect();
        gazegrasp::render::output::write_rgba(
            &out.join(format!("{name}-difference.png")),
            width,
            height,
            &d,
        )
        .expect("diff");
        panic!("{name}: mean difference {mean:.2}, 99.9th percentile {p999}; see target/golden/");
    }
}

#[test]
fn hand_camera_colour_matches_the_golden_image() {
    let scene = Scene::paper_objects().expect("scene");
    let world = SimWorld::new(&scene, RobotModel::panda(), SimConfig::default()).expect("world");
    let inst = SceneMeshes::new(&scene, &world).instances(&world);
    let cam = gazegrasp::render::scene::hand_camera(&world);
    let f = renderer()
        .render(&cam, &inst, &light(&scene))
        .expect("render");
    check_golden("hand_color", f.width, f.height, &f.color);
}

#[test]
fn near_eye_image_matches_the_golden_image() {
    let rig = Rig::default_rig().expect("rig");
    let (side, centre, cams) = &rig.eyes[0];
    let eye = EyeState::looking_at(
        EyeParams::default(),
        *centre,
        *side,
        &Point3::new(0.6, 0.05, -0.1),
    );
    let img = renderer()
        .render_near_eye(&cams[0].1, &eye, &quiet())
        .expect("render");
    let rgba: Vec<u8> = img.to_u8().iter().flat_map(|&v| [v, v, v, 255]).collect();
    check_golden("eye_left_nasal", img.width, img.height, &rgba);
}

#[test]
fn raw_depth_stream_shows_the_invalid_band_on_the_left() {
    let (scene, table) = table_only();
    let z = 0.4;
    let k = Intrinsics::from_hfov(848, 480, 87.0);
    let cam = Camera {
        intrinsics: k,
        world_from_camera: look_at(&Point3::new(0.5, 0.0, z), &Point3::new(0.5001, 0.0, 0.0))
            .expect("pose"),
    };
    let f = renderer()
        .render(&cam, &table, &light(&scene))
        .expect("render");
    let dm = DepthModel {
        edge_dropout: 0.0,
        ..DepthModel::default()
    };
    let mm = dm.apply_to(&f, &k, |_| Default::default(), 1);
    // The right imager, 50 mm to the right, cannot see the first f * B / Z columns.
    let band = (k.fx * dm.baseline_m / z).round() as usize;
    let row = &mm[240 * 848..241 * 848];
    let first = row.iter().position(|&d| d > 0).expect("depth somewhere");
    assert!(
        (first as i64 - band as i64).abs() <= 2,
        "band ends at {first}, expected {band}"
    );
    assert!(row[band + 5..].iter().all(|&d| d > 0));
}

/// Area of a closed polygon (shoelace).
fn polygon_area(p: &[[f64; 2]]) -> f64 {
    let n = p.len();
    (0..n)
        .map(|i| {
            let (a, b) = (p[i], p[(i + 1) % n]);
            a[0] * b[1] - b[0] * a[1]
        })
        .sum::<f64>()
        .abs()
        * 0.5
}

/// A large pupil seen steeply loses its far side behind the limbus: there the refracting
/// point would lie off the corneal cap, and the camera's ray meets the sclera. The analytic
/// outline counts those points as hidden, so a view it calls unoccluded shows the whole
/// pupil in the render, and some steep views are found cut (lids held wide open here).
#[test]
fn the_limbus_hides_what_the_analytic_pupil_calls_hidden() {
    let rig = Rig::default_rig().expect("rig");
    let mut r = renderer();
    let params = EyeParams {
        pupil_radius_m: 0.004,
        upper_lid_deg: 80.0,
        lower_lid_deg: -80.0,
        ..EyeParams::default()
    };
    let (side, centre, cams) = &rig.eyes[0];
    let (mut whole, mut cut) = (0, 0);
    for gy in [-0.35, 0.0, 0.35] {
        for gz in [-0.35, 0.0, 0.35] {
            let target = Point3::new(0.6, gy, gz);
            let eye = EyeState::looking_at(params.clone(), *centre, *side, &target);
            for (name, cam) in cams {
                let Some(ap) = cam.apparent_pupil(&eye) else {
                    continue;
                };
                let img = r.render_near_eye(cam, &eye, &quiet()).expect("render");
                let rendered: f64 = img.pupil_coverage.iter().map(|&v| v as f64).sum();
                let full = polygon_area(&ap.outline_px);
                if ap.occluded_fraction == 0.0 {
                    assert!(
                        rendered > 0.97 * full,
                        "{name} gaze {target:?}: called unoccluded, but {rendered:.0} of \
                         {full:.0} px rendered"
                    );
                    whole += 1;
                } else if rendered < 0.9 * full {
                    cut += 1;
                }
            }
        }
    }
    assert!(whole >= 4 && cut >= 1, "whole {whole}, cut {cut}");
}
