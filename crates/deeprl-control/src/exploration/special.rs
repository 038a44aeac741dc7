//! The special functions the posteriors' entropies need: `ln Γ`, the digamma `ψ`, and the
//! differential entropies of the Beta and Normal distributions.
//!
//! Both functions shift the argument up by the recurrences `ln Γ(x) = ln Γ(x + 1) − ln x`
//! and `ψ(x) = ψ(x + 1) − 1/x` until `x ≥ 16`, then sum their Stirling series; the
//! truncation error there is below 1e-14 (at `x ≥ 8` it was 1e-11).

const SHIFT_TO: f64 = 16.0;

/// `ln Γ(x)` for `x > 0`.
pub fn ln_gamma(mut x: f64) -> f64 {
    debug_assert!(x > 0.0, "ln_gamma needs x > 0, got {x}");
    let mut shift = 0.0;
    while x < SHIFT_TO {
        shift -= x.ln();
        x += 1.0;
    }
    let inv = 1.0 / x;
    let inv2 = inv * inv;
    // Stirling: (x − ½) ln x − x + ½ ln 2π + 1/(12x) − 1/(360x³) + 1/(1260x⁵) − 1/(1680x⁷).
    let series = inv * (1.0 / 12.0 - inv2 * (1.0 / 360.0 - inv2 * (1.0 / 1260.0 - inv2 / 1680.0)));
    shift + (x - 0.5) * x.ln() - x + 0.5 * (2.0 * std::f64::consts::PI).ln() + series
}

/// The digamma function `ψ(x) = d/dx ln Γ(x)` for `x > 0`.
pub fn digamma(mut x: f64) -> f64 {
    debug_assert!(x > 0.0, "digamma needs x > 0, got {x}");
    let mut shift = 0.0;
    while x < SHIFT_TO {
        shift -= 1.0 / x;
        x += 1.0;
    }
    let inv2 = 1.0 / (x * x);
    // ln x − 1/(2x) − 1/(12x²) + 1/(120x⁴) − 1/(252x⁶) + 1/(240x⁸).
    let series = inv2 * (1.0 / 12.0 - inv2 * (1.0 / 120.0 - inv2 * (1.0 / 252.0 - inv2 / 240.0)));
    shift + x.ln() - 0.5 / x - series
}

/// Differential entropy of `Beta(α, β)`:
/// `ln B(α, β) − (α − 1) ψ(α) − (β − 1) ψ(β) + (α + β − 2) ψ(α + β)`.
pub fn beta_entropy(alpha: f64, beta: f64) -> f64 {
    let ln_beta = ln_gamma(alpha) + ln_gamma(beta) - ln_gamma(alpha + beta);
    ln_beta - (alpha - 1.0) * digamma(alpha) - (beta - 1.0) * digamma(beta)
        + (alpha + beta - 2.0) * digamma(alpha + beta)
}

/// Differential entropy of a Normal distribution of variance `variance`: `½ ln(2πe σ²)`.
pub fn normal_entropy(variance: f64) -> f64 {
    0.5 * (2.0 * std::f64::consts::PI * std::f64::consts::E * variance).ln()
}

#[cfg(test)]
mod tests {
    use super::*;

    const EULER_GAMMA: f64 = 0.577_215_664_901_532_9;

    #[test]
    fn ln_gamma_matches_factorials_and_gamma_of_one_half() {
        for (n, factorial) in [(1.0, 1.0), (2.0, 1.0), (5.0, 24.0), (11.0, 3_628_800.0f64)] {
            assert!((ln_gamma(n) - factorial.ln()).abs() < 1e-12, "ln Γ({n})");
        }
        // Γ(½) = √π, Γ(100) = 99!.
        assert!((ln_gamma(0.5) - 0.5 * std::f64::consts::PI.ln()).abs() < 1e-12);
        let ln_99_factorial: f64 = (1..100).map(|k| (k as f64).ln()).sum();
        assert!((ln_gamma(100.0) - ln_99_factorial).abs() < 1e-10);
    }

    #[test]
    fn digamma_matches_its_closed_forms() {
        // ψ(1) = −γ, ψ(½) = −γ − 2 ln 2, ψ(n + 1) = ψ(n) + 1/n.
        assert!((digamma(1.0) + EULER_GAMMA).abs() < 1e-12);
        assert!((digamma(0.5) + EULER_GAMMA + 2.0 * 2f64.ln()).abs() < 1e-12);
        let harmonic_9: f64 = (1..=9).map(|k| 1.0 / k as f64).sum();
        assert!((digamma(10.0) - (harmonic_9 - EULER_GAMMA)).abs() < 1e-12);
        // ψ is the derivative of ln Γ.
        let x = 3.7;
        let numeric = (ln_gamma(x + 1e-5) - ln_gamma(x - 1e-5)) / 2e-5;
        assert!((digamma(x) - numeric).abs() < 1e-8);
    }

    #[test]
    fn beta_and_normal_entropies_match_hand_values() {
        // Uniform on [0, 1]: 0. Beta(2, 1) has density 2x: −∫ 2x ln 2x dx = ½ − ln 2.
        assert!(beta_entropy(1.0, 1.0).abs() < 1e-12);
        assert!((beta_entropy(2.0, 1.0) - (0.5 - 2f64.ln())).abs() < 1e-12);
        assert!((beta_entropy(1.0, 2.0) - beta_entropy(2.0, 1.0)).abs() < 1e-12);
        // A concentrated Beta approaches the Normal of the same variance.
        let (a, b) = (4000.0, 6000.0);
        let variance = a * b / ((a + b) * (a + b) * (a + b + 1.0));
        assert!((beta_entropy(a, b) - normal_entropy(variance)).abs() < 1e-3);
        // Standard normal: ½ ln(2πe) = 1.4189385332.
        assert!((normal_entropy(1.0) - 1.418_938_533_204_672_7).abs() < 1e-12);
    }
}
