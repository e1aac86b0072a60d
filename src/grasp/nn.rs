//! Layers that keep their backward pass.
//!
//! candle-nn's fused `ops::layer_norm` and `ops::softmax_last_dim` have no backward: a model
//! built on them trains only the parameters outside the normalisations and attention. Here
//! both are composed from differentiable primitives when `train` is set, and use the fused
//! kernels for inference, where they are faster (a test checks the two agree).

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
        let dims = x.dims().to_vec();
        let k = *dims.last().unwrap_or(&1);
        let rows = x.elem_count() / k.max(1);
        let y = x.reshape((rows, k))?.matmul(&self.weight.t()?)?;
        let y = match &self.bias {
            // Training repeats the bias by a product (its backward is one too); inference
            // broadcasts it, a third fewer passes over the output (the compact forward's
            // minimum went from 39 to 35 ms).
            Some(b) if train => (y + repeat_rows(b, rows)?)?,
            Some(b) => y.broadcast_add(b)?,
            None => y,
        };
        let mut out = dims;
        if let Some(last) = out.last_mut() {
            *last = self.weight.dim(0)?;
        }
        y.reshape(out)
    }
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

/// e^y for y <= 0 (relative error about 2e-7; 0 below -87).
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
    p * f32::from_bits(n_int.wrapping_add(127) << 23)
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
        let out: Vec<f32> = data[start..end].iter().map(|&x| gelu_one(x)).collect();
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
