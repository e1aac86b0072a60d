//! The Swin Transformer backbone (Liu et al., "Swin Transformer: Hierarchical Vision
//! Transformer using Shifted Windows", ICCV 2021) as GraspFormer uses it: a 4x4 patch
//! embedding, four stages of Swin blocks that alternate window attention (W-MSA) and
//! shifted-window attention (SW-MSA) with a learned relative position bias, and patch
//! merging between stages. It returns the four stages' features for the fusion pyramid.
//!
//! Tokens are kept channels-last, `(batch, height, width, channels)`. Sides that are not a
//! multiple of the window are zero-padded for the attention, as in the reference; a stage
//! smaller than the window attends over the whole stage without a shift.

use candle_core::{Device, Result, Tensor, D};
use candle_nn::VarBuilder;

use super::config::GraspFormerConfig;
use super::nn::{linear, repeat_rows, softmax_last_dim, window_attention_cpu, LayerNorm, Linear};

/// Splits `(b, h, w, c)` into `(b * h/ws * w/ws, ws * ws, c)` windows, row-major.
pub fn window_partition(x: &Tensor, ws: usize) -> Result<Tensor> {
    let (b, h, w, c) = x.dims4()?;
    x.reshape((b, h / ws, ws, w / ws, ws, c))?
        .permute((0, 1, 3, 2, 4, 5))?
        .contiguous()?
        .reshape((b * (h / ws) * (w / ws), ws * ws, c))
}

/// The inverse of [`window_partition`].
pub fn window_reverse(windows: &Tensor, ws: usize, b: usize, h: usize, w: usize) -> Result<Tensor> {
    let c = windows.dim(D::Minus1)?;
    windows
        .reshape((b, h / ws, w / ws, ws, ws, c))?
        .permute((0, 1, 3, 2, 4, 5))?
        .contiguous()?
        .reshape((b, h, w, c))
}

/// The mask's value for token pairs that may not attend to each other. The reference's
/// -100 leaves their softmax weights near e^-100, subnormal in f32, and every product with
/// them then takes the CPU's slow path (the shifted blocks' attention-times-values ran 30x
/// slower than the unshifted ones'); at -1e4 they are exactly zero. Both are zero to
/// f32's precision in the result.
pub const MASKED: f32 = -1e4;

/// The additive attention mask of the shifted windows on an `h x w` (padded) map:
/// `(windows, ws*ws, ws*ws)`, 0 where two tokens come from the same region of the unshifted
/// map and [`MASKED`] where the cyclic shift brought them together from opposite edges.
pub fn shifted_window_mask(
    h: usize,
    w: usize,
    ws: usize,
    shift: usize,
    dev: &Device,
) -> Result<Tensor> {
    let region = |i: usize, n: usize| -> u8 {
        if i < n - ws {
            0
        } else if i < n - shift {
            1
        } else {
            2
        }
    };
    let n = ws * ws;
    let (nh, nw) = (h / ws, w / ws);
    let mut mask = Vec::with_capacity(nh * nw * n * n);
    let mut labels = vec![0u8; n];
    for wr in 0..nh {
        for wc in 0..nw {
            for (t, l) in labels.iter_mut().enumerate() {
                *l = region(wr * ws + t / ws, h) * 3 + region(wc * ws + t % ws, w);
            }
            for &li in &labels {
                mask.extend(labels.iter().map(|&lj| if li == lj { 0.0 } else { MASKED }));
            }
        }
    }
    Tensor::from_vec(mask, (nh * nw, n, n), dev)
}

/// Index into the `(2*table_ws-1)^2` bias table for each pair of tokens in a `ws x ws`
/// window (`ws <= table_ws`), flattened to `ws^4` entries.
pub fn relative_position_index(ws: usize, table_ws: usize) -> Vec<u32> {
    let n = ws * ws;
    let side = 2 * table_ws - 1;
    let mut idx = Vec::with_capacity(n * n);
    for i in 0..n {
        let (ri, ci) = ((i / ws) as isize, (i % ws) as isize);
        for j in 0..n {
            let (rj, cj) = ((j / ws) as isize, (j % ws) as isize);
            let dr = (ri - rj + table_ws as isize - 1) as usize;
            let dc = (ci - cj + table_ws as isize - 1) as usize;
            idx.push((dr * side + dc) as u32);
        }
    }
    idx
}

/// Multi-head self-attention within windows, with a relative position bias.
#[derive(Debug, Clone)]
pub struct WindowAttention {
    qkv: Linear,
    proj: Linear,
    bias_table: Tensor,
    /// [`relative_position_index`] of the full window, made once.
    index: Tensor,
    num_heads: usize,
    table_ws: usize,
    scale: f64,
}

impl WindowAttention {
    pub fn new(dim: usize, num_heads: usize, ws: usize, vb: VarBuilder) -> Result<Self> {
        let side = 2 * ws - 1;
        let bias_table = vb.get_with_hints(
            (side * side, num_heads),
            "relative_position_bias_table",
            candle_nn::Init::Randn {
                mean: 0.0,
                stdev: 0.02,
            },
        )?;
        Ok(Self {
            qkv: linear(dim, 3 * dim, true, vb.pp("qkv"))?,
            proj: linear(dim, dim, true, vb.pp("proj"))?,
            bias_table,
            num_heads,
            index: Tensor::from_vec(relative_position_index(ws, ws), ws.pow(4), vb.device())?,
            table_ws: ws,
            scale: ((dim / num_heads) as f64).powf(-0.5),
        })
    }

    /// The relative position bias of a `ws x ws` window (`n` tokens): `(heads, n, n)`.
    fn bias(&self, ws: usize, n: usize, dev: &Device) -> Result<Tensor> {
        // Stages smaller than the window index the same table with a smaller window.
        let idx = if ws == self.table_ws {
            self.index.clone()
        } else {
            Tensor::from_vec(relative_position_index(ws, self.table_ws), n * n, dev)?
        };
        self.bias_table
            .index_select(&idx, 0)?
            .reshape((n, n, self.num_heads))?
            .permute((2, 0, 1))?
            .contiguous()
    }

    /// `x`: `(windows * b, n, c)`; `mask`: `(windows, n, n)` or none.
    pub fn forward_t(
        &self,
        x: &Tensor,
        ws: usize,
        mask: Option<&Tensor>,
        train: bool,
    ) -> Result<Tensor> {
        let (bw, n, c) = x.dims3()?;
        let hd = c / self.num_heads;
        let qkv = self.qkv.forward_t(x, train)?;
        let bias = self.bias(ws, n, x.device())?;
        // Inference: bias and mask made into one contiguous `(windows, heads, n, n)` term,
        // added over the batch, whose broadcast is along the leading dimension only (a mask
        // broadcast over the heads inside took candle's CPU backend 8 of a shifted block's
        // 11 ms at the first stage).
        let term = match (train, mask) {
            (true, _) => None,
            (false, Some(mask)) => Some(
                bias.unsqueeze(0)?
                    .broadcast_add(&mask.unsqueeze(1)?)?
                    .contiguous()?,
            ),
            (false, None) => Some(bias.unsqueeze(0)?),
        };
        if let Some(term) = &term {
            if x.device().is_cpu() && x.dtype() == candle_core::DType::F32 {
                let out = window_attention_cpu(&qkv, term, self.num_heads, self.scale as f32)?;
                return self.proj.forward_t(&out, train);
            }
        }
        let qkv = qkv
            .reshape((bw, n, 3, self.num_heads, hd))?
            .permute((2, 0, 3, 1, 4))?;
        let q = (qkv.get(0)?.contiguous()? * self.scale)?;
        let k = qkv.get(1)?.contiguous()?;
        let v = qkv.get(2)?.contiguous()?;
        let mut attn = q.matmul(&k.t()?)?; // (bw, heads, n, n)
        if let Some(term) = term {
            let per = term.elem_count();
            attn = attn
                .reshape((bw * self.num_heads * n * n / per, per))?
                .broadcast_add(&term.reshape((1, per))?)?
                .reshape((bw, self.num_heads, n, n))?;
        } else {
            // The bias repeated over the windows by a matrix product (see `repeat_rows`).
            attn = (attn + repeat_rows(&bias, bw)?.reshape((bw, self.num_heads, n, n))?)?;
            if let Some(mask) = mask {
                let nw = mask.dim(0)?;
                attn = attn
                    .reshape((bw / nw, nw, self.num_heads, n, n))?
                    .broadcast_add(&mask.unsqueeze(1)?.unsqueeze(0)?)?
                    .reshape((bw, self.num_heads, n, n))?;
            }
        }
        let attn = softmax_last_dim(&attn, train)?;
        let out = attn.matmul(&v)?.transpose(1, 2)?.reshape((bw, n, c))?;
        self.proj.forward_t(&out, train)
    }
}

/// One Swin block: LN, (S)W-MSA, residual; LN, MLP, residual.
#[derive(Debug, Clone)]
pub struct SwinBlock {
    norm1: LayerNorm,
    attn: WindowAttention,
    norm2: LayerNorm,
    fc1: Linear,
    fc2: Linear,
    window_size: usize,
    shifted: bool,
}

impl SwinBlock {
    pub fn new(
        cfg: &GraspFormerConfig,
        dim: usize,
        heads: usize,
        shifted: bool,
        vb: VarBuilder,
    ) -> Result<Self> {
        let hidden = (dim as f64 * cfg.mlp_ratio).round() as usize;
        Ok(Self {
            norm1: LayerNorm::new(dim, vb.pp("norm1"))?,
            attn: WindowAttention::new(dim, heads, cfg.window_size, vb.pp("attn"))?,
            norm2: LayerNorm::new(dim, vb.pp("norm2"))?,
            fc1: linear(dim, hidden, true, vb.pp("mlp.fc1"))?,
            fc2: linear(hidden, dim, true, vb.pp("mlp.fc2"))?,
            window_size: cfg.window_size,
            shifted,
        })
    }

    /// `x`: `(b, h, w, c)`.
    pub fn forward_t(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        let (b, h, w, c) = x.dims4()?;
        // A stage no larger than the window attends over all of it, unshifted.
        let (ws, shift) = if h.min(w) <= self.window_size {
            (h.min(w), 0)
        } else {
            (
                self.window_size,
                if self.shifted {
                    self.window_size / 2
                } else {
                    0
                },
            )
        };
        let shortcut = x;
        let mut y = self.norm1.forward_t(x, train)?;
        let (hp, wp) = (h.div_ceil(ws) * ws, w.div_ceil(ws) * ws);
        if hp != h || wp != w {
            y = y
                .pad_with_zeros(1, 0, hp - h)?
                .pad_with_zeros(2, 0, wp - w)?;
        }
        if shift > 0 {
            y = y.roll(-(shift as i32), 1)?.roll(-(shift as i32), 2)?;
        }
        let mask = if shift > 0 {
            Some(shifted_window_mask(hp, wp, ws, shift, x.device())?)
        } else {
            None
        };
        let windows = window_partition(&y, ws)?;
        let attended = self.attn.forward_t(&windows, ws, mask.as_ref(), train)?;
        let mut y = window_reverse(&attended, ws, b, hp, wp)?;
        if shift > 0 {
            y = y.roll(shift as i32, 1)?.roll(shift as i32, 2)?;
        }
        if hp != h || wp != w {
            y = y.narrow(1, 0, h)?.narrow(2, 0, w)?;
        }
        let x = (shortcut + y)?;
        let z = self.norm2.forward_t(&x, train)?;
        let z = self
            .fc2
            .forward_t(&self.fc1.forward_gelu(&z, train)?, train)?;
        debug_assert_eq!(z.dim(3)?, c);
        x + z
    }
}

/// Halves the resolution and doubles the channels: concatenates each 2x2 neighbourhood
/// (4c channels), normalises and projects to 2c.
#[derive(Debug, Clone)]
pub struct PatchMerging {
    norm: LayerNorm,
    reduction: Linear,
}

impl PatchMerging {
    pub fn new(dim: usize, vb: VarBuilder) -> Result<Self> {
        Ok(Self {
            norm: LayerNorm::new(4 * dim, vb.pp("norm"))?,
            reduction: linear(4 * dim, 2 * dim, false, vb.pp("reduction"))?,
        })
    }

    /// `(b, h, w, c)` -> `(b, ceil(h/2), ceil(w/2), 2c)`.
    pub fn forward_t(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        let (_, h, w, _) = x.dims4()?;
        let mut x = x.clone();
        if h % 2 == 1 || w % 2 == 1 {
            x = x.pad_with_zeros(1, 0, h % 2)?.pad_with_zeros(2, 0, w % 2)?;
        }
        let x = gather_2x2(&x)?;
        let x = self.norm.forward_t(&x, train)?;
        self.reduction.forward_t(&x, train)
    }
}

/// `(b, h, w, c)` with even sides -> `(b, h/2, w/2, 4c)`, each 2x2 neighbourhood in the
/// reference's order x[0::2, 0::2], x[1::2, 0::2], x[0::2, 1::2], x[1::2, 1::2].
pub fn gather_2x2(x: &Tensor) -> Result<Tensor> {
    let (b, h, w, c) = x.dims4()?;
    let (h2, w2) = (h / 2, w / 2);
    // (b, h2, dh, w2, dw, c) -> (b, h2, w2, dw, dh, c)
    x.reshape((b, h2, 2, w2, 2, c))?
        .permute((0, 1, 3, 4, 2, 5))?
        .contiguous()?
        .reshape((b, h2, w2, 4 * c))
}

/// Non-overlapping `patch x patch` patches projected to `embed_dim` (a convolution whose
/// stride is its kernel, done as patchify-then-linear so that its backward pass is a matrix
/// product), then normalised.
#[derive(Debug, Clone)]
pub struct PatchEmbed {
    proj: Linear,
    norm: LayerNorm,
    patch: usize,
}

impl PatchEmbed {
    pub fn new(cfg: &GraspFormerConfig, vb: VarBuilder) -> Result<Self> {
        let p = cfg.patch_size;
        Ok(Self {
            proj: linear(
                cfg.input.channels() * p * p,
                cfg.embed_dim,
                true,
                vb.pp("proj"),
            )?,
            norm: LayerNorm::new(cfg.embed_dim, vb.pp("norm"))?,
            patch: p,
        })
    }

    /// `(b, in, H, W)` -> `(b, H/p, W/p, embed)`.
    pub fn forward_t(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        let (b, c, h, w) = x.dims4()?;
        let p = self.patch;
        let patches = x
            .reshape((b, c, h / p, p, w / p, p))?
            .permute((0, 2, 4, 1, 3, 5))?
            .contiguous()?
            .reshape((b, h / p, w / p, c * p * p))?;
        self.norm
            .forward_t(&self.proj.forward_t(&patches, train)?, train)
    }
}

/// The hierarchical encoder. `forward_t` returns the four stages' features, channels
/// last: `(b, H / (4 * 2^i), W / (4 * 2^i), embed * 2^i)`.
#[derive(Debug, Clone)]
pub struct SwinBackbone {
    patch_embed: PatchEmbed,
    stages: Vec<Vec<SwinBlock>>,
    merges: Vec<PatchMerging>,
    norms: Vec<LayerNorm>,
}

impl SwinBackbone {
    pub fn new(cfg: &GraspFormerConfig, vb: VarBuilder) -> Result<Self> {
        let patch_embed = PatchEmbed::new(cfg, vb.pp("patch_embed"))?;
        let mut stages = Vec::new();
        let mut merges = Vec::new();
        let mut norms = Vec::new();
        for i in 0..4 {
            let dim = cfg.stage_dim(i);
            let vbs = vb.pp(format!("layers.{i}"));
            let blocks = (0..cfg.depths[i])
                .map(|j| {
                    SwinBlock::new(
                        cfg,
                        dim,
                        cfg.num_heads[i],
                        j % 2 == 1,
                        vbs.pp(format!("blocks.{j}")),
                    )
                })
                .collect::<Result<Vec<_>>>()?;
            stages.push(blocks);
            if i < 3 {
                merges.push(PatchMerging::new(dim, vbs.pp("downsample"))?);
            }
            norms.push(LayerNorm::new(dim, vb.pp(format!("norm{i}")))?);
        }
        Ok(Self {
            patch_embed,
            stages,
            merges,
            norms,
        })
    }

    pub fn forward_t(&self, x: &Tensor, train: bool) -> Result<Vec<Tensor>> {
        let mut x = self.patch_embed.forward_t(x, train)?;
        let mut features = Vec::with_capacity(4);
        for (i, blocks) in self.stages.iter().enumerate() {
            for block in blocks {
                x = block.forward_t(&x, train)?;
            }
            features.push(self.norms[i].forward_t(&x, train)?);
            if i < 3 {
                x = self.merges[i].forward_t(&x, train)?;
            }
        }
        Ok(features)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn partition_and_reverse_are_inverses() {
        let dev = Device::Cpu;
        let x = Tensor::randn(0f32, 1.0, (2, 14, 21, 3), &dev).unwrap();
        let w = window_partition(&x, 7).unwrap();
        assert_eq!(w.dims(), &[2 * 2 * 3, 49, 3]);
        let y = window_reverse(&w, 7, 2, 14, 21).unwrap();
        let d = (x.clone() - y).unwrap().abs().unwrap().max_all().unwrap();
        assert_eq!(d.to_scalar::<f32>().unwrap(), 0.0);
        // Window 1 (second of the first row) starts at column 7 of row 0.
        let first = w.get(1).unwrap().get(0).unwrap().to_vec1::<f32>().unwrap();
        let expect = x
            .get(0)
            .unwrap()
            .get(0)
            .unwrap()
            .get(7)
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        assert_eq!(first, expect);
    }

    /// The mask, computed naively: after the cyclic shift, two tokens of a window may
    /// attend to each other iff both or neither were wrapped around, in rows and in columns.
    #[test]
    #[allow(clippy::needless_range_loop)]
    fn shifted_mask_matches_naive() {
        let dev = Device::Cpu;
        for (h, w, ws, shift) in [(14, 14, 7, 3), (21, 14, 7, 3), (8, 12, 4, 2)] {
            let mask = shifted_window_mask(h, w, ws, shift, &dev).unwrap();
            let (nh, nw) = (h / ws, w / ws);
            assert_eq!(mask.dims(), &[nh * nw, ws * ws, ws * ws]);
            let m = mask.to_vec3::<f32>().unwrap();
            for wr in 0..nh {
                for wc in 0..nw {
                    let win = wr * nw + wc;
                    for i in 0..ws * ws {
                        for j in 0..ws * ws {
                            let (ri, ci) = (wr * ws + i / ws, wc * ws + i % ws);
                            let (rj, cj) = (wr * ws + j / ws, wc * ws + j % ws);
                            let wrapped = |p: usize, n: usize| p >= n - shift;
                            let ok = wrapped(ri, h) == wrapped(rj, h)
                                && wrapped(ci, w) == wrapped(cj, w);
                            let want = if ok { 0.0 } else { MASKED };
                            assert_eq!(m[win][i][j], want, "h{h} w{w} window {win} tokens {i},{j}");
                        }
                    }
                }
            }
        }
    }

    /// The CPU's one-operation attention is the composed (training) one, shifted with
    /// its mask over two images and unshifted, with several heads.
    #[test]
    fn inference_attention_is_the_training_attention() {
        let dev = Device::Cpu;
        let vm = candle_nn::VarMap::new();
        let vb = VarBuilder::from_varmap(&vm, candle_core::DType::F32, &dev);
        let (ws, c, heads) = (4, 24, 3);
        let attn = WindowAttention::new(c, heads, ws, vb).unwrap();
        let mask = shifted_window_mask(8, 12, ws, 2, &dev).unwrap();
        // Large inputs, so that the scores are far from equal (the weights are small).
        let x = Tensor::randn(0f32, 30.0, (2 * 6, ws * ws, c), &dev).unwrap();
        for m in [Some(&mask), None] {
            let a = attn.forward_t(&x, ws, m, false).unwrap();
            let b = attn.forward_t(&x, ws, m, true).unwrap();
            assert_eq!(a.dims(), &[12, 16, c]);
            let d = (a - b).unwrap().abs().unwrap().max_all().unwrap();
            let d = d.to_scalar::<f32>().unwrap();
            assert!(d < 1e-4, "mask {}: {d}", m.is_some());
        }
    }

    #[test]
    fn relative_index_is_symmetric_and_in_range() {
        let idx = relative_position_index(7, 7);
        assert_eq!(idx.len(), 49 * 49);
        assert!(idx.iter().all(|&i| i < 13 * 13));
        // The diagonal (same token) maps to the table's centre.
        for i in 0..49 {
            assert_eq!(idx[i * 49 + i], 6 * 13 + 6);
        }
        // A smaller window indexes the same table consistently.
        let small = relative_position_index(3, 7);
        assert_eq!(small[0], 6 * 13 + 6);
    }

    #[test]
    fn patch_merging_takes_the_reference_order() {
        let dev = Device::Cpu;
        // One channel holding its own (row, col) code, so the merged order is visible.
        let vals: Vec<f32> = (0..4)
            .flat_map(|r| (0..4).map(move |c| (r * 10 + c) as f32))
            .collect();
        let x = Tensor::from_vec(vals, (1, 4, 4, 1), &dev).unwrap();
        let m = gather_2x2(&x).unwrap();
        assert_eq!(m.dims(), &[1, 2, 2, 4]);
        let v = m
            .get(0)
            .unwrap()
            .get(0)
            .unwrap()
            .get(1)
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        // Patch at rows 0-1, columns 2-3: x[0,2], x[1,2], x[0,3], x[1,3].
        assert_eq!(v, vec![2.0, 12.0, 3.0, 13.0]);
    }
}
