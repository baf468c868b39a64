//! Configurations (serde, stored in every checkpoint) and analytic parameter counts.
//!
//! Every `num_params` here is computed from the configuration alone, without allocating the
//! model, and a test checks it against the allocated `tiny` model for every variant.

use serde::{Deserialize, Serialize};

use crate::error::{PolicyError, Result};

/// A SigLIP vision tower (HuggingFace `SiglipVisionConfig` field names), without the
/// attention-pooling head (`vision_use_head = false`, as PaliGemma and pi0 use it).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SiglipConfig {
    /// Token width `D`.
    pub hidden_size: usize,
    /// MLP width.
    pub intermediate_size: usize,
    /// Number of encoder layers.
    pub num_hidden_layers: usize,
    /// Attention heads (head dim = `hidden_size / num_attention_heads`).
    pub num_attention_heads: usize,
    /// Input channels (3).
    pub num_channels: usize,
    /// Training resolution (square); the learned position table has `(image_size/patch_size)²` rows.
    pub image_size: usize,
    /// Patch size of the patchifying convolution (kernel = stride).
    pub patch_size: usize,
    /// LayerNorm epsilon.
    pub layer_norm_eps: f64,
}

impl SiglipConfig {
    /// `google/siglip-so400m-patch14-224` vision tower: 412,442,352 parameters without the head.
    pub fn so400m_patch14_224() -> Self {
        Self {
            hidden_size: 1152,
            intermediate_size: 4304,
            num_hidden_layers: 27,
            num_attention_heads: 16,
            num_channels: 3,
            image_size: 224,
            patch_size: 14,
            layer_norm_eps: 1e-6,
        }
    }

    /// A tiny tower for CPU tests (16×16 images, patch 4 → 4×4 tokens).
    pub fn tiny() -> Self {
        Self {
            hidden_size: 32,
            intermediate_size: 64,
            num_hidden_layers: 2,
            num_attention_heads: 2,
            num_channels: 3,
            image_size: 16,
            patch_size: 4,
            layer_norm_eps: 1e-6,
        }
    }

    /// Patches per side at the training resolution.
    pub fn grid(&self) -> usize {
        self.image_size / self.patch_size.max(1)
    }

    /// Checks divisibility constraints.
    pub fn validate(&self) -> Result<()> {
        if self.hidden_size == 0
            || self.num_attention_heads == 0
            || !self.hidden_size.is_multiple_of(self.num_attention_heads)
        {
            return Err(PolicyError::Config(format!(
                "siglip hidden_size {} not divisible by num_attention_heads {}",
                self.hidden_size, self.num_attention_heads
            )));
        }
        if self.patch_size == 0 || !self.image_size.is_multiple_of(self.patch_size) {
            return Err(PolicyError::Config(format!(
                "siglip image_size {} not divisible by patch_size {}",
                self.image_size, self.patch_size
            )));
        }
        Ok(())
    }

    /// Parameter count (HF naming; no pooling head).
    pub fn num_params(&self) -> usize {
        let d = self.hidden_size;
        let i = self.intermediate_size;
        let p = self.patch_size;
        let patch = self.num_channels * p * p * d + d;
        let pos = self.grid() * self.grid() * d;
        let layer = 2 * d + 4 * (d * d + d) + 2 * d + (d * i + i) + (i * d + d);
        patch + pos + self.num_hidden_layers * layer + 2 * d
    }
}

/// Width and FFN size of one modality expert of the backbone.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ExpertConfig {
    /// Token width of this expert.
    pub width: usize,
    /// GeGLU hidden size.
    pub mlp_dim: usize,
}

/// The shared-attention (mixture-of-transformers) backbone.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BackboneConfig {
    /// Number of layers (all experts have the same depth).
    pub depth: usize,
    /// Query heads.
    pub num_heads: usize,
    /// Key/value heads (1 = multi-query attention).
    pub num_kv_heads: usize,
    /// Head dimension shared by all experts.
    pub head_dim: usize,
    /// Vision-token expert.
    pub vision: ExpertConfig,
    /// Proprioception-token expert.
    pub proprio: ExpertConfig,
    /// Action-token expert.
    pub action: ExpertConfig,
    /// RoPE maximum wavelength.
    pub rope_theta: f64,
}

impl BackboneConfig {
    /// Checks head constraints.
    pub fn validate(&self) -> Result<()> {
        if self.num_kv_heads == 0 || !self.num_heads.is_multiple_of(self.num_kv_heads) {
            return Err(PolicyError::Config(format!(
                "num_heads {} must be a multiple of num_kv_heads {}",
                self.num_heads, self.num_kv_heads
            )));
        }
        if self.head_dim == 0 || !self.head_dim.is_multiple_of(2) {
            return Err(PolicyError::Config(format!("head_dim {} must be even (RoPE)", self.head_dim)));
        }
        if self.depth == 0 {
            return Err(PolicyError::Config("backbone depth must be ≥ 1".into()));
        }
        Ok(())
    }

    /// Parameters of one expert's layer stack plus its final norm.
    pub fn expert_params(&self, e: &ExpertConfig) -> usize {
        let w = e.width;
        let qd = self.num_heads * self.head_dim;
        let kvd = 2 * self.num_kv_heads * self.head_dim;
        let layer = w * qd + w * kvd + qd * w + w * 2 * e.mlp_dim + e.mlp_dim * w + 2 * w;
        self.depth * layer + w
    }

    /// Parameters of the whole backbone (3 experts).
    pub fn num_params(&self) -> usize {
        self.expert_params(&self.vision) + self.expert_params(&self.proprio) + self.expert_params(&self.action)
    }
}

/// The embodiment-specific MLP encoders/decoders.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HeadsConfig {
    /// Hidden width (paper: 1024).
    pub hidden: usize,
    /// Number of linear layers (paper: 3).
    pub layers: usize,
    /// LeakyReLU negative slope (PyTorch default 0.01).
    pub leaky_slope: f64,
}

/// Action and proprioception sizes of one embodiment.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct EmbodimentDims {
    /// Action dimension `D` of one step of the chunk.
    pub action_dim: usize,
    /// Proprioception dimension.
    pub proprio_dim: usize,
}

/// The two embodiments.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Embodiment {
    /// Human hand (egocentric video, no wrist camera).
    Human,
    /// Robot arm (ego + wrist camera).
    Robot,
}

impl Embodiment {
    /// Index into per-embodiment vectors (human 0, robot 1).
    pub fn index(self) -> usize {
        match self {
            Embodiment::Human => 0,
            Embodiment::Robot => 1,
        }
    }

    /// Lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            Embodiment::Human => "human",
            Embodiment::Robot => "robot",
        }
    }
}

/// EgoBridge alignment-loss settings (paper baseline: λ = 1e-4, DTW γ = 0.1, OT weight 1.0).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EgoBridgeConfig {
    /// Weight of the OT loss added to the flow losses.
    pub ot_weight: f64,
    /// Cost scale on each human sample's soft-DTW-nearest robot sample.
    pub lambda: f64,
    /// Soft-DTW smoothing γ.
    pub dtw_gamma: f64,
    /// Sinkhorn blur (ε = blur²).
    pub blur: f64,
    /// ε-scaling factor.
    pub scaling: f64,
    /// How many leading action dimensions enter soft-DTW (EgoVerse: xyz = 3).
    pub dtw_dims: usize,
}

impl Default for EgoBridgeConfig {
    fn default() -> Self {
        Self { ot_weight: 1.0, lambda: 1e-4, dtw_gamma: 0.1, blur: 0.05, scaling: 0.5, dtw_dims: 3 }
    }
}

/// Architecture variant (the paper's method and the baselines of its Table 3).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Variant {
    /// The paper's model: all vision tokens, embodiment-specific encoders/decoders.
    Separate,
    /// pi0-style: one action/proprio encoder and decoder shared by both embodiments (inputs
    /// zero-padded to the larger dimension, outputs cut to each embodiment's dimension).
    SharedHeads,
    /// CLS-token: vision tokens attention-pooled to one token (learned probe, one head).
    ClsToken,
    /// EgoBridge: separate heads plus its OT + soft-DTW latent-alignment loss.
    EgoBridge(EgoBridgeConfig),
}

/// Flow-matching settings (openpi / lerobot pi0 conventions; see crate docs).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FlowConfig {
    /// Beta α of the timestep distribution.
    pub beta_alpha: f64,
    /// Beta β of the timestep distribution.
    pub beta_beta: f64,
    /// `t = scale·Beta + offset`.
    pub time_scale: f64,
    /// `t = scale·Beta + offset`.
    pub time_offset: f64,
    /// Euler steps at inference.
    pub num_steps: usize,
    /// Smallest period of the sin/cos time embedding.
    pub min_period: f64,
    /// Largest period of the sin/cos time embedding.
    pub max_period: f64,
}

impl Default for FlowConfig {
    fn default() -> Self {
        Self {
            beta_alpha: 1.5,
            beta_beta: 1.0,
            time_scale: 0.999,
            time_offset: 0.001,
            num_steps: 10,
            min_period: 4e-3,
            max_period: 4.0,
        }
    }
}

/// The whole policy.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PolicyConfig {
    /// Vision tower.
    pub vision: SiglipConfig,
    /// Wrist-camera input resolution (square); its token grid is `wrist_image_size / patch_size`
    /// with bicubically interpolated position embeddings (paper: 112 → 8×8).
    pub wrist_image_size: usize,
    /// Backbone.
    pub backbone: BackboneConfig,
    /// Encoder/decoder MLPs.
    pub heads: HeadsConfig,
    /// Human action/proprio sizes.
    pub human: EmbodimentDims,
    /// Robot action/proprio sizes.
    pub robot: EmbodimentDims,
    /// Action chunk length `H` (paper: 30).
    pub horizon: usize,
    /// Actions of a chunk the executor runs before re-planning (paper: 15).
    pub execute: usize,
    /// Architecture variant.
    pub variant: Variant,
    /// Flow matching.
    pub flow: FlowConfig,
    /// Image augmentation applied to every camera image in training *and* at inference (the paper's
    /// supplementary: test-time augmentation avoids CFM getting stuck at a stationary point); `None`: off.
    /// Stored with the checkpoint, so inference uses the parameters the policy was trained with.
    #[serde(default)]
    pub augment: Option<trihands_dataset::image::Augment>,
    /// Proprioception features the model does not see (zeroed before the proprio encoder, in training
    /// and at inference; indices into the proprio vector of either embodiment). With chunk positions
    /// relative to the current TCP, the absolute position (features 0–2) is not needed to act and
    /// invites a shortcut — "move towards where the object usually is" — instead of looking.
    #[serde(default)]
    pub masked_proprio: Vec<usize>,
}

/// Largest width, depth, count or size any field of a [`PolicyConfig`] may have.
pub const MAX_DIM: usize = 1 << 16;
/// Most parameters a [`PolicyConfig`] may describe (a rough count by [`PolicyConfig::validate`]).
pub const MAX_PARAMS: u64 = 8_000_000_000;

impl PolicyConfig {
    /// The CPU test configuration (≈0.2M parameters).
    pub fn tiny() -> Self {
        let e = ExpertConfig { width: 32, mlp_dim: 64 };
        Self {
            vision: SiglipConfig::tiny(),
            wrist_image_size: 8,
            backbone: BackboneConfig {
                depth: 2,
                num_heads: 2,
                num_kv_heads: 1,
                head_dim: 16,
                vision: e,
                proprio: e,
                action: e,
                rope_theta: 10_000.0,
            },
            heads: HeadsConfig { hidden: 64, layers: 3, leaky_slope: 0.01 },
            human: EmbodimentDims { action_dim: 3, proprio_dim: 3 },
            robot: EmbodimentDims { action_dim: 4, proprio_dim: 4 },
            horizon: 30,
            execute: 15,
            variant: Variant::Separate,
            flow: FlowConfig::default(),
            augment: None,
            masked_proprio: Vec::new(),
        }
    }

    /// The paper's full-size model (SigLIP So400m/14-224; 6 layers of vision 2048/4096,
    /// proprio 1024/4096, action 1024/4096 experts, 8×256 query heads, 1 KV head; hidden-1024
    /// 3-layer heads). Action/proprio dims (10 = xyz + 6-D rotation + gripper) are this crate's
    /// choice; the paper's are not known here.
    pub fn paper() -> Self {
        Self {
            vision: SiglipConfig::so400m_patch14_224(),
            wrist_image_size: 112,
            backbone: BackboneConfig {
                depth: 6,
                num_heads: 8,
                num_kv_heads: 1,
                head_dim: 256,
                vision: ExpertConfig { width: 2048, mlp_dim: 4096 },
                proprio: ExpertConfig { width: 1024, mlp_dim: 4096 },
                action: ExpertConfig { width: 1024, mlp_dim: 4096 },
                rope_theta: 10_000.0,
            },
            heads: HeadsConfig { hidden: 1024, layers: 3, leaky_slope: 0.01 },
            human: EmbodimentDims { action_dim: 10, proprio_dim: 10 },
            robot: EmbodimentDims { action_dim: 10, proprio_dim: 10 },
            horizon: 30,
            execute: 15,
            variant: Variant::Separate,
            flow: FlowConfig::default(),
            augment: None,
            masked_proprio: Vec::new(),
        }
    }

    /// The same configuration with another variant.
    pub fn with_variant(mut self, variant: Variant) -> Self {
        self.variant = variant;
        self
    }

    /// Dimensions of one embodiment.
    pub fn dims(&self, e: Embodiment) -> EmbodimentDims {
        match e {
            Embodiment::Human => self.human,
            Embodiment::Robot => self.robot,
        }
    }

    /// Whether one encoder/decoder set is shared by both embodiments.
    pub fn shared_heads(&self) -> bool {
        matches!(self.variant, Variant::SharedHeads)
    }

    /// Wrist token grid per side.
    pub fn wrist_grid(&self) -> usize {
        self.wrist_image_size / self.vision.patch_size.max(1)
    }

    /// Checks the whole configuration, sizes included: every width, depth and count is bounded (see
    /// [`MAX_DIM`]) and the parameter count at most [`MAX_PARAMS`], so a damaged or hostile `config.json`
    /// is refused before anything is allocated.
    pub fn validate(&self) -> Result<()> {
        let v = &self.vision;
        let b = &self.backbone;
        let dims = [
            ("vision.hidden_size", v.hidden_size),
            ("vision.intermediate_size", v.intermediate_size),
            ("vision.num_attention_heads", v.num_attention_heads),
            ("vision.image_size", v.image_size),
            ("vision.patch_size", v.patch_size),
            ("vision.num_channels", v.num_channels),
            ("vision.num_hidden_layers", v.num_hidden_layers),
            ("wrist_image_size", self.wrist_image_size),
            ("backbone.depth", b.depth),
            ("backbone.num_heads", b.num_heads),
            ("backbone.num_kv_heads", b.num_kv_heads),
            ("backbone.head_dim", b.head_dim),
            ("backbone.vision.width", b.vision.width),
            ("backbone.vision.mlp_dim", b.vision.mlp_dim),
            ("backbone.proprio.width", b.proprio.width),
            ("backbone.proprio.mlp_dim", b.proprio.mlp_dim),
            ("backbone.action.width", b.action.width),
            ("backbone.action.mlp_dim", b.action.mlp_dim),
            ("heads.hidden", self.heads.hidden),
            ("heads.layers", self.heads.layers),
            ("human.action_dim", self.human.action_dim),
            ("human.proprio_dim", self.human.proprio_dim),
            ("robot.action_dim", self.robot.action_dim),
            ("robot.proprio_dim", self.robot.proprio_dim),
            ("horizon", self.horizon),
            ("execute", self.execute),
            ("flow.num_steps", self.flow.num_steps),
        ];
        for (name, d) in dims {
            if d > MAX_DIM {
                return Err(PolicyError::Config(format!("{name} = {d} is more than {MAX_DIM}")));
            }
            // Every size but the vision tower's depth must be at least 1.
            if d == 0 && name != "vision.num_hidden_layers" {
                return Err(PolicyError::Config(format!("{name} must be at least 1")));
            }
        }
        for (name, x) in [
            ("vision.layer_norm_eps", v.layer_norm_eps),
            ("backbone.rope_theta", b.rope_theta),
            ("heads.leaky_slope", self.heads.leaky_slope),
        ] {
            if !x.is_finite() {
                return Err(PolicyError::Config(format!("{name} = {x} is not finite")));
            }
        }
        // Dimensions ≤ 2^16: products of four stay far below u128's range.
        let wide = |d: usize| d as u128;
        let rough =
            wide(v.num_hidden_layers) * wide(v.hidden_size) * (4 * wide(v.hidden_size) + 2 * wide(v.intermediate_size))
                + wide(v.image_size / v.patch_size.max(1)).pow(2) * wide(v.hidden_size)
                + wide(b.depth)
                    * [b.vision, b.proprio, b.action]
                        .iter()
                        .map(|e| {
                            wide(e.width)
                                * (wide(b.num_heads + 2 * b.num_kv_heads) * wide(b.head_dim) * 2 + 3 * wide(e.mlp_dim))
                        })
                        .sum::<u128>()
                + wide(self.heads.layers) * wide(self.heads.hidden) * wide(self.heads.hidden);
        if rough > u128::from(MAX_PARAMS) {
            return Err(PolicyError::Config(format!("about {rough} parameters, more than {MAX_PARAMS}")));
        }
        self.vision.validate()?;
        self.backbone.validate()?;
        if !self.wrist_image_size.is_multiple_of(self.vision.patch_size) || self.wrist_image_size == 0 {
            return Err(PolicyError::Config(format!(
                "wrist_image_size {} not a positive multiple of patch_size {}",
                self.wrist_image_size, self.vision.patch_size
            )));
        }
        if self.horizon == 0 || self.execute == 0 || self.execute > self.horizon {
            return Err(PolicyError::Config(format!(
                "need 0 < execute ({}) ≤ horizon ({})",
                self.execute, self.horizon
            )));
        }
        if self.heads.layers < 1 {
            return Err(PolicyError::Config("heads.layers must be ≥ 1".into()));
        }
        for d in [self.human, self.robot] {
            if d.action_dim == 0 || d.proprio_dim == 0 {
                return Err(PolicyError::Config("action_dim and proprio_dim must be ≥ 1".into()));
            }
        }
        let widest = self.human.proprio_dim.max(self.robot.proprio_dim);
        if let Some(i) = self.masked_proprio.iter().find(|&&i| i >= widest) {
            return Err(PolicyError::Config(format!("masked_proprio index {i} ≥ proprio_dim {widest}")));
        }
        if self.flow.num_steps == 0 || self.flow.beta_alpha <= 0.0 || self.flow.beta_beta <= 0.0 {
            return Err(PolicyError::Config("flow: num_steps ≥ 1 and Beta parameters > 0 required".into()));
        }
        if let Variant::EgoBridge(eb) = &self.variant
            && (eb.blur <= 0.0 || eb.scaling <= 0.0 || eb.scaling >= 1.0 || eb.dtw_gamma <= 0.0)
        {
            return Err(PolicyError::Config("egobridge: blur > 0, 0 < scaling < 1, dtw_gamma > 0".into()));
        }
        Ok(())
    }

    /// Parameters of an MLP head from `input` to `output` with this config's hidden size/depth.
    pub fn mlp_params(&self, input: usize, output: usize) -> usize {
        let h = self.heads.hidden;
        let mut dims = vec![input];
        dims.extend(std::iter::repeat_n(h, self.heads.layers.saturating_sub(1)));
        dims.push(output);
        dims.windows(2).map(|w| w[0] * w[1] + w[1]).sum()
    }

    /// Embodiment head parameters (action encoder + action decoder + proprio encoder per set).
    pub fn heads_params(&self) -> usize {
        let wa = self.backbone.action.width;
        let wp = self.backbone.proprio.width;
        let set = |d: EmbodimentDims| {
            self.mlp_params(d.action_dim, wa) + self.mlp_params(wa, d.action_dim) + self.mlp_params(d.proprio_dim, wp)
        };
        if self.shared_heads() {
            set(EmbodimentDims {
                action_dim: self.human.action_dim.max(self.robot.action_dim),
                proprio_dim: self.human.proprio_dim.max(self.robot.proprio_dim),
            })
        } else {
            set(self.human) + set(self.robot)
        }
    }

    /// Parameter breakdown computed from the configuration alone.
    pub fn param_breakdown(&self) -> ParamBreakdown {
        let wv = self.backbone.vision.width;
        let wa = self.backbone.action.width;
        ParamBreakdown {
            vision_tower: self.vision.num_params(),
            projector: self.vision.hidden_size * wv + wv,
            cls_pool: if matches!(self.variant, Variant::ClsToken) { wv + 2 * wv * wv } else { 0 },
            backbone: self.backbone.num_params(),
            time_mlp: (2 * wa * wa + wa) + (wa * wa + wa),
            heads: self.heads_params(),
        }
    }

    /// Total parameter count (equals the allocated model's `num_params()`).
    pub fn num_params(&self) -> usize {
        self.param_breakdown().total()
    }
}

/// Where the parameters are.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct ParamBreakdown {
    /// SigLIP tower.
    pub vision_tower: usize,
    /// SigLIP width → vision-expert width projection (with bias).
    pub projector: usize,
    /// CLS-token attention pooling (only in that variant).
    pub cls_pool: usize,
    /// The three experts.
    pub backbone: usize,
    /// pi0 action-time MLP.
    pub time_mlp: usize,
    /// Embodiment-specific encoders/decoders.
    pub heads: usize,
}

impl ParamBreakdown {
    /// Sum of all parts.
    pub fn total(&self) -> usize {
        self.vision_tower + self.projector + self.cls_pool + self.backbone + self.time_mlp + self.heads
    }
}

/// The paper's stated total (arXiv 2606.06627, hyper-parameter table).
pub const PAPER_TOTAL_PARAMS: usize = 1_362_151_162;
