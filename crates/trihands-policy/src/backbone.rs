//! The modality-expert backbone: per-expert Q/K/V/O and GeGLU FFN weights, one joint attention.
//!
//! Token order is `[vision tokens; proprio token; action tokens]`. Every expert has its own
//! RMSNorms, one fused `qkv` projection (the query heads, then K and V of the KV heads, in one
//! matmul), an `o` projection (no biases) and a fused `gate_up` projection for GeGLU. Attention
//! is multi-query: with `K` KV heads and `G = heads/K` query heads per KV head, the queries are
//! laid out as `[B, K, T·G, hd]` (row `t·G + g`, which for `K = 1` is a free reshape of the
//! projection output) so that one batched matmul against `[B, K, hd, T]` computes all heads
//! without materialising repeated keys/values, and the context reshapes back for free. RoPE
//! (split-half, openpi) is applied to the fused projection as `x·cos + swap(x)·sin` with the
//! half-swap done by one matmul with a fixed permutation, the `1/√hd` query scale folded
//! into the query rows of the tables and identity rows for V. Positions are `0..T` unless the caller gives them.
//!
//! Everything here runs on burn's autodiff graph, whose per-node cost dominates at the `tiny`
//! size, so the layer is written to minimise nodes: row-flattened linear layers
//! ([`crate::layers::linear`]), no repeats, one cat per layer for the token modalities. On
//! `flex` the RoPE + attention core, the RMSNorms, GeGLU and the linear layers are single fused
//! nodes with hand-written backward passes (`crate::fused`); other backends run the same
//! function as plain burn ops.

use burn::nn::{Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::activation::softmax;

use crate::config::{BackboneConfig, ExpertConfig};
use std::sync::Arc;

use crate::fused;
use crate::layers::{RmsNorm, geglu, linear};

/// One layer of one expert.
#[derive(Module, Debug)]
pub struct ExpertLayer {
    /// Norm before attention.
    pub pre_attn_norm: RmsNorm,
    /// `W → (heads + 2·kv_heads)·hd` (queries, then K, then V).
    pub qkv: Linear,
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
                qkv: lin(w, (c.num_heads + 2 * c.num_kv_heads) * c.head_dim),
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

/// RoPE tables `[Bp, T, heads + 2·kv_heads, hd]` for `x·cos + swap(x)·sin` on the whole fused
/// projection: `cos = [c, c]`, `sin = [−s, s]` per query/key head (split-half), query heads
/// scaled by `q_scale`, value heads passed through (`cos = 1`, `sin = 0`). `positions` holds
/// `Bp·T` positions (`Bp = 1`: shared by the batch).
fn rope_tables(
    positions: &[usize],
    t: usize,
    (hq, kvh, hd): (usize, usize, usize),
    theta: f64,
    q_scale: f64,
) -> fused::Rope {
    let half = hd / 2;
    let heads = hq + 2 * kvh;
    let bp = positions.len() / t.max(1);
    let inv: Vec<f64> = (0..half).map(|i| theta.powf(-2.0 * i as f64 / hd as f64)).collect();
    let max_p = positions.iter().copied().max().unwrap_or(0);
    // sin/cos once per distinct position
    let sc: Vec<(f64, f64)> = (0..=max_p).flat_map(|p| inv.iter().map(move |f| (p as f64 * f).sin_cos())).collect();
    let mut cos = vec![0f32; bp * t * heads * hd];
    let mut sin = vec![0f32; bp * t * heads * hd];
    for (row, &p) in positions.iter().enumerate() {
        for h in 0..heads {
            let at = (row * heads + h) * hd;
            if h >= hq + kvh {
                cos[at..at + hd].fill(1.0);
                continue;
            }
            let scale = if h < hq { q_scale } else { 1.0 };
            for (i, &(s, c)) in sc[p * half..(p + 1) * half].iter().enumerate() {
                cos[at + i] = (c * scale) as f32;
                cos[at + half + i] = (c * scale) as f32;
                sin[at + i] = (-s * scale) as f32;
                sin[at + half + i] = (s * scale) as f32;
            }
        }
    }
    fused::Rope { cos, sin, bp }
}

/// The `[hd, hd]` permutation with `x·P = [x₂, x₁]` (halves swapped; exact in floating point).
fn half_swap(hd: usize, device: &Device) -> Tensor<2> {
    let half = hd / 2;
    let mut p = vec![0f32; hd * hd];
    for j in 0..hd {
        p[j * hd + (j + half) % hd] = 1.0;
    }
    Tensor::<1>::from_floats(p.as_slice(), device).reshape([hd, hd])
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
    /// `T = ΣT_i`; RoPE positions are `0..T`. Returns the final-normed outputs of each expert.
    pub fn forward(&self, xs: [Tensor<3>; 3], bias: Tensor<4>) -> [Tensor<3>; 3] {
        self.forward_at(xs, bias, None)
    }

    /// [`Backbone::forward`] with per-sample RoPE positions (`positions[b·T + i]`, `None`: `0..T`
    /// for every sample). Lets samples whose sequences carry masked padding tokens keep the
    /// positions they would have without the padding.
    pub fn forward_at(&self, xs: [Tensor<3>; 3], bias: Tensor<4>, positions: Option<&[usize]>) -> [Tensor<3>; 3] {
        let [b, _, _] = xs[0].dims();
        let dev = xs[0].device();
        let lens: Vec<usize> = xs.iter().map(|x| x.dims()[1]).collect();
        let t: usize = lens.iter().sum();
        let (hq, kvh, hd) = (self.num_heads, self.num_kv_heads.max(1), self.head_dim);
        let shared: Vec<usize> = (0..t).collect();
        let positions = match positions {
            Some(p) if p.len() == b * t => p,
            _ => shared.as_slice(),
        };
        let rope = Arc::new(rope_tables(positions, t, (hq, kvh, hd), self.rope_theta, (hd as f64).powf(-0.5)));
        // The fused attention (flex) takes the bias as host data; the plain-ops path tiles it.
        let bias_data = bias.to_data().try_to_vec::<f32>().ok().map(Arc::new);
        let mut plain: Option<PlainAttention> = None;
        let mut xs = xs;
        let experts = self.experts();
        for l in 0..experts[0].layers.len() {
            let layers: [&ExpertLayer; 3] = std::array::from_fn(|i| &experts[i].layers[l]);
            let qkv: Vec<Tensor<3>> = xs
                .iter()
                .zip(&layers)
                .map(|(x, layer)| linear(&layer.qkv, layer.pre_attn_norm.forward(x.clone())))
                .collect();
            let qkv = Tensor::cat(qkv, 1);
            let ctx = fused::attention(&qkv, (hq, kvh, hd), Some(rope.clone()), 1.0, bias_data.clone()).unwrap_or_else(
                || {
                    let p = plain.get_or_insert_with(|| PlainAttention::new(&rope, &bias, (b, t, hq, kvh, hd), &dev));
                    p.forward(qkv)
                },
            );
            let mut start = 0;
            xs = std::array::from_fn(|i| {
                let (x, layer, len) = (xs[i].clone(), layers[i], lens[i]);
                let c = ctx.clone().narrow(1, start, len);
                start += len;
                let x = x + linear(&layer.o, c);
                let gu = linear(&layer.gate_up, layer.pre_ffw_norm.forward(x.clone()));
                x + linear(&layer.down, geglu(gu))
            });
        }
        let [a, p, c] = xs;
        [
            self.vision_expert.final_norm.forward(a),
            self.proprio_expert.final_norm.forward(p),
            self.action_expert.final_norm.forward(c),
        ]
    }
}

/// The attention core as plain burn ops (backends other than `flex`; the fused kernel's
/// reference): RoPE over the whole contiguous projection (V rows have cos = 1, sin = 0), so the
/// half-swap is a free reshape and one matmul; then q, k, v are views.
pub(crate) struct PlainAttention {
    cos: Tensor<4>,
    sin: Tensor<4>,
    swap: Tensor<2>,
    /// `[B, 1, T·G, T]`: score rows are (query, group) pairs, row `t·G + g`.
    bias: Tensor<4>,
    dims: (usize, usize, usize, usize, usize),
}

impl PlainAttention {
    /// Tables on `device` for `[B, T, (hq + 2·kvh)·hd]` projections and a `[B, 1, T, T]` bias.
    pub(crate) fn new(
        rope: &fused::Rope,
        bias: &Tensor<4>,
        (b, t, hq, kvh, hd): (usize, usize, usize, usize, usize),
        device: &Device,
    ) -> Self {
        let heads = hq + 2 * kvh;
        let g = hq / kvh;
        let mk = |v: &[f32]| Tensor::<1>::from_floats(v, device).reshape([rope.bp, t, heads, hd]);
        let bias = bias.clone().reshape([b, t, 1, t]).repeat_dim(2, g).reshape([b, 1, t * g, t]);
        Self { cos: mk(&rope.cos), sin: mk(&rope.sin), swap: half_swap(hd, device), bias, dims: (b, t, hq, kvh, hd) }
    }

    /// `qkv [B, T, (hq + 2·kvh)·hd]` → context `[B, T, hq·hd]`.
    pub(crate) fn forward(&self, qkv: Tensor<3>) -> Tensor<3> {
        let (b, t, hq, kvh, hd) = self.dims;
        let g = hq / kvh;
        let heads = hq + 2 * kvh;
        let swapped = qkv.clone().reshape([b * t * heads, hd]).matmul(self.swap.clone()).reshape([b, t, heads, hd]);
        let qkv = qkv.reshape([b, t, heads, hd]) * self.cos.clone() + swapped * self.sin.clone();
        let q = qkv.clone().narrow(2, 0, hq);
        let k = qkv.clone().narrow(2, hq, kvh);
        let v = qkv.narrow(2, hq + kvh, kvh);
        let (q, k, v) = if kvh == 1 {
            (q.reshape([b, 1, t * g, hd]), k.reshape([b, 1, t, hd]), v.reshape([b, 1, t, hd]))
        } else {
            // [B, T, K, G·hd] → [B, K, T, G·hd] → [B, K, T·G, hd]
            let q = q.reshape([b, t, kvh, g * hd]).swap_dims(1, 2).reshape([b, kvh, t * g, hd]);
            (q, k.swap_dims(1, 2), v.swap_dims(1, 2))
        };
        let att = softmax(q.matmul(k.swap_dims(2, 3)) + self.bias.clone(), 3);
        let ctx = att.matmul(v); // [B, K, T·G, hd]
        if kvh == 1 {
            ctx.reshape([b, t, hq * hd])
        } else {
            ctx.reshape([b, kvh, t, g * hd]).swap_dims(1, 2).reshape([b, t, hq * hd])
        }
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
