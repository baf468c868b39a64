//! # trihands-policy
//!
//! The cotrained conditional flow-matching policy of TriHands ("What Matters When Cotraining
//! Robot Manipulation Policies on Everyday Human Videos?"), written with burn 0.22.
//!
//! ## Architecture ([`model::PolicyModel`])
//! * **Vision**: a SigLIP ViT ([`siglip::SiglipVision`], HF names, no pooling head; So400m/14-224
//!   has 412,442,352 parameters). The ego camera gives `(S/p)²` tokens (paper 16×16); the robot
//!   wrist camera is fed at `wrist_image_size` (paper 112 → 8×8 tokens) with bicubically
//!   interpolated position embeddings. A projector (Linear with bias) maps to the vision expert.
//! * **Backbone** ([`backbone::Backbone`]): `depth` layers of one joint attention over
//!   `[vision; proprio; actions]` tokens with per-modality experts (own RMSNorms, fused QKV, O and
//!   GeGLU FFN of their own widths), MQA (paper 8 query heads × 256, 1 KV head), split-half RoPE.
//!   A cotraining step runs the robot and human minibatches through the shared layers in one
//!   pass ([`model::PolicyModel::velocity_many`]); the losses equal separate passes exactly.
//! * **Mask** (pi0 family, chosen here): three blocks — vision tokens attend bidirectionally to
//!   each other only; the proprio token attends to vision and itself; action tokens attend to
//!   everything (bidirectionally within the chunk). Missing wrist cameras (human data) are
//!   masked out as keys; a batch without any wrist image simply omits those tokens, which is
//!   exactly equivalent. RoPE positions are `0..T` in token order (no gaps for masked tokens).
//! * **Heads**: embodiment-specific 3-layer LeakyReLU MLPs (hidden 1024 in the paper): action
//!   encoder, action decoder, proprio encoder per embodiment. The noisy action token is combined
//!   with a sin/cos time embedding by pi0's action-time MLP (`concat → Linear(2W→W) → swish →
//!   Linear(W→W)`).
//! * **Variants** ([`config::Variant`]): `Separate` (paper), `SharedHeads` (pi0: one head set,
//!   zero-padded inputs), `ClsToken` (one attention-pooled vision token), `EgoBridge` (OT +
//!   soft-DTW latent alignment, [`egobridge`]).
//!
//! ## Flow matching ([`flow`]; openpi / lerobot convention)
//! `t = 1` is noise, `t = 0` is data: `x_t = t·ε + (1 − t)·a`, target `u = ε − a`,
//! `t = 0.999·Beta(1.5, 1) + 0.001`, MSE over action dims and valid steps. Sampling integrates
//! Euler from `t = 1` with `dt = −1/N` (N = 10) from caller-supplied noise.
//!
//! ## Training ([`train`])
//! Algorithm 2: independent, equal-size human and robot minibatches per step, losses summed;
//! robot-only is `cotrain = false`. Adam (β = 0.9, 0.95, ε = 1e-8), LR 3e-5 for the vision tower
//! and 3e-4 for the rest (two parameter groups, split by module), global-norm clipping to 1.0
//! (computed over all gradients, like PyTorch's `clip_grad_norm_`; burn's own clipping is per
//! tensor), linear warmup then cosine decay to 10 %. An optional exponential moving average of
//! the weights ([`ema`], `TrainConfig::ema_decay`) is what validation and inference then run.
//! Checkpoints: one folder with `config.json`, `stats.json`, `train_state.json`, `model.bpk`,
//! `optim.bpk` (and `ema.bpk` with an average), written to a temporary sibling and renamed; resuming continues bit-exactly on CPU because step `s` draws
//! all its randomness from stream `s` of the seed.
//!
//! ## Data ([`batch`])
//! Host-side `Vec<f32>` types (no burn types) documented in [`batch`]; the dataset crate fills
//! them and never depends on burn. Actions and proprio are normalised per embodiment with
//! [`batch::NormStats`] (mean/std, std floored at 1e-3) and denormalised by [`policy::Policy::act`].
//! Training sets feed the trainer either decoded in memory ([`data::TrainSetSource`]) or streamed from
//! disk by worker threads into a bounded prefetch queue ([`stream::StreamingSource`], same batches bit for
//! bit, memory bounded by the per-sample index). `TrainConfig::init_vision` starts the vision tower from
//! an HF SigLIP `model.safetensors` ([`import::init_vision_tower`], shapes checked tensor by tensor).
//!
//! ## Backends ([`device::parse_device`])
//! `flex` (default, pure-Rust CPU; the fused kernels), `ndarray` (feature `ndarray`, deprecated in burn),
//! `wgpu` (feature `wgpu`; Mesa's lavapipe where there is no GPU), `cuda` (feature `cuda`). The test
//! `backends` (`cargo test -p trihands-policy --features ndarray,wgpu --test backends`) checks that the
//! tiny model's forward pass, loss, gradients and a training step agree on flex, ndarray and wgpu to `1e-4`
//! of each tensor's scale. Training with wrist images smaller than the ego images needs the backward pass
//! of bicubic interpolation (the wrist position embeddings), which burn 0.22 has on flex only:
//! [`Trainer::new`] refuses that configuration on other backends (inference works everywhere).
//!
//! Building `cuda` needs internet access once: `burn-cuda` → `cubecl-cuda` → `cubecl-llvm` depends on
//! `tracel-llvm-bundler`, whose build script downloads a prebuilt LLVM 23.1 bundle from the
//! `tracel-ai/tracel-llvm` GitHub releases (`v23.1.0-4`, `linux-x64.tar.xz` and `linux-x64.checksums.json`)
//! into `~/.cache/tracel/` and unpacks it under `~/.local/share/tracel/`; offline, place both files in
//! `~/.cache/tracel/` (named `tracel-llvm-23.1.0-4-linux-x64.tar.xz` / `….checksums.json`) and set
//! `TRACEL_LLVM_BUNDLER_SKIP_CHECKSUM_DOWNLOAD=1`. No CUDA toolkit is needed to compile (cudarc loads the
//! driver, NVRTC and NCCL at run time).
//!
//! ## Several devices ([`Trainer::set_data_parallel`])
//! Data-parallel training on one machine: equal shares of each minibatch per device, gradients averaged
//! with burn's multi-device reduction (`GradientsParams::to_device` + `GradientsAccumulator`), one
//! optimiser step. burn 0.22.1's collective all-reduce (`burn::tensor::distributed`) runs only on CUDA
//! and the remote backend, so it is not used (see the README's "Multi-device / multi-node").

pub mod backbone;
pub mod batch;
pub mod config;
pub mod data;
pub mod device;
pub mod egobridge;
pub mod ema;
pub mod error;
pub mod flow;
mod fused;
pub mod import;
pub mod layers;
pub mod memory;
pub mod model;
pub mod policy;
pub mod siglip;
pub mod stream;
pub mod synthetic;
pub mod train;
pub mod training_data;

pub use batch::{ImageBatch, NormStats, Observation, PolicyStats, TrainBatch};
/// burn, re-exported for callers that need its types (`Device`, tensors).
pub use burn;
pub use config::{Embodiment, PolicyConfig, Variant};
pub use error::{PolicyError, Result};
pub use policy::{ActionChunk, Policy};
pub use train::{DataSource, StepPlan, TrainConfig, Trainer};
pub use training_data::{TrainingData, TrainingSetInfo};
