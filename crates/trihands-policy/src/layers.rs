//! Small building blocks: RMSNorm, LeakyReLU MLP heads, sin/cos embeddings.

use burn::module::Param;
use burn::nn::{Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::activation::leaky_relu;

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
        let ms = x.clone().square().mean_dim(D - 1);
        let inv = ms.add_scalar(self.eps).sqrt().recip();
        let scale = self.scale.val().add_scalar(1.0);
        let shape: [usize; D] = std::array::from_fn(|i| if i == D - 1 { scale.dims()[0] } else { 1 });
        x * inv * scale.reshape(shape)
    }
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
            x = l.forward(x);
            if i + 1 < n {
                x = leaky_relu(x, self.slope);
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
