//! Conditional flow matching, openpi/lerobot pi0 convention: **t = 1 is noise, t = 0 is data**.
//!
//! * `x_t = t·ε + (1 − t)·a`, velocity target `u = dx_t/dt = ε − a`;
//! * `t = time_scale·Beta(α, β) + time_offset` (default `0.999·Beta(1.5, 1) + 0.001`, which puts
//!   more weight on the noisy end);
//! * loss: squared error averaged over action dims, then over valid (unpadded) chunk steps;
//! * sampling: Euler from `t = 1` to `0` with `dt = −1/N`, evaluating `t = 1, 1 − 1/N, …, 1/N`.

use burn::prelude::*;
use rand::Rng;
use rand_distr::{Beta, Distribution, StandardNormal};

use crate::config::FlowConfig;
use crate::error::{PolicyError, Result};

/// Draws `n` flow times from the configured scaled Beta distribution.
pub fn sample_times<R: Rng + ?Sized>(rng: &mut R, n: usize, cfg: &FlowConfig) -> Result<Vec<f32>> {
    let beta = Beta::new(cfg.beta_alpha, cfg.beta_beta)
        .map_err(|e| PolicyError::Config(format!("Beta({}, {}): {e}", cfg.beta_alpha, cfg.beta_beta)))?;
    Ok((0..n).map(|_| (cfg.time_scale * beta.sample(rng) + cfg.time_offset) as f32).collect())
}

/// `n` standard-normal values.
pub fn gaussian<R: Rng + ?Sized>(rng: &mut R, n: usize) -> Vec<f32> {
    (0..n).map(|_| StandardNormal.sample(rng)).collect()
}

/// Per-sample `t` as a `[B, 1, 1]` tensor.
pub fn time_tensor(t: &[f32], device: &Device) -> Tensor<3> {
    Tensor::<1>::from_floats(t, device).reshape([t.len(), 1, 1])
}

/// `x_t = t·ε + (1 − t)·a` for `noise`, `actions`: `[B, H, D]`.
pub fn interpolate(noise: Tensor<3>, actions: Tensor<3>, t: &[f32]) -> Tensor<3> {
    let tt = time_tensor(t, &noise.device());
    noise * tt.clone() + actions * (tt.neg().add_scalar(1.0))
}

/// Velocity target `u = ε − a` (the time derivative of [`interpolate`]).
pub fn velocity_target(noise: Tensor<3>, actions: Tensor<3>) -> Tensor<3> {
    noise - actions
}

/// Masked MSE: `Σ_{b,h} pad[b,h]·mean_d (v − u)² / Σ pad` (`pad`: `[B, H]`, 1 = valid step).
pub fn masked_mse(v: Tensor<3>, u: Tensor<3>, pad: Tensor<2>) -> Tensor<1> {
    let per_step: Tensor<2> = (v - u).square().mean_dim(2).squeeze_dim(2);
    let denom = pad.clone().sum().clamp_min(1.0);
    (per_step * pad).sum() / denom
}

/// Euler integration of `dx/dt = v(x, t)` from `t = 1` (`x = noise`) to `t = 0` in `steps` steps.
pub fn euler_sample<F>(noise: Tensor<3>, steps: usize, mut v: F) -> Result<Tensor<3>>
where
    F: FnMut(Tensor<3>, f32) -> Result<Tensor<3>>,
{
    if steps == 0 {
        return Err(PolicyError::Config("Euler integration needs ≥ 1 step".into()));
    }
    let dt = -1.0 / steps as f32;
    let mut x = noise;
    for i in 0..steps {
        let t = 1.0 + i as f32 * dt;
        let vel = v(x.clone(), t)?;
        x = x + vel.mul_scalar(dt);
    }
    Ok(x)
}
