//! Training memory per device, estimated from a configuration alone: parameters, gradients, Adam's two
//! moments, the weight average, and the activations one training step keeps for its backward pass.
//!
//! # The activation model
//! Counted per sample as the tensors a standard (unfused, no recomputation) implementation of each layer
//! saves for its backward pass, in elements:
//! * **SigLIP layer** over `n` tokens of width `d` with MLP `m` and `a` heads: LayerNorm 1 input and output
//!   (2·n·d), Q, K, V (3·n·d), the softmax output (a·n²), the attention output before the projection (n·d),
//!   LayerNorm 2 input and output (2·n·d), the MLP's first output and its GELU (2·n·m). Plus the patch
//!   embedding's output and the final norm (2·n·d).
//! * **Backbone layer** over the `T` tokens of all modalities, each token in its expert of width `w` and FFN
//!   `f`: RMSNorm 1 input and output (2·w), Q (h·k), K and V (2·g·k for g KV heads), the attention output
//!   (h·k), RMSNorm 2 input and output (2·w), GeGLU's gate, up, activated gate and product (4·f) — summed
//!   over tokens — plus the softmax output (h·T²). The final norms keep 2·w per token.
//! * **Heads**: every MLP layer's input and pre-activation output for the proprio token and the `H` action
//!   tokens (encoders) and the decoder, and the action-time MLP (3·w per action token).
//!
//! A robot sample carries the ego and the wrist image (two towers' worth of tokens, and both in the
//! backbone); a human sample the ego image only. Fused kernels (the flex backend) and activation
//! checkpointing keep less; the estimate is the budget to plan a card by, not a measurement.

use serde::{Deserialize, Serialize};

use crate::config::{Embodiment, PolicyConfig, Variant};

/// Bytes per value of a tensor class.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Precision {
    /// 32-bit float (4 bytes).
    F32,
    /// bfloat16 (2 bytes).
    Bf16,
}

impl Precision {
    /// Bytes per value.
    pub fn bytes(self) -> u64 {
        match self {
            Self::F32 => 4,
            Self::Bf16 => 2,
        }
    }
}

/// What the estimate assumes about a training step.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct MemorySetting {
    /// Robot samples per step on this device.
    pub robot_batch: usize,
    /// Human samples per step on this device (0 for robot-only training).
    pub human_batch: usize,
    /// Weights, gradients and the weight average.
    pub weights: Precision,
    /// Activations.
    pub activations: Precision,
    /// Whether a moving average of the weights is kept.
    pub ema: bool,
}

impl MemorySetting {
    /// The paper's step: 16 robot + 16 human samples, all in f32, with a weight average.
    pub fn paper() -> Self {
        Self { robot_batch: 16, human_batch: 16, weights: Precision::F32, activations: Precision::F32, ema: true }
    }
}

/// Bytes per device of one training step.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct MemoryEstimate {
    /// Parameters.
    pub params: u64,
    /// The weights.
    pub weight_bytes: u64,
    /// Their gradients.
    pub gradient_bytes: u64,
    /// Adam's first and second moments (always f32).
    pub optimizer_bytes: u64,
    /// The weight average.
    pub ema_bytes: u64,
    /// Activations kept for the backward pass, robot samples.
    pub robot_activation_bytes: u64,
    /// Activations kept for the backward pass, human samples.
    pub human_activation_bytes: u64,
}

impl MemoryEstimate {
    /// Everything.
    pub fn total_bytes(&self) -> u64 {
        self.weight_bytes
            + self.gradient_bytes
            + self.optimizer_bytes
            + self.ema_bytes
            + self.robot_activation_bytes
            + self.human_activation_bytes
    }
}

/// Activation elements one sample of `embodiment` keeps (see the module docs).
pub fn activation_elements(config: &PolicyConfig, embodiment: Embodiment) -> u64 {
    let v = &config.vision;
    let b = &config.backbone;
    let u = |x: usize| x as u64;
    let tower = |n: u64| {
        let (d, m, a) = (u(v.hidden_size), u(v.intermediate_size), u(v.num_attention_heads));
        let layer = 2 * n * d + 3 * n * d + a * n * n + n * d + 2 * n * d + 2 * n * m;
        u(v.num_hidden_layers) * layer + 2 * n * d
    };
    let ego = u(v.grid() * v.grid());
    let wrist = match embodiment {
        Embodiment::Robot => u(config.wrist_grid() * config.wrist_grid()),
        Embodiment::Human => 0,
    };
    // The CLS variant pools each image into one token before the backbone.
    let vision_tokens =
        if matches!(config.variant, Variant::ClsToken) { 1 + u64::from(wrist > 0) } else { ego + wrist };
    let horizon = u(config.horizon);
    let tokens = vision_tokens + 1 + horizon;
    let (h, g, k) = (u(b.num_heads), u(b.num_kv_heads), u(b.head_dim));
    let per_token = |w: usize, f: usize| 2 * u(w) + h * k + 2 * g * k + h * k + 2 * u(w) + 4 * u(f);
    let layer = vision_tokens * per_token(b.vision.width, b.vision.mlp_dim)
        + per_token(b.proprio.width, b.proprio.mlp_dim)
        + horizon * per_token(b.action.width, b.action.mlp_dim)
        + h * tokens * tokens;
    let final_norms = 2 * (vision_tokens * u(b.vision.width) + u(b.proprio.width) + horizon * u(b.action.width));
    let dims = config.dims(embodiment);
    let mlp = |input: usize, output: usize, rows: u64| {
        let mut widths = vec![input];
        widths.extend(std::iter::repeat_n(config.heads.hidden, config.heads.layers.saturating_sub(1)));
        widths.push(output);
        rows * widths.windows(2).map(|w| u(w[0]) + u(w[1])).sum::<u64>()
    };
    let heads = mlp(dims.proprio_dim, b.proprio.width, 1)
        + mlp(dims.action_dim, b.action.width, horizon)
        + mlp(b.action.width, dims.action_dim, horizon)
        + 3 * horizon * u(b.action.width);
    let projector = (ego + wrist) * u(v.hidden_size);
    tower(ego) + tower(wrist) + projector + u(b.depth) * layer + final_norms + heads
}

/// The memory of one training step of `config` under `setting`, per device.
pub fn estimate(config: &PolicyConfig, setting: &MemorySetting) -> MemoryEstimate {
    let params = config.num_params() as u64;
    let w = setting.weights.bytes();
    let a = setting.activations.bytes();
    MemoryEstimate {
        params,
        weight_bytes: params * w,
        gradient_bytes: params * w,
        optimizer_bytes: params * 2 * 4,
        ema_bytes: if setting.ema { params * w } else { 0 },
        robot_activation_bytes: setting.robot_batch as u64 * activation_elements(config, Embodiment::Robot) * a,
        human_activation_bytes: setting.human_batch as u64 * activation_elements(config, Embodiment::Human) * a,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The tiny configuration counted by hand: SigLIP d = 32, m = 64, 2 heads, 2 layers, 16² images at patch 4
    /// (16 ego tokens) and an 8² wrist image (4 tokens); backbone depth 2, 2 query heads and 1 KV head of 16,
    /// every expert 32 wide with FFN 64; horizon 30; heads hidden 64, 3 layers; robot dims 4, human 3.
    #[test]
    fn the_tiny_configuration_matches_a_count_by_hand() {
        let c = PolicyConfig::tiny();
        // Tower over n tokens: per layer 2·32n + 3·32n + 2n² + 32n + 2·32n + 2·64n = 384n + 2n², two layers,
        // plus 2·32n.
        let tower = |n: u64| 2 * (384 * n + 2 * n * n) + 64 * n;
        assert_eq!(tower(16), 2 * (6144 + 512) + 1024);
        // Backbone token: 2·32 + 32 + 2·16 + 32 + 2·32 + 4·64 = 480 elements per layer.
        let robot_tokens: u64 = 16 + 4 + 1 + 30;
        let human_tokens: u64 = 16 + 1 + 30;
        let backbone = |t: u64| 2 * (t * 480 + 2 * t * t) + 2 * 32 * t;
        // Heads: proprio encoder p→64→64→32, action encoder 4→64→64→32 and decoder 32→64→64→4 on 30 tokens,
        // time MLP 3·32 per action token.
        let heads = |p: u64, a: u64| {
            (p + 64 + 64 + 64 + 64 + 32)
                + 30 * (a + 64 + 64 + 64 + 64 + 32)
                + 30 * (32 + 64 + 64 + 64 + 64 + a)
                + 30 * 96
        };
        let robot = tower(16) + tower(4) + 20 * 32 + backbone(robot_tokens) + heads(4, 4);
        let human = tower(16) + 16 * 32 + backbone(human_tokens) + heads(3, 3);
        assert_eq!(activation_elements(&c, Embodiment::Robot), robot);
        assert_eq!(activation_elements(&c, Embodiment::Human), human);

        let e = estimate(&c, &MemorySetting::paper());
        let p = c.num_params() as u64;
        assert_eq!(e.params, p);
        assert_eq!((e.weight_bytes, e.gradient_bytes, e.optimizer_bytes, e.ema_bytes), (4 * p, 4 * p, 8 * p, 4 * p));
        assert_eq!(e.robot_activation_bytes, 16 * robot * 4);
        assert_eq!(e.human_activation_bytes, 16 * human * 4);
        assert_eq!(e.total_bytes(), 20 * p + 64 * (robot + human));
    }

    #[test]
    fn precision_and_batch_scale_what_they_should() {
        let c = PolicyConfig::paper();
        let f32 = estimate(&c, &MemorySetting::paper());
        let bf16 = estimate(
            &c,
            &MemorySetting { weights: Precision::Bf16, activations: Precision::Bf16, ..MemorySetting::paper() },
        );
        assert_eq!(bf16.weight_bytes * 2, f32.weight_bytes);
        assert_eq!(bf16.optimizer_bytes, f32.optimizer_bytes, "Adam's moments stay f32");
        assert_eq!(bf16.robot_activation_bytes * 2, f32.robot_activation_bytes);
        let robot_only = estimate(&c, &MemorySetting { human_batch: 0, ..MemorySetting::paper() });
        assert_eq!(robot_only.human_activation_bytes, 0);
        // A robot sample (ego + wrist) keeps more than a human one (ego only).
        assert!(activation_elements(&c, Embodiment::Robot) > activation_elements(&c, Embodiment::Human));
    }
}
