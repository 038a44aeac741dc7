//! Dynamic programming with a known model (notes §6.1–6.2): policy evaluation (iterative
//! sweeps, or exactly by solving `(I − γ P_π) V = r_π`), policy iteration and value
//! iteration.

use deeprl_core::tabular::TabularMdp;
use serde::{Deserialize, Serialize};

use super::{
    CompiledMdp, QTable, Result, StochasticPolicy, TabularError, argmax, check_gamma, check_positive,
    contraction_threshold, invalid_option, sup_distance,
};

/// How policy iteration evaluates each policy.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Evaluation {
    /// Solve the linear system by Gaussian elimination (`O(S³)`, exact to rounding).
    #[default]
    Exact,
    /// Repeated Bellman expectation sweeps to the tolerance (`O(S·A·k)`).
    Iterative,
}

/// Options shared by the dynamic-programming methods.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DpOptions {
    /// Discount factor `γ ∈ [0, 1]`. With `γ = 1` every policy met must reach a terminal
    /// transition, or evaluation is singular / does not converge.
    pub gamma: f64,
    /// For `γ < 1`, iteration stops once `‖V − V*‖∞ ≤ tolerance` is guaranteed; for
    /// `γ = 1`, once successive iterates differ by at most `tolerance`.
    pub tolerance: f64,
    /// Limit on sweeps (value iteration, iterative evaluation) or on policy improvements.
    pub max_iterations: usize,
    /// How policy iteration evaluates each policy.
    pub evaluation: Evaluation,
}

impl Default for DpOptions {
    fn default() -> Self {
        Self { gamma: 0.99, tolerance: 1e-10, max_iterations: 100_000, evaluation: Evaluation::Exact }
    }
}

impl DpOptions {
    /// Checks every field, naming the first one out of range.
    pub fn validate(&self) -> Result<()> {
        check_gamma(self.gamma)?;
        check_positive("tolerance", self.tolerance)?;
        if self.max_iterations == 0 {
            return Err(invalid_option("max_iterations", "must be at least 1"));
        }
        Ok(())
    }
}

/// What the DP solvers return.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct DpSolution {
    /// State values `V(s)`.
    pub v: Vec<f64>,
    /// Action values `Q(s, a) = r(s, a) + γ E[V(s')]` computed from `v`.
    pub q: QTable,
    /// The greedy policy with respect to `q`.
    pub policy: Vec<usize>,
    /// Sweeps (value iteration) or improvement steps (policy iteration) performed.
    pub iterations: usize,
}

/// `Q(s, a) = r(s, a) + γ Σ_{s'} p(s' | s, a) V(s')`, not bootstrapping after terminal
/// transitions (notes §6.2).
pub fn q_from_v(mdp: &TabularMdp, v: &[f64], gamma: f64) -> Result<QTable> {
    check_gamma(gamma)?;
    let m = CompiledMdp::new(mdp)?;
    check_len("v", v.len(), m.n_states)?;
    let mut q = vec![0.0; m.n_states * m.n_actions];
    m.backup(v, gamma, &mut q);
    QTable::from_values(m.n_states, m.n_actions, q)
}

/// Evaluates `policy` by repeated sweeps of the Bellman expectation backup
/// `V(s) ← Σ_a π(a|s) [r(s, a) + γ E V(s')]` (notes §6.2) until the tolerance.
pub fn evaluate_policy_iterative(mdp: &TabularMdp, policy: &StochasticPolicy, options: &DpOptions) -> Result<Vec<f64>> {
    options.validate()?;
    let m = CompiledMdp::new(mdp)?;
    check_policy_shape(&m, policy)?;
    iterative_evaluation(&m, policy.probs(), options).map(|(v, _)| v)
}

/// Evaluates `policy` exactly: solves `(I − γ P_π) V = r_π` by Gaussian elimination with
/// partial pivoting. Errors with [`TabularError::Singular`] when `γ = 1` and the policy can
/// run forever without terminating, and for more than [`MAX_EXACT_STATES`] states.
pub fn evaluate_policy_exact(mdp: &TabularMdp, policy: &StochasticPolicy, gamma: f64) -> Result<Vec<f64>> {
    check_gamma(gamma)?;
    let m = CompiledMdp::new(mdp)?;
    check_policy_shape(&m, policy)?;
    exact_evaluation(&m, policy.probs(), gamma)
}

/// [`evaluate_policy_exact`] for a deterministic policy (`actions[s]` in state `s`).
pub fn evaluate_deterministic_policy(mdp: &TabularMdp, actions: &[usize], gamma: f64) -> Result<Vec<f64>> {
    let policy = StochasticPolicy::from_deterministic(actions, mdp.n_actions)?;
    evaluate_policy_exact(mdp, &policy, gamma)
}

/// Policy iteration (notes §6.1): evaluate the current policy, act greedily with respect
/// to its `Q`, repeat until the policy is stable. Starts from action 0 everywhere. An
/// action only changes when another is better by more than rounding, so ties cannot cycle.
pub fn policy_iteration(mdp: &TabularMdp, options: &DpOptions) -> Result<DpSolution> {
    options.validate()?;
    let m = CompiledMdp::new(mdp)?;
    let (n_s, n_a) = (m.n_states, m.n_actions);
    let mut actions = vec![0usize; n_s];
    let mut probs = vec![0.0; n_s * n_a];
    let mut q = vec![0.0; n_s * n_a];
    for iteration in 1..=options.max_iterations {
        probs.iter_mut().for_each(|p| *p = 0.0);
        for (s, &a) in actions.iter().enumerate() {
            probs[s * n_a + a] = 1.0;
        }
        let v = match options.evaluation {
            Evaluation::Exact => exact_evaluation(&m, &probs, options.gamma)?,
            Evaluation::Iterative => iterative_evaluation(&m, &probs, options)?.0,
        };
        // Policy improvement: π'(s) = argmax_a Q^π(s, a) (notes §6.1).
        m.backup(&v, options.gamma, &mut q);
        let mut stable = true;
        for (s, action) in actions.iter_mut().enumerate() {
            let row = &q[s * n_a..(s + 1) * n_a];
            let best = argmax(row);
            let margin = 1e-12 * (1.0 + row[best].abs());
            if row[best] > row[*action] + margin {
                *action = best;
                stable = false;
            }
        }
        if stable {
            return Ok(DpSolution { v, q: QTable::from_values(n_s, n_a, q)?, policy: actions, iterations: iteration });
        }
    }
    Err(TabularError::NotConverged {
        algorithm: "policy iteration".into(),
        iterations: options.max_iterations,
        last_change: f64::NAN,
    })
}

/// Value iteration (notes §6.2): `Q ← r + γ P V`, `V ← max_a Q`, until the tolerance.
/// Returns the final `V`, `Q` backed up from it, and the greedy policy.
pub fn value_iteration(mdp: &TabularMdp, options: &DpOptions) -> Result<DpSolution> {
    options.validate()?;
    let m = CompiledMdp::new(mdp)?;
    let (n_s, n_a) = (m.n_states, m.n_actions);
    let threshold = contraction_threshold(options.gamma, options.tolerance);
    let mut v = vec![0.0; n_s];
    let mut v_new = vec![0.0; n_s];
    let mut q = vec![0.0; n_s * n_a];
    let mut change = f64::INFINITY;
    for iteration in 1..=options.max_iterations {
        m.backup(&v, options.gamma, &mut q);
        for (s, vs) in v_new.iter_mut().enumerate() {
            *vs = q[s * n_a..(s + 1) * n_a].iter().copied().fold(f64::NEG_INFINITY, f64::max);
        }
        change = sup_distance(&v, &v_new);
        std::mem::swap(&mut v, &mut v_new);
        if change <= threshold {
            m.backup(&v, options.gamma, &mut q);
            let q = QTable::from_values(n_s, n_a, q)?;
            let policy = q.greedy_policy();
            return Ok(DpSolution { v, q, policy, iterations: iteration });
        }
    }
    Err(TabularError::NotConverged {
        algorithm: "value iteration".into(),
        iterations: options.max_iterations,
        last_change: change,
    })
}

/// Solves `A x = b` in place by Gaussian elimination with partial pivoting; `a` is the
/// row-major `n × n` matrix. On return `b` holds `x`. Errors if a pivot is (numerically) zero.
pub fn solve_linear_system(a: &mut [f64], b: &mut [f64], n: usize) -> Result<()> {
    if a.len() != n * n || b.len() != n {
        return Err(invalid_option(
            "linear system",
            format!("matrix has {} entries and right-hand side {} for n = {n}", a.len(), b.len()),
        ));
    }
    let scale = a.iter().fold(0.0f64, |m, x| m.max(x.abs())).max(f64::MIN_POSITIVE);
    for col in 0..n {
        let pivot_row = (col..n).max_by(|&i, &j| a[i * n + col].abs().total_cmp(&a[j * n + col].abs())).unwrap_or(col);
        let pivot = a[pivot_row * n + col];
        if !pivot.is_finite() || pivot.abs() <= 1e-13 * scale {
            return Err(TabularError::Singular(format!("pivot {pivot:e} in column {col} of {n}")));
        }
        if pivot_row != col {
            for k in 0..n {
                a.swap(col * n + k, pivot_row * n + k);
            }
            b.swap(col, pivot_row);
        }
        let (upper, lower) = a.split_at_mut((col + 1) * n);
        let pivot_slice = &upper[col * n + col..col * n + n];
        for (offset, row) in lower.chunks_exact_mut(n).enumerate() {
            let factor = row[col] / pivot;
            if factor != 0.0 {
                for (x, p) in row[col..].iter_mut().zip(pivot_slice) {
                    *x -= factor * p;
                }
                b[col + 1 + offset] -= factor * b[col];
            }
        }
    }
    for col in (0..n).rev() {
        let row = &a[col * n..(col + 1) * n];
        let tail: f64 = row[col + 1..].iter().zip(&b[col + 1..]).map(|(x, y)| x * y).sum();
        b[col] = (b[col] - tail) / row[col];
    }
    Ok(())
}

fn check_len(name: &str, got: usize, expected: usize) -> Result<()> {
    if got == expected { Ok(()) } else { Err(invalid_option(name, format!("has {got} entries, expected {expected}"))) }
}

fn check_policy_shape(m: &CompiledMdp, policy: &StochasticPolicy) -> Result<()> {
    if policy.n_states() != m.n_states || policy.n_actions() != m.n_actions {
        return Err(invalid_option(
            "policy",
            format!(
                "is {} states x {} actions, the MDP {} x {}",
                policy.n_states(),
                policy.n_actions(),
                m.n_states,
                m.n_actions
            ),
        ));
    }
    Ok(())
}

/// `r_π(s) = Σ_a π(a|s) r(s, a)`.
fn policy_reward(m: &CompiledMdp, probs: &[f64]) -> Vec<f64> {
    (0..m.n_states)
        .map(|s| (0..m.n_actions).map(|a| probs[s * m.n_actions + a] * m.reward[s * m.n_actions + a]).sum())
        .collect()
}

/// The most states exact evaluation accepts: its dense `S × S` matrix and `O(S³)`
/// elimination grow quickly (2000 states: 32 MB, a few seconds).
pub const MAX_EXACT_STATES: usize = 2000;

/// Exact evaluation: builds `I − γ P_π` densely and solves for `V`.
pub(crate) fn exact_evaluation(m: &CompiledMdp, probs: &[f64], gamma: f64) -> Result<Vec<f64>> {
    let n = m.n_states;
    if n > MAX_EXACT_STATES {
        return Err(invalid_option(
            "evaluation",
            format!("exact evaluation is limited to {MAX_EXACT_STATES} states, the MDP has {n}; use iterative"),
        ));
    }
    let mut matrix = vec![0.0; n * n];
    for s in 0..n {
        matrix[s * n + s] = 1.0;
        for a in 0..m.n_actions {
            let pi = probs[s * m.n_actions + a];
            if pi == 0.0 {
                continue;
            }
            let sa = s * m.n_actions + a;
            for k in m.offsets[sa]..m.offsets[sa + 1] {
                matrix[s * n + m.next[k]] -= gamma * pi * m.prob[k];
            }
        }
    }
    let mut v = policy_reward(m, probs);
    solve_linear_system(&mut matrix, &mut v, n).map_err(|e| match e {
        TabularError::Singular(detail) => TabularError::Singular(format!(
            "I - gamma P_pi is singular ({detail}): with gamma = {gamma} the policy never terminates from some state"
        )),
        other => other,
    })?;
    Ok(v)
}

/// Iterative evaluation; returns `V` and the number of sweeps.
pub(crate) fn iterative_evaluation(m: &CompiledMdp, probs: &[f64], options: &DpOptions) -> Result<(Vec<f64>, usize)> {
    let threshold = contraction_threshold(options.gamma, options.tolerance);
    let r_pi = policy_reward(m, probs);
    let mut v = vec![0.0; m.n_states];
    let mut v_new = vec![0.0; m.n_states];
    let mut change = f64::INFINITY;
    for sweep in 1..=options.max_iterations {
        for (s, out) in v_new.iter_mut().enumerate() {
            let mut total = r_pi[s];
            for a in 0..m.n_actions {
                let sa = s * m.n_actions + a;
                let pi = probs[sa];
                if pi != 0.0 {
                    total += options.gamma * pi * m.expected_next(sa, &v);
                }
            }
            *out = total;
        }
        change = sup_distance(&v, &v_new);
        std::mem::swap(&mut v, &mut v_new);
        if change <= threshold {
            return Ok((v, sweep));
        }
    }
    Err(TabularError::NotConverged {
        algorithm: "iterative policy evaluation".into(),
        iterations: options.max_iterations,
        last_change: change,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gaussian_elimination_solves_a_pivoting_system() {
        // Zero in the top-left forces a row swap; solution x = (1, 2, 3).
        let mut a = vec![0.0, 2.0, 1.0, 1.0, 1.0, 1.0, 2.0, 1.0, 3.0];
        let mut b = vec![7.0, 6.0, 13.0];
        solve_linear_system(&mut a, &mut b, 3).unwrap();
        for (x, want) in b.iter().zip([1.0, 2.0, 3.0]) {
            assert!((x - want).abs() < 1e-12, "{b:?}");
        }
        let mut singular = vec![1.0, 2.0, 2.0, 4.0];
        let mut rhs = vec![1.0, 2.0];
        assert!(matches!(solve_linear_system(&mut singular, &mut rhs, 2), Err(TabularError::Singular(_))));
    }
}
