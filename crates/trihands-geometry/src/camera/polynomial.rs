//! Odd radial polynomials d(θ) = θ·(1 + k₀θ² + k₁θ⁴ + …) shared by the fisheye models, with the search for
//! the first fold (where d′(θ) ≤ 0) that bounds a model's valid field of view, and a safeguarded inverse.

/// Radial distortion `d(θ) = θ·(1 + Σᵢ kᵢ θ^(2i+2))`.
pub(crate) fn radial(k: &[f64], theta: f64) -> f64 {
    let t2 = theta * theta;
    let mut g = 0.0;
    for &ki in k.iter().rev() {
        g = (g + ki) * t2;
    }
    theta * (1.0 + g)
}

/// d′(θ) = 1 + Σᵢ (2i+3) kᵢ θ^(2i+2).
pub(crate) fn radial_derivative(k: &[f64], theta: f64) -> f64 {
    let t2 = theta * theta;
    let mut acc = 0.0;
    let mut power = t2;
    for (i, &ki) in k.iter().enumerate() {
        acc += (2 * i + 3) as f64 * ki * power;
        power *= t2;
    }
    1.0 + acc
}

/// The largest θ ≤ `limit` such that d is strictly increasing on [0, θ]: the first zero of d′ found by a
/// fine scan and bisection, or `limit` when d′ stays positive.
pub(crate) fn first_fold(k: &[f64], limit: f64) -> f64 {
    const STEPS: usize = 2000;
    let mut previous = 0.0;
    for i in 1..=STEPS {
        let theta = limit * i as f64 / STEPS as f64;
        if radial_derivative(k, theta) <= 0.0 {
            let (mut lo, mut hi) = (previous, theta);
            for _ in 0..60 {
                let mid = 0.5 * (lo + hi);
                if radial_derivative(k, mid) > 0.0 {
                    lo = mid;
                } else {
                    hi = mid;
                }
            }
            return lo;
        }
        previous = theta;
    }
    limit
}

/// Solves d(θ) = target for θ ∈ [0, theta_max] (where d is increasing) by Newton steps kept inside a
/// shrinking bracket. `None` when target lies beyond d(theta_max) or is not finite.
pub(crate) fn invert_radial(k: &[f64], target: f64, theta_max: f64) -> Option<f64> {
    if !target.is_finite() || target < 0.0 {
        return None;
    }
    if target > radial(k, theta_max) {
        return None;
    }
    let (mut lo, mut hi) = (0.0, theta_max);
    let mut theta = target.min(theta_max);
    for _ in 0..100 {
        let f = radial(k, theta) - target;
        if f == 0.0 {
            return Some(theta);
        }
        if f > 0.0 {
            hi = theta;
        } else {
            lo = theta;
        }
        let step = f / radial_derivative(k, theta);
        // Test convergence before the bracket: at the last ulps a Newton step can land on a bracket end, and
        // bisecting there would throw the converged root away.
        if step.abs() <= 1e-15 * theta.max(1e-300) {
            return Some((theta - step).clamp(0.0, theta_max));
        }
        let mut next = theta - step;
        if !(next > lo && next < hi) {
            next = 0.5 * (lo + hi);
        }
        if hi - lo <= 1e-16 {
            return Some(next);
        }
        theta = next;
    }
    Some(theta)
}

/// ∂m/∂(a, b) of the radial map m = (d(θ)/r)·(a, b), θ = atan(r), r = |(a, b)|, and m itself.
pub(crate) fn radial_map_with_jacobian(k: &[f64], a: f64, b: f64) -> ((f64, f64), [[f64; 2]; 2]) {
    let r2 = a * a + b * b;
    if r2 < 1e-16 {
        return ((a, b), [[1.0, 0.0], [0.0, 1.0]]);
    }
    let r = r2.sqrt();
    let theta = r.atan();
    let d = radial(k, theta);
    let sigma = d / r;
    let dd_dr = radial_derivative(k, theta) / (1.0 + r2);
    // dσ/dr divided by r: (d′·r − d)/r³.
    let dsigma_over_r = (dd_dr * r - d) / (r2 * r);
    (
        (sigma * a, sigma * b),
        [
            [sigma + dsigma_over_r * a * a, dsigma_over_r * a * b],
            [dsigma_over_r * a * b, sigma + dsigma_over_r * b * b],
        ],
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fold_of_a_folding_polynomial() {
        // d(θ) = θ − θ³/3 → d′ = 1 − θ², fold at θ = 1.
        let k = [-1.0 / 3.0];
        assert!((first_fold(&k, 1.5) - 1.0).abs() < 1e-12);
        assert_eq!(first_fold(&[0.0], 1.5), 1.5);
    }

    #[test]
    fn inverse_inverts() {
        let k = [0.05, -0.01, 0.002, -0.0003];
        for i in 0..100 {
            let theta = 1.5 * f64::from(i) / 100.0;
            let back = invert_radial(&k, radial(&k, theta), 1.55).unwrap();
            assert!((back - theta).abs() < 1e-13, "{theta} {back}");
        }
        assert!(invert_radial(&k, 10.0, 1.55).is_none());
        assert!(invert_radial(&k, f64::NAN, 1.55).is_none());
    }
}
