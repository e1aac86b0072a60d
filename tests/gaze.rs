//! 3D eye geometry from two cameras, fed with the analytic image positions of
//! the modelled eye: what the paper's refraction-free model costs, and how
//! well the glint rays locate the cornea centre.

use gazegrasp::eye::ellipse;
use gazegrasp::eye::gaze::{
    cornea_center, optical_axis_paper, optical_axis_refracted, optical_axis_through_cornea,
    pupil_center_refracted, pupil_disc_refracted, CorneaModel, EyeCameraCalib, Kappa,
};
use gazegrasp::render::eye::{EyeParams, EyeState};
use gazegrasp::render::rig::Rig;
use nalgebra::{Point3, Vector3};

#[test]
fn optical_axis_and_cornea_centre_from_two_cameras() {
    let rig = Rig::default_rig().expect("rig");
    let (mut axis_err, mut cornea_err, mut via_c, mut refr) =
        (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let tracker = rig.tracker_calib();
    for ((side, centre, cams), eye_calib) in rig.eyes.iter().zip(&tracker.eyes) {
        let calibs: &[EyeCameraCalib] = &eye_calib.cameras;
        for yaw in [-20.0f64, -10.0, 0.0, 10.0, 20.0] {
            for pitch in [-15.0f64, -5.0, 5.0, 15.0] {
                let (y, p) = (yaw.to_radians(), pitch.to_radians());
                let target =
                    centre + Vector3::new(y.cos() * p.cos(), y.sin() * p.cos(), p.sin()) * 0.6;
                let eye = EyeState::looking_at(
                    EyeParams::default(),
                    *centre,
                    *side,
                    &Point3::from(target),
                );
                // Pupil centres and, per camera, the glint of the LED nearest it.
                let mut pupils = [[0.0; 2]; 2];
                let mut near = [[0.0; 2]; 2];
                let mut all: Vec<Vec<Option<[f64; 2]>>> = Vec::new();
                let mut ok = true;
                for (k, (_, cam)) in cams.iter().enumerate() {
                    let Some(ap) = cam.apparent_pupil(&eye) else {
                        ok = false;
                        break;
                    };
                    pupils[k] = ap.center_px;
                    let gl = cam.glints(&eye);
                    let seen: Vec<Option<[f64; 2]>> = (0..cam.leds.len())
                        .map(|i| {
                            gl.iter()
                                .find(|g| g.led == i && g.visible)
                                .map(|g| g.image_px)
                        })
                        .collect();
                    let o = Point3::from(cam.head_from_camera.translation.vector);
                    let nearest =
                        (0..cam.leds.len())
                            .filter(|&i| seen[i].is_some())
                            .min_by(|&a, &b| {
                                (cam.leds[a] - o)
                                    .norm()
                                    .total_cmp(&(cam.leds[b] - o).norm())
                            });
                    match nearest {
                        Some(i) => near[k] = seen[i].expect("seen"),
                        None => ok = false,
                    }
                    all.push(seen);
                }
                if !ok {
                    continue;
                }
                let axis =
                    optical_axis_paper([&calibs[0], &calibs[1]], pupils, near).expect("axis");
                axis_err.push(
                    axis.dot(&eye.optical_axis)
                        .clamp(-1.0, 1.0)
                        .acos()
                        .to_degrees(),
                );
                if let Some((c, _)) =
                    cornea_center([&calibs[0], &calibs[1]], [&all[0], &all[1]], 0.5)
                {
                    cornea_err.push((c - eye.cornea_center()).norm() * 1e3);
                    let a = optical_axis_through_cornea([&calibs[0], &calibs[1]], &c, pupils)
                        .expect("axis");
                    let r = optical_axis_refracted(
                        [&calibs[0], &calibs[1]],
                        &c,
                        pupils,
                        &CorneaModel::default(),
                    )
                    .expect("refracted");
                    refr.push(
                        r.dot(&eye.optical_axis)
                            .clamp(-1.0, 1.0)
                            .acos()
                            .to_degrees(),
                    );
                    via_c.push(
                        a.dot(&eye.optical_axis)
                            .clamp(-1.0, 1.0)
                            .acos()
                            .to_degrees(),
                    );
                }
            }
        }
    }
    axis_err.sort_by(f64::total_cmp);
    cornea_err.sort_by(f64::total_cmp);
    via_c.sort_by(f64::total_cmp);
    refr.sort_by(f64::total_cmp);
    eprintln!("with refraction (cornea centre to refracted pupil centre): median {:.3} deg, max {:.3} deg", refr[refr.len() / 2], refr[refr.len() - 1]);
    assert!(
        refr[refr.len() / 2] < 0.2,
        "refraction-mode axis off by {} deg",
        refr[refr.len() / 2]
    );
    let med = |v: &[f64]| v[v.len() / 2];
    eprintln!(
        "through the cornea centre: median {:.2} deg, max {:.2} deg",
        med(&via_c),
        via_c[via_c.len() - 1]
    );
    eprintln!(
        "paper-model optical axis: {} gazes, median {:.2} deg, max {:.2} deg; cornea centre: {} gazes, median {:.3} mm, max {:.3} mm",
        axis_err.len(),
        med(&axis_err),
        axis_err[axis_err.len() - 1],
        cornea_err.len(),
        med(&cornea_err),
        cornea_err[cornea_err.len() - 1]
    );
    assert!(axis_err.len() >= 30 && cornea_err.len() >= 30);
    // Glint rays locate the cornea centre exactly (no refraction involved).
    assert!(
        med(&cornea_err) < 0.05,
        "cornea centre off by {} mm",
        med(&cornea_err)
    );
    // Planes through the cornea centre contain the refracted pupil ray (Snell
    // keeps it in the plane through the sphere's centre), so this is close.
    assert!(
        med(&via_c) < 0.3,
        "axis through the cornea centre off by {} deg",
        med(&via_c)
    );
    // The paper's planes use a glint in place of the cornea centre, which is
    // exact only for an LED on the camera's axis; with the rig's LEDs 10-16 mm
    // from the cameras it costs about ten degrees.
    assert!(
        med(&axis_err) > 3.0 * med(&via_c) && med(&axis_err) < 30.0,
        "paper-model axis off by {} deg",
        med(&axis_err)
    );
}

/// The image ellipse's centre is not the image of the pupil's centre: refraction
/// magnifies the pupil's near side more than its far side. Tracing the whole
/// ellipse back onto the pupil's plane removes that bias and measures the pupil.
#[test]
fn the_pupil_disc_traced_through_the_cornea_is_free_of_the_centre_bias() {
    let rig = Rig::default_rig().expect("rig");
    let tracker = rig.tracker_calib();
    let angle = |a: &Vector3<f64>, b: &Vector3<f64>| {
        a.normalize()
            .dot(&b.normalize())
            .clamp(-1.0, 1.0)
            .acos()
            .to_degrees()
    };
    let (mut by_centre, mut by_disc, mut radius_err) = (Vec::new(), Vec::new(), Vec::new());
    for ((side, centre, cams), eye_calib) in rig.eyes.iter().zip(&tracker.eyes) {
        let calibs = [&eye_calib.cameras[0], &eye_calib.cameras[1]];
        for (yaw, pitch) in [
            (-25.0f64, -10.0f64),
            (-10.0, 15.0),
            (0.0, 0.0),
            (15.0, -15.0),
            (25.0, 10.0),
        ] {
            for pupil_r in [0.0015, 0.003] {
                let (y, p) = (yaw.to_radians(), pitch.to_radians());
                let target =
                    centre + Vector3::new(y.cos() * p.cos(), y.sin() * p.cos(), p.sin()) * 0.6;
                let params = EyeParams {
                    pupil_radius_m: pupil_r,
                    ..EyeParams::default()
                };
                let eye = EyeState::looking_at(params, *centre, *side, &Point3::from(target));
                let fits: Vec<_> = cams
                    .iter()
                    .filter_map(|(_, cam)| cam.apparent_pupil(&eye))
                    .filter_map(|ap| ellipse::fit(&ap.outline_px)?.to_ellipse())
                    .collect();
                assert_eq!(
                    fits.len(),
                    2,
                    "pupil in view of both cameras at {yaw}, {pitch}"
                );
                let c = eye.cornea_center();
                let cornea = CorneaModel::default();
                let centres = [[fits[0].cx, fits[0].cy], [fits[1].cx, fits[1].cy]];
                let naive = pupil_center_refracted(calibs, &c, centres, &cornea).expect("meet");
                let d = pupil_disc_refracted(calibs, &c, [&fits[0], &fits[1]], naive, &cornea)
                    .expect("disc");
                assert!(d.radius_disagreement < 0.005, "{d:?}");
                let (disc, radius) = (d.center, d.radius_m);
                let truth = eye.pupil_center() - c;
                by_centre.push(angle(&(naive - c), &truth));
                by_disc.push(angle(&(disc - c), &truth));
                radius_err.push((radius / pupil_r - 1.0).abs());
            }
        }
    }
    let med = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let max = |v: &[f64]| v.iter().cloned().fold(0.0, f64::max);
    let (mc, md) = (med(&mut by_centre), med(&mut by_disc));
    eprintln!(
        "axis from the ellipse centre: median {mc:.3} deg, max {:.3}; from the traced disc: median {md:.4}, max {:.4}; radius error max {:.2} %",
        max(&by_centre),
        max(&by_disc),
        100.0 * max(&radius_err)
    );
    assert!(
        md < 0.01 && max(&by_disc) < 0.02,
        "disc axis off by {md} deg"
    );
    assert!(
        mc > 3.0 * md,
        "the centre's bias ({mc} deg) is not what the disc removes"
    );
    assert!(
        max(&radius_err) < 0.005,
        "pupil radius off by {} %",
        100.0 * max(&radius_err)
    );
}

/// A glint whose centre is off (cut by the lid, or a stray reflection matched to an
/// LED) pulls the least-squares cornea centre; its plane misses the centre the
/// others agree on, and it is dropped.
#[test]
fn the_cornea_centre_drops_a_glint_whose_plane_misses_it() {
    let rig = Rig::default_rig().expect("rig");
    let tracker = rig.tracker_calib();
    let (side, centre, cams) = &rig.eyes[0];
    let calibs = [&tracker.eyes[0].cameras[0], &tracker.eyes[0].cameras[1]];
    let target = centre + Vector3::new(1.0, 0.1, -0.1) * 0.6;
    let eye = EyeState::looking_at(EyeParams::default(), *centre, *side, &target);
    let seen: Vec<Vec<Option<[f64; 2]>>> = cams
        .iter()
        .map(|(_, cam)| {
            let gl = cam.glints(&eye);
            (0..cam.leds.len())
                .map(|i| {
                    gl.iter()
                        .find(|g| g.led == i && g.visible)
                        .map(|g| g.image_px)
                })
                .collect()
        })
        .collect();
    assert!(
        seen.iter().all(|s| s.iter().flatten().count() >= 3),
        "three glints per camera"
    );
    let mut moved = seen.clone();
    let k = moved[1].iter().position(Option::is_some).expect("a glint");
    let g = moved[1][k].expect("seen");
    moved[1][k] = Some([g[0] + 2.5, g[1] - 2.0]);
    let err = |glints: &[Vec<Option<[f64; 2]>>], max_px: f64| {
        let (c, dropped) = cornea_center(calibs, [&glints[0], &glints[1]], max_px).expect("centre");
        ((c - eye.cornea_center()).norm() * 1e3, dropped)
    };
    let ((exact, none), (kept, _), (dropped, which)) =
        (err(&seen, 0.5), err(&moved, 1e9), err(&moved, 0.5));
    assert!(none.is_empty(), "exact glints dropped: {none:?}");
    assert_eq!(which, vec![(1, k)], "the moved glint is the one dropped");
    eprintln!("cornea centre error: exact glints {exact:.4} mm, one moved and kept {kept:.4}, dropped {dropped:.4}");
    assert!(exact < 1e-3, "exact glints give {exact} mm");
    assert!(
        kept > 0.01,
        "a moved glint should pull the centre ({kept} mm)"
    );
    assert!(
        dropped < 1e-3,
        "the moved glint was not dropped ({dropped} mm)"
    );
}

#[test]
fn kappa_calibration_from_five_fixations_recovers_the_visual_axis() {
    let rig = Rig::default_rig().expect("rig");
    let (side, centre, _) = &rig.eyes[0];
    let params = EyeParams {
        kappa_alpha_deg: 4.2,
        kappa_beta_deg: 1.8,
        ..EyeParams::default()
    };
    let targets: Vec<Point3<f64>> = [
        (0.0, 0.0),
        (0.15, 0.1),
        (-0.15, 0.1),
        (0.15, -0.1),
        (-0.15, -0.1),
    ]
    .iter()
    .map(|&(y, z)| Point3::new(0.6, y + centre.y, z))
    .collect();
    let samples: Vec<_> = targets
        .iter()
        .map(|t| {
            let e = EyeState::looking_at(params.clone(), *centre, *side, t);
            (e.optical_axis.into_inner(), e.cornea_center(), *t)
        })
        .collect();
    let k = Kappa::calibrate(&samples).expect("calibrates");
    // A new target: the calibrated visual axis points at it.
    let t = Point3::new(0.5, 0.05 + centre.y, -0.2);
    let e = EyeState::looking_at(params, *centre, *side, &t);
    let v = k.visual_axis(&e.optical_axis);
    let err = v
        .dot(&(t - e.cornea_center()).normalize())
        .clamp(-1.0, 1.0)
        .acos()
        .to_degrees();
    eprintln!("kappa {k:?}, error on a new target {err:.3} deg");
    assert!(err < 0.3, "visual axis off by {err} deg");
}

/// What a perfect detector would report for `eye` in `cam`: the analytic pupil ellipse
/// (its centre moved by `shift` px) and every visible glint.
fn analytic_obs(
    cam: &gazegrasp::render::eye::EyeCamera,
    eye: &EyeState,
    shift: [f64; 2],
) -> gazegrasp::eye::pupil::PupilObs {
    use gazegrasp::eye::ellipse::Ellipse;
    use gazegrasp::eye::pupil::{GlintObs, PupilObs};
    let ap = cam.apparent_pupil(eye).expect("pupil in view");
    PupilObs {
        ellipse: Some(Ellipse {
            cx: ap.center_px[0] + shift[0],
            cy: ap.center_px[1] + shift[1],
            a: ap.semi_axes_px[0],
            b: ap.semi_axes_px[1],
            angle_rad: ap.angle_rad,
        }),
        confidence: 1.0,
        glints: cam
            .glints(eye)
            .iter()
            .filter(|g| g.visible)
            .map(|g| GlintObs {
                x: g.image_px[0],
                y: g.image_px[1],
                area_px: 4,
            })
            .collect(),
        coarse: Some(ap.center_px),
        rejected: None,
    }
}

/// The tracker takes one eye's four observations only when they agree on one eye: with
/// the analytic pupils and glints it gives the optical axis; with one camera's pupil
/// misplaced (a misfit) it gives no estimate rather than a wrong one.
#[test]
fn an_eye_whose_observations_disagree_gives_no_estimate() {
    use gazegrasp::eye::tracker::{estimate_eye, GazeMode};
    let rig = Rig::default_rig().expect("rig");
    let tc = rig.tracker_calib();
    let (side, centre, cams) = &rig.eyes[0];
    let target = Point3::from(centre + Vector3::new(0.6, 0.05, -0.05));
    let eye = EyeState::looking_at(EyeParams::default(), *centre, *side, &target);
    let obs = |k: usize, shift: [f64; 2]| analytic_obs(&cams[k].1, &eye, shift);
    let good = estimate_eye(
        &tc.eyes[0],
        &tc,
        [&obs(0, [0.0; 2]), &obs(1, [0.0; 2])],
        GazeMode::Refraction,
    )
    .expect("consistent observations give an estimate");
    let err = good
        .optical_axis
        .dot(&eye.optical_axis)
        .clamp(-1.0, 1.0)
        .acos()
        .to_degrees();
    assert!(err < 0.5, "optical axis off by {err} deg");
    for shift in [[15.0, 0.0], [0.0, 15.0], [-12.0, 9.0]] {
        let bad = estimate_eye(
            &tc.eyes[0],
            &tc,
            [&obs(0, shift), &obs(1, [0.0; 2])],
            GazeMode::Refraction,
        );
        assert!(
            bad.is_none(),
            "a pupil {shift:?} px off still gave an estimate"
        );
    }
}

/// With the user's corneal radius the glints' reflections fix the cornea centre where the
/// glint planes leave its depth loose, and the radius is found from a few fixations:
/// analytic glints of an eye whose cornea is 7.55 mm (the model's is 7.8), the radius
/// calibrated from five views, then each view's centre, moved 0.4 mm towards the cameras,
/// brought back from two glints a camera.
#[test]
fn the_corneal_radius_is_calibrated_and_the_reflections_fix_the_centre() {
    use gazegrasp::eye::pupil::PupilObs;
    use gazegrasp::eye::tracker::{calibrate_cornea_radius, cornea_center_reflection};
    let rig = Rig::default_rig().expect("rig");
    let tc = rig.tracker_calib();
    let params = EyeParams {
        cornea_radius_m: 0.00755,
        ..EyeParams::default()
    };
    let (side, centre, cams) = &rig.eyes[0];
    let calib = &tc.eyes[0];
    let cam_calibs = [&calib.cameras[0], &calib.cameras[1]];
    let mut frames: Vec<[PupilObs; 2]> = Vec::new();
    let mut eyes = Vec::new();
    for (yaw, pitch) in [
        (0.0f64, 0.0f64),
        (-12.0, 8.0),
        (12.0, 8.0),
        (-12.0, -8.0),
        (12.0, -8.0),
    ] {
        let (y, p) = (yaw.to_radians(), pitch.to_radians());
        let target = centre + Vector3::new(y.cos() * p.cos(), y.sin() * p.cos(), p.sin()) * 0.7;
        let eye = EyeState::looking_at(params.clone(), *centre, *side, &Point3::from(target));
        let obs = |k: usize| analytic_obs(&cams[k].1, &eye, [0.0, 0.0]);
        frames.push([obs(0), obs(1)]);
        eyes.push(eye);
    }
    let views: Vec<[&PupilObs; 2]> = frames.iter().map(|f| [&f[0], &f[1]]).collect();
    let r = calibrate_cornea_radius(calib, &tc, &views).expect("a radius");
    assert!((r - 0.00755).abs() < 1e-6, "calibrated radius {r}");
    let towards = (cam_calibs[0].center().coords + cam_calibs[1].center().coords) * 0.5;
    let mut checked = 0;
    for eye in &eyes {
        // Each camera's first two visible glints, by LED.
        let two = |k: usize| {
            let gl = cams[k].1.glints(eye);
            let mut left = 2;
            (0..cams[k].1.leds.len())
                .map(|i| {
                    let g = gl.iter().find(|g| g.led == i && g.visible)?;
                    (left > 0).then(|| {
                        left -= 1;
                        g.image_px
                    })
                })
                .collect::<Vec<_>>()
        };
        let (m0, m1) = (two(0), two(1));
        if m0.iter().flatten().count() < 2 || m1.iter().flatten().count() < 2 {
            continue;
        }
        let truth = eye.cornea_center();
        let c0 = truth + (Point3::from(towards) - truth).normalize() * 0.0004;
        let c = cornea_center_reflection(cam_calibs, [&m0, &m1], &c0, r).expect("refined");
        let err = (c - truth).norm();
        assert!(err < 1e-6, "cornea centre {:.4} mm off", err * 1e3);
        checked += 1;
    }
    assert!(checked >= 4, "only {checked} views had two glints a camera");
}
