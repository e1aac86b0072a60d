//! `gazegrasp eye-eval`: the eye tracker against the rendered eye's analytic truth.
//! Simulated people (eye parameters from documented ranges) are calibrated on five
//! targets, then look at random targets within +-30 deg with random pupil sizes, eyelid
//! apertures, sensor noise, blur and exposure, and a share of blinks. Per near-eye image:
//! the pupil centre's error against the refracted pupil's centroid; per eye: the visual
//! axis's error in both modes (the paper's and refraction). Robustness frames are scored
//! apart: stray reflections as from glasses, the headset slipping 1 or 2 mm after
//! calibration, and the smallest and largest pupils.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::Result;
use nalgebra::{Point3, Vector3};
use serde::Serialize;

use crate::eye::gaze::Kappa;
use crate::eye::image::Gray;
use crate::eye::pupil::{detect, detect_all, PupilConfig, PupilObs};
use crate::eye::tracker::{calibrate_cornea_radii, estimate_eye, gaze_ray, GazeMode, TrackerCalib};
use crate::render::eye::{EyeParams, EyeState};
use crate::render::near_eye::NearEyeSettings;
use crate::render::rig::Rig;
use crate::render::Renderer;
use crate::rng::Rng;

#[derive(Clone, Debug)]
pub struct EyeEvalOptions {
    pub frames: usize,
    pub seed: u64,
    /// Frames per simulated person (each is calibrated first).
    pub frames_per_person: usize,
    pub blink_share: f64,
    /// Where to write the open-eye images (main frames) whose pupil was missed or found
    /// more than 5 px off, with `failures.json` saying what the truth and the detector had,
    /// and `eyes.json`, a row per eye's gaze estimate (error, confidences, occlusion).
    pub failures: Option<PathBuf>,
}

impl Default for EyeEvalOptions {
    fn default() -> Self {
        EyeEvalOptions {
            frames: 2000,
            seed: 1,
            frames_per_person: 100,
            blink_share: 0.1,
            failures: None,
        }
    }
}

#[derive(Clone, Copy, Debug, Default, Serialize, PartialEq)]
pub struct Stat {
    pub median: f64,
    pub p95: f64,
    pub n: usize,
}

impl Stat {
    pub fn of(mut v: Vec<f64>) -> Stat {
        if v.is_empty() {
            return Stat::default();
        }
        v.sort_by(f64::total_cmp);
        let at = |q: f64| v[((v.len() - 1) as f64 * q).round() as usize];
        Stat {
            median: at(0.5),
            p95: at(0.95),
            n: v.len(),
        }
    }
}

#[derive(Clone, Debug, Default, Serialize)]
pub struct Robustness {
    /// Frames with three extra specular spots near the pupil (as from glasses).
    pub glasses_detection_rate_5px: f64,
    pub glasses_pupil_error_px: Stat,
    pub glasses_gaze_error_deg_refraction: Stat,
    /// The headset slipped by 1 mm / 2 mm after calibration (eye moved in the head frame).
    pub slip_1mm_gaze_error_deg_refraction: Stat,
    pub slip_2mm_gaze_error_deg_refraction: Stat,
    /// Pupil radius below 1.5 mm / above 3.5 mm (main frames).
    pub small_pupil_error_px: Stat,
    pub large_pupil_error_px: Stat,
    /// Open-eye images whose pupil is 10-30% covered by the lids or lashes.
    pub covered_detection_rate_5px: f64,
    pub covered_images: usize,
}

/// One open-eye image the detector missed or placed more than 5 px off (`--failures`).
#[derive(Clone, Debug, Serialize)]
pub struct Failure {
    /// The image file, beside `failures.json`.
    pub image: String,
    pub frame: usize,
    /// Camera index: eye * 2 + camera.
    pub camera: usize,
    pub pupil_radius_mm: f64,
    pub occluded_fraction: f64,
    pub truth_center_px: [f64; 2],
    pub truth_semi_axes_px: [f64; 2],
    /// The truth ellipse's major axis from image x (rad).
    pub truth_angle_rad: f64,
    /// The detector's ellipse, confidence, glints and reason, as `gazegrasp pupil` gives them.
    pub detected: PupilObs,
    /// Distance of the detected centre from the truth (px); absent when none was found.
    pub error_px: Option<f64>,
}

/// One eye's refraction-mode gaze estimate on a main frame (`--failures`, `eyes.json`).
#[derive(Clone, Debug, Serialize)]
pub struct EyeRow {
    pub frame: usize,
    pub eye: usize,
    pub error_deg: f64,
    /// The two cameras' pupil confidences and the share of each pupil's outline hidden.
    pub confidence: [f64; 2],
    pub occluded_fraction: [f64; 2],
    pub pupil_radius_mm: f64,
    /// Glints matched to an LED, per camera.
    pub matched_glints: [usize; 2],
    /// The cornea centre's distance from the truth (mm).
    pub cornea_error_mm: f64,
}

#[derive(Clone, Debug, Default, Serialize)]
pub struct EyeEvalReport {
    pub frames: usize,
    pub persons: usize,
    pub open_eye_images: usize,
    pub blink_images: usize,
    pub pupil_error_px: Stat,
    pub detection_rate_5px: f64,
    pub blink_rejection_rate: f64,
    pub gaze_error_deg_paper_model: Stat,
    pub gaze_error_deg_refraction: Stat,
    /// The refraction mode's gaze error per simulated person (main frames), in order:
    /// a calibration that went wrong shows as one person's error far above the rest.
    pub gaze_error_deg_refraction_per_person: Vec<Stat>,
    pub ms_per_eye_image: f64,
    pub ms_per_gaze_estimate: f64,
    pub robustness: Robustness,
}

fn angle_deg(a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    (a.dot(b) / (a.norm() * b.norm()))
        .clamp(-1.0, 1.0)
        .acos()
        .to_degrees()
}

/// Three bright spots near the image centre, as reflections on glasses would be.
fn add_reflections(img: &mut Gray, rng: &mut Rng) {
    for _ in 0..3 {
        let (cx, cy) = (
            img.width as f64 * rng.range(0.3, 0.7),
            img.height as f64 * rng.range(0.3, 0.7),
        );
        let r = rng.range(1.5, 3.5);
        let reach = (3.0 * r).ceil() as isize;
        for dy in -reach..=reach {
            for dx in -reach..=reach {
                let (x, y) = (cx as isize + dx, cy as isize + dy);
                if x < 0 || y < 0 || x as usize >= img.width || y as usize >= img.height {
                    continue;
                }
                let v = (-((dx * dx + dy * dy) as f64) / (2.0 * r * r)).exp() as f32;
                let i = y as usize * img.width + x as usize;
                img.data[i] = (img.data[i] + v).min(1.0);
            }
        }
    }
}

/// Renders the four images of one instant.
fn render(
    renderer: &mut Renderer,
    rig: &Rig,
    eyes: &[EyeState],
    settings: &NearEyeSettings,
) -> Result<Vec<Gray>> {
    let mut out = Vec::new();
    for ((_, _, cams), eye) in rig.eyes.iter().zip(eyes) {
        for (_, cam) in cams {
            let img = renderer.render_near_eye(cam, eye, settings)?;
            out.push(Gray::from_u8(
                img.width as usize,
                img.height as usize,
                &img.to_u8(),
            )?);
        }
    }
    Ok(out)
}

/// Calibrates one person on five targets: each eye's corneal radius, then kappa (both
/// modes, both eyes).
fn calibrate(
    renderer: &mut Renderer,
    rig: &Rig,
    tc: &mut TrackerCalib,
    params: &[EyeParams],
    cfg: &PupilConfig,
) -> Result<()> {
    let mut frames = Vec::new();
    for (yaw, pitch) in [
        (0.0, 0.0),
        (-12.0, 8.0),
        (12.0, 8.0),
        (-12.0, -8.0),
        (12.0, -8.0),
    ] {
        let (y, p) = (f64::to_radians(yaw), f64::to_radians(pitch));
        let target = Point3::new(0.0, 0.0, 0.0)
            + Vector3::new(y.cos() * p.cos(), y.sin() * p.cos(), p.sin()) * 0.7;
        let eyes: Vec<EyeState> = rig
            .eyes
            .iter()
            .zip(params)
            .map(|((side, c, _), p)| EyeState::looking_at(p.clone(), *c, *side, &target))
            .collect();
        for k in 0..2 {
            let imgs = render(
                renderer,
                rig,
                &eyes,
                &NearEyeSettings {
                    noise_seed: 1000 + k,
                    ..NearEyeSettings::default()
                },
            )?;
            let obs: Vec<PupilObs> = imgs.iter().map(|g| detect(g, cfg)).collect();
            frames.push((obs, target));
        }
    }
    let all: Vec<&[PupilObs]> = frames.iter().map(|(o, _)| o.as_slice()).collect();
    calibrate_cornea_radii(tc, &all);
    let mut samples = vec![[Vec::new(), Vec::new()]; tc.eyes.len()];
    for (obs, target) in &frames {
        for (i, e) in tc.eyes.iter().enumerate() {
            for (m, mode) in [GazeMode::Paper, GazeMode::Refraction].iter().enumerate() {
                if let Some(g) = estimate_eye(e, tc, [&obs[2 * i], &obs[2 * i + 1]], *mode) {
                    samples[i][m].push((g.optical_axis.into_inner(), g.cornea_center, *target));
                }
            }
        }
    }
    for (i, s) in samples.iter().enumerate() {
        if let Some(k) = Kappa::calibrate(&s[0]) {
            tc.eyes[i].kappa_paper = k;
        }
        if let Some(k) = Kappa::calibrate(&s[1]) {
            tc.eyes[i].kappa_refraction = k;
        }
    }
    Ok(())
}

/// Runs the evaluation; `progress` gets (frames done, frames).
pub fn run(opts: &EyeEvalOptions, mut progress: impl FnMut(usize, usize)) -> Result<EyeEvalReport> {
    anyhow::ensure!(opts.frames > 0, "--frames must be at least 1");
    let rig = Rig::default_rig()?;
    let mut renderer = Renderer::new()?;
    let cfg = PupilConfig::default();
    let mut rng = Rng::derive(opts.seed, 0xe7e);
    let (mut pupil_err, mut within, mut open) = (Vec::new(), 0usize, 0usize);
    let (mut blinks, mut rejected) = (0usize, 0usize);
    let (mut paper, mut refr) = (Vec::new(), Vec::new());
    let (mut ms_img, mut ms_gaze) = (Vec::new(), Vec::new());
    let mut rb = Robustness::default();
    let (mut gl_within, mut gl_open, mut gl_err, mut gl_gaze) = (0, 0, Vec::new(), Vec::new());
    let (mut slip1, mut slip2) = (Vec::new(), Vec::new());
    let (mut small, mut large) = (Vec::new(), Vec::new());
    let (mut cov_within, mut cov_n) = (0usize, 0usize);
    let mut failures = Vec::new();
    let mut eye_rows = Vec::new();
    if let Some(dir) = &opts.failures {
        std::fs::create_dir_all(dir)
            .map_err(|e| anyhow::anyhow!("--failures {}: {e}", dir.display()))?;
    }
    let mut tc = rig.tracker_calib();
    let mut person: Vec<EyeParams> = Vec::new();
    let mut persons = 0;
    let mut per_person: Vec<Vec<f64>> = Vec::new();
    for f in 0..opts.frames {
        if f % opts.frames_per_person.max(1) == 0 {
            let base = EyeParams::sample(&mut rng);
            person = rig
                .eyes
                .iter()
                .map(|_| EyeParams {
                    kappa_alpha_deg: base.kappa_alpha_deg + rng.range(-0.5, 0.5),
                    iris_seed: (rng.next_u64() % 100_000) as u32,
                    ..base.clone()
                })
                .collect();
            tc = rig.tracker_calib();
            calibrate(&mut renderer, &rig, &mut tc, &person, &cfg)?;
            persons += 1;
            per_person.push(Vec::new());
        }
        // This frame's conditions.
        let kind = f % 5; // 0-2 main, 3 glasses, 4 slip
        let blink = kind < 3 && rng.f64() < opts.blink_share;
        let pupil_r = rng.range(0.001, 0.004);
        let openness = if blink {
            rng.range(0.0, 0.1)
        } else {
            rng.range(0.75, 1.0)
        };
        let slip_mm = if kind == 4 {
            1.0 + (f / 5 % 2) as f64
        } else {
            0.0
        };
        let a = rng.range(0.0, std::f64::consts::TAU);
        let slip = Vector3::new(0.0, a.cos(), a.sin()) * slip_mm * 1e-3;
        let (yaw, pitch) = (
            rng.range(-30f64, 30.0).to_radians(),
            rng.range(-30f64, 30.0).to_radians(),
        );
        let dist = rng.range(0.4, 1.5);
        let target = Point3::from(
            Vector3::new(
                yaw.cos() * pitch.cos(),
                yaw.sin() * pitch.cos(),
                pitch.sin(),
            ) * dist,
        );
        let eyes: Vec<EyeState> = rig
            .eyes
            .iter()
            .zip(&person)
            .map(|((side, c, _), p)| {
                let p = EyeParams {
                    pupil_radius_m: pupil_r,
                    openness,
                    ..p.clone()
                };
                EyeState::looking_at(p, c + slip, *side, &target)
            })
            .collect();
        let settings = NearEyeSettings {
            noise_sigma: rng.range(0.005, 0.02),
            blur_spread_px: rng.range(1.0, 2.0),
            exposure: rng.range(1.3, 1.9),
            noise_seed: (rng.next_u64() & 0x7fff_ffff) as u32,
            ..NearEyeSettings::default()
        };
        let mut imgs = render(&mut renderer, &rig, &eyes, &settings)?;
        if kind == 3 {
            for g in &mut imgs {
                add_reflections(g, &mut rng);
            }
        }
        // Per image on one core; then the whole estimate as the pipeline makes it, the
        // four images spread over the cores.
        for g in &imgs {
            let a = Instant::now();
            detect(g, &cfg);
            ms_img.push(a.elapsed().as_secs_f64() * 1e3);
        }
        let t = Instant::now();
        let obs = detect_all(&imgs, &cfg);
        let _ = gaze_ray(&obs, &tc, GazeMode::Refraction);
        ms_gaze.push(t.elapsed().as_secs_f64() * 1e3);
        // Per image.
        for (k, o) in obs.iter().enumerate() {
            let (e, c) = (k / 2, k % 2);
            let eye = &eyes[e];
            let cam = &rig.eyes[e].2[c].1;
            if eye.is_blink() {
                if kind < 3 {
                    blinks += 1;
                    rejected += (o.ellipse.is_none() && o.confidence == 0.0) as usize;
                }
                continue;
            }
            let Some(truth) = cam.apparent_pupil(eye) else {
                continue;
            };
            if truth.occluded_fraction > 0.3 {
                continue;
            }
            let err = o
                .ellipse
                .as_ref()
                .map(|el| (el.cx - truth.center_px[0]).hypot(el.cy - truth.center_px[1]));
            let ok = err.is_some_and(|e| e <= 5.0);
            match kind {
                0..=2 => {
                    open += 1;
                    within += ok as usize;
                    if let Some(e) = err {
                        pupil_err.push(e);
                        if pupil_r < 0.0015 {
                            small.push(e);
                        } else if pupil_r > 0.0035 {
                            large.push(e);
                        }
                    }
                    if truth.occluded_fraction >= 0.1 {
                        cov_n += 1;
                        cov_within += ok as usize;
                    }
                    if let (Some(dir), false) = (&opts.failures, ok) {
                        let name = format!("frame{f:05}_cam{k}.png");
                        let g = &imgs[k];
                        let rgba: Vec<u8> =
                            g.to_u8().into_iter().flat_map(|b| [b, b, b, 255]).collect();
                        crate::render::output::write_rgba(
                            &dir.join(&name),
                            g.width as u32,
                            g.height as u32,
                            &rgba,
                        )?;
                        failures.push(Failure {
                            image: name,
                            frame: f,
                            camera: k,
                            pupil_radius_mm: pupil_r * 1e3,
                            occluded_fraction: truth.occluded_fraction,
                            truth_center_px: truth.center_px,
                            truth_semi_axes_px: truth.semi_axes_px,
                            truth_angle_rad: truth.angle_rad,
                            detected: o.clone(),
                            error_px: err,
                        });
                    }
                }
                3 => {
                    gl_open += 1;
                    gl_within += ok as usize;
                    if let Some(e) = err {
                        gl_err.push(e);
                    }
                }
                _ => {}
            }
        }
        // Per eye.
        for (i, e) in tc.eyes.iter().enumerate() {
            if eyes[i].is_blink() {
                continue;
            }
            let truth = eyes[i].visual_axis().into_inner();
            for mode in [GazeMode::Paper, GazeMode::Refraction] {
                let Some(g) = estimate_eye(e, &tc, [&obs[2 * i], &obs[2 * i + 1]], mode) else {
                    continue;
                };
                let err = angle_deg(&g.visual_axis, &truth);
                match (kind, mode) {
                    (0..=2, GazeMode::Paper) => paper.push(err),
                    (0..=2, GazeMode::Refraction) => {
                        refr.push(err);
                        per_person.last_mut().expect("a person").push(err);
                        if opts.failures.is_some() {
                            let cams = &rig.eyes[i].2;
                            let occ = |c: usize| {
                                cams[c]
                                    .1
                                    .apparent_pupil(&eyes[i])
                                    .map_or(1.0, |a| a.occluded_fraction)
                            };
                            eye_rows.push(EyeRow {
                                frame: f,
                                eye: i,
                                error_deg: err,
                                confidence: [obs[2 * i].confidence, obs[2 * i + 1].confidence],
                                occluded_fraction: [occ(0), occ(1)],
                                pupil_radius_mm: pupil_r * 1e3,
                                matched_glints: g
                                    .matched_glints
                                    .clone()
                                    .map(|m| m.iter().flatten().count()),
                                cornea_error_mm: (g.cornea_center - eyes[i].cornea_center()).norm()
                                    * 1e3,
                            });
                        }
                    }
                    (3, GazeMode::Refraction) => gl_gaze.push(err),
                    (4, GazeMode::Refraction) if slip_mm < 1.5 => slip1.push(err),
                    (4, GazeMode::Refraction) => slip2.push(err),
                    _ => {}
                }
            }
        }
        progress(f + 1, opts.frames);
    }
    if let Some(dir) = &opts.failures {
        crate::io::write_json(&dir.join("failures.json"), &failures)?;
        crate::io::write_json(&dir.join("eyes.json"), &eye_rows)?;
    }
    rb.glasses_detection_rate_5px = gl_within as f64 / gl_open.max(1) as f64;
    rb.glasses_pupil_error_px = Stat::of(gl_err);
    rb.glasses_gaze_error_deg_refraction = Stat::of(gl_gaze);
    rb.slip_1mm_gaze_error_deg_refraction = Stat::of(slip1);
    rb.slip_2mm_gaze_error_deg_refraction = Stat::of(slip2);
    rb.small_pupil_error_px = Stat::of(small);
    rb.large_pupil_error_px = Stat::of(large);
    rb.covered_detection_rate_5px = cov_within as f64 / cov_n.max(1) as f64;
    rb.covered_images = cov_n;
    Ok(EyeEvalReport {
        frames: opts.frames,
        persons,
        open_eye_images: open,
        blink_images: blinks,
        pupil_error_px: Stat::of(pupil_err),
        detection_rate_5px: within as f64 / open.max(1) as f64,
        blink_rejection_rate: rejected as f64 / blinks.max(1) as f64,
        gaze_error_deg_paper_model: Stat::of(paper),
        gaze_error_deg_refraction: Stat::of(refr),
        gaze_error_deg_refraction_per_person: per_person.into_iter().map(Stat::of).collect(),
        ms_per_eye_image: Stat::of(ms_img).median,
        ms_per_gaze_estimate: Stat::of(ms_gaze).median,
        robustness: rb,
    })
}
