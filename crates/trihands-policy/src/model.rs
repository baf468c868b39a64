//! The policy network: vision tower → projector (→ CLS pooling) → backbone with embodiment heads.

use burn::module::{ModuleMapper, Param};
use burn::nn::{Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::activation::{silu, softmax};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::backbone::{Backbone, MASKED, block_bias};
use crate::config::{Embodiment, PolicyConfig, Variant};
use crate::error::{PolicyError, Result};
use crate::layers::{Mlp, linear, posemb_sincos};
use crate::siglip::SiglipVision;

/// One embodiment's encoders and decoder.
#[derive(Module, Debug)]
pub struct EmbodimentHeads {
    /// Noisy action → action-expert width.
    pub action_encoder: Mlp,
    /// Action-expert output → velocity.
    pub action_decoder: Mlp,
    /// Proprioception → proprio-expert width (one token).
    pub proprio_encoder: Mlp,
}

/// CLS-token baseline: one learned probe attention-pools the vision tokens.
#[derive(Module, Debug)]
pub struct ClsPool {
    /// The probe vector.
    pub probe: Param<Tensor<1>>,
    /// Key projection.
    pub key: Linear,
    /// Value projection.
    pub value: Linear,
}

/// Observation tensors of one minibatch, already normalised: images in `[-1, 1]`, NCHW;
/// proprio by the embodiment's [`crate::batch::NormStats`].
#[derive(Clone, Debug)]
pub struct ObsTensors {
    /// Ego camera `[B, 3, S, S]` (`S = vision.image_size`).
    pub ego: Tensor<4>,
    /// Wrist camera `[B, 3, s, s]` (`s = wrist_image_size`), absent for human data.
    pub wrist: Option<Tensor<4>>,
    /// Per-sample flag: the wrist image is real (false → its tokens are masked out as keys).
    pub wrist_valid: Vec<bool>,
    /// Proprioception `[B, D_p]`.
    pub proprio: Tensor<2>,
    /// Whose data this is.
    pub embodiment: Embodiment,
}

/// Vision prefix computed once per observation (reused by every Euler step).
#[derive(Clone, Debug)]
pub struct VisionPrefix {
    /// `[B, T_v, W_v]`.
    pub tokens: Tensor<3>,
    /// `key_valid[b·T_v + i]`.
    pub valid: Vec<bool>,
}

/// The whole model.
#[derive(Module, Debug)]
pub struct PolicyModel {
    /// SigLIP tower (its own learning rate).
    pub vision_tower: SiglipVision,
    /// SigLIP width → vision-expert width.
    pub projector: Linear,
    /// CLS pooling (CLS-token variant only).
    pub cls_pool: Option<ClsPool>,
    /// Backbone.
    pub backbone: Backbone,
    /// pi0 action-time MLP, first layer (`2W → W`).
    pub time_in: Linear,
    /// pi0 action-time MLP, second layer (`W → W`).
    pub time_out: Linear,
    /// `[human, robot]`, or one shared set.
    pub heads: Vec<EmbodimentHeads>,
    /// The configuration.
    #[module(skip)]
    pub config: PolicyConfig,
}

/// Re-draws every parameter from a private ChaCha8 stream, in module order, so initialisation is
/// reproducible and independent of the backend's global RNG (which concurrent users share):
/// matrices and kernels get Kaiming-uniform `U(±1/√fan_in)` (burn's default bound; `fan_in` =
/// first dim for `[in, out]` linear weights and embeddings, `in·kh·kw` for convolutions);
/// constant vectors (norm scales/shifts) are kept; other vectors (biases) become zero.
struct SeededInit {
    rng: ChaCha8Rng,
}

impl ModuleMapper for SeededInit {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let rng = &mut self.rng;
        let grad = |t: Tensor<D>| if t.device().is_autodiff() { t.set_require_grad(true) } else { t };
        param.map(|t| {
            let dims = t.dims();
            let device = t.device();
            let n: usize = dims.iter().product();
            if D == 1 {
                let vals = t.clone().try_into_vec_as::<f32>().unwrap_or_default();
                let constant = vals.windows(2).all(|w| w[0] == w[1]);
                return if constant { t } else { grad(t.zeros_like()) };
            }
            let fan_in = if D == 4 { dims[1..].iter().product::<usize>() } else { dims[0] };
            let bound = 1.0 / (fan_in.max(1) as f32).sqrt();
            let vals: Vec<f32> = (0..n).map(|_| rng.random_range(-bound..=bound)).collect();
            grad(Tensor::<1>::from_floats(vals.as_slice(), &device).reshape(dims))
        })
    }
}

impl PolicyModel {
    /// Allocates a model initialised reproducibly from `seed` (see the `SeededInit` notes).
    pub fn new_seeded(config: &PolicyConfig, seed: u64, device: &Device) -> Result<Self> {
        let m = Self::new(config, device)?;
        Ok(m.map(&mut SeededInit { rng: ChaCha8Rng::seed_from_u64(seed) }))
    }

    /// Allocates a model with burn's default initialisers (drawn from the backend's global RNG;
    /// use [`PolicyModel::new_seeded`] for reproducible weights).
    pub fn new(config: &PolicyConfig, device: &Device) -> Result<Self> {
        config.validate()?;
        let c = config;
        let wv = c.backbone.vision.width;
        let wa = c.backbone.action.width;
        let wp = c.backbone.proprio.width;
        let h = &c.heads;
        let set = |ad: usize, pd: usize| EmbodimentHeads {
            action_encoder: Mlp::new(ad, h.hidden, wa, h.layers, h.leaky_slope, device),
            action_decoder: Mlp::new(wa, h.hidden, ad, h.layers, h.leaky_slope, device),
            proprio_encoder: Mlp::new(pd, h.hidden, wp, h.layers, h.leaky_slope, device),
        };
        let heads = if c.shared_heads() {
            vec![set(c.human.action_dim.max(c.robot.action_dim), c.human.proprio_dim.max(c.robot.proprio_dim))]
        } else {
            vec![set(c.human.action_dim, c.human.proprio_dim), set(c.robot.action_dim, c.robot.proprio_dim)]
        };
        let cls_pool = matches!(c.variant, Variant::ClsToken).then(|| ClsPool {
            probe: Param::from_tensor(Tensor::zeros([wv], device)),
            key: LinearConfig::new(wv, wv).with_bias(false).init(device),
            value: LinearConfig::new(wv, wv).with_bias(false).init(device),
        });
        Ok(Self {
            vision_tower: SiglipVision::new(&c.vision, device),
            projector: LinearConfig::new(c.vision.hidden_size, wv).init(device),
            cls_pool,
            backbone: Backbone::new(&c.backbone, device),
            time_in: LinearConfig::new(2 * wa, wa).init(device),
            time_out: LinearConfig::new(wa, wa).init(device),
            heads,
            config: c.clone(),
        })
    }

    fn heads_for(&self, e: Embodiment) -> &EmbodimentHeads {
        let i = if self.heads.len() == 1 { 0 } else { e.index() };
        &self.heads[i.min(self.heads.len() - 1)]
    }

    /// Input width of `e`'s heads (its own dims, or the padded shared dims).
    fn head_dims(&self, e: Embodiment) -> (usize, usize) {
        let c = &self.config;
        if c.shared_heads() {
            (c.human.action_dim.max(c.robot.action_dim), c.human.proprio_dim.max(c.robot.proprio_dim))
        } else {
            let d = c.dims(e);
            (d.action_dim, d.proprio_dim)
        }
    }

    /// Checks the observation's shapes against the configuration.
    pub fn check_obs(&self, obs: &ObsTensors) -> Result<()> {
        let c = &self.config;
        let [b, ch, h, w] = obs.ego.dims();
        let s = c.vision.image_size;
        if ch != c.vision.num_channels || h != s || w != s {
            return Err(PolicyError::Shape(format!("ego image is [{b}, {ch}, {h}, {w}], expected [B, 3, {s}, {s}]")));
        }
        if let Some(wr) = &obs.wrist {
            let [wb, wc, wh, ww] = wr.dims();
            let s = c.wrist_image_size;
            if wb != b || wc != ch || wh != s || ww != s {
                return Err(PolicyError::Shape(format!(
                    "wrist image is [{wb}, {wc}, {wh}, {ww}], expected [{b}, 3, {s}, {s}]"
                )));
            }
            if obs.wrist_valid.len() != b {
                return Err(PolicyError::Shape(format!(
                    "wrist_valid has {} flags for {b} samples",
                    obs.wrist_valid.len()
                )));
            }
        }
        let [pb, pd] = obs.proprio.dims();
        let want = c.dims(obs.embodiment).proprio_dim;
        if pb != b || pd != want {
            return Err(PolicyError::Shape(format!("proprio is [{pb}, {pd}], expected [{b}, {want}]")));
        }
        Ok(())
    }

    /// Encodes the cameras into vision-expert tokens (ego grid, then wrist grid when present).
    pub fn encode_vision(&self, obs: &ObsTensors) -> Result<VisionPrefix> {
        let mut out = self.encode_vision_many(&[obs])?;
        out.pop().ok_or_else(|| PolicyError::Shape("no observation".into()))
    }

    /// [`PolicyModel::encode_vision`] of several observation batches (e.g. a cotraining step's
    /// robot and human minibatches) with one pass of the SigLIP tower over all their ego images
    /// and one over all their wrist images: the tower is per-sample, so this is the same
    /// function with half the graph nodes.
    pub fn encode_vision_many(&self, obs: &[&ObsTensors]) -> Result<Vec<VisionPrefix>> {
        for o in obs {
            self.check_obs(o)?;
        }
        let egos: Vec<Tensor<4>> = obs.iter().map(|o| o.ego.clone()).collect();
        let wrists: Vec<Tensor<4>> = obs.iter().filter_map(|o| o.wrist.clone()).collect();
        let n_wrist = wrists.len();
        let ego = self.vision_tower.forward(cat_batch(egos)?);
        let wrist = if n_wrist == 0 { None } else { Some(self.vision_tower.forward(cat_batch(wrists)?)) };
        let (mut e_at, mut w_at) = (0, 0);
        let mut out = Vec::with_capacity(obs.len());
        for o in obs {
            let b = o.ego.dims()[0];
            let e = if obs.len() == 1 { ego.clone() } else { ego.clone().narrow(0, e_at, b) };
            e_at += b;
            let w = match (&o.wrist, &wrist) {
                (Some(_), Some(wt)) => {
                    let w = if n_wrist == 1 { wt.clone() } else { wt.clone().narrow(0, w_at, b) };
                    w_at += b;
                    Some(w)
                }
                _ => None,
            };
            out.push(self.prefix_from_tokens(o, e, w));
        }
        Ok(out)
    }

    /// Projects (and, for the CLS variant, pools) one batch's tower outputs.
    fn prefix_from_tokens(&self, obs: &ObsTensors, ego: Tensor<3>, wrist: Option<Tensor<3>>) -> VisionPrefix {
        let b = obs.ego.dims()[0];
        let te = ego.dims()[1];
        let mut valid = Vec::new();
        let tokens = match wrist {
            Some(wt) => {
                let tw = wt.dims()[1];
                for s in 0..b {
                    valid.extend(std::iter::repeat_n(true, te));
                    let ok = obs.wrist_valid.get(s).copied().unwrap_or(false);
                    valid.extend(std::iter::repeat_n(ok, tw));
                }
                Tensor::cat(vec![ego, wt], 1)
            }
            None => {
                valid = vec![true; b * te];
                ego
            }
        };
        let tokens = linear(&self.projector, tokens);
        match &self.cls_pool {
            Some(pool) => {
                let [_, tv, wv] = tokens.dims();
                let keys = linear(&pool.key, tokens.clone());
                let probe = pool.probe.val().reshape([1, wv, 1]);
                let scores = keys.matmul(probe).reshape([b, tv]).mul_scalar((wv as f64).powf(-0.5));
                let mask: Vec<f32> = valid.iter().map(|&v| if v { 0.0 } else { MASKED }).collect();
                let mask = Tensor::<1>::from_floats(mask.as_slice(), &tokens.device()).reshape([b, tv]);
                let w = softmax(scores + mask, 1).reshape([b, 1, tv]);
                let pooled = w.matmul(linear(&pool.value, tokens));
                VisionPrefix { tokens: pooled, valid: vec![true; b] }
            }
            None => VisionPrefix { tokens, valid },
        }
    }

    /// Predicted velocity `v_θ(x_t, t, obs)` `[B, H, D_e]` and the action-expert latents
    /// `[B, H, W_a]` (EgoBridge aligns these). `x_t` is in normalised action units, `t` per sample.
    pub fn velocity(
        &self,
        prefix: &VisionPrefix,
        proprio: Tensor<2>,
        x_t: Tensor<3>,
        t: &[f32],
        embodiment: Embodiment,
    ) -> Result<(Tensor<3>, Tensor<3>)> {
        let mut out = self.velocity_many(vec![FlowQuery { prefix, proprio, x_t, t, embodiment }])?;
        out.pop().ok_or_else(|| PolicyError::Shape("no query".into()))
    }

    /// [`PolicyModel::velocity`] of several batches (each with its own embodiment's heads) with
    /// one pass of the shared time MLP and backbone over all of them. Shorter vision prefixes
    /// (a human batch has no wrist tokens) are padded with zero tokens that are masked out as
    /// keys and skipped by the RoPE positions, so every batch gets exactly the attention it
    /// would get alone: masked logits are −1e9 and their softmax weights are exactly 0.
    pub fn velocity_many(&self, queries: Vec<FlowQuery<'_>>) -> Result<Vec<(Tensor<3>, Tensor<3>)>> {
        let c = &self.config;
        let hz = queries.first().map_or(c.horizon, |q| q.x_t.dims()[1]);
        for q in &queries {
            let [b, h, d] = q.x_t.dims();
            let want = c.dims(q.embodiment).action_dim;
            if d != want || h != hz || q.t.len() != b || q.prefix.tokens.dims()[0] != b {
                return Err(PolicyError::Shape(format!(
                    "x_t is [{b}, {h}, {d}] with {} times and a prefix of batch {}, expected action dim {want} \
                     and horizon {hz}",
                    q.t.len(),
                    q.prefix.tokens.dims()[0]
                )));
            }
        }
        let Some(first) = queries.first() else { return Ok(Vec::new()) };
        let dev = first.x_t.device();
        let wa = c.backbone.action.width;
        let tv = queries.iter().map(|q| q.prefix.tokens.dims()[1]).max().unwrap_or(0);
        let pad = |x: Tensor<3>, to: usize| {
            let [b, n, d] = x.dims();
            if d == to { x } else { Tensor::cat(vec![x, Tensor::zeros([b, n, to - d], &dev)], 2) }
        };
        let (mut prefixes, mut p_toks, mut a_toks) = (Vec::new(), Vec::new(), Vec::new());
        let (mut times, mut key_valid, mut positions) = (Vec::new(), Vec::new(), Vec::new());
        let mut padded = false;
        for q in &queries {
            let [b, _, _] = q.x_t.dims();
            let (ad, pd) = self.head_dims(q.embodiment);
            let heads = self.heads_for(q.embodiment);
            a_toks.push(heads.action_encoder.forward(pad(q.x_t.clone(), ad)));
            let mut proprio = q.proprio.clone();
            if !c.masked_proprio.is_empty() {
                let [_, n] = proprio.dims();
                let keep: Vec<f32> = (0..n).map(|i| if c.masked_proprio.contains(&i) { 0.0 } else { 1.0 }).collect();
                proprio = proprio * Tensor::<1>::from_floats(keep.as_slice(), &dev).reshape([1, n]);
            }
            p_toks.push(heads.proprio_encoder.forward(pad(proprio.unsqueeze_dim::<3>(1), pd)));
            times.extend_from_slice(q.t);
            let [_, ti, wv] = q.prefix.tokens.dims();
            padded |= ti < tv;
            prefixes.push(if ti < tv {
                Tensor::cat(vec![q.prefix.tokens.clone(), Tensor::zeros([b, tv - ti, wv], &dev)], 1)
            } else {
                q.prefix.tokens.clone()
            });
            for s in 0..b {
                key_valid.extend_from_slice(q.prefix.valid.get(s * ti..(s + 1) * ti).unwrap_or(&[]));
                key_valid.extend(std::iter::repeat_n(false, tv - ti));
                key_valid.extend(std::iter::repeat_n(true, 1 + hz));
                positions.extend(0..ti);
                positions.extend(std::iter::repeat_n(ti, tv - ti));
                positions.extend(ti..ti + 1 + hz);
            }
        }
        let sizes: Vec<usize> = queries.iter().map(|q| q.x_t.dims()[0]).collect();
        let b_all: usize = sizes.iter().sum();
        let f = &c.flow;
        let temb =
            posemb_sincos(&times, wa, f.min_period, f.max_period, &dev).reshape([b_all, 1, wa]).repeat_dim(1, hz);
        let a_tok = Tensor::cat(vec![cat_batch(a_toks)?, temb], 2);
        let a_tok = linear(&self.time_out, silu(linear(&self.time_in, a_tok)));
        let bias = block_bias(b_all, tv, 1, hz, &key_valid, &dev);
        let xs = [cat_batch(prefixes)?, cat_batch(p_toks)?, a_tok];
        let [_, _, latent] = self.backbone.forward_at(xs, bias, padded.then_some(positions.as_slice()));
        let mut out = Vec::with_capacity(queries.len());
        let mut at = 0;
        for (q, &b) in queries.iter().zip(&sizes) {
            let lat = if queries.len() == 1 { latent.clone() } else { latent.clone().narrow(0, at, b) };
            at += b;
            let (ad, _) = self.head_dims(q.embodiment);
            let d = q.x_t.dims()[2];
            let v = self.heads_for(q.embodiment).action_decoder.forward(lat.clone());
            out.push((if ad == d { v } else { v.narrow(2, 0, d) }, lat));
        }
        Ok(out)
    }
}

/// One batch of a [`PolicyModel::velocity_many`] call.
#[derive(Clone, Debug)]
pub struct FlowQuery<'a> {
    /// Its vision prefix.
    pub prefix: &'a VisionPrefix,
    /// Normalised proprioception `[B, D_p]`.
    pub proprio: Tensor<2>,
    /// Noisy actions `[B, H, D_e]`.
    pub x_t: Tensor<3>,
    /// Flow time per sample.
    pub t: &'a [f32],
    /// Whose heads to use.
    pub embodiment: Embodiment,
}

/// Concatenates along the batch axis (no node for a single tensor).
fn cat_batch<const D: usize>(mut v: Vec<Tensor<D>>) -> Result<Tensor<D>> {
    match v.len() {
        0 => Err(PolicyError::Shape("empty batch list".into())),
        1 => v.pop().ok_or_else(|| PolicyError::Shape("empty batch list".into())),
        _ => Ok(Tensor::cat(v, 0)),
    }
}
