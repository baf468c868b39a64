//! EgoBridge alignment loss: debiased Sinkhorn divergence between human and robot action-expert
//! latents, with the cost of each human sample's soft-DTW-nearest robot sample scaled by λ.
//!
//! * Pseudo-pairs: `j*(i) = argmin_j softDTW_γ(a^h_i[:, :k], a^r_j[:, :k])` over the first `k`
//!   (`dtw_dims`, xyz) action dims, squared-Euclidean ground cost, unnormalised (tslearn).
//! * Cost: `C_ij = ½‖z^h_i − z^r_j‖² · W_ij` with `W = 1`, `W[i, j*(i)] = λ` — the **intended
//!   pairwise** cost. (The public EgoVerse code broadcasts geomloss's batched `(1, N, D)` inputs
//!   so that it computes `½‖x_j − y_j‖²·W_ij` instead; this crate does not reproduce that bug.)
//!   The self terms `OT(h, h)`, `OT(r, r)` of the debiased divergence use the plain `½‖·‖²`.
//! * Sinkhorn: log-domain, uniform weights, ε-scaling from `diameter²` down to `blur²` by
//!   `scaling²` per iteration, then a few iterations at `blur²`; `OT_ε = ⟨a, f⟩ + ⟨b, g⟩`.
//!   Gradients flow through the cost only (envelope theorem: `∂OT_ε/∂C = π`), as in geomloss.
//!
//! Potentials are computed on the host in f64 (batch sizes are small); only the cost matrix is a
//! differentiable tensor.

use burn::prelude::*;

use crate::config::EgoBridgeConfig;
use crate::error::{PolicyError, Result};

/// Soft-DTW (Cuturi & Blondel) between `x: [tx, d]` and `y: [ty, d]`, row-major.
pub fn soft_dtw(x: &[f64], y: &[f64], d: usize, gamma: f64) -> Result<f64> {
    if d == 0
        || !x.len().is_multiple_of(d)
        || !y.len().is_multiple_of(d)
        || x.is_empty()
        || y.is_empty()
        || gamma <= 0.0
    {
        return Err(PolicyError::Shape(format!(
            "soft-DTW inputs of {} and {} values, dim {d}, γ {gamma}",
            x.len(),
            y.len()
        )));
    }
    let (tx, ty) = (x.len() / d, y.len() / d);
    let w = ty + 1;
    let mut r = vec![f64::INFINITY; (tx + 1) * w];
    r[0] = 0.0;
    for i in 1..=tx {
        for j in 1..=ty {
            let xi = &x[(i - 1) * d..i * d];
            let yj = &y[(j - 1) * d..j * d];
            let cost: f64 = xi.iter().zip(yj).map(|(a, b)| (a - b).powi(2)).sum();
            let prev = [r[(i - 1) * w + j], r[i * w + j - 1], r[(i - 1) * w + j - 1]];
            r[i * w + j] = cost + softmin(&prev, gamma);
        }
    }
    Ok(r[tx * w + ty])
}

fn softmin(a: &[f64], gamma: f64) -> f64 {
    let m = a.iter().copied().fold(f64::INFINITY, f64::min);
    if !m.is_finite() {
        return m;
    }
    let s: f64 = a.iter().map(|v| (-(v - m) / gamma).exp()).sum();
    m - gamma * s.ln()
}

fn lse(v: impl Iterator<Item = f64>) -> f64 {
    let v: Vec<f64> = v.collect();
    let m = v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if !m.is_finite() {
        return m;
    }
    m + v.iter().map(|x| (x - m).exp()).sum::<f64>().ln()
}

/// Entropic OT between uniform measures with cost `c: [n, m]` (row-major), ε-scaling from
/// `diameter²` to `blur²`. Returns `(OT_ε, π)` with the transport plan `π: [n, m]`.
pub fn sinkhorn(c: &[f64], n: usize, m: usize, blur: f64, scaling: f64) -> Result<(f64, Vec<f64>)> {
    if n == 0 || m == 0 || c.len() != n * m || c.iter().any(|v| !v.is_finite()) {
        return Err(PolicyError::Numerical(format!("Sinkhorn needs a finite {n}×{m} cost ({} values)", c.len())));
    }
    let (la, lb) = (-(n as f64).ln(), -(m as f64).ln());
    let cmax = c.iter().copied().fold(0.0f64, f64::max);
    let eps_end = blur * blur;
    let mut eps_list = Vec::new();
    // cost is ½‖·‖², so diameter² ≈ 2·max C
    let mut eps = (2.0 * cmax).max(eps_end);
    while eps > eps_end {
        eps_list.push(eps);
        eps *= scaling * scaling;
    }
    eps_list.extend(std::iter::repeat_n(eps_end, 20));
    let mut f = vec![0f64; n];
    let mut g = vec![0f64; m];
    for &e in &eps_list {
        let f_new: Vec<f64> = (0..n).map(|i| -e * lse((0..m).map(|j| lb + (g[j] - c[i * m + j]) / e))).collect();
        let g_new: Vec<f64> = (0..m).map(|j| -e * lse((0..n).map(|i| la + (f[i] - c[i * m + j]) / e))).collect();
        f.iter_mut().zip(&f_new).for_each(|(a, b)| *a = 0.5 * (*a + b));
        g.iter_mut().zip(&g_new).for_each(|(a, b)| *a = 0.5 * (*a + b));
    }
    // final (unaveraged) update at ε_end
    let e = eps_end;
    let f2: Vec<f64> = (0..n).map(|i| -e * lse((0..m).map(|j| lb + (g[j] - c[i * m + j]) / e))).collect();
    let g2: Vec<f64> = (0..m).map(|j| -e * lse((0..n).map(|i| la + (f2[i] - c[i * m + j]) / e))).collect();
    let ot = f2.iter().sum::<f64>() / n as f64 + g2.iter().sum::<f64>() / m as f64;
    let mut plan = vec![0f64; n * m];
    for i in 0..n {
        for j in 0..m {
            plan[i * m + j] = (la + lb + (f2[i] + g2[j] - c[i * m + j]) / e).exp();
        }
    }
    Ok((ot, plan))
}

/// `½‖x_i − y_j‖²` as a `[n, m]` tensor for `x: [n, F]`, `y: [m, F]`.
pub fn half_sq_dists(x: Tensor<2>, y: Tensor<2>) -> Tensor<2> {
    let xx = x.clone().square().sum_dim(1); // [n,1]
    let yy = y.clone().square().sum_dim(1).transpose(); // [1,m]
    let xy = x.matmul(y.transpose());
    ((xx + yy) - xy.mul_scalar(2.0)).clamp_min(0.0).mul_scalar(0.5)
}

/// `OT_ε` with a gradient through `cost` (plan held constant).
fn ot_term(cost: Tensor<2>, blur: f64, scaling: f64) -> Result<Tensor<1>> {
    let [n, m] = cost.dims();
    let host: Vec<f64> = cost
        .try_to_vec_as::<f32>()
        .map_err(|e| PolicyError::Numerical(format!("reading OT cost: {e:?}")))?
        .into_iter()
        .map(f64::from)
        .collect();
    let (ot, plan) = sinkhorn(&host, n, m, blur, scaling)?;
    let lin: f64 = plan.iter().zip(&host).map(|(p, c)| p * c).sum();
    let plan32: Vec<f32> = plan.iter().map(|&p| p as f32).collect();
    let plan_t = Tensor::<1>::from_floats(plan32.as_slice(), &cost.device()).reshape([n, m]);
    Ok((cost * plan_t).sum().add_scalar(ot - lin))
}

/// Pseudo-pair weight matrix `W: [n_h, n_r]` from raw action chunks (`[B, H, D_e]` row-major).
pub fn dtw_weights(
    human: &[f32],
    human_dim: usize,
    robot: &[f32],
    robot_dim: usize,
    horizon: usize,
    cfg: &EgoBridgeConfig,
) -> Result<(Vec<f64>, usize, usize)> {
    let k = cfg.dtw_dims.min(human_dim).min(robot_dim).max(1);
    let cut = |a: &[f32], d: usize| -> Vec<Vec<f64>> {
        a.chunks(horizon * d)
            .map(|s| s.chunks(d).flat_map(|step| step.iter().take(k).map(|&v| f64::from(v))).collect())
            .collect()
    };
    let hs = cut(human, human_dim);
    let rs = cut(robot, robot_dim);
    let (nh, nr) = (hs.len(), rs.len());
    let mut w = vec![1.0f64; nh * nr];
    for (i, h) in hs.iter().enumerate() {
        let mut best = (f64::INFINITY, 0usize);
        for (j, r) in rs.iter().enumerate() {
            let d = soft_dtw(h, r, k, cfg.dtw_gamma)?;
            if d < best.0 {
                best = (d, j);
            }
        }
        w[i * nr + best.1] = cfg.lambda;
    }
    Ok((w, nh, nr))
}

/// Debiased Sinkhorn divergence `S = OT(h, r; C·W) − ½OT(h, h) − ½OT(r, r)` between flattened
/// latents `zh: [n_h, F]`, `zr: [n_r, F]`.
pub fn ot_loss(zh: Tensor<2>, zr: Tensor<2>, w: &[f64], cfg: &EgoBridgeConfig) -> Result<Tensor<1>> {
    let [nh, _] = zh.dims();
    let [nr, _] = zr.dims();
    if w.len() != nh * nr {
        return Err(PolicyError::Shape(format!("W has {} entries for {nh}×{nr}", w.len())));
    }
    let w32: Vec<f32> = w.iter().map(|&v| v as f32).collect();
    let wt = Tensor::<1>::from_floats(w32.as_slice(), &zh.device()).reshape([nh, nr]);
    let cxy = half_sq_dists(zh.clone(), zr.clone()) * wt;
    let cxx = half_sq_dists(zh.clone(), zh);
    let cyy = half_sq_dists(zr.clone(), zr);
    let xy = ot_term(cxy, cfg.blur, cfg.scaling)?;
    let xx = ot_term(cxx, cfg.blur, cfg.scaling)?;
    let yy = ot_term(cyy, cfg.blur, cfg.scaling)?;
    Ok(xy - (xx + yy).mul_scalar(0.5))
}
