//! The paper's evaluation statistics: success rates with exact (Clopper–Pearson) and Wilson score intervals,
//! and the mean success rate over tasks with a Gaussian interval.
//!
//! All intervals are two-sided at a given confidence level (e.g. 0.95) and agree with scipy
//! (`binomtest(k, n).proportion_ci(method='exact' | 'wilson')`, `norm.interval`) to 1e-9 or better; see
//! `tests/golden_stats.rs` and `fixtures/sim/gen_stats.py`.

use serde::{Deserialize, Serialize};
use statrs::function::{beta, erf};

use crate::error::{Result, SimError};

/// A point estimate with a two-sided confidence interval, `lower ≤ estimate ≤ upper`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Interval {
    /// The point estimate (the observed proportion `k / n`, or the sample mean).
    pub estimate: f64,
    /// The lower end of the interval.
    pub lower: f64,
    /// The upper end of the interval.
    pub upper: f64,
}

impl Interval {
    /// `upper − lower`.
    pub fn width(&self) -> f64 {
        self.upper - self.lower
    }

    /// Whether `x` lies inside the closed interval.
    pub fn contains(&self, x: f64) -> bool {
        self.lower <= x && x <= self.upper
    }
}

fn check_confidence(confidence: f64) -> Result<()> {
    if confidence.is_finite() && confidence > 0.0 && confidence < 1.0 {
        Ok(())
    } else {
        Err(SimError::InvalidConfig(format!("confidence level must lie in (0, 1), got {confidence}")))
    }
}

fn check_counts(k: u64, n: u64) -> Result<()> {
    if n == 0 {
        return Err(SimError::InvalidConfig("a proportion needs at least one trial (n = 0)".to_owned()));
    }
    if k > n {
        return Err(SimError::InvalidConfig(format!("{k} successes out of {n} trials (k > n)")));
    }
    Ok(())
}

/// The two-sided normal critical value `z = Φ⁻¹((1 + confidence) / 2)`; 1.959963984540054 for 0.95.
///
/// Computed from the upper tail `α = 1 − confidence` (so confidences near 1 keep their precision) with
/// statrs' inverse complementary error function, which is accurate to a few ulps. (No Newton polish on
/// `erfc`: statrs' forward `erfc` is off by ~1e-12 near the 95 % point, which would pull `z` away.)
pub fn two_sided_z(confidence: f64) -> Result<f64> {
    check_confidence(confidence)?;
    // P(|Z| > z) = erfc(z / √2) = α.
    let z = std::f64::consts::SQRT_2 * erf::erfc_inv(1.0 - confidence);
    if z.is_finite() && z > 0.0 {
        Ok(z)
    } else {
        Err(SimError::InvalidConfig(format!("no finite normal quantile for confidence {confidence}")))
    }
}

/// The `p`-quantile of Beta(a, b): the `x` with `I_x(a, b) = p`, by bisection down to adjacent floats.
///
/// Bisection needs only monotonicity of the regularised incomplete beta, so it cannot diverge where Newton
/// steps would overshoot (the densities of Beta(1, n) and Beta(n, 1) are steep at one end).
fn beta_quantile(p: f64, a: f64, b: f64) -> Result<f64> {
    let (mut lo, mut hi) = (0.0_f64, 1.0_f64);
    // 1100 halvings reach adjacent floats anywhere in [0, 1], subnormals included.
    for _ in 0..1100 {
        let mid = 0.5 * (lo + hi);
        if mid <= lo || mid >= hi {
            break;
        }
        let cdf = beta::checked_beta_reg(a, b, mid)
            .map_err(|e| SimError::InvalidConfig(format!("incomplete beta I_{mid}({a}, {b}): {e}")))?;
        if cdf < p {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    Ok(0.5 * (lo + hi))
}

/// The exact (Clopper–Pearson) interval for `k` successes in `n` trials.
///
/// lower = Beta quantile `α/2` of Beta(k, n − k + 1) (0 when k = 0); upper = Beta quantile `1 − α/2` of
/// Beta(k + 1, n − k) (1 when k = n), computed as `1 −` the `α/2` quantile of Beta(n − k, k + 1), so the
/// interval of `n − k` is exactly the mirror image of the interval of `k`.
pub fn clopper_pearson(k: u64, n: u64, confidence: f64) -> Result<Interval> {
    check_confidence(confidence)?;
    check_counts(k, n)?;
    let half_alpha = 0.5 * (1.0 - confidence);
    let (kf, nf) = (k as f64, n as f64);
    let lower = if k == 0 { 0.0 } else { beta_quantile(half_alpha, kf, nf - kf + 1.0)? };
    let upper = if k == n { 1.0 } else { 1.0 - beta_quantile(half_alpha, nf - kf, kf + 1.0)? };
    Ok(Interval { estimate: kf / nf, lower, upper })
}

/// The Wilson score interval (no continuity correction) for `k` successes in `n` trials:
/// centre `(k + z²/2) / (n + z²)`, half-width `z·√(k(n − k)/n + z²/4) / (n + z²)`; the ends are exactly 0 at
/// k = 0 and 1 at k = n, as in scipy.
pub fn wilson(k: u64, n: u64, confidence: f64) -> Result<Interval> {
    check_confidence(confidence)?;
    check_counts(k, n)?;
    let z = two_sided_z(confidence)?;
    let (kf, nf) = (k as f64, n as f64);
    let z2 = z * z;
    let centre = (kf + 0.5 * z2) / (nf + z2);
    let half = z * (kf * (nf - kf) / nf + 0.25 * z2).sqrt() / (nf + z2);
    let lower = if k == 0 { 0.0 } else { centre - half };
    let upper = if k == n { 1.0 } else { centre + half };
    Ok(Interval { estimate: kf / nf, lower, upper })
}

/// The paper's mean over tasks: `mean ± z·s/√n` with the sample standard deviation `s` (ddof = 1).
///
/// The ends are not clipped to [0, 1] (they are what the normal approximation says). Fewer than two values,
/// or a non-finite value, is an error.
pub fn gaussian_mean_interval(values: &[f64], confidence: f64) -> Result<Interval> {
    check_confidence(confidence)?;
    if values.len() < 2 {
        return Err(SimError::InvalidConfig(format!(
            "a Gaussian interval of the mean needs at least two values, got {}",
            values.len()
        )));
    }
    if let Some(bad) = values.iter().find(|v| !v.is_finite()) {
        return Err(SimError::InvalidConfig(format!("non-finite value {bad} in a mean")));
    }
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    // Two passes: the squared deviations from the mean, not E[x²] − E[x]², which cancels.
    let variance = values.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / (n - 1.0);
    let half = two_sided_z(confidence)? * variance.sqrt() / n.sqrt();
    Ok(Interval { estimate: mean, lower: mean - half, upper: mean + half })
}

#[cfg(test)]
mod tests {
    use super::*;
    use approx::assert_relative_eq;
    use proptest::prelude::*;

    #[test]
    fn z_matches_scipy() {
        // scipy.stats.norm.ppf(0.975), norm.ppf(0.95), norm.ppf(0.995).
        assert_relative_eq!(two_sided_z(0.95).unwrap(), 1.959963984540054, max_relative = 1e-15);
        assert_relative_eq!(two_sided_z(0.90).unwrap(), 1.6448536269514722, max_relative = 1e-15);
        assert_relative_eq!(two_sided_z(0.99).unwrap(), 2.5758293035489004, max_relative = 1e-15);
    }

    #[test]
    fn clopper_pearson_known_values() {
        // scipy: binomtest(3, 5).proportion_ci(method='exact').
        let ci = clopper_pearson(3, 5, 0.95).unwrap();
        assert_relative_eq!(ci.estimate, 0.6);
        assert_relative_eq!(ci.lower, 0.14663279963467254, epsilon = 1e-10);
        assert_relative_eq!(ci.upper, 0.9472550494736843, epsilon = 1e-10);
        // The k = 0 interval has the closed form upper = 1 − (α/2)^(1/n).
        let zero = clopper_pearson(0, 15, 0.95).unwrap();
        assert_eq!(zero.lower, 0.0);
        assert_relative_eq!(zero.upper, 1.0 - 0.025_f64.powf(1.0 / 15.0), epsilon = 1e-14);
        let all = clopper_pearson(15, 15, 0.95).unwrap();
        assert_eq!(all.upper, 1.0);
        assert_relative_eq!(all.lower, 0.025_f64.powf(1.0 / 15.0), epsilon = 1e-14);
    }

    #[test]
    fn wilson_known_values() {
        // scipy: binomtest(3, 5).proportion_ci(method='wilson').
        let ci = wilson(3, 5, 0.95).unwrap();
        assert_relative_eq!(ci.lower, 0.23072428127601297, epsilon = 1e-12);
        assert_relative_eq!(ci.upper, 0.8823792257673521, epsilon = 1e-12);
    }

    #[test]
    fn gaussian_hand_checked() {
        // rates 0.6 and 0.8: mean 0.7, s = √0.02, half-width z·s/√2 = z·0.1.
        let ci = gaussian_mean_interval(&[0.6, 0.8], 0.95).unwrap();
        assert_relative_eq!(ci.estimate, 0.7, epsilon = 1e-15);
        assert_relative_eq!(ci.upper - ci.estimate, 0.1959963984540054, epsilon = 1e-14);
        assert_relative_eq!(ci.estimate - ci.lower, 0.1959963984540054, epsilon = 1e-14);
        // Identical rates: a zero-width interval.
        let flat = gaussian_mean_interval(&[0.5, 0.5, 0.5], 0.95).unwrap();
        assert_eq!((flat.lower, flat.upper), (0.5, 0.5));
    }

    #[test]
    fn invalid_input_is_rejected() {
        for result in [
            clopper_pearson(1, 0, 0.95),
            clopper_pearson(6, 5, 0.95),
            clopper_pearson(2, 5, 1.0),
            clopper_pearson(2, 5, 0.0),
            clopper_pearson(2, 5, f64::NAN),
            wilson(0, 0, 0.95),
            wilson(6, 5, 0.95),
            wilson(2, 5, -0.5),
            gaussian_mean_interval(&[0.5], 0.95),
            gaussian_mean_interval(&[], 0.95),
            gaussian_mean_interval(&[0.5, f64::NAN], 0.95),
            gaussian_mean_interval(&[0.5, f64::INFINITY], 0.95),
            gaussian_mean_interval(&[0.5, 0.6], 1.5),
        ] {
            assert!(matches!(result, Err(SimError::InvalidConfig(_))), "{result:?}");
        }
        assert!(matches!(two_sided_z(1.0), Err(SimError::InvalidConfig(_))));
    }

    proptest! {
        #[test]
        fn intervals_are_ordered_and_inside_unit(n in 1u64..300, frac in 0.0f64..=1.0, c in 0.5f64..0.999) {
            let k = ((n as f64) * frac).round() as u64;
            for ci in [clopper_pearson(k, n, c).unwrap(), wilson(k, n, c).unwrap()] {
                prop_assert!(0.0 <= ci.lower && ci.lower <= ci.estimate, "{ci:?}");
                prop_assert!(ci.estimate <= ci.upper && ci.upper <= 1.0, "{ci:?}");
            }
        }

        #[test]
        fn ends_have_their_closed_forms(n in 1u64..300, c in 0.5f64..0.999) {
            // k = 0: CP upper = 1 − (α/2)^(1/n), Wilson upper = z²/(n + z²); both lower ends are 0.
            let (alpha, z) = (1.0 - c, two_sided_z(c).unwrap());
            let (cp, w) = (clopper_pearson(0, n, c).unwrap(), wilson(0, n, c).unwrap());
            prop_assert!(cp.lower == 0.0 && w.lower == 0.0);
            prop_assert!((cp.upper - (1.0 - (0.5 * alpha).powf(1.0 / n as f64))).abs() < 1e-12, "{cp:?}");
            prop_assert!((w.upper - z * z / (n as f64 + z * z)).abs() < 1e-12, "{w:?}");
        }

        #[test]
        fn clopper_pearson_is_wider_than_wilson_at_the_ends_for_small_n(n in 1u64..=45) {
            // For large n the exact end is −ln(α/2)/n ≈ 3.69/n and Wilson's z²/n ≈ 3.84/n, so Wilson's reaches
            // further; at 95 % the exact one is wider only up to n = 45 (which covers 15-episode cells).
            let (cp, w) = (clopper_pearson(0, n, 0.95).unwrap(), wilson(0, n, 0.95).unwrap());
            prop_assert!(cp.upper > w.upper, "{cp:?} {w:?}");
            let (cp, w) = (clopper_pearson(n, n, 0.95).unwrap(), wilson(n, n, 0.95).unwrap());
            prop_assert!(cp.lower < w.lower && cp.upper == 1.0 && w.upper == 1.0, "{cp:?} {w:?}");
        }

        #[test]
        fn clopper_pearson_solves_the_binomial_tail_equations(n in 1u64..60, frac in 0.0f64..=1.0, c in 0.5f64..0.999) {
            // The defining property, checked by a direct binomial sum (independent of the incomplete beta):
            // P(X ≥ k | p = lower) = α/2 and P(X ≤ k | p = upper) = α/2.
            let k = ((n as f64) * frac).round() as u64;
            let ci = clopper_pearson(k, n, c).unwrap();
            let pmf = |i: u64, p: f64| {
                let ln_choose: f64 = (1..=i).map(|j| ((n - i + j) as f64 / j as f64).ln()).sum();
                (ln_choose + i as f64 * p.ln() + (n - i) as f64 * (1.0 - p).ln()).exp()
            };
            if k > 0 {
                let upper_tail: f64 = (k..=n).map(|i| pmf(i, ci.lower)).sum();
                prop_assert!((upper_tail - 0.5 * (1.0 - c)).abs() < 1e-11, "k={k} n={n}: {upper_tail}");
            }
            if k < n {
                let lower_tail: f64 = (0..=k).map(|i| pmf(i, ci.upper)).sum();
                prop_assert!((lower_tail - 0.5 * (1.0 - c)).abs() < 1e-11, "k={k} n={n}: {lower_tail}");
            }
        }

        #[test]
        fn monotone_in_k_and_mirror_symmetric(n in 1u64..200, c in 0.5f64..0.999) {
            let mut prev_cp = clopper_pearson(0, n, c).unwrap();
            let mut prev_w = wilson(0, n, c).unwrap();
            for k in 1..=n {
                let cp = clopper_pearson(k, n, c).unwrap();
                let w = wilson(k, n, c).unwrap();
                prop_assert!(cp.lower > prev_cp.lower && cp.upper > prev_cp.upper, "k={k}: {cp:?} {prev_cp:?}");
                prop_assert!(w.lower > prev_w.lower && w.upper >= prev_w.upper, "k={k}: {w:?} {prev_w:?}");
                let mirror = clopper_pearson(n - k, n, c).unwrap();
                prop_assert!((cp.lower - (1.0 - mirror.upper)).abs() < 1e-15);
                (prev_cp, prev_w) = (cp, w);
            }
        }

        #[test]
        fn wider_at_higher_confidence(n in 1u64..200, frac in 0.0f64..=1.0, c in 0.5f64..0.98) {
            let k = ((n as f64) * frac).round() as u64;
            let (narrow, wide) = (clopper_pearson(k, n, c).unwrap(), clopper_pearson(k, n, c + 0.01).unwrap());
            prop_assert!(wide.lower <= narrow.lower && wide.upper >= narrow.upper);
        }

        #[test]
        fn gaussian_contains_the_mean(values in proptest::collection::vec(0.0f64..=1.0, 2..12)) {
            let ci = gaussian_mean_interval(&values, 0.95).unwrap();
            prop_assert!(ci.lower <= ci.estimate && ci.estimate <= ci.upper);
            let max = values.iter().cloned().fold(f64::MIN, f64::max);
            let min = values.iter().cloned().fold(f64::MAX, f64::min);
            prop_assert!(min - 1e-12 <= ci.estimate && ci.estimate <= max + 1e-12);
        }
    }
}
