//! Small building blocks: RMSNorm, LeakyReLU MLP heads, sin/cos embeddings, and two kernels
//! shaped for burn's CPU backend (row-flattened linear layers, a sigmoid-form tanh-GELU).

use burn::module::Param;
use burn::nn::{Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::activation::{leaky_relu, sigmoid};

/// `l` applied to the last axis of `x` as one `[rows, in] × [in, out]` product.
///
/// burn's `Linear::forward` keeps a rank-3 input batched when its rows are not much fewer
/// than its columns, so flex runs one small GEMM per batch element forward and, backward, one
/// weight-gradient GEMM per batch element plus a reduction over the batch. Flattening the
/// leading axes first makes each of those a single GEMM (the same sums).
pub fn linear<const D: usize>(l: &Linear, x: Tensor<D>) -> Tensor<D> {
    let bias = l.bias.as_ref().map(|b| b.val());
    if let Some(y) = crate::fused::linear(&x, &l.weight.val(), bias.as_ref()) {
        return y;
    }
    linear_ops(l, x)
}

/// [`linear`] as plain burn ops (the fused kernel's reference and fallback).
pub(crate) fn linear_ops<const D: usize>(l: &Linear, x: Tensor<D>) -> Tensor<D> {
    if D <= 2 {
        return l.forward(x);
    }
    let dims = x.dims();
    let rows: usize = dims[..D - 1].iter().product();
    let y = l.forward(x.reshape([rows, dims[D - 1]]));
    let out = y.dims()[1];
    let shape: [usize; D] = std::array::from_fn(|i| if i == D - 1 { out } else { dims[i] });
    y.reshape(shape)
}

/// GELU, tanh approximation (`0.5·x·(1 + tanh(√(2/π)·(x + 0.044715·x³)))`, HF
/// `gelu_pytorch_tanh`), written as `x·σ(2√(2/π)·x·(1 + 0.044715·x²))` — the same function,
/// since `(1 + tanh u)/2 = σ(2u)` — so that it costs one fused sigmoid node instead of libm
/// `powf` and `tanh` per element plus eight graph nodes (burn's `gelu_approximate`).
pub fn gelu_tanh<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    if let Some(y) = crate::fused::gelu_tanh(&x) {
        return y;
    }
    gelu_tanh_ops(x)
}

/// [`gelu_tanh`] as plain burn ops (the fused kernel's reference and fallback).
pub(crate) fn gelu_tanh_ops<const D: usize>(x: Tensor<D>) -> Tensor<D> {
    const C: f64 = 2.0 * core::f64::consts::FRAC_2_SQRT_PI * core::f64::consts::FRAC_1_SQRT_2;
    let inner = x.clone().square().mul_scalar(C * 0.044715).add_scalar(C);
    let s = sigmoid(x.clone() * inner);
    x * s
}

/// Gemma RMSNorm: `x · rsqrt(mean(x²) + eps) · (1 + scale)`, `scale` zero-initialised.
#[derive(Module, Debug)]
pub struct RmsNorm {
    /// Learned scale offset.
    pub scale: Param<Tensor<1>>,
    /// Epsilon.
    #[module(skip)]
    pub eps: f64,
}

impl RmsNorm {
    /// A norm of width `d`.
    pub fn new(d: usize, device: &Device) -> Self {
        Self { scale: Param::from_tensor(Tensor::zeros([d], device)), eps: 1e-6 }
    }

    /// Normalises the last axis.
    pub fn forward<const D: usize>(&self, x: Tensor<D>) -> Tensor<D> {
        if let Some(y) = crate::fused::rms_norm(&x, &self.scale.val(), self.eps) {
            return y;
        }
        self.forward_ops(x)
    }

    /// [`RmsNorm::forward`] as plain burn ops (the fused kernel's reference and fallback).
    pub(crate) fn forward_ops<const D: usize>(&self, x: Tensor<D>) -> Tensor<D> {
        let ms = x.clone().square().mean_dim(D - 1);
        let inv = ms.add_scalar(self.eps).sqrt().recip();
        let scale = self.scale.val().add_scalar(1.0);
        let shape: [usize; D] = std::array::from_fn(|i| if i == D - 1 { scale.dims()[0] } else { 1 });
        x * inv * scale.reshape(shape)
    }
}

/// `gelu_tanh(gate)·up` for `gu = [gate, up]` along the last axis (GeGLU), half the width out.
pub fn geglu<const D: usize>(gu: Tensor<D>) -> Tensor<D> {
    if let Some(y) = crate::fused::geglu(&gu) {
        return y;
    }
    geglu_ops(gu)
}

/// [`geglu`] as plain burn ops (the fused kernel's reference and fallback).
pub(crate) fn geglu_ops<const D: usize>(gu: Tensor<D>) -> Tensor<D> {
    let i = gu.dims()[D - 1] / 2;
    let gate = gu.clone().narrow(D - 1, 0, i);
    let up = gu.narrow(D - 1, i, i);
    gelu_tanh_ops(gate) * up
}

/// A LeakyReLU MLP (`layers` linear layers, activation between them, none after the last).
#[derive(Module, Debug)]
pub struct Mlp {
    /// The linear layers.
    pub layers: Vec<Linear>,
    /// LeakyReLU slope.
    #[module(skip)]
    pub slope: f64,
}

impl Mlp {
    /// `input → hidden (×(layers−1)) → output`.
    pub fn new(input: usize, hidden: usize, output: usize, layers: usize, slope: f64, device: &Device) -> Self {
        let mut dims = vec![input];
        dims.extend(std::iter::repeat_n(hidden, layers.saturating_sub(1)));
        dims.push(output);
        let layers = dims.windows(2).map(|w| LinearConfig::new(w[0], w[1]).init(device)).collect();
        Self { layers, slope }
    }

    /// Applies the MLP to the last axis.
    pub fn forward<const D: usize>(&self, mut x: Tensor<D>) -> Tensor<D> {
        let n = self.layers.len();
        for (i, l) in self.layers.iter().enumerate() {
            x = linear(l, x);
            if i + 1 < n {
                x = match crate::fused::leaky_relu(&x, self.slope) {
                    Some(y) => y,
                    None => leaky_relu(x, self.slope),
                };
            }
        }
        x
    }
}

/// openpi `posemb_sincos`: `[sin(2πt/p_i), cos(2πt/p_i)]` with periods geometrically spaced from
/// `min_period` to `max_period` (`dim/2` of them). Returns `[B, dim]` for `t: [B]`.
pub fn posemb_sincos(t: &[f32], dim: usize, min_period: f64, max_period: f64, device: &Device) -> Tensor<2> {
    let half = dim / 2;
    let mut out = vec![0f32; t.len() * dim];
    for (b, &tb) in t.iter().enumerate() {
        for i in 0..half {
            let frac = if half > 1 { i as f64 / (half - 1) as f64 } else { 0.0 };
            let period = min_period * (max_period / min_period).powf(frac);
            let arg = 2.0 * std::f64::consts::PI * f64::from(tb) / period;
            out[b * dim + i] = arg.sin() as f32;
            out[b * dim + half + i] = arg.cos() as f32;
        }
    }
    Tensor::<1>::from_floats(out.as_slice(), device).reshape([t.len(), dim])
}
