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
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let dims = x.dims().to_vec();
        let k = *dims.last().unwrap_or(&1);
        let rows = x.elem_count() / k.max(1);
        let y = x.reshape((rows, k))?.matmul(&self.weight.t()?)?;
        let y = match &self.bias {
            Some(b) => (y + repeat_rows(b, rows)?)?,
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

/// A linear layer whose bias starts at `bias` (none if `None`).
pub fn linear_with_bias(
    in_dim: usize,
    out_dim: usize,
    bias: Option<f64>,
    vb: VarBuilder,
) -> Result<Linear> {
    let init = candle_nn::Init::Randn {
        mean: 0.0,
        stdev: 0.02,
    };
    let weight = vb.get_with_hints((out_dim, in_dim), "weight", init)?;
    let bias = match bias {
        Some(b) => Some(vb.get_with_hints(out_dim, "bias", candle_nn::Init::Const(b))?),
        None => None,
    };
    Ok(Linear { weight, bias })
}

/// GELU with the exact erf form, as in Swin (in candle on the CPU it is faster than the
/// tanh approximation).
pub fn gelu(x: &Tensor) -> Result<Tensor> {
    x.gelu_erf()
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
