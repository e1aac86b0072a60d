//! Training GraspFormer: AdamW (the paper's learning rate of 1e-4 by default), the
//! mean-squared error of the quality map over every pixel and of the angle (cos 2θ, sin 2θ) and
//! width maps over the labelled grasp pixels ([`Losses`]), and augmentation by rotation, zoom
//! and a jittered crop around a labelled grasp.
//!
//! With `pretrain_shapes`, the first steps see synthetic bars ([`super::shapes`]) instead.
//!
//! The training images are those in neither validation split, so one model can be scored
//! honestly image-wise and object-wise. Checkpoints (weights, config and the run's JSON log)
//! are written every `checkpoint_every` steps through temporary files; `--resume` continues
//! from the last checkpoint's weights and step with the same stream of batches (AdamW's
//! moments restart).

use std::path::{Path, PathBuf};
use std::time::Instant;

use candle_core::{DType, Device, Tensor};
use candle_nn::{AdamW, Optimizer, ParamsAdamW, VarMap};
use serde::{Deserialize, Serialize};

use super::config::GraspFormerConfig;
use super::crop::{batch_of, input, targets, CropSpec};
use super::data::{Dataset, Sample};
use super::evaluate::{evaluate, EvalReport};
use super::graspformer::{config_path, save, GraspFormer, GraspMaps, ModelError};
use crate::rng::Rng;

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TrainOptions {
    pub steps: usize,
    pub batch: usize,
    pub size: usize,
    pub lr: f64,
    pub weight_decay: f64,
    /// Loss weights: quality, angle (cos and sin together), width.
    pub loss_weights: [f64; 3],
    pub checkpoint_every: usize,
    /// The learning rate rises linearly over this many steps.
    pub warmup_steps: usize,
    pub seed: u64,
    /// Validation images scored at each checkpoint (0: none).
    pub val_images: usize,
    /// The first this many steps train on synthetic bars ([`super::shapes`]) instead of
    /// the data's images.
    #[serde(default)]
    pub pretrain_shapes: usize,
    /// With `Some(min)`, the learning rate falls from `lr` to `min` along a half cosine
    /// over this run's steps (from where it started or resumed to `steps`); with `None`
    /// it stays at `lr`.
    #[serde(default)]
    pub cosine_to: Option<f64>,
}

impl Default for TrainOptions {
    fn default() -> Self {
        Self {
            steps: 3000,
            batch: 8,
            size: 224,
            lr: 1e-4,
            weight_decay: 0.01,
            loss_weights: [1.0, 1.0, 1.0],
            checkpoint_every: 100,
            warmup_steps: 100,
            seed: 0,
            val_images: 40,
            pretrain_shapes: 0,
            cosine_to: None,
        }
    }
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct LogRow {
    pub step: usize,
    pub loss: f64,
    pub loss_quality: f64,
    pub loss_angle: f64,
    pub loss_width: f64,
    pub images_per_s: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub val_top1: Option<f64>,
}

/// The JSON log beside the weights (`NAME.train.json`).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct TrainLog {
    pub data: PathBuf,
    pub config: GraspFormerConfig,
    pub options: TrainOptions,
    pub train_images: usize,
    pub step: usize,
    pub seconds: f64,
    /// Each run of the command (the first and every `--resume`): its first step and
    /// options.
    #[serde(default)]
    pub segments: Vec<Segment>,
    pub rows: Vec<LogRow>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Segment {
    pub from_step: usize,
    pub options: TrainOptions,
    /// The dataset and its training images in this run (absent in logs written before
    /// segments recorded them: the top-level `data` names only the last run's).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub data: Option<PathBuf>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub train_images: Option<usize>,
}

pub fn log_path(weights: &Path) -> PathBuf {
    weights.with_extension("train.json")
}

/// One augmented training example: the input and the four target maps, the zoom within
/// 15% of `scale`.
pub fn augmented(
    sample: &Sample,
    size: usize,
    scale: f64,
    rng: &mut Rng,
    kind: super::InputKind,
) -> (Vec<f32>, [Vec<f32>; 4]) {
    let anchor = &sample.pos[(rng.f64() * sample.pos.len() as f64) as usize];
    let spec = CropSpec {
        cx: anchor.x + rng.range(-40.0, 40.0),
        cy: anchor.y + rng.range(-40.0, 40.0),
        angle_rad: rng.range(-std::f64::consts::PI, std::f64::consts::PI),
        scale: scale * rng.range(0.85, 1.15),
        size,
    };
    let x = input(sample, &spec, kind);
    let t = targets(&spec.rects_in_crop(&sample.pos), size);
    (x, t)
}

/// The loss terms of predicted maps against targets.
pub struct Losses {
    /// Squared error of the quality map over every pixel.
    pub quality: Tensor,
    /// Squared error of cos 2θ and sin 2θ (summed) on the labelled grasp pixels: over every
    /// pixel their targets are mostly zero and the heads learn to predict nothing.
    pub angle: Tensor,
    /// Squared error of the width map on the grasp pixels.
    pub width: Tensor,
}

/// The loss terms of `maps` against the targets, each `(b, 1, H, W)`.
pub fn losses(
    maps: &GraspMaps,
    tq: &Tensor,
    tc: &Tensor,
    ts: &Tensor,
    tw: &Tensor,
) -> candle_core::Result<Losses> {
    let positives = tq.sum_all()?.to_scalar::<f32>()?.max(1.0) as f64;
    let on_grasps =
        |t: &Tensor| -> candle_core::Result<Tensor> { t.mul(tq)?.sum_all()? / positives };
    let sq = |a: &Tensor, t: &Tensor| (a - t)?.sqr();
    Ok(Losses {
        quality: sq(&maps.quality, tq)?.mean_all()?,
        angle: on_grasps(&(sq(&maps.cos2, tc)? + sq(&maps.sin2, ts)?)?)?,
        width: on_grasps(&sq(&maps.width, tw)?)?,
    })
}

/// The learning rate at `step` of a run that started (or resumed) at `start`: a linear
/// warm-up over `warmup_steps`, then `lr`, or with `cosine_to` a half cosine down to it
/// at `steps`.
pub fn learning_rate(opts: &TrainOptions, start: usize, step: usize) -> f64 {
    let done = step.saturating_sub(start);
    let warm = ((done + 1) as f64 / opts.warmup_steps.max(1) as f64).min(1.0);
    let lr = match opts.cosine_to {
        None => opts.lr,
        Some(min) => {
            let span = opts.steps.saturating_sub(start).max(1) as f64;
            let t = (done as f64 / span).min(1.0);
            min + (opts.lr - min) * 0.5 * (1.0 + (std::f64::consts::PI * t).cos())
        }
    };
    lr * warm
}

/// Trains and returns the final log. `progress` gets each log row as it is made.
pub fn train(
    data: &Path,
    config: &GraspFormerConfig,
    out: &Path,
    opts: &TrainOptions,
    resume: bool,
    dev: &Device,
    mut progress: impl FnMut(&LogRow, usize),
) -> anyhow::Result<TrainLog> {
    use anyhow::Context;
    anyhow::ensure!(!out.is_dir(), "--out {}: is a directory", out.display());
    let ds = Dataset::open(data)?;
    let held: std::collections::HashSet<&str> = ds
        .splits
        .image_val
        .iter()
        .chain(&ds.splits.object_val)
        .map(String::as_str)
        .collect();
    let train_entries: Vec<_> = ds
        .entries
        .iter()
        .filter(|e| !held.contains(e.name.as_str()))
        .collect();
    let val_entries: Vec<_> = ds
        .entries
        .iter()
        .filter(|e| {
            ds.splits.image_val.contains(&e.name) && !ds.splits.object_val.contains(&e.name)
        })
        .take(opts.val_images)
        .collect();
    anyhow::ensure!(
        !train_entries.is_empty(),
        "{}: no training images outside the validation splits",
        data.display()
    );
    let mut samples = Vec::with_capacity(train_entries.len());
    for e in &train_entries {
        let s = e.load()?;
        if !s.pos.is_empty() {
            samples.push(s);
        }
    }
    anyhow::ensure!(
        !samples.is_empty(),
        "{}: no training image has a grasp",
        data.display()
    );
    if !opts.size.is_multiple_of(config.size_multiple()) {
        anyhow::bail!(
            "--size {}: must be a multiple of {}",
            opts.size,
            config.size_multiple()
        );
    }

    let mut varmap = VarMap::new();
    let model = GraspFormer::init(config, &varmap, dev)?;
    let mut log = TrainLog {
        data: data.to_path_buf(),
        config: config.clone(),
        options: opts.clone(),
        train_images: samples.len(),
        step: 0,
        seconds: 0.0,
        segments: Vec::new(),
        rows: Vec::new(),
    };
    if resume {
        let lp = log_path(out);
        if out.exists() && lp.exists() {
            let mut saved = super::graspformer::load_config(out)?;
            // A resumed run may take other crops; the model records the last.
            saved.crop_px = config.crop_px;
            if &saved != config {
                let (a, b) = (serde_json::to_value(&saved)?, serde_json::to_value(config)?);
                let differ: Vec<String> = a
                    .as_object()
                    .into_iter()
                    .flatten()
                    .filter(|(k, v)| b.get(k.as_str()) != Some(v))
                    .map(|(k, v)| format!("{k} {v} there, {} asked", b[k.as_str()]))
                    .collect();
                anyhow::bail!(
                    "{}: the checkpoint's config ({}) differs from --config {}: {}",
                    config_path(out).display(),
                    saved.name,
                    config.name,
                    differ.join("; ")
                );
            }
            varmap.load(out).map_err(|e| ModelError::Corrupt {
                path: out.to_path_buf(),
                reason: e.to_string(),
            })?;
            let text = std::fs::read_to_string(&lp)
                .with_context(|| format!("reading {}", lp.display()))?;
            let old: TrainLog =
                serde_json::from_str(&text).with_context(|| format!("parsing {}", lp.display()))?;
            log.step = old.step;
            log.seconds = old.seconds;
            log.rows = old.rows;
            log.segments = old.segments;
            if log.segments.is_empty() {
                log.segments.push(Segment {
                    from_step: 0,
                    options: old.options,
                    data: Some(old.data),
                    train_images: Some(old.train_images),
                });
            }
            eprintln!("resuming {} at step {}", out.display(), log.step);
        } else if out.exists() {
            // Weights with no log are not a checkpoint of this command: starting afresh
            // would overwrite them.
            anyhow::bail!(
                "--resume: {} has no log {} beside it, so it is no checkpoint to resume; \
                 move it away, or train without --resume to overwrite it",
                out.display(),
                lp.display()
            );
        } else {
            eprintln!(
                "--resume: no checkpoint at {}, starting afresh",
                out.display()
            );
        }
    }
    log.segments.push(Segment {
        from_step: log.step,
        options: opts.clone(),
        data: Some(data.to_path_buf()),
        train_images: Some(samples.len()),
    });
    let mut opt = AdamW::new(
        varmap.all_vars(),
        ParamsAdamW {
            lr: opts.lr,
            weight_decay: opts.weight_decay,
            ..Default::default()
        },
    )?;
    let kind = config.input;
    let n = opts.size;
    let c = kind.channels();
    // The schedule runs over this run's steps: a resumed run's optimiser starts with
    // fresh moments, so it warms up again.
    let start = log.step;
    let mut window = (0.0, 0.0, 0.0, 0.0, 0usize, Instant::now());
    let started = Instant::now();
    let base_seconds = log.seconds;
    while log.step < opts.steps {
        let mut rng = Rng::derive(opts.seed, log.step as u64);
        let (xs, ts) = if log.step < opts.pretrain_shapes {
            super::shapes::batch(&mut rng, opts.batch, n, kind)
        } else {
            batch_of(opts.batch, || {
                let s = &samples[(rng.f64() * samples.len() as f64) as usize];
                augmented(s, n, config.input_scale, &mut rng, kind)
            })
        };
        let b = opts.batch;
        let x = Tensor::from_vec(xs, (b, c, n, n), dev)?;
        let [tq, tc, tsn, tw] = ts.map(|t| Tensor::from_vec(t, (b, 1, n, n), dev));
        let maps = model.forward_t(&x, true)?;
        let l = losses(&maps, &tq?, &tc?, &tsn?, &tw?)?;
        let [wq, wa, ww] = opts.loss_weights;
        let loss = ((&l.quality * wq)? + (&l.angle * wa)? + (&l.width * ww)?)?;
        opt.set_learning_rate(learning_rate(opts, start, log.step));
        opt.backward_step(&loss)?;
        log.step += 1;
        window.0 += loss.to_dtype(DType::F64)?.to_scalar::<f64>()?;
        window.1 += l.quality.to_dtype(DType::F64)?.to_scalar::<f64>()?;
        window.2 += l.angle.to_dtype(DType::F64)?.to_scalar::<f64>()?;
        window.3 += l.width.to_dtype(DType::F64)?.to_scalar::<f64>()?;
        window.4 += 1;
        let checkpoint =
            log.step.is_multiple_of(opts.checkpoint_every.max(1)) || log.step == opts.steps;
        if checkpoint || log.step.is_multiple_of(10) {
            let k = window.4 as f64;
            let mut row = LogRow {
                step: log.step,
                loss: window.0 / k,
                loss_quality: window.1 / k,
                loss_angle: window.2 / k,
                loss_width: window.3 / k,
                images_per_s: k * b as f64 / window.5.elapsed().as_secs_f64(),
                val_top1: None,
            };
            if checkpoint {
                if !val_entries.is_empty() {
                    let r: EvalReport = evaluate(&model, &val_entries, n, dev, |_, _, _| {})?;
                    row.val_top1 = Some(r.accuracy_top1);
                }
                log.seconds = base_seconds + started.elapsed().as_secs_f64();
                log.rows.push(row.clone());
                save(&varmap, config, out)?;
                crate::io::write_json(&log_path(out), &log)?;
            }
            progress(&row, opts.steps);
            window = (0.0, 0.0, 0.0, 0.0, 0, Instant::now());
        }
    }
    Ok(log)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grasp::config::InputKind;
    use crate::grasp::graspformer::WIDTH_SCALE_PX;

    /// A batch of depth images each holding one bar (36 x 8 pixels, 1 dm high) at a random
    /// orientation near the centre, and its targets: grasps close across the bar, on its
    /// middle half.
    fn bars(rng: &mut Rng, b: usize, n: usize) -> (Vec<f32>, [Vec<f32>; 4]) {
        let mut x = vec![0f32; b * n * n];
        let mut t: [Vec<f32>; 4] = std::array::from_fn(|_| vec![0f32; b * n * n]);
        for k in 0..b {
            let (cx, cy) = (
                n as f64 / 2.0 + rng.range(-6.0, 6.0),
                n as f64 / 2.0 + rng.range(-6.0, 6.0),
            );
            let phi = rng.range(0.0, std::f64::consts::PI);
            let (s, c) = phi.sin_cos();
            let theta = phi + std::f64::consts::FRAC_PI_2;
            for v in 0..n {
                for u in 0..n {
                    let (dx, dy) = (u as f64 + 0.5 - cx, v as f64 + 0.5 - cy);
                    let (along, across) = (c * dx + s * dy, -s * dx + c * dy);
                    if along.abs() > 18.0 || across.abs() > 4.0 {
                        continue;
                    }
                    let i = k * n * n + v * n + u;
                    x[i] = 1.0;
                    if along.abs() <= 9.0 {
                        t[0][i] = 1.0;
                        t[1][i] = (2.0 * theta).cos() as f32;
                        t[2][i] = (2.0 * theta).sin() as f32;
                        t[3][i] = 8.0 / WIDTH_SCALE_PX;
                    }
                }
            }
        }
        (x, t)
    }

    /// The schedule: a warm-up from the run's first step (a resumed run warms up again),
    /// a constant rate without `cosine_to`, and with it a half cosine from `lr` to the
    /// floor at the last step, over the resumed run's own steps.
    #[test]
    fn the_learning_rate_warms_up_and_falls_along_a_cosine() {
        let mut o = TrainOptions {
            steps: 1100,
            lr: 1e-3,
            warmup_steps: 100,
            ..Default::default()
        };
        assert!((learning_rate(&o, 0, 0) - 1e-5).abs() < 1e-12);
        assert!((learning_rate(&o, 0, 99) - 1e-3).abs() < 1e-12);
        assert_eq!(learning_rate(&o, 0, 1000), 1e-3);
        assert!((learning_rate(&o, 500, 500) - 1e-5).abs() < 1e-12);
        o.cosine_to = Some(1e-4);
        assert!((learning_rate(&o, 0, 0) - 1e-5).abs() < 1e-9);
        let mid = learning_rate(&o, 0, 550);
        assert!((mid - 5.5e-4).abs() < 1e-9, "{mid}");
        assert!((learning_rate(&o, 0, 1100) - 1e-4).abs() < 1e-12);
        // Resumed at 600: the cosine spans 600..1100, so its middle is at 850.
        assert!((learning_rate(&o, 600, 850) - 5.5e-4).abs() < 1e-9);
        assert!(learning_rate(&o, 600, 700) > learning_rate(&o, 0, 700));
    }

    /// The angle heads can learn orientation: a small model trained on bars brings the
    /// angle loss from 1 (the best constant, zero) well down. A broken backward pass, a
    /// scrambled pixel shuffle or heads that cannot leave the constant fail it.
    #[test]
    fn learns_the_orientation_of_bars() {
        const STEPS: usize = 200;
        const SEED: u64 = 11;
        let cfg = GraspFormerConfig {
            name: "toy".into(),
            input: InputKind::Depth,
            patch_size: 4,
            embed_dim: 16,
            depths: [1, 1, 1, 1],
            num_heads: [1, 1, 2, 2],
            window_size: 7,
            mlp_ratio: 2.0,
            decoder_dim: 16,
            head_dim: 4,
            input_scale: 1.0,
            decoder_norm: true,
            crop_px: None,
        };
        let dev = Device::Cpu;
        let varmap = VarMap::new();
        let model = GraspFormer::init(&cfg, &varmap, &dev).unwrap();
        // candle draws initial weights from an unseeded generator: redraw each matrix from
        // a seeded one at the spread its initialiser gave it, so the run is repeatable.
        let mut rng = Rng::new(SEED);
        let mut vars: Vec<_> = varmap.data().lock().unwrap().clone().into_iter().collect();
        vars.sort_by(|a, b| a.0.cmp(&b.0));
        for (_, var) in vars.iter().filter(|(_, v)| v.rank() >= 2) {
            let rms = var
                .sqr()
                .unwrap()
                .mean_all()
                .unwrap()
                .to_scalar::<f32>()
                .unwrap();
            let std = (rms as f64).sqrt();
            let w: Vec<f32> = (0..var.elem_count())
                .map(|_| (rng.normal() * std) as f32)
                .collect();
            var.set(&Tensor::from_vec(w, var.shape(), &dev).unwrap())
                .unwrap();
        }
        let mut opt = AdamW::new(
            varmap.all_vars(),
            ParamsAdamW {
                lr: 2e-3,
                ..Default::default()
            },
        )
        .unwrap();
        let (b, n) = (8, 64);
        let mut recent = Vec::new();
        let mut last = f32::NAN;
        let mean = |v: &[f32]| v.iter().sum::<f32>() / v.len() as f32;
        for step in 0..STEPS {
            let (x, t) = bars(&mut rng, b, n);
            let x = Tensor::from_vec(x, (b, 1, n, n), &dev).unwrap();
            let [tq, tc, ts, tw] = t.map(|t| Tensor::from_vec(t, (b, 1, n, n), &dev).unwrap());
            let maps = model.forward_t(&x, true).unwrap();
            let l = losses(&maps, &tq, &tc, &ts, &tw).unwrap();
            let loss = ((&l.quality + &l.angle).unwrap() + &l.width).unwrap();
            opt.backward_step(&loss).unwrap();
            recent.push(l.angle.to_scalar::<f32>().unwrap());
            if step % 25 == 24 {
                last = mean(&recent);
                eprintln!("step {}: angle loss {last:.3}", step + 1);
                recent.clear();
            }
        }
        // Seed 11 (two runs, which differ slightly: training is not bit-repeatable): 0.73 over
        // steps 26-50, 0.17-0.18 by step 100, 0.06-0.09 over the last 25. The plateau's
        // length depends on the weights: seed 5 stayed near 1 for 100 steps and was at 0.70
        // by step 200 (one run). With the pyramid at N(0, 0.02) and no norm, seed 11 stayed at 1
        // for all 200 steps; the real data's angle stays there far longer
        // (models/README.md).
        assert!(
            last < 0.5,
            "angle loss {last:.3} over the last 25 of {STEPS} steps"
        );
    }
}
