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

/// Softmax over the last dimension.
pub fn softmax_last_dim(x: &Tensor, train: bool) -> Result<Tensor> {
    if train {
        candle_nn::ops::softmax(x, D::Minus1)
    } else {
        candle_nn::ops::softmax_last_dim(&x.contiguous()?)
    }
}

/// A linear layer with weights drawn from N(0, 0.02) as in Swin, and zero biases.
pub fn linear(
    in_dim: usize,
    out_dim: usize,
    bias: bool,
    vb: VarBuilder,
) -> Result<candle_nn::Linear> {
    let init = candle_nn::Init::Randn {
        mean: 0.0,
        stdev: 0.02,
    };
    let w = vb.get_with_hints((out_dim, in_dim), "weight", init)?;
    let b = if bias {
        Some(vb.get_with_hints(out_dim, "bias", candle_nn::Init::Const(0.0))?)
    } else {
        None
    };
    Ok(candle_nn::Linear::new(w, b))
}

/// A 2D convolution with candle-nn's default (Kaiming) initialisation.
pub fn conv2d(
    in_ch: usize,
    out_ch: usize,
    kernel: usize,
    stride: usize,
    padding: usize,
    vb: VarBuilder,
) -> Result<candle_nn::Conv2d> {
    let cfg = candle_nn::Conv2dConfig {
        stride,
        padding,
        ..Default::default()
    };
    candle_nn::conv2d(in_ch, out_ch, kernel, cfg, vb)
}

/// GELU with the exact erf form (as in Swin).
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
