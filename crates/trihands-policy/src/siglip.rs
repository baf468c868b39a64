//! SigLIP vision tower with HuggingFace `SiglipVisionModel` parameter names (no pooling head).
//!
//! Module paths mirror HF (`embeddings.patch_embedding`, `embeddings.position_embedding`,
//! `encoder.layers.N.{layer_norm1,self_attn.{q,k,v,out}_proj,layer_norm2,mlp.{fc1,fc2}}`,
//! `post_layernorm`), so [`crate::import`] loads HF safetensors by name.

use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{Embedding, EmbeddingConfig, LayerNorm, LayerNormConfig, Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::activation::softmax;
use burn::tensor::module::interpolate;
use burn::tensor::ops::{InterpolateMode, InterpolateOptions};

use crate::config::SiglipConfig;
use crate::layers::{gelu_tanh, linear};

/// Patch + position embeddings.
#[derive(Module, Debug)]
pub struct SiglipEmbeddings {
    /// Patchifying convolution (kernel = stride = patch size, with bias).
    pub patch_embedding: Conv2d,
    /// Learned position table, `grid²` rows.
    pub position_embedding: Embedding,
}

/// Multi-head self attention.
#[derive(Module, Debug)]
pub struct SiglipAttention {
    /// Query projection.
    pub q_proj: Linear,
    /// Key projection.
    pub k_proj: Linear,
    /// Value projection.
    pub v_proj: Linear,
    /// Output projection.
    pub out_proj: Linear,
    /// Head count.
    #[module(skip)]
    pub heads: usize,
}

/// GELU-tanh MLP.
#[derive(Module, Debug)]
pub struct SiglipMlp {
    /// `D → I`.
    pub fc1: Linear,
    /// `I → D`.
    pub fc2: Linear,
}

/// Pre-norm encoder layer.
#[derive(Module, Debug)]
pub struct SiglipLayer {
    /// Norm before attention.
    pub layer_norm1: LayerNorm,
    /// Attention.
    pub self_attn: SiglipAttention,
    /// Norm before the MLP.
    pub layer_norm2: LayerNorm,
    /// MLP.
    pub mlp: SiglipMlp,
}

/// The encoder stack.
#[derive(Module, Debug)]
pub struct SiglipEncoder {
    /// Layers.
    pub layers: Vec<SiglipLayer>,
}

/// SigLIP vision tower.
#[derive(Module, Debug)]
pub struct SiglipVision {
    /// Embeddings.
    pub embeddings: SiglipEmbeddings,
    /// Encoder.
    pub encoder: SiglipEncoder,
    /// Final LayerNorm.
    pub post_layernorm: LayerNorm,
    /// Position grid per side at the training resolution.
    #[module(skip)]
    pub grid: usize,
}

impl SiglipVision {
    /// Allocates a randomly initialised tower (burn's default initialisers).
    pub fn new(c: &SiglipConfig, device: &Device) -> Self {
        let d = c.hidden_size;
        let ln = || LayerNormConfig::new(d).with_epsilon(c.layer_norm_eps).init(device);
        let layers = (0..c.num_hidden_layers)
            .map(|_| SiglipLayer {
                layer_norm1: ln(),
                self_attn: SiglipAttention {
                    q_proj: LinearConfig::new(d, d).init(device),
                    k_proj: LinearConfig::new(d, d).init(device),
                    v_proj: LinearConfig::new(d, d).init(device),
                    out_proj: LinearConfig::new(d, d).init(device),
                    heads: c.num_attention_heads,
                },
                layer_norm2: ln(),
                mlp: SiglipMlp {
                    fc1: LinearConfig::new(d, c.intermediate_size).init(device),
                    fc2: LinearConfig::new(c.intermediate_size, d).init(device),
                },
            })
            .collect();
        Self {
            embeddings: SiglipEmbeddings {
                patch_embedding: Conv2dConfig::new([c.num_channels, d], [c.patch_size, c.patch_size])
                    .with_stride([c.patch_size, c.patch_size])
                    .init(device),
                position_embedding: EmbeddingConfig::new(c.grid() * c.grid(), d).init(device),
            },
            encoder: SiglipEncoder { layers },
            post_layernorm: ln(),
            grid: c.grid(),
        }
    }

    /// Position embeddings for a `g×g` grid: the learned table when `g` is the training grid,
    /// otherwise bicubically interpolated (`align_corners = false`, as HF
    /// `interpolate_pos_encoding`). Returns `[1, g², D]`.
    pub fn position_embeddings(&self, g: usize) -> Tensor<3> {
        let w = self.embeddings.position_embedding.weight.val();
        let [n, d] = w.dims();
        if g == self.grid {
            return w.reshape([1, n, d]);
        }
        let s = self.grid;
        let img = w.reshape([1, s, s, d]).permute([0, 3, 1, 2]);
        let opts = InterpolateOptions::new(InterpolateMode::Bicubic).with_align_corners(false).with_output_size([g, g]);
        interpolate(img, opts).permute([0, 2, 3, 1]).reshape([1, g * g, d])
    }

    /// `[B, C, H, W]` pixels in `[-1, 1]` → last hidden state `[B, (H/p)·(W/p), D]` (after
    /// `post_layernorm`, like HF's `last_hidden_state`). Non-square inputs use the height's grid
    /// for the position embeddings and must be square.
    pub fn forward(&self, pixels: Tensor<4>) -> Tensor<3> {
        let x = self.embeddings.patch_embedding.forward(pixels);
        let [b, d, gh, gw] = x.dims();
        let x = x.reshape([b, d, gh * gw]).swap_dims(1, 2);
        let mut x = x + self.position_embeddings(gh);
        for layer in &self.encoder.layers {
            x = layer.forward(x);
        }
        self.post_layernorm.forward(x)
    }
}

impl SiglipLayer {
    fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        let h = self.self_attn.forward(self.layer_norm1.forward(x.clone()));
        let x = x + h;
        let h = linear(&self.mlp.fc2, gelu_tanh(linear(&self.mlp.fc1, self.layer_norm2.forward(x.clone()))));
        x + h
    }
}

impl SiglipAttention {
    fn forward(&self, x: Tensor<3>) -> Tensor<3> {
        let [b, t, d] = x.dims();
        let h = self.heads.max(1);
        let hd = d / h;
        let scale = (hd as f64).powf(-0.5);
        if d == h * hd && crate::fused::on_flex(&x) {
            // One product with the three projections' weights side by side (the HF parameters
            // stay separate): the same values as three linears and a cat of their outputs.
            let ls = [&self.q_proj, &self.k_proj, &self.v_proj];
            let w = Tensor::cat(ls.iter().map(|l| l.weight.val()).collect(), 1);
            let bias: Option<Vec<Tensor<1>>> = ls.iter().map(|l| l.bias.as_ref().map(|b| b.val())).collect();
            let bias = bias.map(|b| Tensor::cat(b, 0));
            let qkv = crate::fused::linear(&x, &w, bias.as_ref());
            if let Some(y) = qkv.and_then(|qkv| crate::fused::attention(&qkv, (h, h, hd), None, scale, None)) {
                return linear(&self.out_proj, y);
            }
        }
        let split = |y: Tensor<3>| y.reshape([b, t, h, hd]).swap_dims(1, 2);
        let q = split(linear(&self.q_proj, x.clone())).mul_scalar(scale);
        let k = split(linear(&self.k_proj, x.clone()));
        let v = split(linear(&self.v_proj, x));
        let att = softmax(q.matmul(k.swap_dims(2, 3)), 3);
        let y = att.matmul(v).swap_dims(1, 2).reshape([b, t, d]);
        linear(&self.out_proj, y)
    }
}
