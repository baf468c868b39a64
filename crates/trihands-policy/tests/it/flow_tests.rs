//! Flow matching: closed-form checks and the toy 2-D bimodal distribution.

use rand::Rng;
use trihands_policy::burn::module::Module;
use trihands_policy::burn::nn::{Linear, LinearConfig};
use trihands_policy::burn::optim::{AdamConfig, GradientsParams};
use trihands_policy::burn::prelude::*;
use trihands_policy::burn::tensor::activation::silu;
use trihands_policy::config::FlowConfig;
use trihands_policy::flow::{euler_sample, gaussian, interpolate, masked_mse, sample_times, velocity_target};
use trihands_policy::layers::posemb_sincos;
use trihands_policy::train::step_rng;

use crate::common::{dev, host, max_abs_diff};

fn t3(v: &[f32], shape: [usize; 3]) -> Tensor<3> {
    Tensor::<1>::from_floats(v, &dev()).reshape(shape)
}

#[test]
fn interpolation_endpoints_and_velocity_is_its_derivative() {
    let mut rng = step_rng(1, 0);
    let (b, h, d) = (3, 4, 2);
    let eps = gaussian(&mut rng, b * h * d);
    let a = gaussian(&mut rng, b * h * d);
    let e = t3(&eps, [b, h, d]);
    let at = t3(&a, [b, h, d]);
    // t = 1 is pure noise, t = 0 is data
    assert!(max_abs_diff(&host(interpolate(e.clone(), at.clone(), &[1.0; 3])), &eps) < 1e-6);
    assert!(max_abs_diff(&host(interpolate(e.clone(), at.clone(), &[0.0; 3])), &a) < 1e-6);
    // finite difference in t equals the target ε − a
    let t = [0.3f32, 0.5, 0.9];
    let dt = 1e-2f32;
    let t2: Vec<f32> = t.iter().map(|x| x + dt).collect();
    let x1 = host(interpolate(e.clone(), at.clone(), &t));
    let x2 = host(interpolate(e.clone(), at.clone(), &t2));
    let fd: Vec<f32> = x1.iter().zip(&x2).map(|(p, q)| (q - p) / dt).collect();
    let u = host(velocity_target(e, at));
    assert!(max_abs_diff(&fd, &u) < 1e-3);
}

#[test]
fn masked_mse_ignores_padding() {
    let v = t3(&[1.0, 1.0, 5.0, 5.0], [1, 2, 2]);
    let u = t3(&[0.0; 4], [1, 2, 2]);
    let pad = Tensor::<1>::from_floats([1.0f32, 0.0].as_slice(), &dev()).reshape([1, 2]);
    let l = masked_mse(v, u, pad).into_scalar::<f32>();
    assert!((l - 1.0).abs() < 1e-6);
}

#[test]
fn timesteps_follow_scaled_beta_toward_noise() {
    let mut rng = step_rng(2, 0);
    let cfg = FlowConfig::default();
    let t = sample_times(&mut rng, 40_000, &cfg).expect("times");
    assert!(t.iter().all(|&x| (0.001..=1.0).contains(&x)));
    let mean = t.iter().map(|&x| f64::from(x)).sum::<f64>() / t.len() as f64;
    // E[Beta(1.5, 1)] = 0.6 → 0.999·0.6 + 0.001
    assert!((mean - 0.6004).abs() < 0.005, "mean {mean}");
    // P(t > 0.5) = 1 − (0.499/0.999)^1.5 ≈ 0.647: more weight on the noisy end
    let hi = t.iter().filter(|&&x| x > 0.5).count() as f64 / t.len() as f64;
    assert!((hi - (1.0 - (0.499f64 / 0.999).powf(1.5))).abs() < 0.01, "P(t>0.5) = {hi}");
}

#[test]
fn sincos_embedding_matches_openpi_layout() {
    let e = host(posemb_sincos(&[0.0, 0.25], 8, 4e-3, 4.0, &dev()));
    assert_eq!(&e[..8], &[0.0, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 1.0]);
    // largest period 4.0: sin(2π·0.25/4) in the last sin slot
    assert!((e[8 + 3] - (2.0 * std::f32::consts::PI * 0.25 / 4.0).sin()).abs() < 1e-6);
}

#[test]
fn euler_is_exact_for_a_point_mass_and_constant_fields() {
    let mut rng = step_rng(3, 0);
    let eps = gaussian(&mut rng, 12);
    let a: Vec<f32> = (0..12).map(|i| i as f32 * 0.1 - 0.5).collect();
    let at = t3(&a, [2, 3, 2]);
    // optimal field for data = a: v(x, t) = (x − a)/t; straight paths make Euler exact
    let x = euler_sample(t3(&eps, [2, 3, 2]), 7, |x, t| Ok((x - at.clone()).div_scalar(t))).expect("euler");
    assert!(max_abs_diff(&host(x), &a) < 1e-5);
    // constant field c: x(0) = ε − c
    let x = euler_sample(t3(&eps, [2, 3, 2]), 5, |x, _| Ok(x.zeros_like().add_scalar(0.5))).expect("euler");
    let want: Vec<f32> = eps.iter().map(|e| e - 0.5).collect();
    assert!(max_abs_diff(&host(x), &want) < 1e-5);
    assert!(euler_sample(t3(&eps, [2, 3, 2]), 0, |x, _| Ok(x)).is_err());
}

/// Gaussian data N(μ, σ²): the exact marginal velocity is affine in x; integrating it from
/// N(0, 1) noise must give mean μ and std σ (checks the direction of time and the target).
#[test]
fn euler_with_exact_gaussian_field_recovers_data_distribution() {
    let (mu, sigma) = (2.0f32, 0.5f32);
    let n = 4000;
    let mut rng = step_rng(4, 0);
    let eps = gaussian(&mut rng, n);
    let x = euler_sample(t3(&eps, [n, 1, 1]), 400, |x, t| {
        let s2 = t * t + (1.0 - t) * (1.0 - t) * sigma * sigma;
        let k = (t - (1.0 - t) * sigma * sigma) / s2;
        Ok((x.sub_scalar((1.0 - t) * mu)).mul_scalar(k).sub_scalar(mu))
    })
    .expect("euler");
    let v = host(x);
    let m = v.iter().sum::<f32>() / n as f32;
    let sd = (v.iter().map(|x| (x - m).powi(2)).sum::<f32>() / n as f32).sqrt();
    assert!((m - mu).abs() < 0.05, "mean {m}");
    assert!((sd - sigma).abs() < 0.05, "std {sd}");
}

#[derive(Module, Debug)]
struct ToyVelocity {
    l1: Linear,
    l2: Linear,
    l3: Linear,
}

impl ToyVelocity {
    fn new(device: &Device) -> Self {
        Self {
            l1: LinearConfig::new(2 + 1 + 16, 128).init(device),
            l2: LinearConfig::new(128, 128).init(device),
            l3: LinearConfig::new(128, 2).init(device),
        }
    }
    /// `x: [B, 2]`, `c: [B, 1]`, `t` per sample.
    fn forward(&self, x: Tensor<2>, c: Tensor<2>, t: &[f32]) -> Tensor<2> {
        let te = posemb_sincos(t, 16, 4e-3, 4.0, &x.device());
        let h = silu(self.l1.forward(Tensor::cat(vec![x, c, te], 1)));
        self.l3.forward(silu(self.l2.forward(h)))
    }
}

/// Target: given c ∈ [−1, 1], a = (±1, c) + N(0, 0.1²) with equal mode weights.
fn toy_target(rng: &mut impl Rng, c: f32) -> [f32; 2] {
    let s = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
    let n = gaussian(rng, 2);
    [s + 0.1 * n[0], c + 0.1 * n[1]]
}

fn energy_distance(x: &[[f32; 2]], y: &[[f32; 2]]) -> f64 {
    let d = |a: &[f32; 2], b: &[f32; 2]| f64::from(((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt());
    let mean = |p: &[[f32; 2]], q: &[[f32; 2]]| {
        let mut s = 0.0;
        for a in p {
            for b in q {
                s += d(a, b);
            }
        }
        s / (p.len() * q.len()) as f64
    };
    2.0 * mean(x, y) - mean(x, x) - mean(y, y)
}

/// Energy distance threshold: a sampler that collapses onto one mode scores ≈ 0.9 and one that
/// collapses to the conditional mean ≈ 1.0 (computed below); two independent 400-sample draws
/// of the target itself score ≈ 0.005. 0.1 therefore separates "both modes, right places"
/// from any mode collapse by an order of magnitude while tolerating small blur.
#[test]
fn toy_bimodal_flow_reproduces_both_modes() {
    let d = dev().autodiff();
    d.seed(7);
    let mut model = ToyVelocity::new(&d);
    let mut optim = AdamConfig::new().init();
    let cfg = FlowConfig::default();
    let bsz = 256;
    for step in 0..1500 {
        let mut rng = step_rng(11, step);
        let mut xs = Vec::with_capacity(bsz * 2);
        let mut cs = Vec::with_capacity(bsz);
        for _ in 0..bsz {
            let c: f32 = rng.random_range(-1.0..1.0);
            xs.extend(toy_target(&mut rng, c));
            cs.push(c);
        }
        let t = sample_times(&mut rng, bsz, &cfg).expect("t");
        let eps = gaussian(&mut rng, bsz * 2);
        let a = Tensor::<1>::from_floats(xs.as_slice(), &d).reshape([bsz, 1, 2]);
        let e = Tensor::<1>::from_floats(eps.as_slice(), &d).reshape([bsz, 1, 2]);
        let x_t = interpolate(e.clone(), a.clone(), &t).reshape([bsz, 2]);
        let u = velocity_target(e, a).reshape([bsz, 2]);
        let c = Tensor::<1>::from_floats(cs.as_slice(), &d).reshape([bsz, 1]);
        let loss = (model.forward(x_t, c, &t) - u).square().mean();
        let grads = GradientsParams::from_grads(loss.backward(), &model);
        let lr = if step < 1000 { 3e-3 } else { 1e-3 };
        model = optim.step(lr, model, grads);
    }
    let model = model.valid();
    let dv = dev();
    let n = 400;
    for (k, cond) in [-0.5f32, 0.5].into_iter().enumerate() {
        let mut rng = step_rng(99, k);
        let noise = gaussian(&mut rng, n * 2);
        let c = Tensor::<2>::full([n, 1], cond, &dv);
        let x =
            euler_sample(Tensor::<1>::from_floats(noise.as_slice(), &dv).reshape([n, 1, 2]), cfg.num_steps, |x, t| {
                Ok(model.forward(x.reshape([n, 2]), c.clone(), &vec![t; n]).reshape([n, 1, 2]))
            })
            .expect("sample");
        let v = host(x);
        let samples: Vec<[f32; 2]> = v.chunks(2).map(|p| [p[0], p[1]]).collect();
        let target: Vec<[f32; 2]> = (0..n).map(|_| toy_target(&mut rng, cond)).collect();
        let collapsed: Vec<[f32; 2]> = target.iter().map(|p| [p[0].abs(), p[1]]).collect();
        let mean_only: Vec<[f32; 2]> = target.iter().map(|p| [0.0, p[1]]).collect();
        let ed = energy_distance(&samples, &target);
        let ed_collapse = energy_distance(&collapsed, &target);
        let ed_mean = energy_distance(&mean_only, &target);
        assert!(ed_collapse > 0.7 && ed_mean > 0.7, "reference scores {ed_collapse} {ed_mean}");
        assert!(ed < 0.1, "energy distance {ed} at c = {cond} (collapse {ed_collapse})");
        let right = samples.iter().filter(|p| p[0] > 0.0).count() as f64 / n as f64;
        assert!((0.35..=0.65).contains(&right), "mode balance {right}");
        let near = samples.iter().filter(|p| (p[0].abs() - 1.0).abs() < 0.35 && (p[1] - cond).abs() < 0.35).count();
        assert!(near as f64 > 0.9 * n as f64, "{near} of {n} samples near a mode");
    }
}
