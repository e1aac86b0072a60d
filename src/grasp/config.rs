//! GraspFormer configurations: the Swin widths and depths of the paper's latency table
//! (Swin-T, -S, -B, after Liu et al. 2021), `compact`, the size of the public transformer
//! grasp detector (embed 48, depths 2-2-2-2, heads 1-2-4-8), and `nano` (embed 16, one block
//! a stage), which learns the angle on the twin's images where the larger ones have not yet.

use serde::{Deserialize, Serialize};

/// Which channels the network reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum InputKind {
    /// One channel: depth, centred on the crop's median.
    Depth,
    /// Three channels: colour.
    Rgb,
    /// Four channels: depth then colour.
    Rgbd,
}

impl InputKind {
    pub fn channels(self) -> usize {
        match self {
            InputKind::Depth => 1,
            InputKind::Rgb => 3,
            InputKind::Rgbd => 4,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            InputKind::Depth => "depth",
            InputKind::Rgb => "rgb",
            InputKind::Rgbd => "rgbd",
        }
    }

    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "depth" | "d" => Some(InputKind::Depth),
            "rgb" => Some(InputKind::Rgb),
            "rgbd" => Some(InputKind::Rgbd),
            _ => None,
        }
    }

    pub const ALL: [InputKind; 3] = [InputKind::Depth, InputKind::Rgb, InputKind::Rgbd];
}

/// The network's hyper-parameters. Stored beside the weights as JSON.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GraspFormerConfig {
    /// Preset name (`compact`, `tiny`, `small`, `base`) or a user's own.
    pub name: String,
    pub input: InputKind,
    /// Side of the square patches of the first embedding.
    pub patch_size: usize,
    /// Channels after the patch embedding; stage `i` has `embed_dim * 2^i`.
    pub embed_dim: usize,
    /// Swin blocks per stage (each pair is one W-MSA and one SW-MSA block).
    pub depths: [usize; 4],
    /// Attention heads per stage.
    pub num_heads: [usize; 4],
    /// Side of the attention windows, in tokens.
    pub window_size: usize,
    /// Hidden width of each block's MLP, as a multiple of its channels.
    pub mlp_ratio: f64,
    /// Channels of the feature fusion pyramid.
    pub decoder_dim: usize,
    /// The heads' hidden 1x1 layer has `4 * head_dim` channels.
    pub head_dim: usize,
    /// Crop pixels per image pixel: the zoom the model was trained at, and so the zoom its
    /// input is taken at (0.5: a 224-pixel input covers 448 image pixels).
    #[serde(default = "unit_scale")]
    pub input_scale: f64,
    /// A LayerNorm on the fusion pyramid's output, so the heads see features of unit scale
    /// from the first step (models trained before it have none).
    #[serde(default)]
    pub decoder_norm: bool,
    /// Side of the square crops the model was trained on (pixels), and so the side the
    /// pipeline and `grasp-eval` crop at; `None` in models from before it was recorded,
    /// which take the pipeline's `crop_px` (224).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub crop_px: Option<usize>,
}

fn unit_scale() -> f64 {
    1.0
}

impl GraspFormerConfig {
    pub const PRESETS: [&'static str; 5] = ["nano", "compact", "tiny", "small", "base"];

    /// The named preset for an input kind, or `None` for an unknown name.
    pub fn preset(name: &str, input: InputKind) -> Option<Self> {
        let (embed_dim, depths, num_heads, mlp_ratio, decoder_dim, head_dim) = match name {
            // The network of the bars test, small enough to train in minutes on two cores.
            "nano" => (16, [1, 1, 1, 1], [1, 1, 2, 2], 2.0, 16, 4),
            "compact" => (48, [2, 2, 2, 2], [1, 2, 4, 8], 4.0, 48, 16),
            "tiny" => (96, [2, 2, 6, 2], [3, 6, 12, 24], 4.0, 64, 16),
            "small" => (96, [2, 2, 18, 2], [3, 6, 12, 24], 4.0, 64, 16),
            "base" => (128, [2, 2, 18, 2], [4, 8, 16, 32], 4.0, 96, 16),
            _ => return None,
        };
        Some(Self {
            name: name.to_string(),
            input,
            patch_size: 4,
            embed_dim,
            depths,
            num_heads,
            window_size: 7,
            mlp_ratio,
            decoder_dim,
            head_dim,
            input_scale: 1.0,
            decoder_norm: true,
            crop_px: None,
        })
    }

    /// Channels of stage `i`'s output.
    pub fn stage_dim(&self, i: usize) -> usize {
        self.embed_dim << i
    }

    /// The input side must be a multiple of this (the patch size times the three merges).
    pub fn size_multiple(&self) -> usize {
        self.patch_size * 8
    }

    /// Checks the numbers fit together; the message names the field.
    pub fn validate(&self) -> Result<(), String> {
        if self.patch_size == 0 || self.embed_dim == 0 || self.window_size == 0 {
            return Err("patch_size, embed_dim and window_size must be positive".into());
        }
        // Bounds well above the largest preset (Swin-B), so that a mistyped size is an
        // error here and not an allocation of gigabytes when the network is built.
        for (field, value, max) in [
            ("patch_size", self.patch_size, 32),
            ("embed_dim", self.embed_dim, 512),
            ("window_size", self.window_size, 32),
            ("decoder_dim", self.decoder_dim, 1024),
            ("head_dim", self.head_dim, 256),
        ] {
            if value > max {
                return Err(format!("{field} {value} is over {max}"));
            }
        }
        for i in 0..4 {
            if self.depths[i] > 64 || self.num_heads[i] > 128 {
                return Err(format!(
                    "depths[{i}] = {} (at most 64) or num_heads[{i}] = {} (at most 128) too large",
                    self.depths[i], self.num_heads[i]
                ));
            }
            if self.num_heads[i] == 0 || !self.stage_dim(i).is_multiple_of(self.num_heads[i]) {
                return Err(format!(
                    "num_heads[{i}] = {} must divide the stage's {} channels",
                    self.num_heads[i],
                    self.stage_dim(i)
                ));
            }
            if self.depths[i] == 0 {
                return Err(format!("depths[{i}] must be at least 1"));
            }
        }
        if !(self.mlp_ratio > 0.0 && self.mlp_ratio <= 16.0) {
            return Err(format!("mlp_ratio {} must be in (0, 16]", self.mlp_ratio));
        }
        // The blocks' weights, (4 + 2 * mlp_ratio) * C^2 each: Swin-B has about 90 million.
        let weights: f64 = (0..4)
            .map(|i| {
                let c = self.stage_dim(i) as f64;
                self.depths[i] as f64 * (4.0 + 2.0 * self.mlp_ratio) * c * c
            })
            .sum();
        if weights > 500e6 {
            return Err(format!(
                "embed_dim {}, depths {:?} and mlp_ratio {} make {:.0} million weights (at most 500)",
                self.embed_dim,
                self.depths,
                self.mlp_ratio,
                weights / 1e6
            ));
        }
        if !(self.input_scale.is_finite() && self.input_scale > 0.0) {
            return Err(format!("input_scale {} must be positive", self.input_scale));
        }
        if self.decoder_dim == 0 || self.head_dim == 0 {
            return Err("decoder_dim and head_dim must be positive".into());
        }
        if let Some(px) = self.crop_px {
            if !(16..=1024).contains(&px) || !px.is_multiple_of(self.size_multiple()) {
                return Err(format!(
                    "crop_px {px} must be a multiple of {} in [16, 1024]",
                    self.size_multiple()
                ));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_are_valid() {
        for name in GraspFormerConfig::PRESETS {
            for input in InputKind::ALL {
                let c = GraspFormerConfig::preset(name, input).unwrap();
                c.validate().unwrap();
                assert_eq!(c.name, name);
            }
        }
        assert!(GraspFormerConfig::preset("huge", InputKind::Rgbd).is_none());
    }

    #[test]
    fn sizes_that_would_take_gigabytes_are_refused_by_name() {
        let ok = GraspFormerConfig::preset("nano", InputKind::Rgbd).unwrap();
        type Set = fn(&mut GraspFormerConfig);
        let cases: [(&str, Set); 7] = [
            ("embed_dim", |c| c.embed_dim = 1 << 30),
            ("window_size", |c| c.window_size = 100_000),
            ("head_dim", |c| c.head_dim = 100_000_000),
            ("decoder_dim", |c| c.decoder_dim = 100_000_000),
            ("mlp_ratio", |c| c.mlp_ratio = 1e9),
            ("depths[2]", |c| c.depths[2] = 1000),
            ("embed_dim 512", |c| {
                c.embed_dim = 512;
                c.depths = [2, 2, 60, 2];
                c.num_heads = [8, 8, 8, 8];
            }),
        ];
        for (field, set) in cases {
            let mut c = ok.clone();
            set(&mut c);
            let e = c.validate().unwrap_err();
            assert!(e.contains(field), "{field}: {e}");
        }
    }
}
