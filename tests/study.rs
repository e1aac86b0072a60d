//! The gaze-guided study end to end through the command line: the reduced regression
//! study of `headless/regression.toml` meets its bounds; two shards merged equal the
//! unsharded trials; a rerun resumes (also after a torn row); pick and place puts the
//! object where the user looks next; a grasp view without a grasp is taken again turned;
//! bad input fails before any trial runs.

mod common;
use common::gazegrasp;
use std::path::{Path, PathBuf};

fn tmp(name: &str) -> PathBuf {
    common::tmp("study", name)
}

use gazegrasp::eval::study::{read_rows, Report};

#[derive(serde::Deserialize)]
struct Regression {
    objects: Vec<String>,
    trials: usize,
    seed: u64,
    distractors: usize,
    bounds: Bounds,
}

#[derive(serde::Deserialize)]
struct Bounds {
    min_detected_rate: f64,
    min_grasp_rate: Option<f64>,
    max_gaze_point_error_m: f64,
    max_gaze_error_deg: f64,
}

fn regression() -> Regression {
    toml::from_str(&std::fs::read_to_string("headless/regression.toml").expect("regression file"))
        .expect("regression file parses")
}

fn study(out: &Path, reg: &Regression, objects: &str, extra: &[&str]) {
    let trials = reg.trials.to_string();
    let seed = reg.seed.to_string();
    let distractors = reg.distractors.to_string();
    let mut args = vec![
        "study",
        "--scene",
        "scenes/paper-table1.toml",
        "--objects",
        objects,
        "--trials",
        &trials,
        "--seed",
        &seed,
        "--distractors",
        &distractors,
        "--latency-configs",
        "",
        "--out",
        out.to_str().expect("utf-8"),
    ];
    args.extend_from_slice(extra);
    let (code, stdout, err) = gazegrasp(&args);
    assert_eq!(code, 0, "{args:?}: {err}");
    assert!(stdout.contains("Table I"), "{stdout}");
}

#[test]
fn reduced_study_meets_its_bounds_shards_merge_and_reruns_resume() {
    let reg = regression();
    let d = tmp("reduced");
    let full = d.join("full");
    study(&full, &reg, &reg.objects.join(","), &[]);
    let report: Report = serde_json::from_str(
        &std::fs::read_to_string(full.join("report.json")).expect("report.json"),
    )
    .expect("report parses");
    let rows = read_rows(&full.join("results.jsonl")).expect("rows");
    assert_eq!(rows.len(), reg.objects.len() * reg.trials);
    assert!(full.join("report.md").exists());
    let n = rows.len() as f64;
    let detected = rows.iter().filter(|r| r.detected).count() as f64 / n;
    let grasped = rows.iter().filter(|r| r.grasped).count() as f64 / n;
    for r in &rows {
        eprintln!(
            "trial {} {}: detected {} grasped {} {:?} {:?} gaze error {:?} m, {:?} deg",
            r.trial,
            r.object,
            r.detected,
            r.grasped,
            r.failure,
            r.failure_detail,
            r.gaze_point_error_m,
            r.gaze_error_deg
        );
        // Failures are named, successes are not.
        assert_eq!(r.failure.is_none(), r.grasped, "{r:?}");
    }
    eprintln!(
        "detected {detected:.2}, grasped {grasped:.2}, {:?}",
        report.latency_ms
    );
    assert!(
        detected >= reg.bounds.min_detected_rate,
        "detected {detected}"
    );
    if let Some(min) = reg.bounds.min_grasp_rate {
        assert!(grasped >= min, "grasped {grasped}");
    }
    let gaze = report.gaze_point_error_m_median.expect("gaze points");
    assert!(
        gaze <= reg.bounds.max_gaze_point_error_m,
        "gaze point off by {gaze} m"
    );
    let angle = report.gaze_error_deg.as_ref().expect("gaze rays");
    assert_eq!(
        angle.n,
        rows.iter()
            .filter(|r| r.log.gaze_direction_base.is_some())
            .count(),
        "every fixation's ray has its error"
    );
    assert!(
        angle.median <= reg.bounds.max_gaze_error_deg,
        "gaze ray off by {angle:?} deg"
    );
    assert_eq!(
        report.per_category.len(),
        3,
        "seen, familiar and unseen: {:?}",
        report.per_category
    );
    assert!(report.latency_ms.total > 0.0);
    // The simulated cameras' rendering is timed apart: in no stage and not in the total.
    for r in rows.iter().filter(|r| r.latency_ms.total > 0.0) {
        let l = &r.latency_ms;
        assert!(l.sensor_simulation > 0.0, "trial {}: {l:?}", r.trial);
        // Rendering a near-eye image alone takes tens of ms; handing frames over, under
        // a millisecond. Counted in acquisition, the rendering would break this.
        assert!(
            l.image_acquisition < l.sensor_simulation,
            "trial {}: {l:?}",
            r.trial
        );
        let stages = l.image_acquisition + l.preprocessing + l.gaze_estimation + l.grasp_detection;
        assert!((l.total - stages).abs() < 1e-9, "trial {}: {l:?}", r.trial);
    }
    // The report's figure is the median over the decisions of each one's total with its
    // simulation, not a sum of two medians.
    let mut with: Vec<f64> = rows
        .iter()
        .map(|r| &r.latency_ms)
        .filter(|l| l.total > 0.0)
        .map(|l| l.total + l.sensor_simulation)
        .collect();
    assert!(!with.is_empty(), "no timed decision");
    with.sort_by(f64::total_cmp);
    let l = &report.latency_ms;
    assert!(
        (l.total_with_sensor_simulation - with[with.len() / 2]).abs() < 1e-9
            && l.total_with_sensor_simulation > l.total,
        "{l:?} against {with:?}"
    );

    // Two shards of one object's trials, merged, equal the unsharded trials.
    let one = &reg.objects[0];
    let (s0, s1) = (d.join("s0"), d.join("s1"));
    study(
        &s0,
        &reg,
        one,
        &["--shard-index", "0", "--shard-count", "2"],
    );
    study(
        &s1,
        &reg,
        one,
        &["--shard-index", "1", "--shard-count", "2"],
    );
    let merged = d.join("merged");
    let (code, _, err) = gazegrasp(&[
        "merge",
        s0.to_str().unwrap(),
        s1.to_str().unwrap(),
        s0.to_str().unwrap(),
        "--out",
        merged.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    let m = read_rows(&merged.join("results.jsonl")).expect("merged rows");
    let want: Vec<_> = rows.iter().filter(|r| &r.object == one).collect();
    assert_eq!(m.len(), want.len(), "duplicates are dropped");
    for (a, b) in m.iter().zip(want) {
        assert_eq!(a.outcome(), b.outcome(), "trial {}", a.trial);
    }
    // A row of a category no object has is refused, naming the file and line.
    let odd = d.join("odd");
    std::fs::create_dir_all(&odd).unwrap();
    let text = std::fs::read_to_string(s0.join("results.jsonl")).unwrap();
    let first = text.lines().next().expect("a row");
    let cat = format!("\"category\":\"{}\"", m[0].category);
    assert!(first.contains(&cat), "{first}");
    std::fs::write(
        odd.join("results.jsonl"),
        first.replacen(&cat, "\"category\":\"unsen\"", 1) + "\n",
    )
    .unwrap();
    let (code, _, err) = gazegrasp(&[
        "merge",
        odd.to_str().unwrap(),
        "--out",
        d.join("odd-merged").to_str().unwrap(),
    ]);
    assert!(
        code != 0 && err.contains("results.jsonl:1") && err.contains("`unsen`"),
        "{err}"
    );

    // A rerun with everything done runs nothing; a torn last row is dropped and redone.
    let path = full.join("results.jsonl");
    let text = std::fs::read_to_string(&path).unwrap();
    let mut lines: Vec<&str> = text.lines().collect();
    let last = lines.pop().unwrap();
    let torn = format!("{}\n{}", lines.join("\n"), &last[..last.len() / 2]);
    std::fs::write(&path, torn).unwrap();
    study(&full, &reg, &reg.objects.join(","), &[]);
    let again = read_rows(&path).expect("rows");
    assert_eq!(again.len(), rows.len());
    let by_id = |id| {
        again
            .iter()
            .find(|r| r.trial == id)
            .expect("trial")
            .outcome()
    };
    for r in &rows {
        assert_eq!(by_id(r.trial), r.outcome(), "trial {}", r.trial);
    }
}

#[test]
fn pick_and_place_puts_the_object_where_the_user_looks_next() {
    let reg = regression();
    let out = tmp("place");
    study(&out, &reg, "staples_box", &["--place"]);
    let rows = read_rows(&out.join("results.jsonl")).expect("rows");
    let report: Report = serde_json::from_str(
        &std::fs::read_to_string(out.join("report.json")).expect("report.json"),
    )
    .expect("report parses");
    for r in &rows {
        eprintln!(
            "trial {}: grasped {} placed {:?} {:?} {:?} error {:?}",
            r.trial, r.grasped, r.placed, r.place_failure, r.place_failure_detail, r.place_error_m
        );
        // A place is tried after every held grasp, and only then.
        assert_eq!(r.placed.is_some(), r.grasped, "{r:?}");
        assert_eq!(r.placed == Some(false), r.place_failure.is_some(), "{r:?}");
        if r.placed == Some(true) {
            assert!(r.place_error_m.expect("error") <= 0.05, "{r:?}");
        }
    }
    let placed = rows.iter().filter(|r| r.placed == Some(true)).count();
    assert!(placed >= 1, "no trial placed its object");
    let md = std::fs::read_to_string(out.join("report.md")).expect("report.md");
    assert!(md.contains("Pick and place"), "{md}");
    assert!(report.per_object[0].placed == Some(placed));
}

#[test]
fn a_grasp_view_without_a_grasp_is_taken_again_turned() {
    // Screwdriver trial 53 of the full study (`--trials 15 --seed 1`; shard 8 of 15 of the
    // screwdriver's trials is that one) with the compact model (the shipped nano model
    // finds a grasp in the first view of every trial of that study): the first grasp
    // view's best quality on the gazed screwdriver is 0.06, below the 0.1 threshold, and
    // the view turned a quarter turn finds one of 0.10.
    let out = tmp("second-view");
    let args = [
        "study",
        "--model",
        "models/graspformer-compact-rgbd.safetensors",
        "--scene",
        "scenes/paper-table1.toml",
        "--objects",
        "screwdriver",
        "--trials",
        "15",
        "--seed",
        "1",
        "--shard-index",
        "8",
        "--shard-count",
        "15",
        "--latency-configs",
        "",
        "--out",
        out.to_str().expect("utf-8"),
    ];
    let (code, _, err) = gazegrasp(&args);
    assert_eq!(code, 0, "{err}");
    let rows = read_rows(&out.join("results.jsonl")).expect("rows");
    assert_eq!(rows.len(), 1, "{rows:?}");
    let r = &rows[0];
    assert_eq!(r.trial, 53);
    assert!(r.log.views >= 2, "one grasp view: {r:?}");
    assert!(r.detected, "{r:?}");
    assert_eq!(r.failure, None, "{r:?}");
}

fn rejects(args: &[&str], needles: &[&str]) {
    let (code, _, err) = gazegrasp(args);
    assert_ne!(code, 0, "{args:?}: {err}");
    assert!(!err.contains("panicked"), "{err}");
    assert!(!err.contains("grasped"), "{args:?} ran trials: {err}");
    for n in needles {
        assert!(err.contains(n), "{args:?}: `{n}` not in: {err}");
    }
}

#[test]
fn bad_study_input_fails_before_any_trial() {
    let d = tmp("bad");
    let out = d.join("o");
    let o = out.to_str().unwrap();
    rejects(
        &["study", "--scene", "scenes/nope.toml", "--out", o],
        &["scenes/nope.toml"],
    );
    rejects(
        &["study", "--model", "models/missing.safetensors", "--out", o],
        &["models/missing.safetensors"],
    );
    rejects(
        &["study", "--objects", "teapot", "--out", o],
        &["teapot", "paper-table1"],
    );
    rejects(
        &[
            "study",
            "--shard-index",
            "2",
            "--shard-count",
            "2",
            "--out",
            o,
        ],
        &["shard 2 of 2"],
    );
    rejects(
        &["study", "--shard-index", "1", "--out", o],
        &["shard count"],
    );
    let file = d.join("a-file");
    std::fs::write(&file, b"x").unwrap();
    rejects(
        &["study", "--out", file.join("sub").to_str().unwrap()],
        &["a-file"],
    );
    rejects(
        &["study", "--latency-configs", "huge", "--out", o],
        &["huge"],
    );
    rejects(
        &["merge", d.to_str().unwrap(), "--out", o],
        &["results.jsonl"],
    );
}
