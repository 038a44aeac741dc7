//! Soft value iteration (notes §13.3, §13.7): the soft Bellman backup
//! `Q(s, a) = r(s, a) + γ E[V(s')]`, `V(s) = α log Σ_a exp(Q(s, a) / α)`, and the
//! soft-optimal policy `π(a | s) = exp((Q(s, a) − V(s)) / α)` (§13.4, §13.8).
//!
//! As `α → 0` the soft backup tends to the hard `max`; for every `α > 0` and `γ < 1`,
//! `V_hard ≤ V_soft ≤ V_hard + α log|A| / (1 − γ)`.

use deeprl_core::tabular::TabularMdp;
use serde::{Deserialize, Serialize};

use super::{
    CompiledMdp, QTable, Result, StochasticPolicy, TabularError, check_gamma, check_positive, contraction_threshold,
    invalid_option, sup_distance,
};

/// Options of [`soft_value_iteration`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SoftViOptions {
    /// Discount factor `γ ∈ [0, 1]` (with `γ = 1`, every policy must terminate).
    pub gamma: f64,
    /// Temperature `α > 0`.
    pub temperature: f64,
    /// For `γ < 1`, stop once `‖V − V*_soft‖∞ ≤ tolerance` is guaranteed.
    pub tolerance: f64,
    /// Limit on sweeps.
    pub max_iterations: usize,
}

impl Default for SoftViOptions {
    fn default() -> Self {
        Self { gamma: 0.99, temperature: 1.0, tolerance: 1e-10, max_iterations: 100_000 }
    }
}

impl SoftViOptions {
    /// Checks every field, naming the first one out of range.
    pub fn validate(&self) -> Result<()> {
        check_gamma(self.gamma)?;
        check_positive("temperature", self.temperature)?;
        check_positive("tolerance", self.tolerance)?;
        if self.max_iterations == 0 {
            return Err(invalid_option("max_iterations", "must be at least 1"));
        }
        Ok(())
    }
}

/// What [`soft_value_iteration`] returns.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SoftSolution {
    /// Soft state values `V(s)`.
    pub v: Vec<f64>,
    /// Soft action values `Q(s, a)` backed up from `v`.
    pub q: QTable,
    /// The soft-optimal policy `exp((Q − V) / α)`.
    pub policy: StochasticPolicy,
    /// Sweeps performed.
    pub iterations: usize,
}

/// Soft value iteration on the MDP's own rewards.
pub fn soft_value_iteration(mdp: &TabularMdp, options: &SoftViOptions) -> Result<SoftSolution> {
    options.validate()?;
    let m = CompiledMdp::new(mdp)?;
    soft_vi_compiled(&m, &m.reward, options)
}

/// `α log Σ_a exp(q_a / α)`, computed stably (notes §13.7).
pub fn soft_max(q_row: &[f64], temperature: f64) -> f64 {
    let max = q_row.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if !max.is_finite() {
        return max;
    }
    let sum: f64 = q_row.iter().map(|q| ((q - max) / temperature).exp()).sum();
    max + temperature * sum.ln()
}

/// Writes `π(a | s) = exp((Q(s, a) − V(s)) / α)` for every state into `probs`, with `V`
/// the soft maximum of each row of `q` (so every row sums to one up to rounding).
pub(crate) fn soft_policy_into(q: &[f64], n_actions: usize, temperature: f64, probs: &mut [f64]) {
    for (q_row, p_row) in q.chunks_exact(n_actions).zip(probs.chunks_exact_mut(n_actions)) {
        let v = soft_max(q_row, temperature);
        let mut total = 0.0;
        for (p, qv) in p_row.iter_mut().zip(q_row) {
            *p = ((qv - v) / temperature).exp();
            total += *p;
        }
        // Renormalise away the last ulp so the rows are exact distributions.
        p_row.iter_mut().for_each(|p| *p /= total);
    }
}

/// Discounted soft value iteration on given per-pair rewards.
pub(crate) fn soft_vi_compiled(m: &CompiledMdp, rewards: &[f64], options: &SoftViOptions) -> Result<SoftSolution> {
    let (n_s, n_a) = (m.n_states, m.n_actions);
    let alpha = options.temperature;
    let threshold = contraction_threshold(options.gamma, options.tolerance);
    let mut v = vec![0.0; n_s];
    let mut v_new = vec![0.0; n_s];
    let mut q = vec![0.0; n_s * n_a];
    let mut change = f64::INFINITY;
    for iteration in 1..=options.max_iterations {
        // Soft Bellman backup (notes §13.7).
        m.backup_with(rewards, &v, options.gamma, &mut q);
        for (s, vs) in v_new.iter_mut().enumerate() {
            *vs = soft_max(&q[s * n_a..(s + 1) * n_a], alpha);
        }
        change = sup_distance(&v, &v_new);
        std::mem::swap(&mut v, &mut v_new);
        if change <= threshold {
            m.backup_with(rewards, &v, options.gamma, &mut q);
            let mut probs = vec![0.0; n_s * n_a];
            soft_policy_into(&q, n_a, alpha, &mut probs);
            return Ok(SoftSolution {
                v,
                q: QTable::from_values(n_s, n_a, q)?,
                policy: StochasticPolicy::from_probs(n_s, n_a, probs)?,
                iterations: iteration,
            });
        }
    }
    Err(TabularError::NotConverged {
        algorithm: "soft value iteration".into(),
        iterations: options.max_iterations,
        last_change: change,
    })
}

/// Finite-horizon soft backward messages (notes §13.3 in the log domain, with the
/// expectation backup of §13.7): `Q_t = r + γ E[V_{t+1}]`, `V_t = α log Σ exp(Q_t / α)`,
/// `V_horizon = 0`. Returns the time-indexed policies, row-major `probs[t][s * A + a]`
/// for `t = 0..horizon`.
pub(crate) fn finite_horizon_policies(
    m: &CompiledMdp,
    rewards: &[f64],
    horizon: usize,
    gamma: f64,
    temperature: f64,
) -> Vec<Vec<f64>> {
    let (n_s, n_a) = (m.n_states, m.n_actions);
    let mut v = vec![0.0; n_s];
    let mut q = vec![0.0; n_s * n_a];
    let mut policies = vec![vec![0.0; n_s * n_a]; horizon];
    for t in (0..horizon).rev() {
        m.backup_with(rewards, &v, gamma, &mut q);
        for (s, vs) in v.iter_mut().enumerate() {
            *vs = soft_max(&q[s * n_a..(s + 1) * n_a], temperature);
        }
        soft_policy_into(&q, n_a, temperature, &mut policies[t]);
    }
    policies
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn soft_max_is_stable_and_bounded_by_max_plus_log_count() {
        let q = [1000.0, 999.0, -1e9];
        let v = soft_max(&q, 1.0);
        assert!((v - (1000.0 + (1.0 + (-1.0f64).exp()).ln())).abs() < 1e-9);
        let v_small = soft_max(&q, 1e-3);
        assert!(v_small >= 1000.0 && v_small <= 1000.0 + 1e-3 * 3f64.ln());
    }
}
