//! Maximum-entropy inverse RL on tabular MDPs (notes §14.4–14.6).
//!
//! Each iteration runs a backward pass (soft value iteration on the current reward,
//! finite-horizon or discounted), a forward pass (state-action visitation frequencies
//! `μ` of the resulting soft-optimal policy from the start distribution), and ascends the
//! likelihood gradient `E_expert[∇r] − Σ μ ∇r` (§14.6 step 3), with Adam or plain steps.
//! The backward pass uses the expectation backup of §13.7 (the maximum-causal-entropy form),
//! which never lets the policy count on lucky transitions (§13.6).
//!
//! The reward is linear in `TabularMdp::state_features`, or one free value per state or per
//! state-action pair. Demonstrations are lists of `(state, action)` pairs; a trajectory's
//! final state (reached by its last action) is not listed.

use deeprl_core::seeding::rng_from_seed;
use deeprl_core::tabular::TabularMdp;
use rand::RngExt;
use serde::{Deserialize, Serialize};

use super::soft_vi::{SoftViOptions, finite_horizon_policies, soft_vi_compiled};
use super::{CompiledMdp, Result, StochasticPolicy, TabularError, check_positive, invalid_option};

/// How the learned reward depends on the state (and action).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RewardModel {
    /// `r(s, a) = ψᵀ f(s)` with `f` the MDP's `state_features`.
    #[default]
    StateFeatures,
    /// `r(s, a) = ψ_s`, one value per state.
    TabularState,
    /// `r(s, a) = ψ_{s,a}`, one value per pair.
    TabularStateAction,
}

/// The horizon of the maximum-entropy model.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum IrlHorizon {
    /// Trajectories of at most `steps` actions, time-indexed policies (§13.3).
    Finite {
        /// Horizon `T`; no demonstration may be longer.
        steps: usize,
    },
    /// Infinite horizon with discount `γ < 1`, a stationary policy, and discounted
    /// feature counts `Σ_t γ^t f(s_t)`.
    Discounted {
        /// Discount factor in `[0, 1)`.
        gamma: f64,
    },
}

/// The gradient-ascent rule on the reward parameters.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum Optimizer {
    /// `ψ ← ψ + η ∇L` (§14.6 step 4).
    GradientAscent {
        /// Step size `η`.
        learning_rate: f64,
    },
    /// Adam (β₁ = 0.9, β₂ = 0.999, ε = 1e-8) on `−L`.
    Adam {
        /// Step size.
        learning_rate: f64,
    },
}

/// Which start-state distribution the forward pass uses.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum StartDistribution {
    /// The empirical distribution of the demonstrations' first states (Ziebart et al.):
    /// then the gradient is exactly that of the demonstrations' log-likelihood.
    #[default]
    Demonstrations,
    /// The MDP's `initial` distribution.
    Mdp,
}

/// Options of [`maxent_irl`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MaxEntIrlOptions {
    /// Reward parameterisation.
    pub reward_model: RewardModel,
    /// Finite or discounted horizon.
    pub horizon: IrlHorizon,
    /// Temperature `α > 0` of the soft-optimal policy `exp((Q − V) / α)`.
    pub temperature: f64,
    /// Gradient steps.
    pub iterations: usize,
    /// Update rule.
    pub optimizer: Optimizer,
    /// L2 penalty `λ/2 ‖ψ‖²` subtracted from the log-likelihood.
    pub l2: f64,
    /// Start-state distribution of the forward pass.
    pub start: StartDistribution,
    /// Stop early once `‖∇L‖∞` falls below this.
    pub gradient_tolerance: f64,
    /// Discounted mode: tolerance of the inner soft value iteration and of the forward pass.
    pub inner_tolerance: f64,
}

impl Default for MaxEntIrlOptions {
    fn default() -> Self {
        Self {
            reward_model: RewardModel::StateFeatures,
            horizon: IrlHorizon::Discounted { gamma: 0.9 },
            temperature: 1.0,
            iterations: 200,
            optimizer: Optimizer::Adam { learning_rate: 0.1 },
            l2: 0.0,
            start: StartDistribution::Demonstrations,
            gradient_tolerance: 1e-8,
            inner_tolerance: 1e-10,
        }
    }
}

impl MaxEntIrlOptions {
    /// Checks every field, naming the first one out of range.
    pub fn validate(&self) -> Result<()> {
        match self.horizon {
            IrlHorizon::Finite { steps: 0 } => {
                return Err(invalid_option("horizon", "needs at least 1 step"));
            }
            IrlHorizon::Discounted { gamma } if !(gamma.is_finite() && (0.0..1.0).contains(&gamma)) => {
                return Err(invalid_option("horizon", format!("discount must lie in [0, 1), got {gamma}")));
            }
            _ => {}
        }
        check_positive("temperature", self.temperature)?;
        if self.iterations == 0 {
            return Err(invalid_option("iterations", "must be at least 1"));
        }
        match self.optimizer {
            Optimizer::GradientAscent { learning_rate } | Optimizer::Adam { learning_rate } => {
                check_positive("learning_rate", learning_rate)?
            }
        }
        if !(self.l2.is_finite() && self.l2 >= 0.0) {
            return Err(invalid_option("l2", format!("must be finite and >= 0, got {}", self.l2)));
        }
        if !(self.gradient_tolerance.is_finite() && self.gradient_tolerance >= 0.0) {
            return Err(invalid_option("gradient_tolerance", format!("must be >= 0, got {}", self.gradient_tolerance)));
        }
        check_positive("inner_tolerance", self.inner_tolerance)
    }
}

/// What [`maxent_irl`] returns.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MaxEntIrlResult {
    /// Reward parameters `ψ`.
    pub params: Vec<f64>,
    /// The learned reward `r(s, a)`, row-major.
    pub rewards: Vec<f64>,
    /// The soft-optimal policy of the learned reward (for a finite horizon, the one at
    /// `t = 0`, which looks furthest ahead).
    pub policy: StochasticPolicy,
    /// Expert feature counts (averaged over demonstrations, discounted if the horizon is).
    pub expert_feature_counts: Vec<f64>,
    /// Expected feature counts under the final policy.
    pub expected_feature_counts: Vec<f64>,
    /// Log-likelihood of the demonstrations, `(1/N) Σ_i Σ_t w_t log π_t(a | s)` with `w_t = 1`
    /// or `γ^t`, before each step (last entry: at the returned parameters).
    pub log_likelihoods: Vec<f64>,
    /// `‖∇L‖∞` before each step.
    pub gradient_norms: Vec<f64>,
    /// Gradient steps taken.
    pub iterations: usize,
}

/// State and state-action visitation frequencies.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Visitation {
    /// `Σ_t w_t p(s_t = s)`.
    pub states: Vec<f64>,
    /// `Σ_t w_t p(s_t = s, a_t = a)`, row-major.
    pub state_actions: Vec<f64>,
}

/// Expected visitation of the soft-optimal policy for `rewards` (row-major `r(s, a)`) from
/// `start` (§14.5: forward messages weighted by the policy of the backward messages).
pub fn expected_visitation(
    mdp: &TabularMdp,
    rewards: &[f64],
    horizon: IrlHorizon,
    temperature: f64,
    start: &[f64],
) -> Result<Visitation> {
    let m = CompiledMdp::new(mdp)?;
    check_positive("temperature", temperature)?;
    if rewards.len() != m.n_states * m.n_actions || rewards.iter().any(|r| !r.is_finite()) {
        return Err(invalid_option("rewards", format!("need {} finite values", m.n_states * m.n_actions)));
    }
    if start.len() != m.n_states {
        return Err(invalid_option("start", format!("has {} entries for {} states", start.len(), m.n_states)));
    }
    let options = MaxEntIrlOptions { horizon, temperature, ..MaxEntIrlOptions::default() };
    options.validate()?;
    let model = SoftModel::solve(&m, rewards, &options)?;
    let state_actions = model.visitation(&m, start, options.inner_tolerance)?;
    Ok(Visitation { states: sum_actions(&state_actions, m.n_actions), state_actions })
}

/// The log-likelihood `(1/N) Σ_i Σ_t w_t log π_t(a_t | s_t)` of `demonstrations` under the
/// soft-optimal policy of `rewards` (row-major `r(s, a)`), as [`maxent_irl`] reports it.
pub fn demonstration_log_likelihood(
    mdp: &TabularMdp,
    demonstrations: &[Vec<(usize, usize)>],
    rewards: &[f64],
    horizon: IrlHorizon,
    temperature: f64,
) -> Result<f64> {
    let m = CompiledMdp::new(mdp)?;
    if rewards.len() != m.n_states * m.n_actions || rewards.iter().any(|r| !r.is_finite()) {
        return Err(invalid_option("rewards", format!("need {} finite values", m.n_states * m.n_actions)));
    }
    let options = MaxEntIrlOptions { horizon, temperature, ..MaxEntIrlOptions::default() };
    options.validate()?;
    check_demonstrations(demonstrations, m.n_states, m.n_actions, horizon)?;
    let model = SoftModel::solve(&m, rewards, &options)?;
    Ok(model.log_likelihood(demonstrations, m.n_actions, horizon))
}

/// Learns a reward from expert demonstrations by maximum-entropy IRL (§14.6).
pub fn maxent_irl(
    mdp: &TabularMdp,
    demonstrations: &[Vec<(usize, usize)>],
    options: &MaxEntIrlOptions,
) -> Result<MaxEntIrlResult> {
    options.validate()?;
    let m = CompiledMdp::new(mdp)?;
    let (n_s, n_a) = (m.n_states, m.n_actions);
    let features = Features::new(mdp, options.reward_model)?;
    check_demonstrations(demonstrations, n_s, n_a, options.horizon)?;
    let start = match options.start {
        StartDistribution::Mdp => mdp.initial.clone(),
        StartDistribution::Demonstrations => {
            let mut p = vec![0.0; n_s];
            let firsts: Vec<usize> = demonstrations.iter().filter_map(|d| d.first().map(|x| x.0)).collect();
            for &s in &firsts {
                p[s] += 1.0 / firsts.len() as f64;
            }
            p
        }
    };
    let expert_sa = expert_counts(demonstrations, n_s, n_a, options.horizon);
    let expert_feature_counts = features.project(&expert_sa);

    let dim = features.dim;
    let mut params = vec![0.0; dim];
    let mut rewards = vec![0.0; n_s * n_a];
    let mut adam_m = vec![0.0; dim];
    let mut adam_v = vec![0.0; dim];
    let mut log_likelihoods = Vec::with_capacity(options.iterations + 1);
    let mut gradient_norms = Vec::with_capacity(options.iterations);
    let mut iterations = 0;
    loop {
        features.rewards(&params, &mut rewards);
        // Backward pass: soft-optimal policy of the current reward (§14.6 step 1).
        let model = SoftModel::solve(&m, &rewards, options)?;
        log_likelihoods.push(model.log_likelihood(demonstrations, n_a, options.horizon));
        // Forward pass: visitation frequencies μ (§14.6 step 2).
        let mu = model.visitation(&m, &start, options.inner_tolerance)?;
        let expected = features.project(&mu);
        // ∇L = (expert counts − expected counts) / α − λψ (§14.6 step 3; 1/α from π = exp((Q − V)/α)).
        let gradient: Vec<f64> = expert_feature_counts
            .iter()
            .zip(&expected)
            .zip(&params)
            .map(|((e, x), p)| (e - x) / options.temperature - options.l2 * p)
            .collect();
        let norm = gradient.iter().fold(0.0f64, |acc, g| acc.max(g.abs()));
        if iterations == options.iterations || norm < options.gradient_tolerance {
            return Ok(MaxEntIrlResult {
                params,
                rewards,
                policy: StochasticPolicy::from_probs(n_s, n_a, model.first_policy().to_vec())?,
                expert_feature_counts,
                expected_feature_counts: expected,
                log_likelihoods,
                gradient_norms,
                iterations,
            });
        }
        gradient_norms.push(norm);
        iterations += 1;
        // Update ψ ← ψ + η ∇L (§14.6 step 4), or its Adam counterpart.
        match options.optimizer {
            Optimizer::GradientAscent { learning_rate } => {
                params.iter_mut().zip(&gradient).for_each(|(p, g)| *p += learning_rate * g);
            }
            Optimizer::Adam { learning_rate } => {
                let (b1, b2, eps) = (0.9f64, 0.999f64, 1e-8);
                let step = i32::try_from(iterations).unwrap_or(i32::MAX);
                for i in 0..dim {
                    adam_m[i] = b1 * adam_m[i] + (1.0 - b1) * gradient[i];
                    adam_v[i] = b2 * adam_v[i] + (1.0 - b2) * gradient[i] * gradient[i];
                    let m_hat = adam_m[i] / (1.0 - b1.powi(step));
                    let v_hat = adam_v[i] / (1.0 - b2.powi(step));
                    params[i] += learning_rate * m_hat / (v_hat.sqrt() + eps);
                }
            }
        }
    }
}

/// Samples `episodes` trajectories of at most `max_len` steps from `policy` in `mdp`,
/// starting from `mdp.initial`, stopping early at terminal transitions. Deterministic for
/// a given `seed`.
pub fn sample_demonstrations(
    mdp: &TabularMdp,
    policy: &StochasticPolicy,
    episodes: usize,
    max_len: usize,
    seed: u64,
) -> Result<Vec<Vec<(usize, usize)>>> {
    mdp.validate().map_err(TabularError::InvalidMdp)?;
    if policy.n_states() != mdp.n_states || policy.n_actions() != mdp.n_actions {
        return Err(invalid_option("policy", "shape does not match the MDP"));
    }
    let mut rng = rng_from_seed(seed);
    let mut demos = Vec::with_capacity(episodes);
    for _ in 0..episodes {
        let mut s = sample_index(&mdp.initial, rng.random::<f64>());
        let mut demo = Vec::with_capacity(max_len);
        while demo.len() < max_len {
            let a = sample_index(policy.row(s), rng.random::<f64>());
            demo.push((s, a));
            let outcomes = &mdp.transitions[s][a];
            let mut u = rng.random::<f64>();
            let mut chosen = outcomes.len() - 1;
            for (i, t) in outcomes.iter().enumerate() {
                u -= t.prob;
                if u < 0.0 {
                    chosen = i;
                    break;
                }
            }
            let t = outcomes[chosen];
            if t.terminated {
                break;
            }
            s = t.next_state;
        }
        demos.push(demo);
    }
    Ok(demos)
}

fn sample_index(probs: &[f64], mut u: f64) -> usize {
    let mut last = 0;
    for (i, p) in probs.iter().enumerate() {
        if *p > 0.0 {
            last = i;
            u -= p;
            if u < 0.0 {
                return i;
            }
        }
    }
    last
}

/// The soft-optimal policy of a reward: time-indexed (finite horizon) or stationary.
enum SoftModel {
    Finite { policies: Vec<Vec<f64>> },
    Discounted { gamma: f64, policy: Vec<f64> },
}

impl SoftModel {
    fn solve(m: &CompiledMdp, rewards: &[f64], options: &MaxEntIrlOptions) -> Result<Self> {
        Ok(match options.horizon {
            IrlHorizon::Finite { steps } => {
                SoftModel::Finite { policies: finite_horizon_policies(m, rewards, steps, 1.0, options.temperature) }
            }
            IrlHorizon::Discounted { gamma } => {
                let soft = SoftViOptions {
                    gamma,
                    temperature: options.temperature,
                    tolerance: options.inner_tolerance,
                    max_iterations: 1_000_000,
                };
                let solution = soft_vi_compiled(m, rewards, &soft)?;
                SoftModel::Discounted { gamma, policy: solution.policy.probs().to_vec() }
            }
        })
    }

    fn first_policy(&self) -> &[f64] {
        match self {
            SoftModel::Finite { policies } => &policies[0],
            SoftModel::Discounted { policy, .. } => policy,
        }
    }

    fn policy_at(&self, t: usize) -> &[f64] {
        match self {
            SoftModel::Finite { policies } => &policies[t],
            SoftModel::Discounted { policy, .. } => policy,
        }
    }

    /// `(1/N) Σ_i Σ_t w_t log π_t(a_t | s_t)`.
    fn log_likelihood(&self, demonstrations: &[Vec<(usize, usize)>], n_a: usize, horizon: IrlHorizon) -> f64 {
        let total: f64 = demonstrations
            .iter()
            .map(|demo| {
                demo.iter()
                    .enumerate()
                    .map(|(t, &(s, a))| step_weight(horizon, t) * self.policy_at(t)[s * n_a + a].ln())
                    .sum::<f64>()
            })
            .sum();
        total / demonstrations.len() as f64
    }

    /// Forward messages: `D_0 = start`, `μ_t(s, a) = D_t(s) π_t(a | s)`,
    /// `D_{t+1}(s') = Σ μ_t(s, a) p(s' | s, a)` over non-terminal outcomes; returns
    /// `Σ_t w_t μ_t` (§14.5).
    fn visitation(&self, m: &CompiledMdp, start: &[f64], tolerance: f64) -> Result<Vec<f64>> {
        let (n_s, n_a) = (m.n_states, m.n_actions);
        let mut mu = vec![0.0; n_s * n_a];
        let mut d = start.to_vec();
        let mut d_next = vec![0.0; n_s];
        let (steps, gamma) = match self {
            SoftModel::Finite { policies } => (policies.len(), 1.0),
            // Mass left after t steps is at most γ^t: enough steps to push it below tolerance.
            SoftModel::Discounted { gamma, .. } => {
                let needed = if *gamma == 0.0 { 1.0 } else { (tolerance.ln() / gamma.ln()).ceil() + 1.0 };
                (needed.min(10_000_000.0) as usize, *gamma)
            }
        };
        let mut weight = 1.0;
        for t in 0..steps {
            let pi = self.policy_at(t);
            d_next.iter_mut().for_each(|x| *x = 0.0);
            for (s, &ds) in d.iter().enumerate() {
                if ds == 0.0 {
                    continue;
                }
                for a in 0..n_a {
                    let sa = s * n_a + a;
                    let flow = ds * pi[sa];
                    mu[sa] += weight * flow;
                    for k in m.offsets[sa]..m.offsets[sa + 1] {
                        d_next[m.next[k]] += flow * m.prob[k];
                    }
                }
            }
            std::mem::swap(&mut d, &mut d_next);
            weight *= gamma;
        }
        Ok(mu)
    }
}

fn step_weight(horizon: IrlHorizon, t: usize) -> f64 {
    match horizon {
        IrlHorizon::Finite { .. } => 1.0,
        IrlHorizon::Discounted { gamma } => gamma.powi(t.min(i32::MAX as usize) as i32),
    }
}

fn sum_actions(sa: &[f64], n_a: usize) -> Vec<f64> {
    sa.chunks_exact(n_a).map(|row| row.iter().sum()).collect()
}

/// `(1/N) Σ_i Σ_t w_t 1[(s_t, a_t) = (s, a)]`, row-major.
fn expert_counts(demonstrations: &[Vec<(usize, usize)>], n_s: usize, n_a: usize, horizon: IrlHorizon) -> Vec<f64> {
    let mut counts = vec![0.0; n_s * n_a];
    let n = demonstrations.len() as f64;
    for demo in demonstrations {
        for (t, &(s, a)) in demo.iter().enumerate() {
            counts[s * n_a + a] += step_weight(horizon, t) / n;
        }
    }
    counts
}

fn check_demonstrations(demos: &[Vec<(usize, usize)>], n_s: usize, n_a: usize, horizon: IrlHorizon) -> Result<()> {
    if demos.is_empty() {
        return Err(TabularError::InvalidDemonstration("no demonstrations given".into()));
    }
    for (i, demo) in demos.iter().enumerate() {
        if demo.is_empty() {
            return Err(TabularError::InvalidDemonstration(format!("demonstration {i} is empty")));
        }
        if let IrlHorizon::Finite { steps } = horizon
            && demo.len() > steps
        {
            return Err(TabularError::InvalidDemonstration(format!(
                "demonstration {i} has {} steps, more than the horizon {steps}",
                demo.len()
            )));
        }
        if let Some((t, &(s, a))) = demo.iter().enumerate().find(|(_, (s, a))| *s >= n_s || *a >= n_a) {
            return Err(TabularError::InvalidDemonstration(format!(
                "demonstration {i}, step {t}: (state {s}, action {a}) outside {n_s} states x {n_a} actions"
            )));
        }
    }
    Ok(())
}

/// The reward's feature map `φ(s, a)` for the chosen model.
struct Features {
    model: RewardModel,
    n_states: usize,
    n_actions: usize,
    dim: usize,
    /// State features, row-major `n_states × dim` (only for `StateFeatures`).
    state_features: Vec<f64>,
}

impl Features {
    fn new(mdp: &TabularMdp, model: RewardModel) -> Result<Self> {
        let (n_s, n_a) = (mdp.n_states, mdp.n_actions);
        let (dim, state_features) = match model {
            RewardModel::TabularState => (n_s, Vec::new()),
            RewardModel::TabularStateAction => (n_s * n_a, Vec::new()),
            RewardModel::StateFeatures => {
                let rows = mdp.state_features.as_ref().ok_or_else(|| {
                    invalid_option("reward_model", "state-features needs TabularMdp::state_features, which is None")
                })?;
                if rows.len() != n_s {
                    return Err(TabularError::InvalidMdp(format!("{} feature rows for {n_s} states", rows.len())));
                }
                let dim = rows.first().map_or(0, Vec::len);
                if dim == 0 {
                    return Err(TabularError::InvalidMdp("state features are empty".into()));
                }
                let mut flat = Vec::with_capacity(n_s * dim);
                for (s, row) in rows.iter().enumerate() {
                    if row.len() != dim || row.iter().any(|x| !x.is_finite()) {
                        return Err(TabularError::InvalidMdp(format!(
                            "state {s} has {} features (expected {dim} finite values)",
                            row.len()
                        )));
                    }
                    flat.extend_from_slice(row);
                }
                (dim, flat)
            }
        };
        Ok(Self { model, n_states: n_s, n_actions: n_a, dim, state_features })
    }

    /// `r(s, a) = ψᵀ φ(s, a)` for every pair.
    fn rewards(&self, params: &[f64], out: &mut [f64]) {
        let n_a = self.n_actions;
        match self.model {
            RewardModel::TabularStateAction => out.copy_from_slice(params),
            RewardModel::TabularState => {
                for (row, &p) in out.chunks_exact_mut(n_a).zip(params) {
                    row.fill(p);
                }
            }
            RewardModel::StateFeatures => {
                for (s, row) in out.chunks_exact_mut(n_a).enumerate() {
                    let f = &self.state_features[s * self.dim..(s + 1) * self.dim];
                    row.fill(f.iter().zip(params).map(|(x, p)| x * p).sum());
                }
            }
        }
    }

    /// `Σ_{s,a} w(s, a) φ(s, a)` for a weighting `w` over pairs.
    fn project(&self, weights: &[f64]) -> Vec<f64> {
        let n_a = self.n_actions;
        match self.model {
            RewardModel::TabularStateAction => weights.to_vec(),
            RewardModel::TabularState => sum_actions(weights, n_a),
            RewardModel::StateFeatures => {
                let mut out = vec![0.0; self.dim];
                for s in 0..self.n_states {
                    let w: f64 = weights[s * n_a..(s + 1) * n_a].iter().sum();
                    if w != 0.0 {
                        let f = &self.state_features[s * self.dim..(s + 1) * self.dim];
                        out.iter_mut().zip(f).for_each(|(o, x)| *o += w * x);
                    }
                }
                out
            }
        }
    }
}
