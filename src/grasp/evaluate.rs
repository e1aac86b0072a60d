//! The rectangle metric over a validation set: every validation image is scored, once,
//! without augmentation. The crop is centred on the image's first labelled rectangle
//! (its target object: the twin's writer lists the target's grasps first, and Cornell has
//! one object per image); the model's best grasp (top-1) and best five (top-5) are mapped
//! back to the image and compared with every labelled rectangle of the image.

use std::collections::BTreeMap;

use candle_core::{Device, Tensor};
use serde::Serialize;

use super::crop::{input, CropSpec};
use super::data::{DataError, Entry, Sample};
use super::decode::{decode, DecodeConfig, Detection, MapSet};
use super::graspformer::{GraspFormer, GraspMaps, ModelError};

#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct EvalReport {
    pub accuracy_top1: f64,
    pub accuracy_top5: f64,
    pub images: usize,
    /// Images without a labelled grasp (not scored).
    pub skipped: usize,
    pub ms_per_image: f64,
    /// The crops' side (pixels).
    pub crop_px: usize,
    /// The same figures for each entry's `object` (the image's target, for the twin's data).
    pub by_object: BTreeMap<String, ObjectScore>,
}

#[derive(Debug, Clone, Default, Serialize, PartialEq)]
pub struct ObjectScore {
    pub accuracy_top1: f64,
    pub accuracy_top5: f64,
    pub images: usize,
    /// Its images without a labelled grasp (not scored).
    pub skipped: usize,
}

#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error(transparent)]
    Data(#[from] DataError),
    #[error(transparent)]
    Model(#[from] ModelError),
}

/// The maps of batch item `b` as plain vectors.
pub fn map_set(maps: &GraspMaps, b: usize) -> candle_core::Result<MapSet> {
    let get =
        |t: &Tensor| -> candle_core::Result<Vec<f32>> { t.get(b)?.flatten_all()?.to_vec1::<f32>() };
    let (_, _, h, w) = maps.quality.dims4()?;
    Ok(MapSet {
        h,
        w,
        quality: get(&maps.quality)?,
        cos2: get(&maps.cos2)?,
        sin2: get(&maps.sin2)?,
        width: get(&maps.width)?,
    })
}

/// Runs the model on one crop and returns detections in source-image pixels.
pub fn detect(
    model: &GraspFormer,
    sample: &Sample,
    spec: &CropSpec,
    decode_cfg: &DecodeConfig,
    k: usize,
    dev: &Device,
) -> Result<Vec<Detection>, ModelError> {
    let kind = model.config.input;
    let x = Tensor::from_vec(
        input(sample, spec, kind),
        (1, kind.channels(), spec.size, spec.size),
        dev,
    )?;
    let maps = model.predict(&x)?;
    let set = map_set(&maps, 0)?;
    Ok(decode(&set, decode_cfg, k)
        .into_iter()
        .map(|d| Detection {
            rect: spec.rect_to_source(&d.rect),
            quality: d.quality,
        })
        .collect())
}

/// The validation crop of a sample, at the model's `scale`.
pub fn val_crop(sample: &Sample, size: usize, scale: f64) -> Option<CropSpec> {
    sample
        .pos
        .first()
        .map(|r| CropSpec::centred(r.x.round(), r.y.round(), size).zoomed(scale))
}

pub fn evaluate(
    model: &GraspFormer,
    entries: &[&Entry],
    size: usize,
    dev: &Device,
    mut progress: impl FnMut(usize, usize, f64),
) -> Result<EvalReport, EvalError> {
    let cfg = DecodeConfig::default();
    let (mut top1, mut top5, mut n, mut skipped) = (0usize, 0usize, 0usize, 0usize);
    // Per object: top-1 hits, top-5 hits, images scored, images skipped.
    let mut per: BTreeMap<String, [usize; 4]> = BTreeMap::new();
    let mut secs = 0.0;
    for (i, e) in entries.iter().enumerate() {
        let s = e.load()?;
        let o = per.entry(e.object.clone()).or_default();
        let Some(spec) = val_crop(&s, size, model.config.input_scale) else {
            skipped += 1;
            o[3] += 1;
            continue;
        };
        let t = std::time::Instant::now();
        let dets = detect(model, &s, &spec, &cfg, 5, dev)?;
        secs += t.elapsed().as_secs_f64();
        let hit1 = dets.first().is_some_and(|d| d.rect.matches_any(&s.pos));
        let hit5 = dets.iter().any(|d| d.rect.matches_any(&s.pos));
        o[0] += hit1 as usize;
        o[1] += hit5 as usize;
        o[2] += 1;
        n += 1;
        top1 += hit1 as usize;
        top5 += hit5 as usize;
        progress(i + 1, entries.len(), top1 as f64 / n as f64);
    }
    let frac = |k: usize, n: usize| if n == 0 { 0.0 } else { k as f64 / n as f64 };
    Ok(EvalReport {
        accuracy_top1: frac(top1, n),
        accuracy_top5: frac(top5, n),
        images: n,
        skipped,
        ms_per_image: if n == 0 { 0.0 } else { 1e3 * secs / n as f64 },
        crop_px: size,
        by_object: per
            .into_iter()
            .map(|(k, [t1, t5, m, skipped])| {
                let score = ObjectScore {
                    accuracy_top1: frac(t1, m),
                    accuracy_top5: frac(t5, m),
                    images: m,
                    skipped,
                };
                (k, score)
            })
            .collect(),
    })
}
