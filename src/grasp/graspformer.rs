//! GraspFormer (the paper's section III-B): a Swin backbone, a feature fusion pyramid that
//! concatenates the four stages' features at a common scale, and 1x1 heads for grasp
//! quality, cos 2θ, sin 2θ and opening width at the input resolution.
//!
//! The pyramid projects each stage to `decoder_dim` channels with a 1x1 convolution,
//! upsamples it (nearest) to a quarter of the input resolution, concatenates the four,
//! fuses them, and returns to the input resolution with a real pixel shuffle (the public
//! reference's patch expansion reshapes where a pixel shuffle was meant, which scrambles
//! the maps: a test here checks that a feature lands where it came from).

use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Module, Result, Tensor};
use candle_nn::{VarBuilder, VarMap};

use super::config::GraspFormerConfig;
use super::nn::{conv2d, gelu};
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

/// Concatenating feature pyramid with the pixel-shuffle return to full resolution.
#[derive(Debug, Clone)]
pub struct FusionPyramid {
    lateral: Vec<candle_nn::Conv2d>,
    fuse: candle_nn::Conv2d,
    refine: candle_nn::Conv2d,
    expand: candle_nn::Conv2d,
    upscale: usize,
}

impl FusionPyramid {
    pub fn new(cfg: &GraspFormerConfig, vb: VarBuilder) -> Result<Self> {
        let d = cfg.decoder_dim;
        let lateral = (0..4)
            .map(|i| conv2d(cfg.stage_dim(i), d, 1, 1, 0, vb.pp(format!("lateral.{i}"))))
            .collect::<Result<Vec<_>>>()?;
        Ok(Self {
            lateral,
            fuse: conv2d(4 * d, d, 1, 1, 0, vb.pp("fuse"))?,
            refine: conv2d(d, d, 3, 1, 1, vb.pp("refine"))?,
            expand: conv2d(
                d,
                cfg.head_dim * cfg.patch_size * cfg.patch_size,
                1,
                1,
                0,
                vb.pp("expand"),
            )?,
            upscale: cfg.patch_size,
        })
    }

    /// The stages' features -> `(b, head_dim, H, W)`.
    pub fn forward(&self, features: &[Tensor]) -> Result<Tensor> {
        let (_, _, h, w) = features[0].dims4()?;
        let mut scaled = Vec::with_capacity(4);
        for (f, lat) in features.iter().zip(&self.lateral) {
            let y = lat.forward(f)?;
            let (_, _, fh, fw) = y.dims4()?;
            scaled.push(if fh == h && fw == w {
                y
            } else {
                y.upsample_nearest2d(h, w)?
            });
        }
        let x = Tensor::cat(&scaled, 1)?;
        let x = gelu(&self.fuse.forward(&x)?)?;
        let x = gelu(&self.refine.forward(&x)?)?;
        let x = self.expand.forward(&x)?;
        gelu(&candle_nn::ops::pixel_shuffle(&x, self.upscale)?)
    }
}

/// The whole network.
#[derive(Debug, Clone)]
pub struct GraspFormer {
    pub config: GraspFormerConfig,
    backbone: SwinBackbone,
    pyramid: FusionPyramid,
    quality: candle_nn::Conv2d,
    cos2: candle_nn::Conv2d,
    sin2: candle_nn::Conv2d,
    width: candle_nn::Conv2d,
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
        let hd = config.head_dim;
        Ok(Self {
            config: config.clone(),
            backbone: SwinBackbone::new(config, vb.pp("backbone"))?,
            pyramid: FusionPyramid::new(config, vb.pp("pyramid"))?,
            quality: conv2d(hd, 1, 1, 1, 0, vb.pp("head.quality"))?,
            cos2: conv2d(hd, 1, 1, 1, 0, vb.pp("head.cos2"))?,
            sin2: conv2d(hd, 1, 1, 1, 0, vb.pp("head.sin2"))?,
            width: conv2d(hd, 1, 1, 1, 0, vb.pp("head.width"))?,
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
        if dims[2] == 0 || dims[3] == 0 || dims[2] % m != 0 || dims[3] % m != 0 {
            return Err(bad(format!(
                "height and width must be positive multiples of {m}"
            )));
        }
        Ok(())
    }

    /// Runs the network; `train` selects the differentiable normalisations.
    pub fn forward_t(&self, x: &Tensor, train: bool) -> Result<GraspMaps> {
        let features = self.backbone.forward_t(x, train)?;
        let y = self.pyramid.forward(&features)?;
        Ok(GraspMaps {
            quality: candle_nn::ops::sigmoid(&self.quality.forward(&y)?)?,
            cos2: self.cos2.forward(&y)?,
            sin2: self.sin2.forward(&y)?,
            width: candle_nn::ops::sigmoid(&self.width.forward(&y)?)?,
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
    let make =
        "gazegrasp grasp-dataset --out data/grasp && gazegrasp train --data data/grasp".to_string();
    if !weights.exists() {
        return Err(ModelError::Missing {
            path: weights.to_path_buf(),
            make,
        });
    }
    let cpath = config_path(weights);
    let text = std::fs::read_to_string(&cpath).map_err(|e| ModelError::Missing {
        path: cpath.clone(),
        make: format!("{make} (reading it failed: {e})"),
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
    let tmp = path.with_extension("safetensors.tmp");
    varmap.save(&tmp).map_err(|e| werr(&tmp, e.to_string()))?;
    std::fs::rename(&tmp, path).map_err(|e| werr(path, e.to_string()))?;
    let json = serde_json::to_string_pretty(config).map_err(|e| werr(path, e.to_string()))?;
    crate::io::write_atomic(&config_path(path), json.as_bytes())
        .map_err(|e| werr(&config_path(path), e.to_string()))?;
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
                assert_eq!(t.dims(), &[1, cfg.stage_dim(i), s, s], "{name} stage {i}");
            }
            if name == "compact" {
                let maps = m.predict(&x).unwrap();
                for t in [&maps.quality, &maps.cos2, &maps.sin2, &maps.width] {
                    assert_eq!(t.dims(), &[1, 1, 224, 224]);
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
        // Channel k*16 + r*4 + c of a quarter-resolution cell goes to sub-pixel (r, c).
        let dev = Device::Cpu;
        let mut v = vec![0f32; 16 * 2 * 2];
        // cell (1, 0), sub-pixel (2, 3) -> full-res pixel (4 + 2, 0 + 3)
        v[(2 * 4 + 3) * 4 + 2] = 1.0;
        let x = Tensor::from_vec(v, (1, 16, 2, 2), &dev).unwrap();
        let y = candle_nn::ops::pixel_shuffle(&x, 4).unwrap();
        let y = y.get(0).unwrap().get(0).unwrap().to_vec2::<f32>().unwrap();
        for (r, row) in y.iter().enumerate() {
            for (c, &val) in row.iter().enumerate() {
                assert_eq!(val, if (r, c) == (6, 3) { 1.0 } else { 0.0 }, "({r}, {c})");
            }
        }
    }
}
