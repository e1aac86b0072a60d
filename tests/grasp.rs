//! The grasp detector through its public API and the CLI: the synthetic dataset, a short
//! training run, evaluation, and clear errors for bad models and inputs.

mod common;
use common::{fails_with, gazegrasp};

fn tmp(name: &str) -> std::path::PathBuf {
    common::tmp("grasp", name)
}

use candle_core::{Device, Tensor};
use gazegrasp::eval::grasp_dataset::{generate, DatasetOptions, ObjectSet};
use gazegrasp::grasp::data::{Dataset, Format, Split};
use gazegrasp::grasp::graspformer::{config_path, save};
use gazegrasp::grasp::{GraspFormer, GraspFormerConfig, InputKind, ModelError};

#[test]
fn dataset_train_and_eval_end_to_end() {
    let d = tmp("e2e");
    let data = d.join("data");
    generate(
        &data,
        &DatasetOptions {
            images: 6,
            seed: 4,
            set: ObjectSet::Train,
            format: Format::Cornell,
            pcd: false,
            max_objects: 2,
            confirm: 6,
        },
    )
    .unwrap();
    // Labels of the images' targets were tried in physics, and most hold: at least two
    // thirds here (34 of 40 in the README's training set; on these scenes a spray can's
    // label slipped at 8.2 of the 9 cm lift and a soap bar's at 6.7, so 4 of 6 held and
    // the check sits on its bound: one more slip on these scenes fails it).
    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(data.join("manifest.json")).unwrap())
            .unwrap();
    let checked = &manifest["confirmed_by_physics"];
    let trials = checked["trials"].as_u64().unwrap();
    assert!(trials >= 4, "{checked}");
    let held = checked["held"].as_u64().unwrap();
    assert!(3 * held >= 2 * trials, "{checked}");
    // The writer names each image's target object. Fix the splits, keeping the names, so
    // the test knows what is scored.
    let splits: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(data.join("splits.json")).unwrap()).unwrap();
    let targets = splits["targets"].clone();
    assert_eq!(targets.as_object().map(|t| t.len()), Some(6), "{splits}");
    let fixed = serde_json::json!({
        "image_val": ["pcd0000", "pcd0002"],
        "object_val": ["pcd0003"],
        "targets": targets,
    });
    std::fs::write(data.join("splits.json"), fixed.to_string()).unwrap();
    let ds = Dataset::open(&data).unwrap();
    assert_eq!(ds.entries.len(), 6);
    assert_eq!(ds.entries[0].object, targets["pcd0000"].as_str().unwrap());
    let (train, val) = ds.split(Split::Object);
    assert_eq!((train.len(), val.len()), (5, 1));
    let s = ds.entries[0].load().unwrap();
    assert_eq!((s.width, s.height), (640, 480));
    assert!(!s.pos.is_empty(), "the target object has grasps");
    // Labels lie on the image and open at most to the Panda's 8 cm (< 200 px at 0.3 m).
    for r in &s.pos {
        assert!(r.x >= 0.0 && r.x < 640.0 && r.y >= 0.0 && r.y < 480.0);
        assert!(r.width_px > 2.0 && r.width_px < 200.0, "{r:?}");
    }
    // Depth is metric where the sensor sees the table (0.3-0.55 m away).
    let valid: Vec<f32> = s.depth_m.iter().copied().filter(|d| *d > 0.0).collect();
    assert!(valid.len() > 640 * 480 / 2);
    assert!(valid.iter().all(|d| *d > 0.15 && *d < 1.0));

    // A couple of training steps through the CLI, then its evaluation.
    let model = d.join("m.safetensors");
    let m = model.to_str().unwrap();
    // `train` on the dataset, one image a batch, with `args` after.
    let train = |out: &str, args: &[&str]| {
        let mut all = vec!["train", "--data", data.to_str().unwrap(), "--out", out];
        all.extend(["--batch", "1"]);
        all.extend(args);
        gazegrasp(&all)
    };
    let (code, _, err) = train(
        m,
        &[
            "--steps",
            "2",
            "--size",
            "64",
            "--checkpoint-every",
            "1",
            "--pretrain-shapes",
            "1",
        ],
    );
    assert_eq!(code, 0, "{err}");
    assert!(model.exists() && config_path(&model).exists());
    let (code, _, err) = train(m, &["--steps", "3", "--size", "96", "--resume"]);
    assert_eq!(code, 0, "{err}");
    assert!(
        err.contains("resuming") && err.contains("at step 2"),
        "{err}"
    );
    // Weights with no log beside them are no checkpoint: --resume refuses to start
    // afresh over them, and leaves them as they were.
    let orphan = d.join("orphan.safetensors");
    std::fs::copy(&model, &orphan).unwrap();
    std::fs::copy(config_path(&model), config_path(&orphan)).unwrap();
    let before = std::fs::read(&orphan).unwrap();
    let (code, _, err) = train(
        orphan.to_str().unwrap(),
        &["--steps", "1", "--size", "64", "--resume"],
    );
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("orphan.safetensors") && err.contains("no log"),
        "{err}"
    );
    assert_eq!(std::fs::read(&orphan).unwrap(), before);
    // Resuming with another network names what differs.
    let (code, _, err) = train(
        m,
        &[
            "--steps", "4", "--size", "64", "--config", "nano", "--resume",
        ],
    );
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("differs from --config nano") && err.contains("embed_dim 48 there, 16 asked"),
        "{err}"
    );
    let json = d.join("eval.json");
    let (code, out, err) = gazegrasp(&[
        "grasp-eval",
        "--data",
        data.to_str().unwrap(),
        "--model",
        m,
        "--split",
        "image",
        "--json",
        json.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("accuracy_top1"), "{out}");
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(v["images"].as_u64(), Some(2));
    // The model records the crops it was last trained on, and grasp-eval takes them.
    let cfg: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(config_path(&model)).unwrap()).unwrap();
    assert_eq!(cfg["crop_px"].as_u64(), Some(96));
    assert_eq!(v["crop_px"].as_u64(), Some(96));
    let top1 = v["accuracy_top1"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&top1));
    // ... and scores each target object on its own.
    let by_object = v["by_object"].as_object().unwrap();
    let scored: u64 = by_object
        .values()
        .map(|o| o["images"].as_u64().unwrap())
        .sum();
    assert_eq!(scored, 2, "{v}");
    let hits: f64 = by_object
        .values()
        .map(|o| o["accuracy_top1"].as_f64().unwrap() * o["images"].as_f64().unwrap())
        .sum();
    assert!((hits / 2.0 - top1).abs() < 1e-9, "{v}");
    for name in ["pcd0000", "pcd0002"] {
        let object = targets[name].as_str().unwrap();
        assert!(by_object.contains_key(object), "{object}: {v}");
    }
    // The run's log records the steps, the config and the losses.
    let log: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d.join("m.train.json")).unwrap()).unwrap();
    assert_eq!(log["step"].as_u64(), Some(3));
    // The first step was on synthetic bars; the run says so.
    assert_eq!(
        log["segments"][0]["options"]["pretrain_shapes"].as_u64(),
        Some(1)
    );
    // Each run (the first and the resumed one) names its dataset.
    for seg in 0..2 {
        assert_eq!(
            log["segments"][seg]["data"].as_str(),
            data.to_str(),
            "{}",
            log["segments"]
        );
    }
    // Training takes the images in neither split (pcd0001, pcd0004, pcd0005) that have a
    // grasp (an object too wide for the gripper in every direction has none).
    let with_grasps = ["pcd0001", "pcd0004", "pcd0005"]
        .iter()
        .filter(|n| {
            let cpos = std::fs::read_to_string(data.join(format!("{n}cpos.txt"))).unwrap();
            !cpos.trim().is_empty()
        })
        .count() as u64;
    assert!(with_grasps >= 1);
    assert_eq!(log["train_images"].as_u64(), Some(with_grasps));
    assert!(log["rows"]
        .as_array()
        .unwrap()
        .iter()
        .all(|r| r["loss"].as_f64().unwrap().is_finite()));
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn bad_models_and_inputs_give_clear_errors() {
    let d = tmp("bad");
    let dev = Device::Cpu;
    // Missing weights name the path and the commands that make them.
    let missing = d.join("none.safetensors");
    let e = GraspFormer::load(&missing, &dev).unwrap_err().to_string();
    assert!(
        e.contains("none.safetensors") && e.contains("gazegrasp train"),
        "{e}"
    );

    let cfg = GraspFormerConfig::preset("compact", InputKind::Rgbd).unwrap();
    let vm = candle_nn::VarMap::new();
    let m = GraspFormer::init(&cfg, &vm, &dev).unwrap();
    let good = d.join("good.safetensors");
    save(&vm, &cfg, &good).unwrap();
    // The weights are as readable as the config beside them (not safetensors' 0600).
    let mode = |p: &std::path::Path| std::fs::metadata(p).unwrap().permissions();
    assert_eq!(mode(&good), mode(&good.with_extension("json")));
    let loaded = GraspFormer::load(&good, &dev).unwrap();
    let x = Tensor::randn(0f32, 1.0, (1, 4, 64, 64), &dev).unwrap();
    let a = m
        .predict(&x)
        .unwrap()
        .quality
        .flatten_all()
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
    let b = loaded
        .predict(&x)
        .unwrap()
        .quality
        .flatten_all()
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
    assert_eq!(a, b, "saved and loaded weights compute the same maps");

    // Wrong channels and sizes.
    let e = m
        .predict(&Tensor::zeros((1, 3, 64, 64), candle_core::DType::F32, &dev).unwrap())
        .unwrap_err();
    assert!(
        matches!(e, ModelError::Input { .. }) && e.to_string().contains("takes 4 channels, not 3"),
        "{e}"
    );
    let e = m
        .predict(&Tensor::zeros((1, 4, 60, 64), candle_core::DType::F32, &dev).unwrap())
        .unwrap_err();
    assert!(e.to_string().contains("multiples of 32"), "{e}");

    // A corrupt weights file.
    let bad = d.join("bad.safetensors");
    std::fs::write(&bad, b"not a safetensors file").unwrap();
    std::fs::copy(config_path(&good), config_path(&bad)).unwrap();
    let e = GraspFormer::load(&bad, &dev).unwrap_err().to_string();
    assert!(
        e.contains("bad.safetensors") && e.contains("safetensors"),
        "{e}"
    );

    // Weights of one config under another's name.
    let tiny = GraspFormerConfig::preset("tiny", InputKind::Rgbd).unwrap();
    std::fs::write(config_path(&good), serde_json::to_string(&tiny).unwrap()).unwrap();
    let e = GraspFormer::load(&good, &dev).unwrap_err().to_string();
    assert!(
        e.contains("do not match the config") && e.contains("tensor `"),
        "{e}"
    );
    // An RGB-D checkpoint loaded as depth-only.
    let depth = GraspFormerConfig::preset("compact", InputKind::Depth).unwrap();
    std::fs::write(config_path(&good), serde_json::to_string(&depth).unwrap()).unwrap();
    let e = GraspFormer::load(&good, &dev).unwrap_err().to_string();
    assert!(e.contains("patch_embed.proj.weight"), "{e}");
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn cli_rejects_bad_flags() {
    let d = tmp("cli");
    let out = d.join("x");
    let o = out.to_str().unwrap();
    fails_with(
        &["grasp-dataset", "--out", o, "--set", "kitchen"],
        &["--set kitchen", "familiar"],
    );
    fails_with(
        &["grasp-dataset", "--out", o, "--format", "coco"],
        &["--format coco"],
    );
    fails_with(
        &["grasp-dataset", "--out", o, "--images", "0"],
        &["--images 0"],
    );
    // A folder that already holds a dataset is not written over.
    let taken = d.join("taken");
    std::fs::create_dir_all(&taken).unwrap();
    std::fs::write(taken.join("manifest.json"), "{\"images\": 12}").unwrap();
    fails_with(
        &[
            "grasp-dataset",
            "--out",
            taken.to_str().unwrap(),
            "--images",
            "1",
        ],
        &["manifest.json", "already"],
    );
    assert_eq!(
        std::fs::read_to_string(taken.join("manifest.json")).unwrap(),
        "{\"images\": 12}"
    );
    fails_with(
        &["train", "--data", o, "--config", "huge"],
        &["--config huge", "compact"],
    );
    fails_with(
        &["train", "--data", o, "--input", "thermal"],
        &["--input thermal"],
    );
    // A config file that is missing, not a config, or not a valid one.
    let missing = d.join("none.json");
    fails_with(
        &["train", "--data", o, "--config", missing.to_str().unwrap()],
        &["none.json", "cannot read"],
    );
    let junk = d.join("junk.json");
    std::fs::write(&junk, r#"{"name": "x"}"#).unwrap();
    fails_with(
        &["train", "--data", o, "--config", junk.to_str().unwrap()],
        &["junk.json", "not a GraspFormer config"],
    );
    let mut c = GraspFormerConfig::preset("compact", InputKind::Rgbd).unwrap();
    c.num_heads[2] = 5;
    let invalid = d.join("invalid.json");
    std::fs::write(&invalid, serde_json::to_string(&c).unwrap()).unwrap();
    fails_with(
        &["train", "--data", o, "--config", invalid.to_str().unwrap()],
        &["invalid.json", "num_heads[2]"],
    );
    c.num_heads[2] = 4;
    c.crop_px = Some(100);
    std::fs::write(&invalid, serde_json::to_string(&c).unwrap()).unwrap();
    fails_with(
        &["train", "--data", o, "--config", invalid.to_str().unwrap()],
        &["invalid.json", "crop_px 100"],
    );
    fails_with(&["grasp-eval", "--data", o, "--size", "8"], &["--size 8"]);
    for bad in ["1,x,1", "1,-1,1", "0,0,0", "1,1"] {
        fails_with(
            &["train", "--data", o, "--loss-weights", bad],
            &[&format!("--loss-weights {bad}"), "Q,A,W"],
        );
    }
    fails_with(&["train", "--data", o], &["not a directory"]);
    fails_with(
        &["grasp-eval", "--data", o, "--model", "nope.safetensors"],
        &["nope.safetensors", "gazegrasp train"],
    );
    fails_with(
        &["grasp-eval", "--data", o, "--split", "random"],
        &["--split random"],
    );
    fails_with(
        &["bench", "grasp", "--configs", "huge"],
        &["--configs huge"],
    );
    std::fs::remove_dir_all(&d).unwrap();
}

/// The shipped model scores 0.94 top-5 on these 16 scenes (and 0.98 on the image-wise
/// validation set; the compact model, the default before, 0.50 and 0.63); an untrained
/// one finds no grasp above threshold at all.
const SHIPPED_TOP5_BOUND: f64 = 0.7;

/// The shipped model on fresh scenes of training-category objects: a regression bound on
/// the rectangle metric, well below the figure recorded in the README.
#[test]
fn shipped_model_finds_grasps_on_fresh_scenes() {
    let d = tmp("shipped");
    let data = d.join("data");
    generate(
        &data,
        &DatasetOptions {
            images: 16,
            seed: 99,
            set: ObjectSet::Train,
            format: Format::Cornell,
            pcd: false,
            max_objects: 3,
            confirm: 0,
        },
    )
    .unwrap();
    let ds = Dataset::open(&data).unwrap();
    let all: Vec<_> = ds.entries.iter().collect();
    let dev = Device::Cpu;
    let model =
        GraspFormer::load(std::path::Path::new(gazegrasp::cli::DEFAULT_MODEL), &dev).unwrap();
    let size = model.config.crop_px.unwrap_or(224);
    let r = gazegrasp::grasp::evaluate::evaluate(&model, &all, size, &dev, |_, _, _| {}).unwrap();
    eprintln!("shipped model on fresh scenes: {r:?}");
    assert!(r.images >= 10, "{r:?}");
    assert!(r.accuracy_top5 >= SHIPPED_TOP5_BOUND, "{r:?}");
    std::fs::remove_dir_all(&d).unwrap();
}
