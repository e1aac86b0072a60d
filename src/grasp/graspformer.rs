//! GraspFormer (the paper's section III-B): a Swin backbone, a feature fusion pyramid that
//! concatenates the four stages' features at a common scale, and 1x1 heads for grasp
//! quality, cos 2θ, sin 2θ and opening width at the input resolution.
//!
//! The pyramid projects each stage to `decoder_dim` channels with a 1x1 convolution,
//! upsamples it (nearest) to a quarter of the input resolution, concatenates the four and
//! fuses them. Each head is a 1x1 convolution that gives, per quarter-resolution cell, the
//! 4x4 input-resolution pixels it covers; a real pixel shuffle puts them in place (the
//! public reference's patch expansion reshapes where a pixel shuffle was meant, which
//! scrambles the maps: a test here checks that a value lands where it belongs). Doing the
//! heads before the shuffle keeps every full-resolution tensor down to four channels.

use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Result, Tensor};
use candle_nn::{VarBuilder, VarMap};

use super::config::GraspFormerConfig;
use super::nn::{linear_scaled, linear_with_bias, LayerNorm, Linear};
use super::swin::SwinBackbone;

/// The maps the heads predict, each `(b, 1, H, W)`.
#[derive(Debug, Clone)]
pub struct GraspMaps {
    /// Grasp quality in [0, 1].
    pub quality: Tensor,
    pub cos2: Tensor,
    pub sin2: Tensor,
    /// Opening width divided by [`WIDTH_SCALE_PX`], in [0, 1].
    pub width: Tensor,
}

/// The width maps are in units of this many pixels, in training targets and decoding alike.
pub const WIDTH_SCALE_PX: f32 = 150.0;

/// Concatenating feature pyramid, channels last.
#[derive(Debug, Clone)]
pub struct FusionPyramid {
    lateral: Vec<Linear>,
    fuse: Linear,
    refine: Linear,
    norm: Option<LayerNorm>,
}

/// Nearest-neighbour upsampling of `(b, h, w, c)` by an integer factor, as products with
/// constant 0/1 matrices along each axis (their backward pass is a product too; a
/// broadcast's would be a strided sum, slow on candle's CPU backend).
pub fn upsample_nearest_cl(x: &Tensor, s: usize) -> Result<Tensor> {
    if s == 1 {
        return Ok(x.clone());
    }
    let (b, h, w, c) = x.dims4()?;
    let repeat = |n: usize| -> Result<Tensor> {
        let mut m = vec![0f32; n * s * n];
        for i in 0..n * s {
            m[i * n + i / s] = 1.0;
        }
        Tensor::from_vec(m, (n * s, n), x.device())
    };
    // Along w: (b*h, w, c) -> (b*h, w*s, c).
    let y = repeat(w)?
        .broadcast_left(b * h)?
        .matmul(&x.reshape((b * h, w, c))?)?;
    // Along h: (b, h, w*s*c) -> (b, h*s, w*s*c).
    let y = repeat(h)?
        .broadcast_left(b)?
        .matmul(&y.reshape((b, h, w * s * c))?)?;
    y.reshape((b, h * s, w * s, c))
}

/// Pixel shuffle of channels-last `(b, h, w, k * s * s)` to channels-first `(b, k, h*s, w*s)`:
/// channel `k * s*s + r * s + c` of cell `(y, x)` goes to pixel `(y*s + r, x*s + c)` of map `k`.
pub fn pixel_shuffle_cl(x: &Tensor, s: usize) -> Result<Tensor> {
    let (b, h, w, ch) = x.dims4()?;
    let k = ch / (s * s);
    x.reshape((b, h, w, k, s, s))?
        .permute((0, 3, 1, 4, 2, 5))?
        .contiguous()?
        .reshape((b, k, h * s, w * s))
}

impl FusionPyramid {
    pub fn new(cfg: &GraspFormerConfig, vb: VarBuilder) -> Result<Self> {
        let d = cfg.decoder_dim;
        let lateral = (0..4)
            .map(|i| linear_scaled(cfg.stage_dim(i), d, vb.pp(format!("lateral.{i}"))))
            .collect::<Result<Vec<_>>>()?;
        Ok(Self {
            lateral,
            fuse: linear_scaled(4 * d, d, vb.pp("fuse"))?,
            refine: linear_scaled(d, d, vb.pp("refine"))?,
            norm: cfg
                .decoder_norm
                .then(|| LayerNorm::new(d, vb.pp("norm")))
                .transpose()?,
        })
    }

    /// The stages' features (channels last) -> `(b, H/4, W/4, decoder_dim)`.
    pub fn forward(&self, features: &[Tensor], train: bool) -> Result<Tensor> {
        let (_, h, w, _) = features[0].dims4()?;
        let mut scaled = Vec::with_capacity(4);
        for (f, lat) in features.iter().zip(&self.lateral) {
            let y = lat.forward_t(f, train)?;
            let (_, fh, fw, _) = y.dims4()?;
            // Stages padded to an odd size are cropped after upsampling.
            let s = h.div_ceil(fh).max(w.div_ceil(fw));
            let y = upsample_nearest_cl(&y, s)?;
            scaled.push(y.narrow(1, 0, h)?.narrow(2, 0, w)?);
        }
        let x = Tensor::cat(&scaled, 3)?;
        let x = self.fuse.forward_gelu(&x, train)?;
        let x = self.refine.forward_gelu(&x, train)?;
        match &self.norm {
            Some(n) => n.forward_t(&x, train),
            None => Ok(x),
        }
    }
}

/// The whole network.
#[derive(Debug, Clone)]
pub struct GraspFormer {
    pub config: GraspFormerConfig,
    backbone: SwinBackbone,
    pyramid: FusionPyramid,
    head_hidden: Linear,
    /// The four 1x1 heads: quality, cos 2θ, sin 2θ, width, each as `patch_size^2`
    /// sub-pixels. Quality starts near the share of pixels that are grasps (a bias of -3
    /// before the sigmoid) and width, scored on grasp pixels only, mid-range (0.5, 75 px),
    /// so training does not spend its first thousands of steps walking the biases: AdamW
    /// moves a bias by about the learning rate a step.
    heads: [Linear; 4],
    upscale: usize,
}

/// Why a model could not be made, loaded or run.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ModelError {
    #[error("no model weights at {path}: make them with `{make}`")]
    Missing { path: PathBuf, make: String },
    #[error("{path}: {reason}")]
    Corrupt { path: PathBuf, reason: String },
    #[error("{path}: the weights do not match the config ({reason})")]
    Mismatch { path: PathBuf, reason: String },
    #[error("model config: {0}")]
    Config(String),
    #[error("input {what}: {reason}")]
    Input { what: String, reason: String },
    #[error("writing {path}: {reason}")]
    Write { path: PathBuf, reason: String },
    #[error(transparent)]
    Candle(#[from] candle_core::Error),
}

impl GraspFormer {
    pub fn new(config: &GraspFormerConfig, vb: VarBuilder) -> Result<Self> {
        let (d, hd, p) = (config.decoder_dim, config.head_dim, config.patch_size);
        Ok(Self {
            config: config.clone(),
            backbone: SwinBackbone::new(config, vb.pp("backbone"))?,
            pyramid: FusionPyramid::new(config, vb.pp("pyramid"))?,
            head_hidden: linear_scaled(d, hd * 4, vb.pp("head.hidden"))?,
            heads: [
                linear_with_bias(hd * 4, p * p, Some(-3.0), vb.pp("head.quality"))?,
                linear_with_bias(hd * 4, p * p, Some(0.0), vb.pp("head.cos2"))?,
                linear_with_bias(hd * 4, p * p, Some(0.0), vb.pp("head.sin2"))?,
                linear_with_bias(hd * 4, p * p, Some(0.0), vb.pp("head.width"))?,
            ],
            upscale: p,
        })
    }

    /// A freshly initialised model whose parameters live in `varmap` (for training).
    pub fn init(
        config: &GraspFormerConfig,
        varmap: &VarMap,
        dev: &Device,
    ) -> std::result::Result<Self, ModelError> {
        config.validate().map_err(ModelError::Config)?;
        Ok(Self::new(
            config,
            VarBuilder::from_varmap(varmap, DType::F32, dev),
        )?)
    }

    /// Checks an input batch `(b, channels, H, W)` before running it.
    pub fn check_input(&self, x: &Tensor) -> std::result::Result<(), ModelError> {
        let dims = x.dims();
        let bad = |reason: String| ModelError::Input {
            what: format!("tensor of shape {dims:?}"),
            reason,
        };
        if dims.len() != 4 {
            return Err(bad("expected (batch, channels, height, width)".into()));
        }
        let want = self.config.input.channels();
        if dims[1] != want {
            return Err(bad(format!(
                "the {} model ({} input) takes {want} channels, not {}",
                self.config.name,
                self.config.input.name(),
                dims[1]
            )));
        }
        let m = self.config.size_multiple();
        if dims[2] == 0 || dims[3] == 0 || !dims[2].is_multiple_of(m) || !dims[3].is_multiple_of(m)
        {
            return Err(bad(format!(
                "height and width must be positive multiples of {m}"
            )));
        }
        Ok(())
    }

    /// Runs the network; `train` selects the differentiable normalisations.
    pub fn forward_t(&self, x: &Tensor, train: bool) -> Result<GraspMaps> {
        let features = self.backbone.forward_t(x, train)?;
        let y = self.pyramid.forward(&features, train)?;
        let y = self.head_hidden.forward_gelu(&y, train)?;
        let outs = self
            .heads
            .iter()
            .map(|h| h.forward_t(&y, train))
            .collect::<Result<Vec<_>>>()?;
        let maps = pixel_shuffle_cl(&Tensor::cat(&outs, 3)?, self.upscale)?;
        Ok(GraspMaps {
            quality: candle_nn::ops::sigmoid(&maps.narrow(1, 0, 1)?)?,
            cos2: maps.narrow(1, 1, 1)?,
            sin2: maps.narrow(1, 2, 1)?,
            width: candle_nn::ops::sigmoid(&maps.narrow(1, 3, 1)?)?,
        })
    }

    /// Inference on a checked input.
    pub fn predict(&self, x: &Tensor) -> std::result::Result<GraspMaps, ModelError> {
        self.check_input(x)?;
        Ok(self.forward_t(x, false)?)
    }

    /// The stage features (for the shape tests and for inspection).
    pub fn features(&self, x: &Tensor) -> Result<Vec<Tensor>> {
        self.backbone.forward_t(x, false)
    }

    /// Loads `path` (safetensors) and its config `path` with the extension `.json`.
    pub fn load(path: &Path, dev: &Device) -> std::result::Result<Self, ModelError> {
        let config = load_config(path)?;
        let tensors =
            candle_core::safetensors::load(path, dev).map_err(|e| ModelError::Corrupt {
                path: path.to_path_buf(),
                reason: format!("not a readable safetensors file: {e}"),
            })?;
        let vm = VarMap::new();
        // Build once on a fresh map to learn the names and shapes the config needs.
        let _probe = Self::init(&config, &vm, dev)?;
        let want = vm
            .data()
            .lock()
            .map_err(|_| ModelError::Config("poisoned".into()))?
            .clone();
        for (name, var) in &want {
            match tensors.get(name) {
                None => {
                    return Err(ModelError::Mismatch {
                        path: path.to_path_buf(),
                        reason: format!("tensor `{name}` is missing"),
                    })
                }
                Some(t) if t.dims() != var.dims() => {
                    return Err(ModelError::Mismatch {
                        path: path.to_path_buf(),
                        reason: format!(
                            "tensor `{name}` has shape {:?}, the config needs {:?}",
                            t.dims(),
                            var.dims()
                        ),
                    })
                }
                Some(_) => {}
            }
        }
        if let Some(extra) = tensors.keys().find(|k| !want.contains_key(*k)) {
            return Err(ModelError::Mismatch {
                path: path.to_path_buf(),
                reason: format!("tensor `{extra}` is not part of the {} config", config.name),
            });
        }
        let tensors = tensors
            .into_iter()
            .map(|(k, v)| Ok((k, v.to_dtype(DType::F32)?)))
            .collect::<Result<std::collections::HashMap<_, _>>>()?;
        let vb = VarBuilder::from_tensors(tensors, DType::F32, dev);
        Ok(Self::new(&config, vb)?)
    }
}

/// The JSON config stored beside a weights file.
pub fn config_path(weights: &Path) -> PathBuf {
    weights.with_extension("json")
}

/// Reads the config beside `weights`.
pub fn load_config(weights: &Path) -> std::result::Result<GraspFormerConfig, ModelError> {
    let make = format!(
        "gazegrasp grasp-dataset --out NEW_FOLDER && gazegrasp train --data NEW_FOLDER --out {}",
        weights.display()
    );
    if !weights.exists() {
        return Err(ModelError::Missing {
            path: weights.to_path_buf(),
            make,
        });
    }
    let cpath = config_path(weights);
    let text = std::fs::read_to_string(&cpath).map_err(|e| ModelError::Corrupt {
        path: cpath.clone(),
        reason: format!(
            "the config beside {} cannot be read ({e}); weights come with their NAME.json",
            weights.display()
        ),
    })?;
    let config: GraspFormerConfig =
        serde_json::from_str(&text).map_err(|e| ModelError::Corrupt {
            path: cpath.clone(),
            reason: e.to_string(),
        })?;
    config
        .validate()
        .map_err(|e| ModelError::Config(format!("{}: {e}", cpath.display())))?;
    Ok(config)
}

/// Writes the weights in `varmap` and the config beside them, each through a temporary
/// file and a rename.
pub fn save(
    varmap: &VarMap,
    config: &GraspFormerConfig,
    path: &Path,
) -> std::result::Result<(), ModelError> {
    let werr = |p: &Path, e: String| ModelError::Write {
        path: p.to_path_buf(),
        reason: e,
    };
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).map_err(|e| werr(dir, e.to_string()))?;
    }
    if path.is_dir() {
        return Err(werr(path, "is a directory".into()));
    }
    let tmp = path.with_extension("safetensors.tmp");
    let saved = varmap
        .save(&tmp)
        .map_err(|e| werr(&tmp, e.to_string()))
        .and_then(|_| std::fs::rename(&tmp, path).map_err(|e| werr(path, e.to_string())));
    if saved.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    saved?;
    let json = serde_json::to_string_pretty(config).map_err(|e| werr(path, e.to_string()))?;
    crate::io::write_atomic(&config_path(path), json.as_bytes())
        .map_err(|e| werr(&config_path(path), e.to_string()))?;
    // safetensors writes through a private temporary file (mode 0600 on Unix): give
    // the weights the mode the config got from a plain create, the umask's.
    let mode = std::fs::metadata(config_path(path)).map(|m| m.permissions());
    if let Ok(mode) = mode {
        std::fs::set_permissions(path, mode).map_err(|e| werr(path, e.to_string()))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grasp::config::InputKind;

    #[test]
    fn pyramid_and_heads_shapes_for_every_config() {
        let dev = Device::Cpu;
        for name in GraspFormerConfig::PRESETS {
            let cfg = GraspFormerConfig::preset(name, InputKind::Rgbd).unwrap();
            let vm = VarMap::new();
            let m = GraspFormer::init(&cfg, &vm, &dev).unwrap();
            let x = Tensor::randn(0f32, 1.0, (1, 4, 224, 224), &dev).unwrap();
            let f = m.features(&x).unwrap();
            for (i, t) in f.iter().enumerate() {
                let s = 56 >> i;
                assert_eq!(t.dims(), &[1, s, s, cfg.stage_dim(i)], "{name} stage {i}");
            }
            let maps = m.predict(&x).unwrap();
            for t in [&maps.quality, &maps.cos2, &maps.sin2, &maps.width] {
                assert_eq!(t.dims(), &[1, 1, 224, 224], "{name}");
            }
            let q = maps
                .quality
                .flatten_all()
                .unwrap()
                .to_vec1::<f32>()
                .unwrap();
            assert!(q.iter().all(|v| (0.0..=1.0).contains(v)));
        }
    }

    /// The fused candle-nn normalisations have no backward; in training mode every
    /// parameter must receive a non-zero gradient.
    #[test]
    fn every_parameter_receives_a_gradient() {
        let dev = Device::Cpu;
        let cfg = GraspFormerConfig::preset("compact", InputKind::Rgbd).unwrap();
        let vm = VarMap::new();
        let m = GraspFormer::init(&cfg, &vm, &dev).unwrap();
        // 64x64 also exercises padding (16 tokens per side with window 7) and stages
        // smaller than the window.
        let x = Tensor::randn(0f32, 1.0, (2, 4, 64, 64), &dev).unwrap();
        let maps = m.forward_t(&x, true).unwrap();
        let target = Tensor::randn(0f32, 1.0, (2, 1, 64, 64), &dev).unwrap();
        let mut loss = Tensor::zeros((), DType::F32, &dev).unwrap();
        for t in [&maps.quality, &maps.cos2, &maps.sin2, &maps.width] {
            loss = (loss + (t - &target).unwrap().sqr().unwrap().mean_all().unwrap()).unwrap();
        }
        let grads = loss.backward().unwrap();
        let data = vm.data().lock().unwrap();
        assert!(data.len() > 100, "{} parameters", data.len());
        for (name, var) in data.iter() {
            let g = grads
                .get(var.as_tensor())
                .unwrap_or_else(|| panic!("{name} has no gradient"));
            let n = g
                .sqr()
                .unwrap()
                .sum_all()
                .unwrap()
                .to_scalar::<f32>()
                .unwrap();
            assert!(n > 0.0 && n.is_finite(), "{name}: gradient norm {n}");
        }
        // Training and inference modes compute the same function.
        let a = m.forward_t(&x, false).unwrap().quality;
        let d = (a - &maps.quality)
            .unwrap()
            .abs()
            .unwrap()
            .max_all()
            .unwrap();
        assert!(d.to_scalar::<f32>().unwrap() < 1e-4);
    }

    #[test]
    fn pixel_shuffle_keeps_features_in_place() {
        // Channel k*16 + r*4 + c of a quarter-resolution cell goes to sub-pixel (r, c) of
        // map k; a reshape in its place would move it elsewhere.
        let dev = Device::Cpu;
        let (h, w) = (2, 3);
        let mut v = vec![0f32; h * w * 64];
        // map 2, cell (1, 0), sub-pixel (2, 3) -> pixel (4 + 2, 0 + 3)
        v[w * 64 + 2 * 16 + 2 * 4 + 3] = 1.0;
        let x = Tensor::from_vec(v, (1, h, w, 64), &dev).unwrap();
        let y = pixel_shuffle_cl(&x, 4).unwrap();
        assert_eq!(y.dims(), &[1, 4, 8, 12]);
        let y = y.get(0).unwrap().to_vec3::<f32>().unwrap();
        for (k, map) in y.iter().enumerate() {
            for (r, row) in map.iter().enumerate() {
                for (c, &val) in row.iter().enumerate() {
                    let want = if (k, r, c) == (2, 6, 3) { 1.0 } else { 0.0 };
                    assert_eq!(val, want, "map {k} ({r}, {c})");
                }
            }
        }
    }

    #[test]
    fn nearest_upsampling_repeats_cells() {
        let dev = Device::Cpu;
        let x = Tensor::from_vec(vec![1f32, 2.0, 3.0, 4.0], (1, 2, 2, 1), &dev).unwrap();
        let y = upsample_nearest_cl(&x, 2)
            .unwrap()
            .squeeze(3)
            .unwrap()
            .get(0)
            .unwrap();
        let y = y.to_vec2::<f32>().unwrap();
        assert_eq!(y[0], vec![1.0, 1.0, 2.0, 2.0]);
        assert_eq!(y[3], vec![3.0, 3.0, 4.0, 4.0]);
    }
}
