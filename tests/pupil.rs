//! The pupil detector on rendered near-eye frames, scored against the
//! analytic refracted pupil centre (fixed seeds), and on files via the CLI.

use gazegrasp::eye::image::Gray;
use gazegrasp::eye::pupil::{detect, PupilConfig};
use gazegrasp::render::eye::{EyeParams, EyeState};
use gazegrasp::render::near_eye::NearEyeSettings;
use gazegrasp::render::rig::Rig;
use gazegrasp::render::Renderer;
use gazegrasp::rng::Rng;
use nalgebra::{Point3, Vector3};
use std::process::Command;

#[test]
fn pupil_centres_on_rendered_frames_are_sub_pixel_and_blinks_are_rejected() {
    let rig = Rig::default_rig().expect("rig");
    let mut r = Renderer::new().expect("the pupil tests render frames and need a GPU adapter");
    let mut rng = Rng::new(9);
    let (mut errs, mut open, mut blinks, mut rejected) = (Vec::new(), 0, 0, 0);
    for k in 0..60 {
        let (side, c, cams) = &rig.eyes[k % 2];
        let (_, cam) = &cams[(k / 2) % 2];
        let mut p = EyeParams::sample(&mut rng);
        let blink = rng.f64() < 0.15;
        if blink {
            p.openness = rng.range(0.0, 0.1);
        }
        let (yaw, pitch) = (
            rng.range(-30f64, 30.0).to_radians(),
            rng.range(-30f64, 30.0).to_radians(),
        );
        let target = c + Vector3::new(
            yaw.cos() * pitch.cos(),
            yaw.sin() * pitch.cos(),
            pitch.sin(),
        ) * 0.6;
        let eye = EyeState::looking_at(p, *c, *side, &Point3::from(target));
        let img = r
            .render_near_eye(
                cam,
                &eye,
                &NearEyeSettings {
                    noise_seed: k as u32,
                    ..Default::default()
                },
            )
            .expect("render");
        let g = Gray::from_u8(img.width as usize, img.height as usize, &img.to_u8()).expect("size");
        let o = detect(&g, &PupilConfig::default());
        if eye.is_blink() {
            blinks += 1;
            if o.ellipse.is_none() && o.confidence == 0.0 {
                rejected += 1;
            }
            continue;
        }
        let truth = cam.apparent_pupil(&eye).expect("outline");
        if truth.occluded_fraction > 0.3 {
            continue;
        }
        open += 1;
        if let Some(e) = o.ellipse {
            errs.push((e.cx - truth.center_px[0]).hypot(e.cy - truth.center_px[1]));
        }
    }
    errs.sort_by(f64::total_cmp);
    let within_5 = errs.iter().filter(|&&e| e < 5.0).count() as f64 / open as f64;
    let median = errs[errs.len() / 2];
    eprintln!("open {open}, found {}, within 5 px {within_5:.3}, median {median:.3} px, blinks {blinks} rejected {rejected}", errs.len());
    assert!(open >= 25 && blinks >= 5);
    assert!(median < 0.3, "median pupil error {median:.3} px");
    assert!(
        within_5 >= 0.8,
        "only {within_5:.3} of open frames within 5 px"
    );
    assert_eq!(rejected, blinks, "a blink frame reported a pupil");
}

#[test]
fn pupil_command_reads_files_and_rejects_bad_ones() {
    let d = std::env::temp_dir().join(format!("gazegrasp-pupil-{}", std::process::id()));
    std::fs::create_dir_all(&d).expect("dir");
    // A dark disc on grey, as an 8-bit colour PNG, and a black JPEG.
    let (w, h) = (160u32, 120u32);
    let disc = image::RgbImage::from_fn(w, h, |x, y| {
        let v = if (x as f64 - 80.4).hypot(y as f64 - 60.2) < 15.0 {
            20
        } else {
            150
        };
        image::Rgb([v, v, v])
    });
    disc.save(d.join("disc.png")).expect("png");
    image::GrayImage::from_pixel(64, 64, image::Luma([0]))
        .save(d.join("black.jpg"))
        .expect("jpg");
    std::fs::write(d.join("broken.png"), b"not a png").expect("write");
    let out = d.join("out.json");
    let run = |args: &[&str]| {
        Command::new(env!("CARGO_BIN_EXE_gazegrasp"))
            .args(args)
            .output()
            .expect("runs")
    };
    let o = run(&[
        "pupil",
        d.join("disc.png").to_str().expect("utf8"),
        d.join("black.jpg").to_str().expect("utf8"),
        "--json",
        out.to_str().expect("utf8"),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).expect("json")).expect("json");
    let c = &v["images"][0]["center"];
    assert!(
        (c[0].as_f64().expect("x") - 80.4).abs() < 0.5
            && (c[1].as_f64().expect("y") - 60.2).abs() < 0.5,
        "{c}"
    );
    assert_eq!(v["images"][1]["confidence"], 0.0);
    assert!(v["images"][1]["ellipse"].is_null());
    let o = run(&["pupil", d.join("broken.png").to_str().expect("utf8")]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        err.contains("broken.png") && !err.contains("panicked"),
        "{err}"
    );
    // A JPEG cut short decodes (grey below the cut) but is refused, naming the file.
    let cut = d.join("cut.jpg");
    let whole = std::fs::read(d.join("black.jpg")).expect("jpg");
    std::fs::write(&cut, &whole[..whole.len() * 2 / 3]).expect("write");
    let o = run(&["pupil", cut.to_str().expect("utf8")]);
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("cut.jpg") && err.contains("cut short"),
        "{err}"
    );
    let tiny = d.join("tiny.png");
    image::GrayImage::from_pixel(8, 8, image::Luma([0]))
        .save(&tiny)
        .expect("png");
    let o = run(&["pupil", tiny.to_str().expect("utf8")]);
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("8x8") && err.contains("tiny.png"), "{err}");
}

/// Fuzz-style: many images of random sizes and contents never panic; black, white, flat
/// grey and noise images report no pupil with confidence 0.
#[test]
fn random_images_never_panic_and_featureless_ones_have_no_pupil() {
    let mut rng = gazegrasp::rng::Rng::new(77);
    let cfg = gazegrasp::eye::pupil::PupilConfig::default();
    for k in 0..240 {
        let w = 32 + (rng.f64() * 380.0) as usize;
        let h = 32 + (rng.f64() * 380.0) as usize;
        let kind = k % 6;
        let px: Vec<f32> = (0..w * h)
            .map(|_| match kind {
                0 => 0.0,
                1 => 1.0,
                2 => 0.5,
                3 => rng.f64() as f32,
                4 => (0.5 + 0.05 * rng.normal()).clamp(0.0, 1.0) as f32,
                // Random blobs and stripes: anything may be found, but no panic.
                _ => 0.0,
            })
            .collect();
        let mut px = px;
        if kind == 5 {
            for _ in 0..(1 + (rng.f64() * 6.0) as usize) {
                let (cx, cy) = (rng.f64() * w as f64, rng.f64() * h as f64);
                let r = 2.0 + rng.f64() * 80.0;
                let v = rng.f64() as f32;
                for y in 0..h {
                    for x in 0..w {
                        if (x as f64 - cx).hypot(y as f64 - cy) < r {
                            px[y * w + x] = v;
                        }
                    }
                }
            }
        }
        let img = gazegrasp::eye::image::Gray::new(w, h, px).expect("valid size");
        let obs = gazegrasp::eye::pupil::detect(&img, &cfg);
        assert!(obs.confidence.is_finite() && (0.0..=1.0).contains(&obs.confidence));
        if kind < 5 {
            assert!(
                obs.ellipse.is_none(),
                "image {k} ({w}x{h}, kind {kind}) found {:?}",
                obs.ellipse
            );
            assert_eq!(obs.confidence, 0.0, "image {k} kind {kind}");
        }
    }
}
