//! The command line: outputs and clear errors for bad input, never a panic.

mod common;
use common::{fails_with, gazegrasp};

fn tmp(name: &str) -> std::path::PathBuf {
    common::tmp("cli", name)
}

use std::path::Path;
use std::process::Command;

#[test]
fn scripted_pick_writes_the_report() {
    let d = tmp("pick");
    let out = d.join("out.json");
    let (code, stdout, err) = gazegrasp(&[
        "scripted-pick",
        "--objects",
        "knife,staples_box",
        "--json",
        out.to_str().expect("utf8"),
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(stdout.contains("succeeded"));
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).expect("written")).expect("json");
    assert_eq!(v["total"], 2);
    let objs = v["objects"].as_array().expect("objects");
    for o in objs {
        for k in ["name", "category", "lifted_m", "held"] {
            assert!(!o[k].is_null(), "{k} missing in {o}");
        }
    }
    assert_eq!(
        v["succeeded"].as_u64(),
        Some(objs.iter().filter(|o| o["held"] == true).count() as u64)
    );
}

#[test]
fn bench_physics_reports_real_time_factor() {
    let d = tmp("bench");
    let out = d.join("b.json");
    let (code, _, err) = gazegrasp(&[
        "bench",
        "physics",
        "--seconds",
        "0.2",
        "--json",
        out.to_str().expect("utf8"),
    ]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&out).expect("written")).expect("json");
    assert!(v["real_time_factor"].as_f64().expect("number") > 0.0);
}

#[test]
fn malformed_urdf_names_the_file_and_line() {
    let d = tmp("urdf");
    let bad = d.join("bad.urdf");
    let text = std::fs::read_to_string("urdf/panda.urdf").expect("urdf");
    std::fs::write(
        &bad,
        text.replacen(
            "<joint name=\"panda_joint3\" type=\"revolute\"",
            "<joint name=\"panda_joint3\" type=\"spinning\"",
            1,
        ),
    )
    .expect("write");
    fails_with(
        &["scripted-pick", "--urdf", bad.to_str().expect("utf8")],
        &["bad.urdf", "spinning", "line"],
    );
    // Broken XML.
    std::fs::write(&bad, &text[..text.len() / 2]).expect("write");
    fails_with(
        &["scripted-pick", "--urdf", bad.to_str().expect("utf8")],
        &["bad.urdf", "malformed URDF", "line"],
    );
    // A value that is not a number.
    std::fs::write(
        &bad,
        text.replacen("<mass value=\"4.971\"/>", "<mass value=\"heavy\"/>", 1),
    )
    .expect("write");
    fails_with(
        &["scripted-pick", "--urdf", bad.to_str().expect("utf8")],
        &["bad.urdf", "line 16", "heavy"],
    );
    // A joint that names a missing link.
    std::fs::write(
        &bad,
        text.replacen(
            "<child link=\"panda_link4\"/>",
            "<child link=\"panda_link44\"/>",
            1,
        ),
    )
    .expect("write");
    fails_with(
        &["scripted-pick", "--urdf", bad.to_str().expect("utf8")],
        &["bad.urdf", "panda_joint4", "panda_link44"],
    );
    fails_with(
        &["scripted-pick", "--urdf", "/nonexistent/x.urdf"],
        &["/nonexistent/x.urdf"],
    );
}

#[test]
fn malformed_scene_and_object_files_name_the_file_and_field() {
    let d = tmp("scene");
    let s = d.join("s.toml");
    std::fs::write(&s, "name = 'x'\n[table]\nfriction = 'high'\n").expect("write");
    fails_with(
        &["scripted-pick", "--scene", s.to_str().expect("utf8")],
        &["s.toml", "friction", "line 3"],
    );
    std::fs::write(&s, "name = 'x'\n[[objects]]\nname = 'bananna'\n").expect("write");
    fails_with(
        &["scripted-pick", "--scene", s.to_str().expect("utf8")],
        &["bananna", "banana", "scissors"],
    );
    std::fs::write(&s, "name = 'x'\n[[objects]]\nname = 'apple'\nxy = [0.5, 0.0]\n[[objects]]\nname = 'mug'\nxy = [0.53, 0.01]\n").expect("write");
    fails_with(
        &["scripted-pick", "--scene", s.to_str().expect("utf8")],
        &["s.toml", "mug", "apple", "overlaps"],
    );
    // A home posture outside the joint limits fails before any pick.
    std::fs::write(&s, "name = 'x'\n[robot]\nhome = [0, 0, 0, 0, 0, 0, 0]\n").expect("write");
    fails_with(
        &["scripted-pick", "--scene", s.to_str().expect("utf8")],
        &["home position", "panda_joint4"],
    );
    // A user object folder with a broken file.
    let objs = d.join("objs");
    std::fs::create_dir_all(&objs).expect("dir");
    std::fs::write(objs.join("cup.toml"), "name = 'cup'\ncategory = 'training'\nmass_kg = 0.2\ncolor = [1, 1, 1]\n[shape]\nkind = 'cylinder'\nradius = 0.04\n").expect("write");
    std::fs::write(
        &s,
        "name = 'x'\nobject_dirs = ['objs']\n[[objects]]\nname = 'cup'\n",
    )
    .expect("write");
    fails_with(
        &["scripted-pick", "--scene", s.to_str().expect("utf8")],
        &["cup.toml", "length"],
    );
    // Fixed, it is found by name.
    std::fs::write(objs.join("cup.toml"), "name = 'cup'\ncategory = 'training'\nmass_kg = 0.2\ncolor = [1, 1, 1]\n[shape]\nkind = 'cylinder'\nradius = 0.03\nlength = 0.09\n").expect("write");
    let out = d.join("r.json");
    let (code, _, err) = gazegrasp(&[
        "scripted-pick",
        "--scene",
        s.to_str().expect("utf8"),
        "--json",
        out.to_str().expect("utf8"),
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(std::fs::read_to_string(&out)
        .expect("written")
        .contains("\"cup\""));
}

#[test]
fn bad_flags_and_outputs_fail_before_running() {
    fails_with(
        &["scripted-pick", "--objects", "unicorn"],
        &["unicorn", "apple"],
    );
    fails_with(
        &["scripted-pick", "--json", "/nonexistent-dir/out.json"],
        &["/nonexistent-dir"],
    );
    fails_with(&["scripted-pick", "--threads", "0"], &["--threads"]);
    fails_with(&["scripted-pick", "--physics-hz", "5"], &["--physics-hz"]);
    fails_with(&["bench", "physics", "--seconds", "0"], &["--seconds"]);
    // Weights that do not load fail before any config is timed.
    fails_with(
        &[
            "bench",
            "grasp",
            "--configs",
            "base",
            "--model",
            "/nonexistent-dir/w.safetensors",
        ],
        &["/nonexistent-dir/w.safetensors", "gazegrasp train"],
    );
    fails_with(&["scripted-pick", "--bogus"], &["--bogus"]);
    assert!(Path::new(env!("CARGO_BIN_EXE_gazegrasp")).exists());
}

#[test]
fn render_writes_images_and_truth() {
    let d = tmp("render");
    let (code, stdout, err) = gazegrasp(&[
        "render",
        "--out",
        d.to_str().expect("utf8"),
        "--gaze-at",
        "apple",
    ]);
    assert_eq!(code, 0, "{err}");
    for f in [
        "color.png",
        "depth.png",
        "depth_vis.png",
        "ids.png",
        "scene.png",
        "truth.json",
        "eye_left_nasal.png",
        "eye_right_temporal.png",
    ] {
        assert!(d.join(f).is_file(), "{f} missing; printed {stdout}");
    }
    let depth = image::open(d.join("depth.png")).expect("png");
    assert!(
        matches!(depth, image::DynamicImage::ImageLuma16(_)),
        "depth must be 16-bit"
    );
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("truth.json")).expect("truth"))
            .expect("json");
    assert_eq!(v["gaze_target_object"], "apple");
    assert_eq!(v["eyes"].as_array().map(|e| e.len()), Some(2));
    assert_eq!(v["hand_camera"]["intrinsics"]["fx"], 612.4);
    fails_with(
        &[
            "render",
            "--out",
            d.to_str().expect("utf8"),
            "--gaze-at",
            "unicorn",
        ],
        &["unicorn"],
    );
}

#[test]
fn a_missing_gpu_adapter_is_a_clear_error() {
    let d = tmp("noadapter");
    let out = Command::new(env!("CARGO_BIN_EXE_gazegrasp"))
        .args(["render", "--out", d.to_str().expect("utf8")])
        .env("WGPU_BACKEND", "metal")
        .output()
        .expect("runs");
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{err}");
    assert!(
        err.contains("no usable GPU adapter")
            && err.contains("mesa-vulkan-drivers")
            && !err.contains("panicked"),
        "{err}"
    );
}

/// Where Vulkan is missing wgpu may take Mesa's OpenGL llvmpipe, which cannot render the
/// depth image's format: that must be the same clear error, not a pipeline validation
/// failure. (A GL adapter that can render everything, as on a GPU machine, may succeed.)
#[test]
fn an_opengl_adapter_that_cannot_render_is_a_clear_error() {
    let d = tmp("gladapter");
    let out = Command::new(env!("CARGO_BIN_EXE_gazegrasp"))
        .args(["render", "--out", d.to_str().expect("utf8")])
        .env("WGPU_BACKEND", "gl")
        .output()
        .expect("runs");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!err.contains("panicked"), "{err}");
    if !out.status.success() {
        assert_eq!(out.status.code(), Some(2), "{err}");
        assert!(
            err.contains("no usable GPU adapter") && err.contains("mesa-vulkan-drivers"),
            "{err}"
        );
    }
}
