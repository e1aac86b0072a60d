//! `gazegrasp eye-eval` on a fixed seed: the tracker's accuracy bounds, both gaze modes,
//! and the report's fields.

mod common;
use common::{fails_with, gazegrasp};

#[test]
fn eye_eval_meets_its_bounds_on_a_fixed_seed() {
    let d = common::tmp("eye-eval", "run");
    let out = d.join("eye.json");
    let (code, _, err) = gazegrasp(&[
        "eye-eval",
        "--frames",
        "60",
        "--seed",
        "3",
        "--json",
        out.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).unwrap()).unwrap();
    eprintln!("{}", serde_json::to_string_pretty(&r).unwrap());
    let f = |path: &[&str]| -> f64 {
        let mut v = &r;
        for p in path {
            v = &v[p];
        }
        v.as_f64().unwrap_or_else(|| panic!("{path:?} missing"))
    };
    assert_eq!(f(&["frames"]), 60.0);
    for key in [
        "detection_rate_5px",
        "blink_rejection_rate",
        "ms_per_eye_image",
        "ms_per_gaze_estimate",
    ] {
        assert!(f(&[key]).is_finite(), "{key}");
    }
    // Bounds this tracker meets today on this seed (the targets are in
    // README.md; here 0.04 / 0.16 px, 0.98, 0.07 / 0.16 deg on 46 eyes).
    assert!(f(&["pupil_error_px", "median"]) <= 0.3);
    assert!(f(&["pupil_error_px", "p95"]) <= 1.0);
    assert!(f(&["blink_rejection_rate"]) >= 0.99);
    assert!(f(&["detection_rate_5px"]) >= 0.95);
    let refr = f(&["gaze_error_deg_refraction", "median"]);
    let paper = f(&["gaze_error_deg_paper_model", "median"]);
    // The targets are 0.5 and 1.0; here 0.07 / 0.16 with the calibrated corneal radius
    // fixing the cornea centre's depth (a median of 0.13 before, 0.3 before the refined glints
    // and the pupil disc).
    assert!(refr <= 0.15, "refraction-mode gaze error {refr} deg");
    let p95 = f(&["gaze_error_deg_refraction", "p95"]);
    assert!(p95 <= 1.0, "refraction-mode gaze error p95 {p95} deg");
    // Most open eyes get an estimate: the glints must be in view (with the cameras
    // lower, most straight-ahead frames had none and gave no gaze).
    let eyes = f(&["gaze_error_deg_refraction", "n"]);
    assert!(eyes >= 35.0, "only {eyes} eyes had a gaze estimate");
    assert!(
        paper > refr,
        "the paper's model ({paper}) should cost accuracy"
    );
    fails_with(&["eye-eval", "--frames", "0"], &["--frames"]);
}
