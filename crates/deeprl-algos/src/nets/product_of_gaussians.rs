//! Products of Gaussian factors (PEARL's posterior over a task variable, notes §18 with the
//! amortised inference of §12.4): each of N rows gives a diagonal Gaussian `N(μ_n, σ²_n)` over a
//! latent of L dimensions, and their normalised product is
//!
//! ```text
//! 1/σ² = Σ_n 1/σ²_n,   μ = σ² Σ_n μ_n / σ²_n
//! ```
//!
//! with `σ²_n = max(softplus(raw_n), 1e-7)` from a network's raw output. Forward, backward and
//! the KL to the standard normal prior, on host arrays.

use super::squashed_gaussian::softplus;

/// Lower bound of each factor's variance (the PEARL paper's clamp).
pub const MIN_VARIANCE: f32 = 1e-7;

/// The product of one set's Gaussian factors, rows `[μ_n (L) | raw σ²_n (L)]`, into the
/// posterior's mean and variance (see the module docs).
pub fn product_of_gaussians(factors: &[f32], latent: usize, mean: &mut [f32], variance: &mut [f32]) {
    for d in 0..latent {
        let (mut precision, mut weighted) = (0.0f64, 0.0f64);
        for row in factors.chunks_exact(2 * latent) {
            let p = 1.0 / f64::from(softplus(row[latent + d]).max(MIN_VARIANCE));
            precision += p;
            weighted += p * f64::from(row[d]);
        }
        variance[d] = (1.0 / precision) as f32;
        mean[d] = (weighted / precision) as f32;
    }
}

/// The gradient of a loss with respect to the factor rows, given its gradients `grad_mean` and
/// `grad_std` with respect to the posterior's mean μ and standard deviation σ = √σ²:
/// `∂μ/∂μ_n = p_n/P`, `∂μ/∂p_n = (μ_n − μ)/P`, `∂σ/∂p_n = −σ³/2` with `p_n = 1/σ²_n`, `P = Σ p_n`.
pub fn product_of_gaussians_backward(
    factors: &[f32],
    latent: usize,
    (mean, variance): (&[f32], &[f32]),
    (grad_mean, grad_std): (&[f32], &[f32]),
    grad_factors: &mut [f32],
) {
    for (row, grad) in factors.chunks_exact(2 * latent).zip(grad_factors.chunks_exact_mut(2 * latent)) {
        for d in 0..latent {
            let raw = row[latent + d];
            let var_n = softplus(raw);
            let p = 1.0 / var_n.max(MIN_VARIANCE);
            let sigma = variance[d].sqrt();
            grad[d] = grad_mean[d] * p * variance[d];
            let grad_p = grad_mean[d] * (row[d] - mean[d]) * variance[d] - 0.5 * grad_std[d] * sigma * sigma * sigma;
            // p = 1/softplus(raw): ∂p/∂raw = −p² · sigmoid(raw), zero where the clamp held.
            let sigmoid = 1.0 / (1.0 + (-raw).exp());
            grad[latent + d] = if var_n > MIN_VARIANCE { -grad_p * p * p * sigmoid } else { 0.0 };
        }
    }
}

/// KL(N(μ, σ²) ‖ N(0, I)) = ½ Σ (σ² + μ² − 1 − ln σ²).
pub fn kl_to_prior(mean: &[f32], variance: &[f32]) -> f64 {
    mean.iter().zip(variance).map(|(&m, &v)| 0.5 * f64::from(v + m * m - 1.0 - v.ln())).sum()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Two factors of equal variance average their means and halve the variance; a sharper
    /// factor pulls the mean towards it in proportion to its precision.
    #[test]
    fn the_product_of_gaussians_matches_closed_forms() {
        let raw_for = |var: f32| (var.exp() - 1.0).ln(); // softplus⁻¹
        let factors = [1.0, raw_for(2.0), 3.0, raw_for(2.0)];
        let (mut m, mut v) = ([0.0f32], [0.0f32]);
        product_of_gaussians(&factors, 1, &mut m, &mut v);
        assert!((m[0] - 2.0).abs() < 1e-5 && (v[0] - 1.0).abs() < 1e-5, "{m:?} {v:?}");
        // Precisions 1 and 3: μ = (1·0 + 3·4)/4 = 3, σ² = 1/4.
        let factors = [0.0, raw_for(1.0), 4.0, raw_for(1.0 / 3.0)];
        product_of_gaussians(&factors, 1, &mut m, &mut v);
        assert!((m[0] - 3.0).abs() < 1e-4 && (v[0] - 0.25).abs() < 1e-5, "{m:?} {v:?}");
        assert!((kl_to_prior(&[0.0, 1.0], &[1.0, 1.0]) - 0.5).abs() < 1e-9);
    }

    /// The backward pass against central differences of L = Σ_d (a_d μ_d + b_d σ_d).
    #[test]
    fn the_product_of_gaussians_gradient_matches_finite_differences() {
        let latent = 2;
        let factors: Vec<f32> = vec![0.3, -0.2, 0.1, 0.5, -0.7, 0.4, -0.3, 0.9, 0.2, 0.1, 1.2, -0.4];
        let (a, b) = ([0.7f32, -1.3], [0.4f32, 0.9]);
        let loss = |f: &[f32]| -> f64 {
            let (mut m, mut v) = ([0.0f32; 2], [0.0f32; 2]);
            product_of_gaussians(f, latent, &mut m, &mut v);
            (0..latent).map(|d| f64::from(a[d] * m[d] + b[d] * v[d].sqrt())).sum()
        };
        let (mut m, mut v) = ([0.0f32; 2], [0.0f32; 2]);
        product_of_gaussians(&factors, latent, &mut m, &mut v);
        let mut grad = vec![0.0f32; factors.len()];
        product_of_gaussians_backward(&factors, latent, (&m, &v), (&a, &b), &mut grad);
        for k in 0..factors.len() {
            let h = 1e-2f32;
            let (mut up, mut down) = (factors.clone(), factors.clone());
            up[k] += h;
            down[k] -= h;
            let numeric = (loss(&up) - loss(&down)) / (2.0 * f64::from(h));
            assert!((numeric - f64::from(grad[k])).abs() < 2e-3, "factor {k}: {numeric} vs {}", grad[k]);
        }
    }
}
