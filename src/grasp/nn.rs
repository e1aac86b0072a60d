//! Layers that keep their backward pass.
//!
//! candle-nn's fused `ops::layer_norm` and `ops::softmax_last_dim` have no backward: a model
//! built on them trains only the parameters outside the normalisations and attention. Here
//! both are composed from differentiable primitives when `train` is set, and use the fused
//! kernels for inference, where they are faster (a test checks the two agree).
//!
//! Inference on the CPU also runs each linear layer (with the GELU after it) and each
//! window attention as one operation of its own (`CpuLinear`, [`window_attention_cpu`]),
//! which makes no intermediate tensors; tests check them against the training path.

use candle_core::{Result, Tensor, D};
use candle_nn::VarBuilder;

/// Layer normalisation over the last dimension, with a learned scale and shift.
#[derive(Debug, Clone)]
pub struct LayerNorm {
    weight: Tensor,
    bias: Tensor,
    eps: f64,
}

impl LayerNorm {
    pub fn new(dim: usize, vb: VarBuilder) -> Result<Self> {
        let weight = vb.get_with_hints(dim, "weight", candle_nn::Init::Const(1.0))?;
        let bias = vb.get_with_hints(dim, "bias", candle_nn::Init::Const(0.0))?;
        Ok(Self {
            weight,
            bias,
            eps: 1e-5,
        })
    }

    pub fn forward_t(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        if !train {
            let x = x.contiguous()?;
            return candle_nn::ops::layer_norm(&x, &self.weight, &self.bias, self.eps as f32);
        }
        let mean = x.mean_keepdim(D::Minus1)?;
        let centred = x.broadcast_sub(&mean)?;
        let var = centred.sqr()?.mean_keepdim(D::Minus1)?;
        let normed = centred.broadcast_div(&(var + self.eps)?.sqrt()?)?;
        normed
            .broadcast_mul(&self.weight)?
            .broadcast_add(&self.bias)
    }
}

/// A vector repeated as `rows` rows, as a matrix product with a column of ones: its
/// backward pass is then a matrix product too, where a broadcast's would be a sum over
/// the leading dimension, which candle's CPU backend does slowly (14 ms for 25k x 48,
/// against 0.3 ms for the product).
pub fn repeat_rows(v: &Tensor, rows: usize) -> Result<Tensor> {
    let ones = Tensor::ones((rows, 1), v.dtype(), v.device())?;
    ones.matmul(&v.reshape((1, v.elem_count()))?)
}

/// Softmax over the last dimension.
pub fn softmax_last_dim(x: &Tensor, train: bool) -> Result<Tensor> {
    if train {
        candle_nn::ops::softmax(x, D::Minus1)
    } else {
        candle_nn::ops::softmax_last_dim(&x.contiguous()?)
    }
}

/// A linear layer over the last dimension. Leading dimensions are flattened into one
/// matrix product: candle-nn's `Linear` broadcasts the weight over them instead, and the
/// backward pass then materialises and sums one weight gradient per row of the batch
/// (flattening cut a compact training step's backward from 4.7 s to 3.8 s at batch 8).
#[derive(Debug, Clone)]
pub struct Linear {
    weight: Tensor,
    bias: Option<Tensor>,
}

impl Linear {
    pub fn forward_t(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        if let Some(y) = self.cpu_inference(x, train, false)? {
            return Ok(y);
        }
        let dims = x.dims().to_vec();
        let k = *dims.last().unwrap_or(&1);
        let rows = x.elem_count() / k.max(1);
        let y = x.reshape((rows, k))?.matmul(&self.weight.t()?)?;
        let y = match &self.bias {
            // Training repeats the bias by a product (its backward is one too).
            Some(b) if train => (y + repeat_rows(b, rows)?)?,
            Some(b) => y.broadcast_add(b)?,
            None => y,
        };
        y.reshape(self.out_dims(&dims)?)
    }

    /// The layer followed by [`gelu`]; on the CPU at inference, in one pass.
    pub fn forward_gelu(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        match self.cpu_inference(x, train, true)? {
            Some(y) => Ok(y),
            None => gelu(&self.forward_t(x, train)?, train),
        }
    }

    fn out_dims(&self, dims: &[usize]) -> Result<Vec<usize>> {
        let mut out = dims.to_vec();
        if let Some(last) = out.last_mut() {
            *last = self.weight.dim(0)?;
        }
        Ok(out)
    }

    /// Inference on the CPU in f32 as one operation ([`CpuLinear`]), `None` elsewhere.
    fn cpu_inference(&self, x: &Tensor, train: bool, gelu: bool) -> Result<Option<Tensor>> {
        if train || !x.device().is_cpu() || x.dtype() != candle_core::DType::F32 {
            return Ok(None);
        }
        let dims = x.dims().to_vec();
        let k = *dims.last().unwrap_or(&1);
        let x2 = x.contiguous()?.reshape((x.elem_count() / k.max(1), k))?;
        let op = CpuLinear { gelu };
        let w = self.weight.contiguous()?;
        let y = match &self.bias {
            Some(b) => x2.apply_op3_no_bwd(&w, &b.contiguous()?, &op)?,
            None => x2.apply_op2_no_bwd(&w, &op)?,
        };
        Ok(Some(y.reshape(self.out_dims(&dims)?)?))
    }
}

/// `x W^T + b`, then GELU if asked, for inference on the CPU: the bias is written as the
/// output's first value and the product added onto it, where candle zeroes the output,
/// writes the product and adds the bias in a third pass (with GELU a fourth); the three
/// were a fifth of the compact forward pass.
#[derive(Debug, Clone, Copy)]
struct CpuLinear {
    gelu: bool,
}

/// The data of a contiguous f32 tensor.
fn f32s<'a>(
    (s, l): (&'a candle_core::CpuStorage, &candle_core::Layout),
    what: &str,
) -> Result<&'a [f32]> {
    let candle_core::CpuStorage::F32(data) = s else {
        candle_core::bail!("{what} must be f32");
    };
    let Some((start, end)) = l.contiguous_offsets() else {
        candle_core::bail!("{what} must be contiguous");
    };
    Ok(&data[start..end])
}

/// `dst = alpha dst + beta lhs rhs` in f32 by gemm, one thread (or candle's count where
/// `threaded`): `dst` is m x n with rows `dst_rs` apart, `lhs` m x k with rows `lhs_rs`
/// apart, both with adjacent columns; `rhs` k x n with element (i, j) at
/// `i * rhs_rs + j * rhs_cs`. `alpha` 0 leaves `dst` unread.
///
/// # Safety
/// The pointers must reach every element those shapes and strides name.
unsafe fn gemm_f32(
    (m, n, k): (usize, usize, usize),
    (dst, dst_rs): (*mut f32, usize),
    (lhs, lhs_rs): (*const f32, usize),
    (rhs, rhs_rs, rhs_cs): (*const f32, usize, usize),
    alpha: f32,
    beta: f32,
    threaded: bool,
) {
    let parallelism = match candle_core::utils::get_num_threads() {
        t if threaded && t > 1 => gemm::Parallelism::Rayon(t),
        _ => gemm::Parallelism::None,
    };
    gemm::gemm(
        m,
        n,
        k,
        dst,
        1,
        dst_rs as isize,
        alpha != 0.0,
        lhs,
        1,
        lhs_rs as isize,
        rhs,
        rhs_cs as isize,
        rhs_rs as isize,
        alpha,
        beta,
        false,
        false,
        false,
        parallelism,
    );
}

impl CpuLinear {
    fn run(
        &self,
        x: (&candle_core::CpuStorage, &candle_core::Layout),
        w: (&candle_core::CpuStorage, &candle_core::Layout),
        b: Option<(&candle_core::CpuStorage, &candle_core::Layout)>,
    ) -> Result<(candle_core::CpuStorage, candle_core::Shape)> {
        let (rows, k) = x.1.shape().dims2()?;
        let (n, wk) = w.1.shape().dims2()?;
        if wk != k {
            candle_core::bail!("linear: input has {k} features, the weight takes {wk}");
        }
        let (xs, ws) = (f32s(x, "linear: input")?, f32s(w, "linear: weight")?);
        let mut dst = match b {
            Some(b) => {
                let bs = f32s(b, "linear: bias")?;
                if bs.len() != n {
                    candle_core::bail!("linear: bias of {} for {n} outputs", bs.len());
                }
                let mut d = Vec::with_capacity(rows * n);
                for _ in 0..rows {
                    d.extend_from_slice(bs);
                }
                d
            }
            None => vec![0f32; rows * n],
        };
        // SAFETY: `dst` holds rows x n, row-major; `xs` rows x k, row-major; `ws` n x k
        // row-major, read as its transpose (k x n: row stride 1, column stride k). All
        // three slices are as long as those shapes say (checked above and by the layouts).
        unsafe {
            gemm_f32(
                (rows, n, k),
                (dst.as_mut_ptr(), n),
                (xs.as_ptr(), k),
                (ws.as_ptr(), 1, k),
                if b.is_some() { 1.0 } else { 0.0 },
                1.0,
                true,
            );
        }
        if self.gelu {
            gelu_in_place(&mut dst);
        }
        Ok((candle_core::CpuStorage::F32(dst), (rows, n).into()))
    }
}

impl candle_core::CustomOp2 for CpuLinear {
    fn name(&self) -> &'static str {
        "cpu-linear"
    }

    fn cpu_fwd(
        &self,
        s1: &candle_core::CpuStorage,
        l1: &candle_core::Layout,
        s2: &candle_core::CpuStorage,
        l2: &candle_core::Layout,
    ) -> Result<(candle_core::CpuStorage, candle_core::Shape)> {
        self.run((s1, l1), (s2, l2), None)
    }
}

impl candle_core::CustomOp3 for CpuLinear {
    fn name(&self) -> &'static str {
        "cpu-linear"
    }

    fn cpu_fwd(
        &self,
        s1: &candle_core::CpuStorage,
        l1: &candle_core::Layout,
        s2: &candle_core::CpuStorage,
        l2: &candle_core::Layout,
        s3: &candle_core::CpuStorage,
        l3: &candle_core::Layout,
    ) -> Result<(candle_core::CpuStorage, candle_core::Shape)> {
        self.run((s1, l1), (s2, l2), Some((s3, l3)))
    }
}

/// Window attention for inference on the CPU in f32, in one operation: `qkv` is
/// `(windows, n, 3 * c)` as the qkv layer gives it (q, k, v, each `heads` x `c / heads`),
/// `term` the bias and mask to add to the scaled scores, `(t, heads, n, n)` with window `w`
/// taking `term[w % t]`. Returns `(windows, n, c)`, the heads side by side. Candle's
/// composition of the same copies q, k and v out, scales q, adds the term, makes the
/// softmax's output and transposes the result, each a pass over memory.
pub fn window_attention_cpu(
    qkv: &Tensor,
    term: &Tensor,
    heads: usize,
    scale: f32,
) -> Result<Tensor> {
    qkv.contiguous()?
        .apply_op2_no_bwd(&term.contiguous()?, &CpuWindowAttention { heads, scale })
}

#[derive(Debug, Clone, Copy)]
struct CpuWindowAttention {
    heads: usize,
    scale: f32,
}

impl candle_core::CustomOp2 for CpuWindowAttention {
    fn name(&self) -> &'static str {
        "cpu-window-attention"
    }

    fn cpu_fwd(
        &self,
        s1: &candle_core::CpuStorage,
        l1: &candle_core::Layout,
        s2: &candle_core::CpuStorage,
        l2: &candle_core::Layout,
    ) -> Result<(candle_core::CpuStorage, candle_core::Shape)> {
        let (qkv, term) = (f32s((s1, l1), "qkv")?, f32s((s2, l2), "term")?);
        let (windows, n, c3) = l1.shape().dims3()?;
        let (t, heads, tn, tn2) = l2.shape().dims4()?;
        let c = c3 / 3;
        if c3 != 3 * c || heads != self.heads || !c.is_multiple_of(heads) || (tn, tn2) != (n, n) {
            candle_core::bail!(
                "window attention: qkv {:?} and term {:?} for {} heads",
                l1.shape(),
                l2.shape(),
                self.heads
            );
        }
        if t == 0 || !windows.is_multiple_of(t) {
            candle_core::bail!("window attention: {windows} windows over {t} terms");
        }
        let hd = c / heads;
        let mut out = vec![0f32; windows * n * c];
        let mut scores = vec![0f32; n * n];
        for w in 0..windows {
            let x = &qkv[w * n * c3..(w + 1) * n * c3];
            for h in 0..heads {
                let tw = &term[((w % t) * heads + h) * n * n..][..n * n];
                scores.copy_from_slice(tw);
                let (q, k, v) = (h * hd, c + h * hd, 2 * c + h * hd);
                // SAFETY: `scores` is n x n row-major. q and k are read at rows of stride
                // 3c within this window's n x 3c block, hd columns from their offsets
                // (q = h hd and k = c + h hd, each + hd <= 3c), so their last elements lie
                // before n 3c.
                unsafe {
                    // scores = term + scale q k^T
                    gemm_f32(
                        (n, n, hd),
                        (scores.as_mut_ptr(), n),
                        (x.as_ptr().add(q), c3),
                        (x.as_ptr().add(k), 1, c3),
                        1.0,
                        self.scale,
                        false,
                    );
                }
                scores.chunks_exact_mut(n).for_each(softmax_in_place);
                // SAFETY: `scores` is n x n row-major; v is read at rows of stride 3c
                // from offset 2c + h * hd, hd columns, its last element at
                // (n - 1) 3c + 2c + h hd + hd - 1 < n 3c, inside this window's block; the
                // output is written at rows of stride c from w n c + h hd, hd columns, its
                // last element at w n c + (n - 1) c + h hd + hd - 1 < (w + 1) n c.
                unsafe {
                    // out = softmax(scores) v
                    gemm_f32(
                        (n, hd, n),
                        (out.as_mut_ptr().add(w * n * c + h * hd), c),
                        (scores.as_ptr(), n),
                        (x.as_ptr().add(v), c3, 1),
                        0.0,
                        1.0,
                        false,
                    );
                }
            }
        }
        Ok((candle_core::CpuStorage::F32(out), (windows, n, c).into()))
    }
}

/// The softmax of one row, in place: in AVX2's lanes where the CPU has them.
fn softmax_in_place(row: &mut [f32]) {
    crate::wide::with_avx2(
        #[inline(always)]
        || softmax_row(row),
    )
}

/// Max and sum over eight partial lanes, so that the compiler can vectorise them.
#[inline(always)]
fn softmax_row(row: &mut [f32]) {
    let mut m = [f32::NEG_INFINITY; 8];
    let mut chunks = row.chunks_exact(8);
    for ch in &mut chunks {
        for (a, &b) in m.iter_mut().zip(ch) {
            *a = if b > *a { b } else { *a };
        }
    }
    let max = chunks
        .remainder()
        .iter()
        .chain(&m)
        .fold(f32::NEG_INFINITY, |a, &b| if b > a { b } else { a });
    row.iter_mut().for_each(|v| *v = exp_nonpositive(*v - max));
    let mut s = [0f32; 8];
    let mut chunks = row.chunks_exact(8);
    for ch in &mut chunks {
        for (a, &b) in s.iter_mut().zip(ch) {
            *a += b;
        }
    }
    let sum: f32 = chunks.remainder().iter().chain(&s).sum();
    let inv = 1.0 / sum;
    row.iter_mut().for_each(|v| *v *= inv);
}

/// A linear layer with weights drawn from N(0, 0.02) as in Swin, and zero biases.
pub fn linear(in_dim: usize, out_dim: usize, bias: bool, vb: VarBuilder) -> Result<Linear> {
    linear_with_bias(in_dim, out_dim, bias.then_some(0.0), vb)
}

/// A linear layer whose bias starts at `bias` (none if `None`), its weights drawn from
/// N(0, 0.02) as in Swin.
pub fn linear_with_bias(
    in_dim: usize,
    out_dim: usize,
    bias: Option<f64>,
    vb: VarBuilder,
) -> Result<Linear> {
    linear_init(in_dim, out_dim, bias, 0.02, vb)
}

/// A linear layer that keeps the scale of its input: weights from N(0, 1 / in_dim).
pub fn linear_scaled(in_dim: usize, out_dim: usize, vb: VarBuilder) -> Result<Linear> {
    linear_init(
        in_dim,
        out_dim,
        Some(0.0),
        (in_dim as f64).recip().sqrt(),
        vb,
    )
}

fn linear_init(
    in_dim: usize,
    out_dim: usize,
    bias: Option<f64>,
    stdev: f64,
    vb: VarBuilder,
) -> Result<Linear> {
    let init = candle_nn::Init::Randn { mean: 0.0, stdev };
    let weight = vb.get_with_hints((out_dim, in_dim), "weight", init)?;
    let bias = match bias {
        Some(b) => Some(vb.get_with_hints(out_dim, "bias", candle_nn::Init::Const(b))?),
        None => None,
    };
    Ok(Linear { weight, bias })
}

/// GELU with the exact erf form, as in Swin. Training uses candle's (it has a backward
/// pass); inference on the CPU uses [`FastGelu`], the same function to 1e-6 in vectorised
/// code, where candle's calls libm's `erff` per element (2.4 against 1.0 ms for the first
/// stage's 600k activations; the compact forward's minimum went from 44 to 40 ms).
pub fn gelu(x: &Tensor, train: bool) -> Result<Tensor> {
    if train || !x.device().is_cpu() || x.dtype() != candle_core::DType::F32 {
        return x.gelu_erf();
    }
    x.contiguous()?.apply_op1_no_bwd(&FastGelu)
}

/// x Φ(x) with erf from Abramowitz and Stegun's 7.1.26 (absolute error under 1.5e-7) and
/// an exponential by range reduction, both written so that the compiler vectorises them.
#[derive(Debug, Clone, Copy)]
pub struct FastGelu;

/// e^y for y <= 0 (relative error about 2e-7), exactly 0 below -87 (and for NaN): a
/// softmax's masked entries must come out zero, not subnormal (see `swin::MASKED`).
#[inline(always)]
fn exp_nonpositive(y: f32) -> f32 {
    let k = y.max(-87.0) * std::f32::consts::LOG2_E;
    // Round to nearest by the 1.5 * 2^23 trick (no SSE4.1 rounding on baseline x86-64).
    const MAGIC: f32 = 12_582_912.0;
    let shifted = k + MAGIC;
    let n = shifted - MAGIC;
    let f = (k - n) * std::f32::consts::LN_2; // |f| <= ln2 / 2
                                              // e^f by its Taylor series to the 6th power (error below 2e-7 on |f| <= 0.35).
    let p = 1.0
        + f * (1.0
            + f * (0.5
                + f * (1.0 / 6.0 + f * (1.0 / 24.0 + f * (1.0 / 120.0 + f * (1.0 / 720.0))))));
    // 2^n from the integer n that sits in the low bits of `shifted`: integer operations
    // only, which vectorise where a float-to-int cast (saturating in Rust) does not.
    let n_int = shifted.to_bits().wrapping_sub(MAGIC.to_bits());
    let e = p * f32::from_bits(n_int.wrapping_add(127) << 23);
    // A select, which vectorises as a blend.
    if y > -87.0 {
        e
    } else {
        0.0
    }
}

#[inline(always)]
fn gelu_one(x: f32) -> f32 {
    let z = x * std::f32::consts::FRAC_1_SQRT_2;
    let a = z.abs();
    let t = 1.0 / (1.0 + 0.327_591_1 * a);
    let poly = t
        * (0.254_829_6
            + t * (-0.284_496_74 + t * (1.421_413_7 + t * (-1.453_152 + t * 1.061_405_4))));
    let erf = (1.0 - poly * exp_nonpositive(-a * a)).copysign(z);
    0.5 * x * (1.0 + erf)
}

/// [`gelu_one`] over `v`, in AVX2's eight lanes where the CPU has them (baseline x86-64
/// has four).
fn gelu_in_place(v: &mut [f32]) {
    crate::wide::with_avx2(
        #[inline(always)]
        || v.iter_mut().for_each(|x| *x = gelu_one(*x)),
    )
}

impl candle_core::CustomOp1 for FastGelu {
    fn name(&self) -> &'static str {
        "fast-gelu"
    }

    fn cpu_fwd(
        &self,
        storage: &candle_core::CpuStorage,
        layout: &candle_core::Layout,
    ) -> Result<(candle_core::CpuStorage, candle_core::Shape)> {
        let candle_core::CpuStorage::F32(data) = storage else {
            candle_core::bail!("fast-gelu: f32 only");
        };
        let Some((start, end)) = layout.contiguous_offsets() else {
            candle_core::bail!("fast-gelu: contiguous input only");
        };
        // One core: spread over threads it was slower, the second core being busy with
        // candle's own workers.
        let mut out = data[start..end].to_vec();
        gelu_in_place(&mut out);
        Ok((candle_core::CpuStorage::F32(out), layout.shape().clone()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::{DType, Device, Var};

    #[test]
    fn fused_and_composed_agree() {
        let dev = Device::Cpu;
        let vm = candle_nn::VarMap::new();
        let vb = VarBuilder::from_varmap(&vm, DType::F32, &dev);
        let ln = LayerNorm::new(8, vb.pp("ln")).unwrap();
        let x = Tensor::randn(0f32, 2.0, (3, 5, 8), &dev).unwrap();
        let a = ln.forward_t(&x, true).unwrap();
        let b = ln.forward_t(&x, false).unwrap();
        let d = (a - b).unwrap().abs().unwrap().max_all().unwrap();
        assert!(d.to_scalar::<f32>().unwrap() < 1e-4);
        let s1 = softmax_last_dim(&x, true).unwrap();
        let s2 = softmax_last_dim(&x, false).unwrap();
        let d = (s1 - s2).unwrap().abs().unwrap().max_all().unwrap();
        assert!(d.to_scalar::<f32>().unwrap() < 1e-6);
    }

    /// A masked entry's weight is exactly zero, not a subnormal number (whose products
    /// take the CPU's slow path), and the row still sums to one.
    #[test]
    fn masked_softmax_weights_are_zero() {
        let mut row: Vec<f32> = (0..49)
            .map(|i| {
                if i % 3 == 0 {
                    -1e4
                } else {
                    (i % 7) as f32 * 0.3
                }
            })
            .collect();
        softmax_in_place(&mut row);
        for (i, v) in row.iter().enumerate() {
            if i % 3 == 0 {
                assert_eq!(*v, 0.0, "entry {i}");
            } else {
                assert!(v.is_normal(), "entry {i}: {v}");
            }
        }
        assert!((row.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        assert_eq!(exp_nonpositive(-87.5), 0.0);
        assert!((exp_nonpositive(-1.0) - (-1f32).exp()).abs() < 1e-7);
    }

    /// The inference product (bias first, product onto it, GELU in place) is the
    /// training path's function, with and without a bias, over leading dimensions.
    #[test]
    fn inference_linear_is_the_training_linear() {
        let dev = Device::Cpu;
        let mut vm = candle_nn::VarMap::new();
        let vb = VarBuilder::from_varmap(&vm, DType::F32, &dev);
        let x = Tensor::randn(0f32, 1.0, (3, 37, 24), &dev).unwrap();
        for (name, bias) in [("with", true), ("without", false)] {
            let l = linear(24, 40, bias, vb.pp(name)).unwrap();
            if let Some(b) = &l.bias {
                // Non-zero biases, so that their place in the output is tested.
                let v = Tensor::randn(0f32, 1.0, 40, &dev).unwrap();
                vm.set_one(format!("{name}.bias"), &v).unwrap();
                assert_eq!(b.dims(), &[40]);
            }
            for gelu_too in [false, true] {
                let (a, t) = if gelu_too {
                    (l.forward_gelu(&x, false), l.forward_gelu(&x, true))
                } else {
                    (l.forward_t(&x, false), l.forward_t(&x, true))
                };
                let (a, t) = (a.unwrap(), t.unwrap());
                assert_eq!(a.dims(), &[3, 37, 40]);
                let d = (a - t).unwrap().abs().unwrap().max_all().unwrap();
                let d = d.to_scalar::<f32>().unwrap();
                assert!(d < 1e-5, "{name} bias, gelu {gelu_too}: {d}");
            }
        }
    }

    #[test]
    fn fast_gelu_is_candles_gelu() {
        let dev = Device::Cpu;
        // Dense over the range that matters, then the tails and a large tensor (threads).
        let mut v: Vec<f32> = (-20_000..=20_000).map(|i| i as f32 * 1e-3).collect();
        v.extend([
            -1e4f32, -300.0, -88.0, -40.0, 40.0, 88.0, 300.0, 1e4, 0.0, -0.0,
        ]);
        v.extend((0..100_000).map(|i| ((i * 7919) % 20_000) as f32 * 1e-3 - 10.0));
        let x = Tensor::from_vec(v.clone(), v.len(), &dev).unwrap();
        let a = gelu(&x, false).unwrap().to_vec1::<f32>().unwrap();
        let b = x.gelu_erf().unwrap().to_vec1::<f32>().unwrap();
        for ((x, a), b) in v.iter().zip(&a).zip(&b) {
            assert!(
                (a - b).abs() <= 1e-6 * (1.0 + x.abs()),
                "gelu({x}): {a} vs {b}"
            );
        }
    }

    #[test]
    fn composed_layer_norm_has_gradients() {
        let dev = Device::Cpu;
        let vm = candle_nn::VarMap::new();
        let vb = VarBuilder::from_varmap(&vm, DType::F32, &dev);
        let ln = LayerNorm::new(4, vb.pp("ln")).unwrap();
        let x = Var::from_tensor(&Tensor::randn(0f32, 1.0, (2, 4), &dev).unwrap()).unwrap();
        let y = ln.forward_t(x.as_tensor(), true).unwrap();
        let loss = (y.broadcast_mul(&Tensor::new(&[1f32, 2.0, 3.0, 4.0], &dev).unwrap()))
            .unwrap()
            .sum_all()
            .unwrap();
        let grads = loss.backward().unwrap();
        for v in vm.all_vars() {
            assert!(grads.get(v.as_tensor()).is_some());
        }
        assert!(grads.get(x.as_tensor()).is_some());
    }
}
