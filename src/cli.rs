//! Command-line flags, turned into a validated plan before anything runs.

use crate::eval::scripted::{self, PickCriteria, ScriptedReport};
use crate::eval::study::{Shard, StudyContext, StudyOptions};
use crate::robot::model::RobotModel;
use crate::robot::motion::MotionConfig;
use crate::scene::Scene;
use crate::sim::SimConfig;
use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand};
use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

#[derive(Parser, Debug)]
#[command(
    name = "gazegrasp",
    version,
    about = "A simulation-first digital twin of gaze-guided robotic grasping"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Runs the main job on the embedded default scenario: the gaze-guided pick of a few
    /// of the paper's objects (one trial each, among distractors), a summary table and
    /// the study files (report.json, report.md, results.jsonl) in --out.
    Demo {
        #[arg(long, default_value = "runs/demo")]
        out: PathBuf,
        /// Objects to pick (comma-separated).
        #[arg(long, value_delimiter = ',', default_value = "mouse,orange,scissors")]
        objects: Vec<String>,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        #[arg(long, default_value = DEFAULT_MODEL)]
        model: PathBuf,
        /// The rerun recording (default: OUT/demo.rrd).
        #[arg(long)]
        rrd: Option<PathBuf>,
    },
    /// The seen/familiar/unseen study: per object of the scene, trials with it among
    /// distractors; detection and grasp rates, failure reasons and the latency table.
    Study {
        /// Scene file (default: the embedded scenes/paper-table1.toml).
        #[arg(long)]
        scene: Option<PathBuf>,
        /// Trials per object.
        #[arg(long, default_value_t = 15)]
        trials: usize,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Output folder: results.jsonl (one row per trial, appended as trials finish;
        /// a rerun resumes), report.json and report.md.
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value = DEFAULT_MODEL)]
        model: PathBuf,
        /// Distractor objects per trial.
        #[arg(long, default_value_t = 3)]
        distractors: usize,
        /// Only these objects (comma-separated).
        #[arg(long, value_delimiter = ',')]
        objects: Vec<String>,
        /// Run the trials whose id modulo --shard-count is this (default from
        /// SLURM_ARRAY_TASK_ID or JOB_COMPLETION_INDEX).
        #[arg(long)]
        shard_index: Option<usize>,
        /// Default from SLURM_ARRAY_TASK_COUNT or GAZEGRASP_SHARD_COUNT.
        #[arg(long)]
        shard_count: Option<usize>,
        /// GraspFormer configs timed for the latency table besides the shipped model.
        #[arg(long, value_delimiter = ',', default_value = "tiny,small,base")]
        latency_configs: Vec<String>,
        /// Log the run for the rerun viewer to this .rrd file.
        #[arg(long)]
        rrd: Option<PathBuf>,
        /// Pick and place: after each grasp the user looks at a free spot on the table
        /// and the object is put down there (`placed` in the results and report).
        #[arg(long)]
        place: bool,
    },
    /// Merges study folders (e.g. shards) into one, de-duplicating trials by id.
    Merge {
        #[arg(required = true)]
        dirs: Vec<PathBuf>,
        #[arg(long)]
        out: PathBuf,
    },
    /// Records a session: the simulated rig's calibration and one gaze-guided pick of
    /// OBJECT (among distractors), every frame, head pose, joint state and command, into
    /// DIR (format in `gazegrasp::session`); the pipeline's own log goes to DIR/pick.json.
    Record {
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value = "mouse")]
        object: String,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        /// Scene file (default: the embedded scenes/paper-table1.toml).
        #[arg(long)]
        scene: Option<PathBuf>,
        #[arg(long, default_value = DEFAULT_MODEL)]
        model: PathBuf,
        /// Record from the rig this rig file describes (simulated or real devices)
        /// instead of the simulated rig on --scene.
        #[arg(long)]
        rig: Option<PathBuf>,
    },
    /// Feeds a recorded session back through the pipeline (calibration, then the pick)
    /// with no simulator or hardware, and reports the gaze point and grasp, and whether
    /// they equal the recording's.
    Replay {
        dir: PathBuf,
        #[arg(long, default_value = DEFAULT_MODEL)]
        model: PathBuf,
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// One gaze-guided pick on the rig a rig file describes (`gazegrasp::hw::rig`): the
    /// simulated rig (OBJECT among distractors), a recorded session, or real devices (a
    /// Franka, the RealSense, V4L2 eye cameras); the same pipeline code on each. Prints
    /// the pipeline's log; --record DIR records the session (sim and hardware).
    Pick {
        #[arg(long)]
        rig: PathBuf,
        #[arg(long, default_value = DEFAULT_MODEL)]
        model: PathBuf,
        #[arg(long)]
        record: Option<PathBuf>,
        /// The simulated rig's target object.
        #[arg(long, default_value = "mouse")]
        object: String,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// Writes the arm as a MuJoCo MJCF model, for franka-sim (`FR3_MJCF=FILE`), so the
    /// Franka driver can run against a simulated robot with the twin's kinematics.
    ExportMjcf {
        #[arg(long)]
        out: PathBuf,
        /// Robot description (default: the embedded Panda).
        #[arg(long)]
        urdf: Option<PathBuf>,
    },
    /// Picks each object of a scene with a grasp computed from its geometry.
    ScriptedPick {
        /// Scene file (default: the embedded scenes/paper-objects.toml).
        #[arg(long)]
        scene: Option<PathBuf>,
        #[arg(long)]
        json: Option<PathBuf>,
        /// Only these objects (comma-separated names).
        #[arg(long, value_delimiter = ',')]
        objects: Vec<String>,
        /// Overrides the scene's placement seed.
        #[arg(long)]
        seed: Option<u64>,
        /// A URDF to use instead of the scene's robot.
        #[arg(long)]
        urdf: Option<PathBuf>,
        /// Worker threads (each pick runs in its own world).
        #[arg(long, default_value_t = default_threads())]
        threads: usize,
        /// Physics and control rate.
        #[arg(long, default_value_t = default_rate_hz())]
        physics_hz: f64,
    },
    /// Renders what the cameras see of a scene and writes the images and
    /// their ground truth to a folder.
    Render {
        /// Scene file (default: the embedded scenes/paper-objects.toml).
        #[arg(long)]
        scene: Option<PathBuf>,
        /// Output folder (created if missing).
        #[arg(long)]
        out: PathBuf,
        #[arg(long)]
        seed: Option<u64>,
        /// Head rig config (default: the embedded assets/rig/headset.toml).
        #[arg(long)]
        rig: Option<PathBuf>,
        /// The object the simulated user looks at (default: the scene's first).
        #[arg(long)]
        gaze_at: Option<String>,
    },
    /// Finds the pupil and glints in near-eye images (PNG or JPEG, grey or
    /// colour): per image the ellipse, centre, confidence, glints and time.
    Pupil {
        #[arg(required = true)]
        images: Vec<PathBuf>,
        #[arg(long)]
        json: Option<PathBuf>,
    },
    /// Scores the eye tracker on rendered frames against the eye model's truth: pupil
    /// error, detection and blink rejection, gaze error in both modes, timings, and
    /// robustness cases.
    EyeEval {
        #[arg(long, default_value_t = 2000)]
        frames: usize,
        #[arg(long, default_value_t = 1)]
        seed: u64,
        #[arg(long)]
        json: Option<PathBuf>,
        /// Write each open-eye image whose pupil was missed or more than 5 px off into
        /// this folder, with failures.json (the truth and the detector's answer).
        #[arg(long)]
        failures: Option<PathBuf>,
    },
    /// Renders and labels a Cornell-style grasp dataset of tabletop scenes seen by the
    /// hand's D435i (training objects only, unless --set names a held-out category).
    GraspDataset {
        /// Output folder (created if missing).
        #[arg(long)]
        out: PathBuf,
        #[arg(long, default_value_t = 1000)]
        images: usize,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Which objects: train (seen and training objects), familiar or unseen.
        #[arg(long, default_value = "train")]
        set: String,
        /// cornell or jacquard.
        #[arg(long, default_value = "cornell")]
        format: String,
        /// Also write Cornell's ASCII PCD depth files (large).
        #[arg(long)]
        pcd: bool,
        /// At most this many objects per image.
        #[arg(long, default_value_t = 3)]
        max_objects: usize,
        /// Check this many labels (one per image, spread over the set) by physics trials.
        #[arg(long, default_value_t = 20)]
        confirm: usize,
    },
    /// Trains GraspFormer on a Cornell or Jacquard layout dataset.
    Train {
        #[arg(long)]
        data: PathBuf,
        /// compact, tiny, small or base, or a JSON config file (as written beside weights;
        /// --input and --scale apply to it).
        #[arg(long, default_value = "compact")]
        config: String,
        /// depth, rgb or rgbd.
        #[arg(long, default_value = "rgbd")]
        input: String,
        /// Weights to write (the config goes beside them as .json, the log as .train.json).
        #[arg(long, default_value = DEFAULT_MODEL)]
        out: PathBuf,
        #[arg(long, default_value_t = 3000)]
        steps: usize,
        #[arg(long, default_value_t = 8)]
        batch: usize,
        /// Side of the square training crops, in pixels.
        #[arg(long, default_value_t = 224)]
        size: usize,
        /// Crop pixels per image pixel (the zoom, jittered by 15% in training); stored in the
        /// model's config, so evaluation and the pipeline take their crops at the same zoom.
        #[arg(long, default_value_t = 1.0)]
        scale: f64,
        /// Train the first N steps on synthetic bars on a noisy table (the backbone learns
        /// orientation there before it meets the data's images; see models/README.md).
        #[arg(long, default_value_t = 0)]
        pretrain_shapes: usize,
        #[arg(long, default_value_t = 1e-4)]
        lr: f64,
        /// Lower the learning rate along a half cosine to this value at the last step (over
        /// this run's steps, a resumed one from where it resumed); without it the rate stays.
        #[arg(long)]
        cosine_to: Option<f64>,
        /// Weights of the quality, angle and width losses, as Q,A,W.
        #[arg(long, default_value = "1,1,1")]
        loss_weights: String,
        #[arg(long, default_value_t = 100)]
        checkpoint_every: usize,
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Continue from the checkpoint at --out.
        #[arg(long)]
        resume: bool,
    },
    /// Scores a model with the rectangle metric on a dataset's validation images.
    GraspEval {
        #[arg(long)]
        data: PathBuf,
        #[arg(long, default_value = DEFAULT_MODEL)]
        model: PathBuf,
        /// image or object.
        #[arg(long, default_value = "image")]
        split: String,
        #[arg(long)]
        json: Option<PathBuf>,
        /// Crop side in pixels [default: the side the model was trained at, else 224].
        #[arg(long)]
        size: Option<usize>,
    },
    /// Benchmarks.
    Bench {
        #[command(subcommand)]
        what: BenchWhat,
    },
}

#[derive(Subcommand, Debug)]
enum BenchWhat {
    /// Real-time factor of the physics with the arm moving.
    Physics {
        #[arg(long)]
        scene: Option<PathBuf>,
        #[arg(long)]
        json: Option<PathBuf>,
        /// Simulated seconds.
        #[arg(long, default_value_t = 10.0)]
        seconds: f64,
        /// Physics and control rate.
        #[arg(long, default_value_t = default_rate_hz())]
        physics_hz: f64,
    },
    /// Time per RGB-D frame (render, readback and depth model).
    Render {
        #[arg(long)]
        scene: Option<PathBuf>,
        #[arg(long)]
        json: Option<PathBuf>,
        #[arg(long, default_value_t = 20)]
        frames: usize,
    },
    /// GraspFormer forward time at 224x224, batch 1, per config and input, and peak memory.
    Grasp {
        #[arg(long)]
        json: Option<PathBuf>,
        /// Timed runs per config and input.
        #[arg(long, default_value_t = 10)]
        runs: usize,
        /// Only these configs (comma-separated).
        #[arg(long, value_delimiter = ',')]
        configs: Vec<String>,
        /// Also time these trained weights (a row with weights "trained"); the shipped
        /// model when present and none is given.
        #[arg(long)]
        model: Option<PathBuf>,
    },
}

/// The shipped GraspFormer weights.
pub const DEFAULT_MODEL: &str = "models/graspformer-nano41x96-rgbd.safetensors";

fn default_rate_hz() -> f64 {
    1.0 / SimConfig::default().dt_s
}

/// The simulator settings for a rate given on the command line.
fn sim_config(physics_hz: f64) -> Result<SimConfig> {
    if !(100.0..=10_000.0).contains(&physics_hz) {
        bail!("--physics-hz {physics_hz}: must be between 100 and 10000");
    }
    Ok(SimConfig {
        dt_s: 1.0 / physics_hz,
        ..SimConfig::default()
    })
}

fn default_threads() -> usize {
    std::thread::available_parallelism()
        .map(|n| n.get())
        .unwrap_or(1)
        .min(4)
}

/// `record` never writes over a session: a finished one (with its `pick.json`) or the
/// partial one a failed recording leaves behind, kept for a look.
fn refuse_recorded(out: &Path) -> Result<()> {
    let events = out.join("events.jsonl");
    if !events.exists() {
        return Ok(());
    }
    if out.join("pick.json").exists() {
        bail!(
            "{}: a session is already recorded here; choose another folder",
            events.display()
        );
    }
    bail!(
        "{}: a partial session is here (a recording that failed before its pick.json was written); remove {} or choose another folder",
        events.display(),
        out.display()
    )
}

fn partial_note(out: &Path) -> String {
    if out.join("events.jsonl").exists() {
        format!(
            "recording into {} failed; what was recorded stays there (no pick.json)",
            out.display()
        )
    } else {
        format!("recording into {} failed", out.display())
    }
}

/// An error and its causes on one line, as `{:#}` prints them, but leaving out a cause
/// whose text the message already holds (errors that print their source, as most of
/// ours do, would otherwise show an OS error twice).
pub fn error_text(e: &anyhow::Error) -> String {
    let mut text = String::new();
    for cause in e.chain() {
        let part = cause.to_string();
        if text.contains(&part) {
            continue;
        }
        if !text.is_empty() {
            text.push_str(": ");
        }
        text.push_str(&part);
    }
    text
}

/// Parses flags and runs; errors are printed by `main` with their causes.
pub fn run<I: IntoIterator<Item = OsString>>(args: I) -> Result<ExitCode> {
    let cli = match Cli::try_parse_from(args) {
        Ok(c) => c,
        Err(e) => {
            // clap prints help and version to stdout and usage errors to stderr.
            let code = if e.use_stderr() { 2 } else { 0 };
            let _ = e.print();
            return Ok(ExitCode::from(code));
        }
    };
    match cli.command {
        Command::Demo {
            out,
            objects,
            seed,
            model,
            rrd,
        } => {
            let rrd = rrd.unwrap_or_else(|| out.join("demo.rrd"));
            let scene = embedded_scene()?;
            let opts = StudyOptions {
                trials_per_object: 1,
                seed,
                only: objects,
                latency_configs: Vec::new(),
                ..StudyOptions::default()
            };
            study(scene, opts, &model, &out, Shard::ALL, Some(&rrd))
        }
        Command::Study {
            scene,
            trials,
            seed,
            out,
            model,
            distractors,
            objects,
            shard_index,
            shard_count,
            latency_configs,
            rrd,
            place,
        } => {
            let shard = Shard::resolve(shard_index, shard_count, |k| std::env::var(k).ok())?;
            if trials == 0 {
                bail!("--trials 0: nothing to run");
            }
            if trials > 10_000 {
                bail!("--trials {trials}: at most 10000 per object");
            }
            let scene = match scene {
                Some(p) => Scene::load(&p, None)?,
                None => embedded_scene()?,
            };
            let latency_configs: Vec<String> = latency_configs
                .into_iter()
                .filter(|c| !c.is_empty())
                .collect();
            for c in &latency_configs {
                if crate::grasp::GraspFormerConfig::preset(c, crate::grasp::InputKind::Rgbd)
                    .is_none()
                {
                    bail!("--latency-configs: unknown config {c:?} (compact, tiny, small, base)");
                }
            }
            let opts = StudyOptions {
                trials_per_object: trials,
                seed,
                distractors,
                only: objects,
                latency_configs,
                place,
                ..StudyOptions::default()
            };
            study(scene, opts, &model, &out, shard, rrd.as_deref())
        }
        Command::Merge { dirs, out } => {
            let r = crate::eval::study::merge(&dirs, &out)?;
            print_study(&r);
            eprintln!("wrote {}", out.display());
            Ok(ExitCode::SUCCESS)
        }
        Command::Record {
            out,
            object,
            seed,
            scene,
            model,
            rig: Some(rig),
        } => {
            if scene.is_some() {
                bail!("--scene and --rig: the rig file says which rig to record");
            }
            refuse_recorded(&out)?;
            let pick = pick_on_rig(&rig, &model, Some(out.clone()), object, seed)
                .with_context(|| partial_note(&out))?;
            crate::io::write_json(&out.join("pick.json"), &pick)?;
            println!(
                "recorded {}; gaze point {:?}",
                out.display(),
                pick.gaze_point_base
            );
            Ok(ExitCode::SUCCESS)
        }
        Command::Record {
            out,
            object,
            seed,
            scene,
            model,
            rig: None,
        } => {
            refuse_recorded(&out)?;
            let scene = match scene {
                Some(p) => Scene::load(&p, None)?,
                None => embedded_scene()?,
            };
            let setup = SimRigSetup {
                record: Some(out.clone()),
                ..SimRigSetup::default()
            };
            let (row, pick) =
                sim_pick(scene, object, seed, &model, setup).with_context(|| partial_note(&out))?;
            crate::io::write_json(&out.join("pick.json"), &pick)?;
            crate::io::write_json(&out.join("trial.json"), &row)?;
            println!(
                "recorded {}: {} ({}); gaze point {:?}",
                out.display(),
                row.object,
                row.outcome(),
                pick.gaze_point_base
            );
            Ok(ExitCode::SUCCESS)
        }
        Command::Replay { dir, model, json } => {
            check_output(json.as_deref())?;
            let report = replay_session(&dir, &model)?;
            println!(
                "replayed {}: {} ({} events, {} left); gaze point {:?}; matches the recording: {}",
                dir.display(),
                report.result,
                report.events_used,
                report.events_left,
                report.pick.gaze_point_base,
                report
                    .matches_recording
                    .map_or("no pick.json to compare".to_owned(), |m| m.to_string())
            );
            if let Some(j) = json {
                crate::io::write_json(&j, &report)?;
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Pick {
            rig,
            model,
            record,
            object,
            seed,
            json,
        } => {
            check_output(json.as_deref())?;
            let pick = pick_on_rig(&rig, &model, record, object, seed)?;
            println!("{}", serde_json::to_string_pretty(&pick)?);
            if let Some(j) = json {
                crate::io::write_json(&j, &pick)?;
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::ExportMjcf { out, urdf } => {
            let model = load_model(urdf.as_deref())?;
            let text = crate::robot::mjcf::to_mjcf(&model, 7);
            crate::io::write_atomic(&out, text.as_bytes())?;
            eprintln!("wrote {}", out.display());
            Ok(ExitCode::SUCCESS)
        }
        Command::ScriptedPick {
            scene,
            json,
            objects,
            seed,
            urdf,
            threads,
            physics_hz,
        } => {
            check_output(json.as_deref())?;
            let sim = sim_config(physics_hz)?;
            if threads == 0 || threads > 256 {
                bail!("--threads {threads}: must be between 1 and 256");
            }
            let scene = load_scene(scene.as_deref(), seed)?;
            for n in &objects {
                if scene.object(n).is_none() {
                    let names: Vec<&str> =
                        scene.objects.iter().map(|o| o.def.name.as_str()).collect();
                    bail!(
                        "--objects: `{n}` is not in scene `{}`; it has: {}",
                        scene.file.name,
                        names.join(", ")
                    );
                }
            }
            let model = load_model(urdf.as_deref().or(scene.urdf.as_deref()))?;
            let report = scripted_picks(&scene, &model, &objects, threads, &sim)?;
            finish(&report, json.as_deref())
        }
        Command::Render {
            scene,
            out,
            seed,
            rig,
            gaze_at,
        } => {
            let scene = load_scene(scene.as_deref(), seed)?;
            let rig = match rig {
                Some(p) => crate::render::rig::Rig::load(&p)?,
                None => crate::render::rig::Rig::default_rig()?,
            };
            if let Some(g) = &gaze_at {
                if scene.object(g).is_none() {
                    bail!("--gaze-at: `{g}` is not in scene `{}`", scene.file.name);
                }
            }
            let model = load_model(scene.urdf.as_deref())?;
            std::fs::create_dir_all(&out)
                .with_context(|| format!("{}: cannot create the folder", out.display()))?;
            let written = crate::eval::render_files::write(
                &scene,
                model,
                &rig,
                gaze_at.as_deref(),
                &out,
                seed.unwrap_or(scene.file.placement.seed),
            )?;
            for f in written {
                println!("{}", f.display());
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::GraspDataset {
            out,
            images,
            seed,
            set,
            format,
            pcd,
            max_objects,
            confirm,
        } => {
            use crate::eval::grasp_dataset::{generate, DatasetOptions, ObjectSet};
            let set = ObjectSet::parse(&set)
                .with_context(|| format!("--set {set}: expected train, familiar or unseen"))?;
            let format = match format.as_str() {
                "cornell" => crate::grasp::data::Format::Cornell,
                "jacquard" => crate::grasp::data::Format::Jacquard,
                other => bail!("--format {other}: expected cornell or jacquard"),
            };
            if images == 0 {
                bail!("--images 0: nothing to make");
            }
            if !(1..=6).contains(&max_objects) {
                bail!("--max-objects {max_objects}: must be between 1 and 6");
            }
            let files = generate(
                &out,
                &DatasetOptions {
                    images,
                    seed,
                    set,
                    format,
                    pcd,
                    max_objects,
                    confirm,
                },
            )?;
            println!("wrote {} files to {}", files.len(), out.display());
            Ok(ExitCode::SUCCESS)
        }
        Command::Train {
            data,
            config,
            input,
            out,
            steps,
            batch,
            size,
            scale,
            pretrain_shapes,
            lr,
            cosine_to,
            loss_weights,
            checkpoint_every,
            seed,
            resume,
        } => {
            use crate::grasp::{GraspFormerConfig, InputKind};
            let kind = InputKind::parse(&input)
                .with_context(|| format!("--input {input}: expected depth, rgb or rgbd"))?;
            let mut cfg = if config.ends_with(".json") {
                let text = std::fs::read_to_string(&config)
                    .with_context(|| format!("--config {config}: cannot read it"))?;
                let mut c: GraspFormerConfig = serde_json::from_str(&text)
                    .with_context(|| format!("--config {config}: not a GraspFormer config"))?;
                c.input = kind;
                c.validate()
                    .map_err(|e| anyhow::anyhow!("--config {config}: {e}"))?;
                c
            } else {
                GraspFormerConfig::preset(&config, kind).with_context(|| {
                    format!(
                        "--config {config}: expected one of {} or a JSON config file",
                        GraspFormerConfig::PRESETS.join(", ")
                    )
                })?
            };
            if !(scale.is_finite() && (0.1..=4.0).contains(&scale)) {
                bail!("--scale {scale}: must be in [0.1, 4]");
            }
            cfg.input_scale = scale;
            cfg.crop_px = Some(size);
            if batch == 0 || steps == 0 {
                bail!("--batch and --steps must be at least 1");
            }
            if batch > 1024 {
                bail!("--batch {batch}: at most 1024");
            }
            if !(lr > 0.0 && lr < 1.0) {
                bail!("--lr {lr}: must be in (0, 1)");
            }
            if let Some(min) = cosine_to {
                if !(min >= 0.0 && min <= lr) {
                    bail!("--cosine-to {min}: must be in [0, --lr {lr}]");
                }
            }
            let weights: [f64; 3] = loss_weights
                .split(',')
                .map(|w| w.trim().parse::<f64>())
                .collect::<Result<Vec<_>, _>>()
                .ok()
                .and_then(|w| w.try_into().ok())
                .filter(|w: &[f64; 3]| {
                    w.iter().all(|x| x.is_finite() && *x >= 0.0) && w.iter().sum::<f64>() > 0.0
                })
                .with_context(|| {
                    format!(
                        "--loss-weights {loss_weights}: expected three weights Q,A,W, each at least 0 and not all 0"
                    )
                })?;
            let opts = crate::grasp::train::TrainOptions {
                steps,
                batch,
                size,
                lr,
                loss_weights: weights,
                checkpoint_every,
                seed,
                pretrain_shapes,
                cosine_to,
                ..Default::default()
            };
            let log = crate::grasp::train::train(
                &data,
                &cfg,
                &out,
                &opts,
                resume,
                &candle_core::Device::Cpu,
                |row, total| {
                    // From the last window's throughput (a resumed run starts past step 0).
                    let eta = (total - row.step.min(total)) as f64 * batch as f64
                        / row.images_per_s.max(1e-9);
                    let val = row
                        .val_top1
                        .map(|v| format!(" val_top1 {:.3}", v))
                        .unwrap_or_default();
                    eprintln!(
                    "step {}/{total} loss {:.4} (q {:.4} angle {:.4} width {:.4}) {:.1} img/s eta {:.0} s{val}",
                    row.step, row.loss, row.loss_quality, row.loss_angle, row.loss_width, row.images_per_s, eta
                );
                },
            )?;
            println!(
                "trained {} steps in {:.0} s; weights at {}",
                log.step,
                log.seconds,
                out.display()
            );
            Ok(ExitCode::SUCCESS)
        }
        Command::GraspEval {
            data,
            model,
            split,
            json,
            size,
        } => {
            check_output(json.as_deref())?;
            use crate::grasp::data::{Dataset, Split};
            let split = match split.as_str() {
                "image" => Split::Image,
                "object" => Split::Object,
                other => bail!("--split {other}: expected image or object"),
            };
            let dev = candle_core::Device::Cpu;
            let m = crate::grasp::GraspFormer::load(&model, &dev)?;
            let size = size.or(m.config.crop_px).unwrap_or(224);
            let multiple = m.config.size_multiple();
            if !(16..=1024).contains(&size) || !size.is_multiple_of(multiple) {
                bail!("--size {size}: must be a multiple of {multiple} in [16, 1024]");
            }
            let ds = Dataset::open(&data)?;
            let (_, val) = ds.split(split);
            if val.is_empty() {
                bail!("{}: the split has no validation images", data.display());
            }
            let report = crate::grasp::evaluate::evaluate(&m, &val, size, &dev, |i, n, acc| {
                if i % 20 == 0 || i == n {
                    eprintln!("grasp-eval: {i}/{n} images, top-1 {acc:.3}");
                }
            })?;
            if report.images == 0 {
                bail!(
                    "{}: none of the split's {} validation images has a ground-truth rectangle (an empty cpos.txt or grasps.txt), so none can be scored",
                    data.display(),
                    val.len()
                );
            }
            println!(
                "accuracy_top1 {:.4}  accuracy_top5 {:.4}  images {}  ({:.1} ms/image)",
                report.accuracy_top1, report.accuracy_top5, report.images, report.ms_per_image
            );
            // One line per object where the images name their objects (the twin's targets,
            // Jacquard's files), not for Cornell's runs of ten.
            let named = !ds.splits.targets.is_empty()
                || val
                    .iter()
                    .all(|e| e.format == crate::grasp::data::Format::Jacquard);
            if named {
                for (object, o) in &report.by_object {
                    println!(
                        "  {object:<16} top-1 {:.3}  top-5 {:.3}  images {}  skipped {}",
                        o.accuracy_top1, o.accuracy_top5, o.images, o.skipped
                    );
                }
            }
            if let Some(p) = json {
                crate::io::write_json(&p, &report)?;
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::EyeEval {
            frames,
            seed,
            json,
            failures,
        } => {
            check_output(json.as_deref())?;
            if frames == 0 {
                bail!("--frames 0: nothing to evaluate");
            }
            if frames > 1_000_000 {
                bail!("--frames {frames}: at most 1000000");
            }
            let opts = crate::eval::eye_eval::EyeEvalOptions {
                frames,
                seed,
                failures,
                ..Default::default()
            };
            let step = (frames / 20).max(1);
            let r = crate::eval::eye_eval::run(&opts, |done, total| {
                if done % step == 0 || done == total {
                    eprintln!("[{done:>5}/{total}] frames");
                }
            })?;
            let text = serde_json::to_string_pretty(&r)?;
            println!("{text}");
            if let Some(p) = json {
                crate::io::write_json(&p, &r)?;
                eprintln!("wrote {}", p.display());
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Pupil { images, json } => {
            check_output(json.as_deref())?;
            let cfg = crate::eye::pupil::PupilConfig::default();
            let mut rows = Vec::new();
            for p in &images {
                let img = crate::eye::image::Gray::load(p)?;
                let t0 = std::time::Instant::now();
                let o = crate::eye::pupil::detect(&img, &cfg);
                let ms = t0.elapsed().as_secs_f64() * 1e3;
                match &o.ellipse {
                    Some(e) => println!(
                        "{}: pupil at ({:.2}, {:.2}), axes {:.1} x {:.1} px, confidence {:.2}, {} glints, {ms:.1} ms",
                        p.display(),
                        e.cx,
                        e.cy,
                        e.a,
                        e.b,
                        o.confidence,
                        o.glints.len()
                    ),
                    None => println!(
                        "{}: no pupil ({}), {} glints, {ms:.1} ms",
                        p.display(),
                        o.rejected.as_deref().unwrap_or("?"),
                        o.glints.len()
                    ),
                }
                rows.push(serde_json::json!({
                    "image": p.display().to_string(),
                    "width": img.width,
                    "height": img.height,
                    "ellipse": o.ellipse,
                    "center": o.ellipse.map(|e| [e.cx, e.cy]),
                    "confidence": o.confidence,
                    "glints": o.glints,
                    "rejected": o.rejected,
                    "ms": ms,
                }));
            }
            if let Some(p) = json {
                crate::io::write_json(&p, &serde_json::json!({ "images": rows }))?;
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Bench {
            what:
                BenchWhat::Render {
                    scene,
                    json,
                    frames,
                },
        } => {
            check_output(json.as_deref())?;
            if frames == 0 || frames > 10_000 {
                bail!("--frames {frames}: must be between 1 and 10000");
            }
            let scene = load_scene(scene.as_deref(), None)?;
            let model = load_model(scene.urdf.as_deref())?;
            let r = crate::eval::bench::render(&scene, model, frames)?;
            println!("{}", serde_json::to_string_pretty(&r)?);
            if let Some(p) = json {
                crate::io::write_json(&p, &r)?;
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Bench {
            what:
                BenchWhat::Grasp {
                    json,
                    runs,
                    configs,
                    model,
                },
        } => {
            check_output(json.as_deref())?;
            if runs == 0 || runs > 1000 {
                bail!("--runs {runs}: must be between 1 and 1000");
            }
            let configs: Vec<String> = if configs.is_empty() {
                crate::grasp::GraspFormerConfig::PRESETS
                    .iter()
                    .map(|s| s.to_string())
                    .collect()
            } else {
                configs
            };
            for c in &configs {
                if !crate::grasp::GraspFormerConfig::PRESETS.contains(&c.as_str()) {
                    bail!(
                        "--configs {c}: expected one of {}",
                        crate::grasp::GraspFormerConfig::PRESETS.join(", ")
                    );
                }
            }
            // The shipped weights are timed when they are there; weights asked for by
            // name must be.
            let model = match model {
                Some(m) => Some(m),
                None => Some(PathBuf::from(DEFAULT_MODEL)).filter(|p| p.exists()),
            };
            let r = crate::eval::bench::grasp(&configs, model.as_deref(), runs)?;
            println!("{}", serde_json::to_string_pretty(&r)?);
            if let Some(p) = json {
                crate::io::write_json(&p, &r)?;
            }
            Ok(ExitCode::SUCCESS)
        }
        Command::Bench {
            what:
                BenchWhat::Physics {
                    scene,
                    json,
                    seconds,
                    physics_hz,
                },
        } => {
            check_output(json.as_deref())?;
            let sim = sim_config(physics_hz)?;
            if !(seconds > 0.0 && seconds <= 3600.0) {
                bail!("--seconds {seconds}: must be in (0, 3600]");
            }
            let scene = load_scene(scene.as_deref(), None)?;
            let model = load_model(scene.urdf.as_deref())?;
            let r = crate::eval::bench::physics(&scene, &model, &sim, seconds)?;
            println!("{}", serde_json::to_string_pretty(&r)?);
            if let Some(p) = json {
                crate::io::write_json(&p, &r)?;
            }
            Ok(ExitCode::SUCCESS)
        }
    }
}

/// Checks everything a study needs, then runs it with a progress line per trial.
fn study(
    scene: Scene,
    opts: StudyOptions,
    model: &Path,
    out: &Path,
    shard: Shard,
    rrd: Option<&Path>,
) -> Result<ExitCode> {
    let specs = crate::eval::study::trials(&scene, &opts)?;
    // The output folder must take files before hours of trials start.
    std::fs::create_dir_all(out)
        .with_context(|| format!("{}: cannot create the output folder", out.display()))?;
    let probe = out.join(".gazegrasp-write-test");
    std::fs::write(&probe, b"")
        .with_context(|| format!("{}: the output folder is not writable", out.display()))?;
    let _ = std::fs::remove_file(&probe);
    let n = specs.iter().filter(|t| shard.includes(t.id)).count();
    eprintln!(
        "study of {} on {} trial(s) (shard {} of {}); loading the model...",
        scene.file.name, n, shard.index, shard.count
    );
    let start = std::time::Instant::now();
    let mut ctx = StudyContext::new(scene, opts, model)?;
    if let Some(p) = rrd {
        ctx.rrd = Some(crate::eval::rrd::RrdLog::create(p)?);
    }
    let r = crate::eval::study::run(&mut ctx, shard, out, |rows, total| {
        let last = rows.last().expect("one row");
        let det = rows.iter().filter(|r| r.detected).count();
        let gr = rows.iter().filter(|r| r.grasped).count();
        eprintln!(
            "[{:>4}/{total}] {:>5.0} s  trial {:>4} {:<15} {:<8} {:<8}  detected {:.0}%  grasped {:.0}%{}",
            rows.len(),
            start.elapsed().as_secs_f64(),
            last.trial,
            last.object,
            if last.detected { "detected" } else { "missed" },
            if last.grasped { "grasped" } else { "failed" },
            100.0 * det as f64 / rows.len() as f64,
            100.0 * gr as f64 / rows.len() as f64,
            last.failure
                .as_ref()
                .map(|f| format!("  ({f})"))
                .unwrap_or_default()
        );
    })?;
    print_study(&r);
    if let Some(log) = ctx.rrd.take() {
        log.finish()?;
        eprintln!("wrote {}", rrd.expect("given").display());
    }
    eprintln!("wrote {}", out.display());
    Ok(ExitCode::SUCCESS)
}

/// The embedded `scenes/paper-table1.toml`.
fn embedded_scene() -> Result<Scene> {
    Scene::from_str(
        crate::scene::PAPER_TABLE1,
        Path::new("scenes/paper-table1.toml"),
        None,
    )
    .context("loading the embedded scene")
}

/// How a trial on the simulated arm is set up beyond the scene and the trial.
#[derive(Default)]
struct SimRigSetup {
    record: Option<PathBuf>,
    /// The user's side from a rig file's other drivers.
    headset: Option<crate::hw::Headset<'static>>,
    /// The head rig's geometry, if not the built-in headset.
    head_rig: Option<PathBuf>,
    no_scene_camera: bool,
}

/// One trial of `object` on the simulated rig (calibration first), optionally recorded.
fn sim_pick(
    scene: Scene,
    object: String,
    seed: u64,
    model: &Path,
    setup: SimRigSetup,
) -> Result<(crate::eval::study::TrialRow, crate::pipeline::PickLog)> {
    let opts = StudyOptions {
        trials_per_object: 1,
        seed,
        only: vec![object],
        latency_configs: Vec::new(),
        ..StudyOptions::default()
    };
    let mut ctx = StudyContext::new(scene, opts, model)?;
    let spec = crate::eval::study::trials(&ctx.scene, &ctx.opts)?[0].clone();
    ctx.record = setup.record;
    ctx.headset = setup.headset;
    ctx.scene_camera = !setup.no_scene_camera;
    if let Some(p) = &setup.head_rig {
        ctx.rig = crate::render::rig::Rig::load(p)?;
    }
    let row = ctx.run(&spec)?;
    let pick = ctx.last_pick.take().unwrap_or_default();
    Ok((row, pick))
}

/// One pick (after calibration) on the rig a rig file describes, optionally recorded.
fn pick_on_rig(
    rig: &Path,
    model: &Path,
    record: Option<PathBuf>,
    object: String,
    seed: u64,
) -> Result<crate::pipeline::PickLog> {
    use crate::hw::rig::RigPlan;
    let (_, plan) = crate::hw::rig::RigFile::load(rig)?;
    Ok(match plan {
        RigPlan::Sim { scene_camera } => {
            let setup = SimRigSetup {
                record,
                no_scene_camera: !scene_camera,
                ..SimRigSetup::default()
            };
            let (row, pick) = sim_pick(embedded_scene()?, object, seed, model, setup)?;
            println!("{}: {}", row.object, row.outcome());
            pick
        }
        RigPlan::Replay { dir } => {
            if record.is_some() {
                bail!("--record: a replayed session is already a recording");
            }
            let r = replay_session(&dir, model)?;
            println!("replayed {}: {}", dir.display(), r.result);
            r.pick
        }
        RigPlan::SimHand(plan) => {
            let setup = SimRigSetup {
                record,
                headset: Some(open_headset(&plan, rig)?),
                head_rig: plan.head_rig.clone(),
                no_scene_camera: matches!(plan.scene, crate::hw::rig::ScenePlan::None),
            };
            let (row, pick) = sim_pick(embedded_scene()?, object, seed, model, setup)?;
            println!(
                "{} (the simulated arm, the user's side from {}): {}",
                row.object,
                rig.display(),
                row.outcome()
            );
            pick
        }
        RigPlan::Hardware(plan) => hardware_pick(&plan, rig, model, record)?,
    })
}

/// The user's side of a rig file that is not the simulated user. A head or scene camera
/// left to the simulator (`sim`) is `None` here: the simulated rig supplies it.
fn open_headset(
    plan: &crate::hw::rig::HeadsetPlan,
    rig_file: &Path,
) -> Result<crate::hw::Headset<'static>> {
    use crate::hw::rig::{EyesPlan, HeadPlan, ScenePlan};
    use crate::hw::{EyeCameras, FixedHead, HeadPose, PromptTargets, SceneCamera, TargetDisplay};
    use crate::session::{Replay, Replayed};
    let at = |field: &str| format!("{}: {field}", rig_file.display());
    let replay = match &plan.replay_dir {
        Some(d) => Some(Replayed(std::rc::Rc::new(
            Replay::open_streams(d).with_context(|| at("[replay] dir"))?,
        ))),
        None => None,
    };
    let replayed = || {
        replay
            .clone()
            .expect("the plan names the recording of replayed devices")
    };
    let head_rig = || -> Result<crate::render::rig::Rig> {
        Ok(match &plan.head_rig {
            Some(p) => crate::render::rig::Rig::load(p)?,
            None => crate::render::rig::Rig::default_rig()?,
        })
    };
    let (eyes, targets): (Box<dyn EyeCameras>, Box<dyn TargetDisplay>) = match &plan.eyes {
        EyesPlan::Replay => (Box::new(replayed()), Box::new(replayed())),
        EyesPlan::Hardware(e) => {
            eyes_match_rig(&head_rig()?, e.devices.len(), e.width, e.height)
                .map_err(|m| anyhow::anyhow!(at(&m)))?;
            (
                open_v4l_eyes(e).with_context(|| at("[eyes] devices"))?,
                Box::new(PromptTargets { settle_s: 1.5 }),
            )
        }
    };
    let head: Option<Box<dyn HeadPose>> = match &plan.head {
        HeadPlan::Sim => None,
        HeadPlan::Fixed(p) => Some(Box::new(FixedHead(*p))),
        HeadPlan::Replay => Some(Box::new(replayed())),
    };
    let scene: Option<Box<dyn SceneCamera>> = match &plan.scene {
        ScenePlan::None | ScenePlan::Sim => None,
        ScenePlan::Replay => Some(Box::new(replayed())),
        ScenePlan::Hardware {
            device,
            width,
            height,
            exposure,
            intrinsics,
        } => {
            let rig = head_rig()?;
            let k = match intrinsics {
                Some(k) => *k,
                None => {
                    let k = rig.scene_intrinsics;
                    if (k.width, k.height) != (*width, *height) {
                        bail!(
                            "[scene] intrinsics: the camera streams {width}x{height} but the head \
                             rig's scene camera model is {}x{}; give intrinsics = [fx, fy, cx, cy]",
                            k.width,
                            k.height
                        );
                    }
                    k
                }
            };
            open_v4l_scene(device, k, rig.head_from_scene_camera, *exposure)
                .with_context(|| at("[scene] device"))?
        }
    };
    Ok(crate::hw::Headset {
        eyes,
        head,
        scene,
        targets,
    })
}

/// The tracker's near-eye camera models come from the head rig, so there must be a
/// device for each of its cameras (two an eye), streaming the size it was modelled at.
fn eyes_match_rig(
    rig: &crate::render::rig::Rig,
    devices: usize,
    width: u32,
    height: u32,
) -> std::result::Result<(), String> {
    let cameras: usize = rig.eyes.iter().map(|(_, _, c)| c.len()).sum();
    if devices != cameras {
        return Err(format!(
            "[eyes] devices: {devices} listed, but the head rig has {cameras} near-eye cameras \
             (two an eye, in the order eye 0 camera 0, eye 0 camera 1, eye 1 camera 0, ...)"
        ));
    }
    for (_, _, cams) in &rig.eyes {
        for (name, c) in cams {
            let k = c.intrinsics;
            if (k.width, k.height) != (width, height) {
                return Err(format!(
                    "[eyes] width, height: the cameras stream {width}x{height} but the head rig's \
                     `{name}` is modelled at {}x{}; give [calibration] head_rig a head rig of \
                     that size",
                    k.width, k.height
                ));
            }
        }
    }
    Ok(())
}

#[cfg(feature = "v4l")]
fn open_v4l_eyes(e: &crate::hw::rig::EyesSection) -> Result<Box<dyn crate::hw::EyeCameras>> {
    Ok(Box::new(crate::hw::v4l::V4lEyes::open(
        &e.devices, e.width, e.height, e.exposure,
    )?))
}

#[cfg(not(feature = "v4l"))]
fn open_v4l_eyes(_: &crate::hw::rig::EyesSection) -> Result<Box<dyn crate::hw::EyeCameras>> {
    bail!("[eyes] driver: `hardware` needs the cargo feature `v4l`")
}

#[cfg(feature = "v4l")]
fn open_v4l_scene(
    device: &str,
    k: crate::camera::Intrinsics,
    head_from_camera: crate::math::Pose,
    exposure: Option<i64>,
) -> Result<Option<Box<dyn crate::hw::SceneCamera>>> {
    Ok(Some(Box::new(crate::hw::v4l::V4lScene::open(
        device,
        k,
        head_from_camera,
        exposure,
    )?)))
}

#[cfg(not(feature = "v4l"))]
fn open_v4l_scene(
    _: &str,
    _: crate::camera::Intrinsics,
    _: crate::math::Pose,
    _: Option<i64>,
) -> Result<Option<Box<dyn crate::hw::SceneCamera>>> {
    bail!("[scene] driver: `hardware` needs the cargo feature `v4l`")
}

/// Calibration and one pick on the real arm and hand camera.
#[cfg(all(feature = "franka", feature = "realsense"))]
fn hardware_pick(
    plan: &crate::hw::rig::HardwarePlan,
    rig_file: &Path,
    model_path: &Path,
    record: Option<PathBuf>,
) -> Result<crate::pipeline::PickLog> {
    use crate::hw::{franka::FrankaArm, realsense::RealSense, DeviceRig, HandRig};
    let Some(tcp_from_camera) = plan.tcp_from_camera else {
        bail!("[calibration] tcp_from_camera: real devices need the hand-eye calibration");
    };
    let tracker = match &plan.headset.head_rig {
        Some(p) => crate::render::rig::Rig::load(p)?.tracker_calib(),
        None => crate::render::rig::Rig::default_rig()?.tracker_calib(),
    };
    let model = crate::grasp::GraspFormer::load(model_path, &candle_core::Device::Cpu)?;
    let at = |field: &str| format!("{}: {field}", rig_file.display());
    let headset = open_headset(&plan.headset, rig_file)?;
    let rig = DeviceRig {
        hand: HandRig {
            arm: FrankaArm::connect(plan.arm.clone()).with_context(|| at("[arm.franka] host"))?,
            camera: Box::new(
                RealSense::open(plan.rgbd.serial.as_deref()).with_context(|| at("[rgbd]"))?,
            ),
        },
        headset,
    };
    let mut p = crate::pipeline::Pipeline {
        cfg: crate::pipeline::PipelineConfig::default(),
        calib: crate::pipeline::Calibration {
            tracker,
            tcp_from_camera,
        },
        model: &model,
        chain: crate::robot::kinematics::Chain::panda_arm(&RobotModel::panda())?,
        device: candle_core::Device::Cpu,
    };
    let mut log = crate::pipeline::PickLog::default();
    let mut none = crate::pipeline::NoObserver;
    match record {
        Some(dir) => {
            let meta = serde_json::json!({
                "tcp_from_camera": crate::session::pose7(&tcp_from_camera),
                "rig": if plan.headset.head_rig.is_some() { "file" } else { "default" },
            });
            let mut rec = crate::session::Recorder::create(rig, &dir, meta, false)?;
            p.calibrate(&mut rec)?;
            let r = p.pick(&mut rec, &mut log, &mut none);
            rec.flush()?;
            r?;
        }
        None => {
            let mut rig = rig;
            p.calibrate(&mut rig)?;
            p.pick(&mut rig, &mut log, &mut none)?;
        }
    }
    Ok(log)
}

#[cfg(not(all(feature = "franka", feature = "realsense")))]
fn hardware_pick(
    _: &crate::hw::rig::HardwarePlan,
    _: &Path,
    _: &Path,
    _: Option<PathBuf>,
) -> Result<crate::pipeline::PickLog> {
    bail!("the real arm needs a build with the features franka and realsense (see README)")
}

/// What `gazegrasp replay` reports.
#[derive(serde::Serialize)]
struct ReplayReport {
    /// `ok`, or the pipeline's failure kind.
    result: String,
    pick: crate::pipeline::PickLog,
    /// Whether the gaze point, grasp rectangle and grasp equal those in DIR/pick.json.
    matches_recording: Option<bool>,
    events_used: usize,
    events_left: usize,
}

fn replay_session(dir: &Path, model_path: &Path) -> Result<ReplayReport> {
    use crate::session::Replay;
    let mut replay = Replay::open(dir)?;
    let meta = &replay.header.meta;
    let field = |k: &str| {
        meta.get(k).with_context(|| {
            format!(
                "{}: meta.{k} is missing",
                dir.join("session.json").display()
            )
        })
    };
    let t: [f64; 7] =
        serde_json::from_value(field("tcp_from_camera")?.clone()).with_context(|| {
            format!(
                "{}: meta.tcp_from_camera",
                dir.join("session.json").display()
            )
        })?;
    if field("rig")?.as_str() != Some("default") {
        bail!(
            "{}: meta.rig {}: only the default head rig is known",
            dir.join("session.json").display(),
            field("rig")?
        );
    }
    let model = crate::grasp::GraspFormer::load(model_path, &candle_core::Device::Cpu)?;
    let mut p = crate::pipeline::Pipeline {
        cfg: crate::pipeline::PipelineConfig::default(),
        calib: crate::pipeline::Calibration {
            tracker: crate::render::rig::Rig::default_rig()?.tracker_calib(),
            tcp_from_camera: crate::session::pose_from(&t),
        },
        model: &model,
        chain: crate::robot::kinematics::Chain::panda_arm(&RobotModel::panda())?,
        device: candle_core::Device::Cpu,
    };
    p.calibrate(&mut replay)
        .context("calibrating from the recording")?;
    let mut pick = crate::pipeline::PickLog::default();
    let result = match p.pick(&mut replay, &mut pick, &mut crate::pipeline::NoObserver) {
        Ok(_) => "ok".to_owned(),
        Err(e) => {
            use crate::pipeline::PipelineError;
            match &e {
                PipelineError::Driver(d) => bail!("replaying {}: {d}", dir.display()),
                PipelineError::EyeImages { .. } => bail!("replaying {}: {e}", dir.display()),
                _ => e.kind().to_owned(),
            }
        }
    };
    let recorded = dir.join("pick.json");
    let matches_recording = if recorded.exists() {
        let text = std::fs::read_to_string(&recorded)
            .with_context(|| format!("{}: cannot read", recorded.display()))?;
        let r: crate::pipeline::PickLog = serde_json::from_str(&text)
            .with_context(|| format!("{}: not a pick log", recorded.display()))?;
        Some(
            r.gaze_point_base == pick.gaze_point_base
                && r.rect == pick.rect
                && serde_json::to_value(r.grasp.as_ref())?
                    == serde_json::to_value(pick.grasp.as_ref())?,
        )
    } else {
        None
    };
    let events_used = *replay.done.borrow();
    Ok(ReplayReport {
        result,
        pick,
        matches_recording,
        events_used,
        events_left: replay.remaining(),
    })
}

fn print_study(r: &crate::eval::study::Report) {
    println!("{}", crate::eval::study::markdown(r));
}

fn load_scene(path: Option<&Path>, seed: Option<u64>) -> Result<Scene> {
    Ok(match path {
        Some(p) => Scene::load(p, seed)?,
        None => match seed {
            Some(s) => Scene::from_str(
                crate::scene::PAPER_OBJECTS,
                Path::new("scenes/paper-objects.toml"),
                Some(s),
            )?,
            None => Scene::paper_objects()?,
        },
    })
}

fn load_model(urdf: Option<&Path>) -> Result<RobotModel> {
    let model = match urdf {
        Some(p) => RobotModel::from_file(p)?,
        None => RobotModel::panda(),
    };
    for w in &model.warnings {
        eprintln!("warning: {}: {w}", model.source.display());
    }
    Ok(model)
}

/// Fails early if an output file cannot be written where asked.
fn check_output(path: Option<&Path>) -> Result<()> {
    if let Some(p) = path {
        crate::io::check_writable_file(p)?;
    }
    Ok(())
}

fn scripted_picks(
    scene: &Scene,
    model: &RobotModel,
    only: &[String],
    threads: usize,
    sim: &SimConfig,
) -> Result<ScriptedReport> {
    // Build the world once up front, so a bad robot or object fails here
    // with its reason rather than as twelve failed picks.
    crate::sim::SimWorld::new(scene, model.clone(), sim.clone())
        .with_context(|| format!("building the world of scene `{}`", scene.file.name))?;
    let start = std::time::Instant::now();
    eprintln!(
        "picking {} object(s) on {threads} thread(s)...",
        if only.is_empty() {
            scene.objects.len()
        } else {
            only.len()
        }
    );
    let r = scripted::run(
        scene,
        model,
        only,
        sim,
        &MotionConfig::default(),
        &PickCriteria::default(),
        threads,
    );
    eprintln!(
        "({} picks took {:.1} s of wall time)",
        r.total,
        start.elapsed().as_secs_f64()
    );
    Ok(r)
}

fn finish(report: &ScriptedReport, json: Option<&Path>) -> Result<ExitCode> {
    use std::io::Write;
    print_table(report);
    let _ = std::io::stdout().flush();
    if let Some(p) = json {
        crate::io::write_json(p, report)?;
        eprintln!("wrote {}", p.display());
    }
    Ok(ExitCode::SUCCESS)
}

fn print_table(r: &ScriptedReport) {
    println!(
        "scene {}: lift {:.2} m, hold {:.1} s",
        r.scene, r.criteria.lift_m, r.criteria.hold_s
    );
    println!(
        "{:<16} {:<9} {:>8} {:>8} {:>8} {:>13}  result",
        "object", "category", "width_m", "lifted_m", "slip_m", "fingers_N"
    );
    for o in &r.objects {
        println!(
            "{:<16} {:<9} {:>8.4} {:>8.4} {:>8.4} {:>6.1} {:>6.1}  {}",
            o.name,
            o.category,
            o.grasp_width_m,
            o.lifted_m,
            o.slip_m,
            o.finger_force_n[0],
            o.finger_force_n[1],
            if o.held {
                "held".to_owned()
            } else {
                format!("FAILED: {}", o.failure.as_deref().unwrap_or("?"))
            }
        );
    }
    println!("succeeded {}/{}", r.succeeded, r.total);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_error_that_prints_its_source_shows_it_once() {
        let os = std::io::Error::from(std::io::ErrorKind::NotFound);
        let shown = os.to_string();
        #[derive(Debug, thiserror::Error)]
        #[error("s.toml: cannot read: {source}")]
        struct Read {
            source: std::io::Error,
        }
        let e = anyhow::Error::new(Read { source: os }).context("loading the scene");
        assert_eq!(
            error_text(&e),
            format!("loading the scene: s.toml: cannot read: {shown}")
        );
        let plain = anyhow::anyhow!("inner").context("outer");
        assert_eq!(error_text(&plain), "outer: inner");
    }

    #[test]
    fn eye_cameras_must_stream_the_size_the_head_rig_models() {
        let rig = crate::render::rig::Rig::default_rig().expect("built in");
        assert!(eyes_match_rig(&rig, 4, 400, 400).is_ok());
        let e = eyes_match_rig(&rig, 2, 400, 400).unwrap_err();
        assert!(
            e.contains("2 listed") && e.contains("4 near-eye cameras"),
            "{e}"
        );
        let e = eyes_match_rig(&rig, 4, 192, 192).unwrap_err();
        assert!(
            e.contains("192x192") && e.contains("400x400") && e.contains("left_nasal"),
            "{e}"
        );
    }
}
