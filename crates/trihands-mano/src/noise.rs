//! Calibrated keypoint noise (the paper's noise ablation).
//!
//! [`NoiseModel::fit`] takes two label sources for the same frames (e.g. a monocular estimator and the
//! triangulated labels) and fits, per keypoint and per axis, a Gaussian to their difference
//! `e = noisy − reference`: mean `μ` and standard deviation `σ` (population, over the frames where both are
//! valid). [`NoiseModel::inject`] adds zero-mean Gaussian noise `k·σ ⊙ n`, `n ~ N(0, I)`, to a sequence from a
//! seeded ChaCha8 generator, so the same seed gives the same noise on every machine. The mean `μ` (the
//! systematic offset between the sources) is reported but not injected unless `with_bias` is set.

use nalgebra::Vector3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::error::{ManoError, Result};

/// Per-keypoint, per-axis Gaussian error model.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct NoiseModel {
    /// Mean error per keypoint (metres).
    pub mean: Vec<Vector3<f64>>,
    /// Standard deviation per keypoint and axis (metres).
    pub std: Vec<Vector3<f64>>,
    /// Frames used per keypoint.
    pub samples: Vec<usize>,
}

impl NoiseModel {
    /// Fits the model from two sources, `[frame][keypoint]`, `None` = missing.
    pub fn fit(noisy: &[Vec<Option<Vector3<f64>>>], reference: &[Vec<Option<Vector3<f64>>>]) -> Result<Self> {
        if noisy.len() != reference.len() || noisy.is_empty() {
            return Err(ManoError::InvalidInput(format!(
                "noise fit needs equally long non-empty sources, got {} and {} frames",
                noisy.len(),
                reference.len()
            )));
        }
        let k = noisy[0].len();
        if k == 0 || noisy.iter().chain(reference).any(|f| f.len() != k) {
            return Err(ManoError::InvalidInput("every frame must have the same keypoint count".into()));
        }
        let mut sum = vec![Vector3::zeros(); k];
        let mut sq = vec![Vector3::zeros(); k];
        let mut n = vec![0usize; k];
        for (a, b) in noisy.iter().zip(reference) {
            for j in 0..k {
                if let (Some(p), Some(q)) = (a[j], b[j])
                    && p.iter().chain(q.iter()).all(|x| x.is_finite())
                {
                    let e = p - q;
                    sum[j] += e;
                    sq[j] += e.component_mul(&e);
                    n[j] += 1;
                }
            }
        }
        if let Some(j) = n.iter().position(|&c| c < 2) {
            return Err(ManoError::InvalidInput(format!("keypoint {j} has fewer than 2 valid pairs")));
        }
        let mean: Vec<Vector3<f64>> = sum.iter().zip(&n).map(|(s, &c)| s / c as f64).collect();
        let std = sq
            .iter()
            .zip(&mean)
            .zip(&n)
            .map(|((s, m), &c)| (s / c as f64 - m.component_mul(m)).map(|v| v.max(0.0).sqrt()))
            .collect();
        Ok(Self { mean, std, samples: n })
    }

    /// An isotropic model with the same σ for every keypoint and axis.
    pub fn isotropic(keypoints: usize, sigma: f64) -> Self {
        Self {
            mean: vec![Vector3::zeros(); keypoints],
            std: vec![Vector3::repeat(sigma); keypoints],
            samples: vec![0; keypoints],
        }
    }

    /// Adds noise at `k ×` the fitted σ to a sequence `[frame][keypoint]` (in place), seeded.
    /// With `with_bias`, the fitted mean (times 1, not k) is added as well.
    pub fn inject(&self, sequence: &mut [Vec<Vector3<f64>>], k: f64, seed: u64, with_bias: bool) -> Result<()> {
        if !k.is_finite() || k < 0.0 {
            return Err(ManoError::InvalidInput(format!("noise scale {k} must be finite and ≥ 0")));
        }
        if let Some(f) = sequence.iter().position(|f| f.len() != self.std.len()) {
            return Err(ManoError::InvalidInput(format!(
                "frame {f} has {} keypoints, the noise model {}",
                sequence[f].len(),
                self.std.len()
            )));
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        for frame in sequence.iter_mut() {
            for (j, p) in frame.iter_mut().enumerate() {
                let n = Vector3::new(
                    StandardNormal.sample(&mut rng),
                    StandardNormal.sample(&mut rng),
                    StandardNormal.sample(&mut rng),
                );
                *p += k * self.std[j].component_mul(&n);
                if with_bias {
                    *p += self.mean[j];
                }
            }
        }
        Ok(())
    }
}
