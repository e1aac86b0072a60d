//! Recording and replay: a session recorded from the simulated rig, replayed with no
//! simulator, gives the same gaze point and grasp as the live run.

mod common;

use common::{fails_with, gazegrasp, tmp};
use serde_json::Value;

fn json(path: &std::path::Path) -> Value {
    serde_json::from_str(&std::fs::read_to_string(path).expect("readable")).expect("json")
}

/// `events` (JSON lines) with `edit` applied to the first event named `name`, which
/// must be there.
fn edit_first(events: &str, name: &str, edit: impl FnOnce(&mut Value)) -> String {
    let mut edit = Some(edit);
    let lines: Vec<String> = events
        .lines()
        .map(|l| {
            let mut v: Value = serde_json::from_str(l).unwrap();
            if v["event"] == name {
                if let Some(f) = edit.take() {
                    f(&mut v);
                }
            }
            v.to_string()
        })
        .collect();
    assert!(edit.is_none(), "no `{name}` event");
    lines.join("\n") + "\n"
}

#[test]
fn a_replayed_recording_gives_the_live_gaze_point_and_grasp() {
    let d = tmp("session", "replay");
    let rec = d.join("rec");
    let (code, out, err) = gazegrasp(&[
        "record",
        "--out",
        rec.to_str().unwrap(),
        "--object",
        "mouse",
        "--seed",
        "2",
    ]);
    assert_eq!(code, 0, "{out}\n{err}");
    let header = json(&rec.join("session.json"));
    assert_eq!(header["format"], "gazegrasp-session");
    let live = json(&rec.join("pick.json"));
    assert!(live["gaze_point_base"].is_array(), "{live}");
    assert!(live["rect"].is_array(), "{live}");
    // The head's scene camera was recorded and the gaze point falls inside its image.
    let px = live["gaze_scene_px"]
        .as_array()
        .expect("gaze in the scene camera");
    let (u, v) = (px[0].as_f64().unwrap(), px[1].as_f64().unwrap());
    assert!(
        (0.0..640.0).contains(&u) && (0.0..480.0).contains(&v),
        "{px:?}"
    );
    let scenes = std::fs::read_dir(rec.join("frames"))
        .unwrap()
        .filter(|e| {
            let n = e.as_ref().unwrap().file_name();
            n.to_string_lossy().starts_with("scene_")
        })
        .count();
    assert!(scenes >= 1, "no scene camera frames recorded");

    let report = d.join("replay.json");
    let (code, out, err) = gazegrasp(&[
        "replay",
        rec.to_str().unwrap(),
        "--json",
        report.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{out}\n{err}");
    let r = json(&report);
    // Compared here field by field, not only through the command's own verdict.
    for k in ["gaze_point_base", "gaze_direction_base", "rect", "grasp"] {
        assert_eq!(r["pick"][k], live[k], "{k}");
    }
    assert_eq!(r["matches_recording"], true);
    assert_eq!(r["events_left"], 0, "the replay used the whole recording");
    // Live, the simulated cameras' rendering was timed apart from acquisition; a
    // recording's frames are read, not simulated.
    let sim = |log: &Value| log["latency"]["sensor_simulation"].as_f64();
    assert!(sim(&live).is_some_and(|ms| ms > 0.0), "{}", live["latency"]);
    assert_eq!(sim(&r["pick"]), Some(0.0), "{}", r["pick"]["latency"]);
    // Writing the frames to the session is timed apart too; a replay writes nothing.
    let recording = |log: &Value| log["latency"]["recording"].as_f64();
    assert!(
        recording(&live).is_some_and(|ms| ms > 0.0),
        "{}",
        live["latency"]
    );
    assert_eq!(recording(&r["pick"]), Some(0.0), "{}", r["pick"]["latency"]);
    assert!(r["pick"]["latency"]["total"].as_f64() > Some(0.0));

    // The same through a rig file whose devices all replay.
    let rig = d.join("replay.toml");
    let text = include_str!("../assets/rig/replay-example.toml")
        .replace("runs/session", rec.to_str().unwrap());
    std::fs::write(&rig, text).unwrap();
    let picked = d.join("picked.json");
    let (code, out, err) = gazegrasp(&[
        "pick",
        "--rig",
        rig.to_str().unwrap(),
        "--json",
        picked.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{out}\n{err}");
    assert_eq!(json(&picked)["gaze_point_base"], live["gaze_point_base"]);
    assert_eq!(json(&picked)["rect"], live["rect"]);

    // Only the user's side replayed (eyes, head, scene camera, calibration), into the
    // simulated arm and hand camera of the same scene, object and seed: the recorded
    // gaze drives the twin to the same gaze point and grasp, and the object is lifted
    // by physics as in the live run.
    let rig = d.join("gaze.toml");
    let text = include_str!("../assets/rig/replay-gaze-example.toml")
        .replace("runs/session", rec.to_str().unwrap());
    std::fs::write(&rig, text).unwrap();
    let (code, out, err) = gazegrasp(&[
        "pick",
        "--rig",
        rig.to_str().unwrap(),
        "--object",
        "mouse",
        "--seed",
        "2",
        "--json",
        picked.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{out}\n{err}");
    let mixed = json(&picked);
    for k in [
        "gaze_point_base",
        "gaze_direction_base",
        "gaze_scene_px",
        "rect",
        "grasp",
    ] {
        assert_eq!(mixed[k], live[k], "{k}");
    }
    let trial = json(&rec.join("trial.json"));
    assert!(out.contains("mouse (the simulated arm"), "{out}");
    assert_eq!(
        out.contains("\"grasped\":true"),
        trial["grasped"] == true,
        "live {trial}; replayed gaze: {out}"
    );
    // A wrong object name is an error before anything runs.
    fails_with(
        &[
            "pick",
            "--rig",
            rig.to_str().unwrap(),
            "--object",
            "no_such_object",
        ],
        &["no_such_object"],
    );

    // Recording into a folder that holds a session is refused; nothing is lost.
    fails_with(
        &[
            "record",
            "--out",
            rec.to_str().unwrap(),
            "--object",
            "mouse",
        ],
        &["events.jsonl", "already recorded"],
    );
    assert_eq!(json(&rec.join("pick.json")), live);
    // Without its pick.json (a recording that failed) it is a partial session, kept.
    let aside = d.join("pick.json.aside");
    std::fs::rename(rec.join("pick.json"), &aside).unwrap();
    fails_with(
        &["record", "--out", rec.to_str().unwrap()],
        &["events.jsonl", "a partial session is here", "remove"],
    );
    std::fs::rename(&aside, rec.join("pick.json")).unwrap();

    // A recording whose head pose was moved no longer matches: the replay notices.
    let events = std::fs::read_to_string(rec.join("events.jsonl")).unwrap();
    let edited = edit_first(&events, "head", |v| {
        let x = v["pose"][0].as_f64().unwrap();
        v["pose"][0] = Value::from(x + 0.05);
    });
    std::fs::write(rec.join("events.jsonl"), edited).unwrap();
    let (code, out, err) = gazegrasp(&[
        "replay",
        rec.to_str().unwrap(),
        "--json",
        report.to_str().unwrap(),
    ]);
    assert!(!err.contains("panicked"), "{err}");
    if code == 0 {
        assert_eq!(json(&report)["matches_recording"], false, "{out}");
    } else {
        assert!(err.contains("diverged") || err.contains("differs"), "{err}");
    }

    // An eye frame with one image too few is refused, not paired wrongly.
    let edited = edit_first(&events, "eyes", |v| {
        v["images"].as_array_mut().unwrap().pop();
    });
    std::fs::write(rec.join("events.jsonl"), edited).unwrap();
    fails_with(
        &["replay", rec.to_str().unwrap()],
        &["events.jsonl", "`eyes` event: 3 images"],
    );
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn a_hardware_rig_in_a_build_without_its_drivers_names_the_feature() {
    fails_with(
        &["pick", "--rig", "assets/rig/lab-example.toml"],
        &["assets/rig/lab-example.toml", "cargo feature `realsense`"],
    );
    let d = tmp("session", "badrig");
    let f = d.join("r.toml");
    std::fs::write(&f, "[arm]\ndriver = \"sim\"\n").unwrap();
    fails_with(&["pick", "--rig", f.to_str().unwrap()], &["r.toml", "rgbd"]);
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn replay_of_a_folder_without_a_session_names_the_file() {
    let d = tmp("session", "empty");
    fails_with(&["replay", d.to_str().unwrap()], &["session.json"]);
    std::fs::write(
        d.join("session.json"),
        r#"{"format":"other","version":1,"dof":7,"control_period_s":0.01}"#,
    )
    .unwrap();
    fails_with(&["replay", d.to_str().unwrap()], &["format `other`"]);
    // A control period no arm has (its trajectories would have billions of samples).
    for period in ["0.0", "1e-9", "-1", "1e300"] {
        std::fs::write(
            d.join("session.json"),
            format!(
                r#"{{"format":"gazegrasp-session","version":1,"dof":9,"control_period_s":{period}}}"#
            ),
        )
        .unwrap();
        fails_with(
            &["replay", d.to_str().unwrap()],
            &["session.json", "control_period_s"],
        );
    }
    let _ = std::fs::remove_dir_all(&d);
}
