//! Tabular methods on finite MDPs (notes §6.1–6.4, §13.3, §13.7, §14.4–14.6):
//!
//! - [`dp`]: policy evaluation (iterative and exact), policy iteration, value iteration;
//! - [`soft_vi`]: soft value iteration and the soft-optimal stochastic policy;
//! - [`mod@q_learning`] and [`mod@sarsa`]: model-free TD control on any tabular [`Env`](deeprl_core::Env);
//! - [`mod@dyna_q`]: Q-learning on real and model-simulated transitions (Dyna, §11.4.1);
//! - [`exploration`]: ε-greedy and Boltzmann action selection with decay schedules;
//! - [`mod@maxent_irl`]: maximum-entropy inverse RL from expert (state, action) trajectories;
//! - [`run`]: [`run_tabular`], one entry point for the command line.
//!
//! Everything works on [`TabularMdp`]; model-free methods need only an environment whose
//! `tabular_state()` returns the state index. Transitions flagged `terminated` never
//! bootstrap: the value after them is zero.

pub mod dp;
pub mod dyna_q;
pub mod exploration;
pub mod maxent_irl;
pub mod q_learning;
pub mod run;
pub mod sarsa;
pub mod soft_vi;
pub mod td;

use deeprl_core::CoreError;
use deeprl_core::tabular::TabularMdp;
use serde::{Deserialize, Serialize};
use thiserror::Error;

pub use dp::{DpOptions, DpSolution, Evaluation, policy_iteration, value_iteration};
pub use dyna_q::{EmpiricalModel, dyna_q};
pub use exploration::{Exploration, Schedule};
pub use maxent_irl::{IrlHorizon, MaxEntIrlOptions, MaxEntIrlResult, Optimizer, RewardModel, maxent_irl};
pub use q_learning::q_learning;
pub use run::{TabularAlgorithm, TabularOptions, TabularReport, run_tabular, run_tabular_on, run_tabular_with};
pub use sarsa::sarsa;
pub use soft_vi::{SoftSolution, SoftViOptions, soft_value_iteration};
pub use td::{LearningRate, TdOptions, TdResult, greedy_rollouts};

/// Everything that can go wrong in the tabular methods.
#[derive(Debug, Error)]
pub enum TabularError {
    /// The transition table is malformed (shape, probabilities, non-finite rewards).
    #[error("invalid MDP: {0}")]
    InvalidMdp(String),
    /// An option out of its valid range.
    #[error("invalid option `{name}`: {reason}")]
    InvalidOption {
        /// Option name.
        name: String,
        /// What is wrong with its value.
        reason: String,
    },
    /// An iterative method hit its iteration limit before reaching the tolerance.
    #[error("{algorithm} did not converge within {iterations} iterations (last change {last_change:e})")]
    NotConverged {
        /// The method.
        algorithm: String,
        /// The iteration limit.
        iterations: usize,
        /// The last sup-norm change of the iterate.
        last_change: f64,
    },
    /// A linear system without a unique solution (e.g. an undiscounted policy that never terminates).
    #[error("singular linear system: {0}")]
    Singular(String),
    /// The environment does not expose what a tabular method needs.
    #[error("environment {env} is not tabular: {reason}")]
    NotTabular {
        /// Environment id.
        env: String,
        /// What is missing.
        reason: String,
    },
    /// An algorithm name that [`run_tabular`] does not know.
    #[error("unknown tabular algorithm {name:?}; expected one of: {expected}")]
    UnknownAlgorithm {
        /// The name given.
        name: String,
        /// The accepted names.
        expected: String,
    },
    /// An expert demonstration that does not fit the MDP.
    #[error("invalid demonstration: {0}")]
    InvalidDemonstration(String),
    /// An error from the environment layer.
    #[error(transparent)]
    Core(#[from] CoreError),
}

/// `Result` with [`TabularError`].
pub type Result<T, E = TabularError> = std::result::Result<T, E>;

pub(crate) fn invalid_option(name: &str, reason: impl Into<String>) -> TabularError {
    TabularError::InvalidOption { name: name.to_string(), reason: reason.into() }
}

/// Checks a discount factor: finite and in `[0, 1]`.
pub(crate) fn check_gamma(gamma: f64) -> Result<()> {
    if gamma.is_finite() && (0.0..=1.0).contains(&gamma) {
        Ok(())
    } else {
        Err(invalid_option("gamma", format!("must lie in [0, 1], got {gamma}")))
    }
}

/// Checks a value that must be finite and strictly positive.
pub(crate) fn check_positive(name: &str, value: f64) -> Result<()> {
    if value.is_finite() && value > 0.0 {
        Ok(())
    } else {
        Err(invalid_option(name, format!("must be finite and > 0, got {value}")))
    }
}

/// An action-value table `Q(s, a)`, stored row-major (`values[s * n_actions + a]`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct QTable {
    n_states: usize,
    n_actions: usize,
    values: Vec<f64>,
}

impl QTable {
    /// A table with every entry equal to `init`.
    pub fn new(n_states: usize, n_actions: usize, init: f64) -> Self {
        Self { n_states, n_actions, values: vec![init; n_states * n_actions] }
    }

    /// A table from row-major values; errors if the length is not `n_states * n_actions`.
    pub fn from_values(n_states: usize, n_actions: usize, values: Vec<f64>) -> Result<Self> {
        if values.len() != n_states * n_actions {
            return Err(invalid_option(
                "q values",
                format!("{} values for {n_states} states x {n_actions} actions", values.len()),
            ));
        }
        Ok(Self { n_states, n_actions, values })
    }

    /// Number of states.
    pub fn n_states(&self) -> usize {
        self.n_states
    }

    /// Number of actions.
    pub fn n_actions(&self) -> usize {
        self.n_actions
    }

    /// All values, row-major.
    pub fn values(&self) -> &[f64] {
        &self.values
    }

    /// `Q(s, a)`.
    pub fn get(&self, s: usize, a: usize) -> f64 {
        self.values[s * self.n_actions + a]
    }

    /// Sets `Q(s, a)`.
    pub fn set(&mut self, s: usize, a: usize, value: f64) {
        self.values[s * self.n_actions + a] = value;
    }

    /// The row `Q(s, ·)`.
    pub fn row(&self, s: usize) -> &[f64] {
        &self.values[s * self.n_actions..(s + 1) * self.n_actions]
    }

    /// The row `Q(s, ·)`, mutable.
    pub fn row_mut(&mut self, s: usize) -> &mut [f64] {
        &mut self.values[s * self.n_actions..(s + 1) * self.n_actions]
    }

    /// `argmax_a Q(s, a)`, the lowest index among ties.
    pub fn greedy_action(&self, s: usize) -> usize {
        argmax(self.row(s))
    }

    /// `max_a Q(s, a)`.
    pub fn max_value(&self, s: usize) -> f64 {
        self.row(s).iter().copied().fold(f64::NEG_INFINITY, f64::max)
    }

    /// The greedy policy: one action per state.
    pub fn greedy_policy(&self) -> Vec<usize> {
        (0..self.n_states).map(|s| self.greedy_action(s)).collect()
    }

    /// `V(s) = max_a Q(s, a)` for every state.
    pub fn state_values(&self) -> Vec<f64> {
        (0..self.n_states).map(|s| self.max_value(s)).collect()
    }
}

/// Index of the largest value, the lowest index among ties (0 for an empty slice).
pub(crate) fn argmax(values: &[f64]) -> usize {
    let mut best = 0;
    for (i, v) in values.iter().enumerate().skip(1) {
        if *v > values[best] {
            best = i;
        }
    }
    best
}

/// A stochastic policy `π(a | s)`, stored row-major; every row sums to one.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StochasticPolicy {
    n_states: usize,
    n_actions: usize,
    probs: Vec<f64>,
}

impl StochasticPolicy {
    /// The uniform policy.
    pub fn uniform(n_states: usize, n_actions: usize) -> Self {
        let p = if n_actions == 0 { 0.0 } else { 1.0 / n_actions as f64 };
        Self { n_states, n_actions, probs: vec![p; n_states * n_actions] }
    }

    /// The one-hot policy that takes `actions[s]` in state `s`.
    pub fn from_deterministic(actions: &[usize], n_actions: usize) -> Result<Self> {
        let mut probs = vec![0.0; actions.len() * n_actions];
        for (s, &a) in actions.iter().enumerate() {
            if a >= n_actions {
                return Err(invalid_option(
                    "policy",
                    format!("action {a} in state {s} is out of range 0..{n_actions}"),
                ));
            }
            probs[s * n_actions + a] = 1.0;
        }
        Ok(Self { n_states: actions.len(), n_actions, probs })
    }

    /// A policy from row-major probabilities; errors unless every row is a distribution
    /// (non-negative, summing to one within `1e-9`).
    pub fn from_probs(n_states: usize, n_actions: usize, probs: Vec<f64>) -> Result<Self> {
        if probs.len() != n_states * n_actions {
            return Err(invalid_option(
                "policy",
                format!("{} probabilities for {n_states} states x {n_actions} actions", probs.len()),
            ));
        }
        for s in 0..n_states {
            let row = &probs[s * n_actions..(s + 1) * n_actions];
            if let Some(a) = row.iter().position(|p| !p.is_finite() || *p < 0.0) {
                return Err(invalid_option("policy", format!("pi({a} | {s}) = {} is not a probability", row[a])));
            }
            let total: f64 = row.iter().sum();
            if (total - 1.0).abs() > 1e-9 {
                return Err(invalid_option("policy", format!("pi(. | {s}) sums to {total}")));
            }
        }
        Ok(Self { n_states, n_actions, probs })
    }

    /// Number of states.
    pub fn n_states(&self) -> usize {
        self.n_states
    }

    /// Number of actions.
    pub fn n_actions(&self) -> usize {
        self.n_actions
    }

    /// All probabilities, row-major.
    pub fn probs(&self) -> &[f64] {
        &self.probs
    }

    /// `π(a | s)`.
    pub fn prob(&self, s: usize, a: usize) -> f64 {
        self.probs[s * self.n_actions + a]
    }

    /// The distribution `π(· | s)`.
    pub fn row(&self, s: usize) -> &[f64] {
        &self.probs[s * self.n_actions..(s + 1) * self.n_actions]
    }

    /// The most likely action per state (lowest index among ties).
    pub fn mode(&self) -> Vec<usize> {
        (0..self.n_states).map(|s| argmax(self.row(s))).collect()
    }
}

/// The transition table flattened for fast sweeps: per `(s, a)` the expected reward and
/// the non-terminal successors with their probabilities (terminal outcomes only contribute
/// reward, since nothing is bootstrapped after them).
#[derive(Clone, Debug)]
pub(crate) struct CompiledMdp {
    pub n_states: usize,
    pub n_actions: usize,
    /// Expected immediate reward `r(s, a)`, row-major.
    pub reward: Vec<f64>,
    /// `offsets[sa]..offsets[sa + 1]` indexes `next` and `prob` for pair `sa`.
    pub offsets: Vec<usize>,
    pub next: Vec<usize>,
    /// Probability of reaching `next` without terminating.
    pub prob: Vec<f64>,
}

impl CompiledMdp {
    /// Validates `mdp` and flattens it (duplicate successors summed).
    pub fn new(mdp: &TabularMdp) -> Result<Self> {
        mdp.validate().map_err(TabularError::InvalidMdp)?;
        if mdp.n_states == 0 || mdp.n_actions == 0 {
            return Err(TabularError::InvalidMdp(format!(
                "needs at least one state and one action, got {} states and {} actions",
                mdp.n_states, mdp.n_actions
            )));
        }
        let n_pairs = mdp.n_states * mdp.n_actions;
        let mut reward = Vec::with_capacity(n_pairs);
        let mut offsets = Vec::with_capacity(n_pairs + 1);
        let mut next = Vec::new();
        let mut prob = Vec::new();
        offsets.push(0);
        for (s, row) in mdp.transitions.iter().enumerate() {
            for (a, outcomes) in row.iter().enumerate() {
                let start = next.len();
                let mut r = 0.0;
                for t in outcomes {
                    if !t.reward.is_finite() || !t.prob.is_finite() || t.prob < 0.0 {
                        return Err(TabularError::InvalidMdp(format!(
                            "s={s}, a={a}: outcome with probability {} and reward {}",
                            t.prob, t.reward
                        )));
                    }
                    r += t.prob * t.reward;
                    if t.terminated || t.prob == 0.0 {
                        continue;
                    }
                    match next[start..].iter().position(|&n| n == t.next_state) {
                        Some(i) => prob[start + i] += t.prob,
                        None => {
                            next.push(t.next_state);
                            prob.push(t.prob);
                        }
                    }
                }
                reward.push(r);
                offsets.push(next.len());
            }
        }
        Ok(Self { n_states: mdp.n_states, n_actions: mdp.n_actions, reward, offsets, next, prob })
    }

    /// `E[V(s') · 1(not terminated) | s, a]` for pair index `sa = s * n_actions + a`.
    #[inline]
    pub fn expected_next(&self, sa: usize, v: &[f64]) -> f64 {
        let (lo, hi) = (self.offsets[sa], self.offsets[sa + 1]);
        self.next[lo..hi].iter().zip(&self.prob[lo..hi]).map(|(&n, &p)| p * v[n]).sum()
    }

    /// `Q = r + γ P V` for every pair, written into `q`, with `r` the given rewards.
    pub fn backup_with(&self, rewards: &[f64], v: &[f64], gamma: f64, q: &mut [f64]) {
        for (sa, qv) in q.iter_mut().enumerate() {
            *qv = rewards[sa] + gamma * self.expected_next(sa, v);
        }
    }

    /// `Q = r + γ P V` with the MDP's own rewards.
    pub fn backup(&self, v: &[f64], gamma: f64, q: &mut [f64]) {
        self.backup_with(&self.reward, v, gamma, q);
    }
}

/// The largest absolute difference between two equally long slices.
pub(crate) fn sup_distance(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max)
}

/// The stopping threshold on successive iterates that guarantees a sup-norm error of at
/// most `tolerance` for a γ-contraction: `‖V_{k+1} − V*‖ ≤ γ/(1−γ) ‖V_{k+1} − V_k‖`.
pub(crate) fn contraction_threshold(gamma: f64, tolerance: f64) -> f64 {
    if gamma == 0.0 {
        f64::INFINITY
    } else if gamma < 1.0 {
        tolerance * (1.0 - gamma) / gamma
    } else {
        tolerance
    }
}
