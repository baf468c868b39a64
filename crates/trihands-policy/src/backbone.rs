//! The modality-expert backbone: per-expert Q/K/V/O and GeGLU FFN weights, one joint attention.
//!
//! Token order is `[vision tokens; proprio token; action tokens]`. Every expert has its own
//! RMSNorms, a fused `kv` projection (K and V of the single KV head in one matmul), `q` and `o`
//! projections (no biases) and a fused `gate_up` projection for GeGLU. Attention is multi-query:
//! with `K` KV heads and `G = heads/K` query heads per KV head, the queries are laid out as
//! `[B, K, G·T, hd]` so that one batched matmul against `[B, K, hd, T]` computes all heads
//! without materialising repeated keys/values. RoPE (split-half, openpi) is applied to q and k
//! with positions `0..T`.

use burn::nn::{Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::activation::{gelu_approximate, softmax};

use crate::config::{BackboneConfig, ExpertConfig};
use crate::layers::RmsNorm;

/// One layer of one expert.
#[derive(Module, Debug)]
pub struct ExpertLayer {
    /// Norm before attention.
    pub pre_attn_norm: RmsNorm,
    /// `W → heads·hd`.
    pub q: Linear,
    /// `W → 2·kv_heads·hd` (K then V).
    pub kv: Linear,
    /// `heads·hd → W`.
    pub o: Linear,
    /// Norm before the FFN.
    pub pre_ffw_norm: RmsNorm,
    /// `W → 2·I` (gate then up).
    pub gate_up: Linear,
    /// `I → W`.
    pub down: Linear,
}

/// One modality expert: its layers and final norm.
#[derive(Module, Debug)]
pub struct Expert {
    /// Layers (same depth for all experts).
    pub layers: Vec<ExpertLayer>,
    /// Final RMSNorm.
    pub final_norm: RmsNorm,
}

impl Expert {
    fn new(c: &BackboneConfig, e: &ExpertConfig, device: &Device) -> Self {
        let w = e.width;
        let lin = |i: usize, o: usize| LinearConfig::new(i, o).with_bias(false).init(device);
        let layers = (0..c.depth)
            .map(|_| ExpertLayer {
                pre_attn_norm: RmsNorm::new(w, device),
                q: lin(w, c.num_heads * c.head_dim),
                kv: lin(w, 2 * c.num_kv_heads * c.head_dim),
                o: lin(c.num_heads * c.head_dim, w),
                pre_ffw_norm: RmsNorm::new(w, device),
                gate_up: lin(w, 2 * e.mlp_dim),
                down: lin(e.mlp_dim, w),
            })
            .collect();
        Self { layers, final_norm: RmsNorm::new(w, device) }
    }
}

/// The three-expert backbone.
#[derive(Module, Debug)]
pub struct Backbone {
    /// Expert of the vision tokens.
    pub vision_expert: Expert,
    /// Expert of the proprioception token.
    pub proprio_expert: Expert,
    /// Expert of the action tokens.
    pub action_expert: Expert,
    /// Query heads.
    #[module(skip)]
    pub num_heads: usize,
    /// KV heads.
    #[module(skip)]
    pub num_kv_heads: usize,
    /// Head dim.
    #[module(skip)]
    pub head_dim: usize,
    /// RoPE wavelength.
    #[module(skip)]
    pub rope_theta: f64,
}

/// RoPE cos/sin tables `[1, T, 1, hd/2]` for positions `0..T`.
fn rope_tables(t: usize, hd: usize, theta: f64, device: &Device) -> (Tensor<4>, Tensor<4>) {
    let half = hd / 2;
    let mut cos = vec![0f32; t * half];
    let mut sin = vec![0f32; t * half];
    for p in 0..t {
        for i in 0..half {
            let timescale = theta.powf(2.0 * i as f64 / hd as f64);
            let a = p as f64 / timescale;
            cos[p * half + i] = a.cos() as f32;
            sin[p * half + i] = a.sin() as f32;
        }
    }
    let mk = |v: Vec<f32>| Tensor::<1>::from_floats(v.as_slice(), device).reshape([1, t, 1, half]);
    (mk(cos), mk(sin))
}

/// Split-half rotary embedding of `x: [B, T, heads, hd]`.
fn apply_rope(x: Tensor<4>, cos: &Tensor<4>, sin: &Tensor<4>) -> Tensor<4> {
    let hd = x.dims()[3];
    let half = hd / 2;
    let x1 = x.clone().narrow(3, 0, half);
    let x2 = x.narrow(3, half, half);
    let a = x1.clone() * cos.clone() - x2.clone() * sin.clone();
    let b = x2 * cos.clone() + x1 * sin.clone();
    Tensor::cat(vec![a, b], 3)
}

impl Backbone {
    /// Allocates the backbone.
    pub fn new(c: &BackboneConfig, device: &Device) -> Self {
        Self {
            vision_expert: Expert::new(c, &c.vision, device),
            proprio_expert: Expert::new(c, &c.proprio, device),
            action_expert: Expert::new(c, &c.action, device),
            num_heads: c.num_heads,
            num_kv_heads: c.num_kv_heads,
            head_dim: c.head_dim,
            rope_theta: c.rope_theta,
        }
    }

    fn experts(&self) -> [&Expert; 3] {
        [&self.vision_expert, &self.proprio_expert, &self.action_expert]
    }

    /// Runs all layers. `xs` are the token sequences of the three experts (`[B, T_i, W_i]`),
    /// `bias` the additive attention bias `[B, 1, T, T]` (0 = may attend, large negative = masked),
    /// `T = ΣT_i`. Returns the final-normed outputs of each expert.
    pub fn forward(&self, xs: [Tensor<3>; 3], bias: Tensor<4>) -> [Tensor<3>; 3] {
        let [b, _, _] = xs[0].dims();
        let lens: Vec<usize> = xs.iter().map(|x| x.dims()[1]).collect();
        let t: usize = lens.iter().sum();
        let (hq, kvh, hd) = (self.num_heads, self.num_kv_heads, self.head_dim);
        let g = hq / kvh.max(1);
        let (cos, sin) = rope_tables(t, hd, self.rope_theta, &xs[0].device());
        // Rows of the score matrix are (group, query) pairs: tile the bias over the groups once.
        let bias = if g > 1 { bias.repeat_dim(2, g) } else { bias };
        let scale = (hd as f64).powf(-0.5);
        let mut xs = xs;
        let experts = self.experts();
        for l in 0..experts[0].layers.len() {
            let layers: Vec<&ExpertLayer> = experts.iter().map(|e| &e.layers[l]).collect();
            let mut qs = Vec::with_capacity(3);
            let mut kvs = Vec::with_capacity(3);
            for (x, layer) in xs.iter().zip(&layers) {
                let h = layer.pre_attn_norm.forward(x.clone());
                qs.push(layer.q.forward(h.clone()));
                kvs.push(layer.kv.forward(h));
            }
            let q = Tensor::cat(qs, 1).reshape([b, t, hq, hd]);
            let kv = Tensor::cat(kvs, 1);
            let k = kv.clone().narrow(2, 0, kvh * hd).reshape([b, t, kvh, hd]);
            let v = kv.narrow(2, kvh * hd, kvh * hd).reshape([b, t, kvh, hd]);
            let q = apply_rope(q, &cos, &sin).mul_scalar(scale);
            let k = apply_rope(k, &cos, &sin);
            // q: [B, T, K, G, hd] → [B, K, G, T, hd] → [B, K, G·T, hd]
            let q = q.reshape([b, t, kvh, g, hd]).permute([0, 2, 3, 1, 4]).reshape([b, kvh, g * t, hd]);
            let k = k.permute([0, 2, 3, 1]); // [B, K, hd, T]
            let v = v.swap_dims(1, 2); // [B, K, T, hd]
            let att = softmax(q.matmul(k) + bias.clone(), 3);
            let ctx = att.matmul(v).reshape([b, kvh, g, t, hd]).permute([0, 3, 1, 2, 4]).reshape([b, t, hq * hd]);
            let mut start = 0;
            let mut next = Vec::with_capacity(3);
            for ((x, layer), &len) in xs.into_iter().zip(&layers).zip(&lens) {
                let c = ctx.clone().narrow(1, start, len);
                start += len;
                let x = x + layer.o.forward(c);
                let h = layer.pre_ffw_norm.forward(x.clone());
                let gu = layer.gate_up.forward(h);
                let i = gu.dims()[2] / 2;
                let gate = gu.clone().narrow(2, 0, i);
                let up = gu.narrow(2, i, i);
                next.push(x + layer.down.forward(gelu_approximate(gate) * up));
            }
            xs = match <[Tensor<3>; 3]>::try_from(next) {
                Ok(a) => a,
                Err(_) => unreachable!("three experts in, three out"),
            };
        }
        let [a, p, c] = xs;
        [
            self.vision_expert.final_norm.forward(a),
            self.proprio_expert.final_norm.forward(p),
            self.action_expert.final_norm.forward(c),
        ]
    }
}

/// The pi0 block mask as an additive bias `[B, 1, T, T]`: blocks are vision (0), proprio (1),
/// actions (2); a query attends to a key iff `block(key) ≤ block(query)` and the key is valid
/// (`key_valid[b·T + k]`, e.g. false for a missing wrist camera's tokens).
pub fn block_bias(b: usize, tv: usize, tp: usize, ta: usize, key_valid: &[bool], device: &Device) -> Tensor<4> {
    let t = tv + tp + ta;
    let block = |i: usize| {
        if i < tv {
            0
        } else if i < tv + tp {
            1
        } else {
            2
        }
    };
    let mut bias = vec![0f32; b * t * t];
    for s in 0..b {
        for q in 0..t {
            for k in 0..t {
                let valid = key_valid.get(s * t + k).copied().unwrap_or(true);
                if block(k) > block(q) || !valid {
                    bias[(s * t + q) * t + k] = MASKED;
                }
            }
        }
    }
    Tensor::<1>::from_floats(bias.as_slice(), device).reshape([b, 1, t, t])
}

/// Additive bias of a masked logit (finite, so fully masked rows cannot produce NaN).
pub const MASKED: f32 = -1e9;
