//! Fitted Q-iteration (notes §6.3.2) and fitted value iteration (§6.3.1) with a neural
//! function on a fixed dataset.
//!
//! Fitted Q-iteration repeats, for `iterations` rounds: compute `y_i = r_i + γ (1 − d_i)
//! max_a' Q_φ(s'_i, a')` for every transition with the current network, then regress
//! `Q_φ(s_i, a_i)` on the frozen targets for `gradient_steps` mini-batch Adam steps on
//! `½ (Q_φ(s_i, a_i) − y_i)²`. Fitted value iteration needs the model: for every sampled
//! state, `y_i = max_a (r(s_i, a) + γ E[V_φ(s'_i)])`, then `V_φ(s_i)` is regressed on `y_i`.

use deeprl_core::seeding::{DeepRng, SeedSequence};
use deeprl_core::tabular::TabularMdp;
use deeprl_core::{Action, Env};
use deeprl_nn::{Activation, AdamConfig};
use rand::RngExt;
use serde::{Deserialize, Serialize};

use super::dqn::{QLoss, q_loss_and_gradient};
use crate::harness::config::AlgoConfig;
use crate::harness::evaluate::DEFAULT_MAX_EPISODE_STEPS;
use crate::harness::{HarnessError, Result};
use crate::nets::qnet::{EncoderKind, FlushSubnormals, QNetSpec, QNetwork};

/// Settings of fitted Q-iteration and fitted value iteration.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FqiConfig {
    /// Discount γ.
    pub gamma: f64,
    /// Rounds of target computation (the outer loop `k` of §6.3.2).
    pub iterations: usize,
    /// Adam steps of regression per round.
    pub gradient_steps: usize,
    /// Mini-batch size of the regression (the whole dataset if larger).
    pub batch_size: usize,
    /// Adam learning rate.
    pub learning_rate: f64,
    /// Hidden widths of the MLP (empty: a linear function of the features).
    pub hidden_sizes: Vec<usize>,
    /// Hidden activation.
    pub activation: Activation,
}

impl Default for FqiConfig {
    fn default() -> Self {
        Self {
            gamma: 0.99,
            iterations: 50,
            gradient_steps: 200,
            batch_size: 128,
            learning_rate: 1e-3,
            hidden_sizes: vec![64, 64],
            activation: Activation::Relu,
        }
    }
}

impl AlgoConfig for FqiConfig {
    fn validate(&self) -> std::result::Result<(), String> {
        if !(0.0..=1.0).contains(&self.gamma) {
            return Err(format!("gamma must lie in [0, 1], got {}", self.gamma));
        }
        if self.iterations == 0 || self.gradient_steps == 0 || self.batch_size == 0 {
            return Err("iterations, gradient_steps and batch_size must be at least 1".into());
        }
        if !(self.learning_rate.is_finite() && self.learning_rate > 0.0) {
            return Err(format!("learning_rate must be finite and > 0, got {}", self.learning_rate));
        }
        if self.hidden_sizes.contains(&0) {
            return Err(format!("hidden_sizes must be positive, got {:?}", self.hidden_sizes));
        }
        Ok(())
    }
}

/// A fixed dataset of transitions `(s_i, a_i, r_i, s'_i, d_i)` with flat f32 observations.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct TransitionDataset {
    obs_dim: usize,
    n_actions: usize,
    obs: Vec<f32>,
    actions: Vec<usize>,
    rewards: Vec<f32>,
    next_obs: Vec<f32>,
    terminated: Vec<f32>,
}

impl TransitionDataset {
    /// An empty dataset for `obs_dim`-value observations and `n_actions` actions.
    pub fn new(obs_dim: usize, n_actions: usize) -> Result<Self> {
        if obs_dim == 0 || n_actions == 0 {
            return Err(HarnessError::InvalidArgument("a transition dataset needs obs_dim and n_actions >= 1".into()));
        }
        Ok(Self { obs_dim, n_actions, ..Self::default() })
    }

    /// Appends one transition; `terminated` stops the bootstrap (a time-limit cut is not
    /// termination, and the real successor must be given).
    pub fn push(&mut self, obs: &[f32], action: usize, reward: f32, next_obs: &[f32], terminated: bool) -> Result<()> {
        if obs.len() != self.obs_dim || next_obs.len() != self.obs_dim {
            return Err(HarnessError::InvalidArgument(format!(
                "transition dataset: observations of {} and {} values, expected {}",
                obs.len(),
                next_obs.len(),
                self.obs_dim
            )));
        }
        if action >= self.n_actions {
            return Err(HarnessError::InvalidArgument(format!(
                "transition dataset: action {action} outside 0..{}",
                self.n_actions
            )));
        }
        if !reward.is_finite() {
            return Err(HarnessError::InvalidArgument(format!("transition dataset: reward {reward} is not finite")));
        }
        self.obs.extend_from_slice(obs);
        self.actions.push(action);
        self.rewards.push(reward);
        self.next_obs.extend_from_slice(next_obs);
        self.terminated.push(if terminated { 1.0 } else { 0.0 });
        Ok(())
    }

    /// `steps` transitions of uniformly random actions on `env` (a discrete-action env with
    /// Box observations), resetting at episode ends; all randomness from `seed`.
    pub fn collect_random(env: &mut dyn Env, steps: usize, seed: u64) -> Result<Self> {
        let n_actions = env
            .action_space()
            .n()
            .ok_or_else(|| HarnessError::InvalidArgument(format!("{} has no discrete action space", env.spec().id)))?;
        let obs_dim = env.observation_space().flat_dim();
        let mut data = Self::new(obs_dim, n_actions)?;
        let seeds = SeedSequence::new(seed);
        let mut rng = seeds.rng("fqi-actions");
        let mut obs = vec![0.0f32; obs_dim];
        let mut next = vec![0.0f32; obs_dim];
        let mut episode = 0u64;
        env.reset_into(Some(seeds.env_seed(0)), &mut obs)?;
        for _ in 0..steps {
            let a = rng.random_range(0..n_actions);
            let outcome = env.step_into(&Action::Discrete(a), &mut next)?;
            data.push(&obs, a, outcome.reward as f32, &next, outcome.terminated)?;
            if outcome.terminated || outcome.truncated {
                episode += 1;
                env.reset_into(Some(seeds.env_seed(0).wrapping_add(episode)), &mut obs)?;
            } else {
                std::mem::swap(&mut obs, &mut next);
            }
        }
        Ok(data)
    }

    /// Number of transitions.
    pub fn len(&self) -> usize {
        self.actions.len()
    }

    /// Whether the dataset is empty.
    pub fn is_empty(&self) -> bool {
        self.actions.is_empty()
    }

    /// Values per observation.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    /// Number of actions.
    pub fn n_actions(&self) -> usize {
        self.n_actions
    }
}

/// What [`fitted_q_iteration`] and [`fitted_value_iteration`] return.
#[derive(Debug)]
pub struct FittedResult {
    /// The fitted function: `Q(s, ·)` (FQI) or `V(s)` as a one-column network (FVI).
    pub network: QNetwork,
    /// The mean regression loss of the last gradient steps of each round.
    pub losses: Vec<f64>,
    /// `max_i |y_i^(k+1) − y_i^(k)|` between successive rounds' targets (0 for the first).
    pub target_changes: Vec<f64>,
}

fn mlp_spec(config: &FqiConfig, obs_dim: usize, outputs: usize) -> QNetSpec {
    QNetSpec {
        obs_shape: vec![obs_dim],
        n_actions: outputs,
        hidden: config.hidden_sizes.clone(),
        activation: config.activation,
        dueling: false,
        encoder: EncoderKind::Mlp,
    }
}

fn nn(context: &'static str) -> impl FnOnce(deeprl_nn::NnError) -> HarnessError {
    move |e| HarnessError::algorithm(context, e)
}

/// Evaluates `net` on `rows` observations in chunks of `chunk`, passing each chunk's output.
fn for_each_chunk(
    net: &mut QNetwork,
    obs: &[f32],
    obs_dim: usize,
    chunk: usize,
    mut f: impl FnMut(usize, &[f32]),
) -> Result<()> {
    let rows = obs.len() / obs_dim;
    let mut start = 0;
    while start < rows {
        let len = chunk.min(rows - start);
        let out = net.q_values(&obs[start * obs_dim..(start + len) * obs_dim], len).map_err(nn("forward pass"))?;
        f(start, out);
        start += len;
    }
    Ok(())
}

/// Regresses column `columns[i]` of `net(inputs_i)` on `targets[i]` for `steps` Adam steps on
/// uniformly drawn mini-batches; returns the mean loss of the last steps.
#[allow(clippy::too_many_arguments)]
fn regress(
    net: &mut QNetwork,
    inputs: &[f32],
    obs_dim: usize,
    columns: &[usize],
    targets: &[f32],
    steps: usize,
    batch: usize,
    rng: &mut DeepRng,
) -> Result<f64> {
    let n = net.n_actions();
    let rows = columns.len();
    let mut x = vec![0.0f32; batch * obs_dim];
    let mut a = vec![0usize; batch];
    let mut y = vec![0.0f32; batch];
    let mut grad = vec![0.0f32; batch * n];
    let mut td = vec![0.0f32; batch];
    let tail = steps.div_ceil(10);
    let mut tail_loss = 0.0;
    for step in 0..steps {
        for k in 0..batch {
            // The full dataset in order when it fits one batch, else uniform draws.
            let i = if rows == batch { k } else { rng.random_range(0..rows) };
            x[k * obs_dim..(k + 1) * obs_dim].copy_from_slice(&inputs[i * obs_dim..(i + 1) * obs_dim]);
            a[k] = columns[i];
            y[k] = targets[i];
        }
        let q = net.forward_train(&x, batch).map_err(nn("regression forward pass"))?;
        let loss = q_loss_and_gradient(q, &a, &y, &[], QLoss::Mse, 1.0, &mut grad, &mut td);
        if !loss.is_finite() {
            return Err(HarnessError::InvalidArgument(format!("fitted iteration: regression loss is {loss}")));
        }
        net.train_step(&grad, None).map_err(nn("regression step"))?;
        if step + tail >= steps {
            tail_loss += loss / tail as f64;
        }
    }
    Ok(tail_loss)
}

/// Fitted Q-iteration (notes §6.3.2) on `data` with an MLP `Q_φ`, from `seed`.
pub fn fitted_q_iteration(data: &TransitionDataset, config: &FqiConfig, seed: u64) -> Result<FittedResult> {
    config.validate().map_err(HarnessError::InvalidConfig)?;
    let _flush = FlushSubnormals::new();
    if data.is_empty() {
        return Err(HarnessError::InvalidArgument("fitted Q-iteration needs a non-empty dataset".into()));
    }
    let seeds = SeedSequence::new(seed);
    let batch = config.batch_size.min(data.len());
    let (d, n) = (data.obs_dim, data.n_actions);
    let chunk = 256.max(batch);
    let mut net =
        QNetwork::new(&mlp_spec(config, d, n), chunk, &mut seeds.rng("fqi-init")).map_err(nn("building Q"))?;
    net.enable_training(AdamConfig { lr: config.learning_rate, ..AdamConfig::default() })
        .map_err(nn("building the optimiser"))?;
    let mut rng = seeds.rng("fqi-minibatch");
    let gamma = config.gamma as f32;
    let mut targets = vec![0.0f32; data.len()];
    let mut previous: Option<Vec<f32>> = None;
    let (mut losses, mut changes) = (Vec::new(), Vec::new());
    for _ in 0..config.iterations {
        // Step 2: y_i = r_i + γ (1 − d_i) max_a' Q_φ(s'_i, a'), with φ frozen for the round.
        for_each_chunk(&mut net, &data.next_obs, d, chunk, |start, q| {
            for (r, row) in q.chunks_exact(n).enumerate() {
                let i = start + r;
                let best = row.iter().copied().fold(f32::NEG_INFINITY, f32::max);
                targets[i] = data.rewards[i] + gamma * (1.0 - data.terminated[i]) * best;
            }
        })?;
        changes.push(previous.as_ref().map_or(0.0, |p| max_abs_diff(p, &targets)));
        previous = Some(targets.clone());
        // Step 3: φ ← argmin ½ Σ ‖Q_φ(s_i, a_i) − y_i‖².
        let loss = regress(&mut net, &data.obs, d, &data.actions, &targets, config.gradient_steps, batch, &mut rng)?;
        losses.push(loss);
    }
    Ok(FittedResult { network: net, losses, target_changes: changes })
}

/// Fitted value iteration (notes §6.3.1) on the known model `mdp`, with state `s` described
/// by row `s` of `features` (`n_states × feature_dim`, e.g. one-hot); every state is a sample.
pub fn fitted_value_iteration(
    mdp: &TabularMdp,
    features: &[f32],
    feature_dim: usize,
    config: &FqiConfig,
    seed: u64,
) -> Result<FittedResult> {
    config.validate().map_err(HarnessError::InvalidConfig)?;
    let _flush = FlushSubnormals::new();
    mdp.validate().map_err(|e| HarnessError::InvalidArgument(format!("fitted value iteration: {e}")))?;
    let s_count = mdp.n_states;
    if feature_dim == 0 || features.len() != s_count * feature_dim {
        return Err(HarnessError::InvalidArgument(format!(
            "fitted value iteration: {} feature values for {s_count} states of {feature_dim} features",
            features.len()
        )));
    }
    let seeds = SeedSequence::new(seed);
    let batch = config.batch_size.min(s_count);
    let chunk = 256.max(batch);
    let mut net = QNetwork::new(&mlp_spec(config, feature_dim, 1), chunk, &mut seeds.rng("fvi-init"))
        .map_err(nn("building V"))?;
    net.enable_training(AdamConfig { lr: config.learning_rate, ..AdamConfig::default() })
        .map_err(nn("building the optimiser"))?;
    let mut rng = seeds.rng("fvi-minibatch");
    let mut values = vec![0.0f32; s_count];
    let mut targets = vec![0.0f32; s_count];
    let columns = vec![0usize; s_count];
    let mut previous: Option<Vec<f32>> = None;
    let (mut losses, mut changes) = (Vec::new(), Vec::new());
    for _ in 0..config.iterations {
        for_each_chunk(&mut net, features, feature_dim, chunk, |start, v| {
            values[start..start + v.len()].copy_from_slice(v);
        })?;
        // y_s = max_a Σ_{s'} p(s'|s, a) (r + γ (1 − d) V_φ(s')).
        for (s, y) in targets.iter_mut().enumerate() {
            let mut best = f64::NEG_INFINITY;
            for outcomes in &mdp.transitions[s] {
                let q: f64 = outcomes
                    .iter()
                    .map(|t| {
                        let bootstrap = if t.terminated { 0.0 } else { f64::from(values[t.next_state]) };
                        t.prob * (t.reward + config.gamma * bootstrap)
                    })
                    .sum();
                best = best.max(q);
            }
            *y = best as f32;
        }
        changes.push(previous.as_ref().map_or(0.0, |p| max_abs_diff(p, &targets)));
        previous = Some(targets.clone());
        let loss =
            regress(&mut net, features, feature_dim, &columns, &targets, config.gradient_steps, batch, &mut rng)?;
        losses.push(loss);
    }
    Ok(FittedResult { network: net, losses, target_changes: changes })
}

fn max_abs_diff(a: &[f32], b: &[f32]) -> f64 {
    a.iter().zip(b).map(|(x, y)| f64::from((x - y).abs())).fold(0.0, f64::max)
}

/// One-hot features of every state of an `n_states`-state MDP (`n_states × n_states`).
pub fn one_hot_features(n_states: usize) -> Vec<f32> {
    let mut f = vec![0.0f32; n_states * n_states];
    for s in 0..n_states {
        f[s * n_states + s] = 1.0;
    }
    f
}

/// The dataset of every `(s, a)` of a deterministic tabular MDP with one-hot observations:
/// one transition per pair, its single outcome. Errors if some pair has several outcomes.
pub fn dataset_from_deterministic_mdp(mdp: &TabularMdp) -> Result<TransitionDataset> {
    let s_count = mdp.n_states;
    let features = one_hot_features(s_count);
    let mut data = TransitionDataset::new(s_count, mdp.n_actions)?;
    for s in 0..s_count {
        for a in 0..mdp.n_actions {
            let outcomes: Vec<_> = mdp.transitions[s][a].iter().filter(|t| t.prob > 0.0).collect();
            let [t] = outcomes[..] else {
                return Err(HarnessError::InvalidArgument(format!(
                    "state {s}, action {a} has {} outcomes; the MDP is not deterministic",
                    outcomes.len()
                )));
            };
            let row = |i: usize| &features[i * s_count..(i + 1) * s_count];
            data.push(row(s), a, t.reward as f32, row(t.next_state), t.terminated)?;
        }
    }
    Ok(data)
}

/// Which fitted method [`run_fitted_tabular`] runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum FittedMethod {
    /// Fitted Q-iteration on transitions drawn from the MDP (§6.3.2).
    FittedQIteration,
    /// Fitted value iteration on the MDP itself (§6.3.1).
    FittedValueIteration,
}

impl FittedMethod {
    /// Both, in the order `deeprl tabular` lists them.
    pub const ALL: [FittedMethod; 2] = [FittedMethod::FittedQIteration, FittedMethod::FittedValueIteration];

    /// The command-line name.
    pub fn name(self) -> &'static str {
        match self {
            FittedMethod::FittedQIteration => "fitted-q-iteration",
            FittedMethod::FittedValueIteration => "fitted-value-iteration",
        }
    }

    /// The method a command-line name (or `fqi` / `fvi`) means, if any.
    pub fn from_name(name: &str) -> Option<Self> {
        match name {
            "fitted-q-iteration" | "fqi" => Some(FittedMethod::FittedQIteration),
            "fitted-value-iteration" | "fvi" => Some(FittedMethod::FittedValueIteration),
            _ => None,
        }
    }
}

/// What [`run_fitted_tabular`] found, against value iteration's exact answer.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FittedReport {
    /// The method that ran.
    pub method: FittedMethod,
    /// Environment id.
    pub env_id: String,
    /// The fitted values: `Q(s, a)` row-major (FQI) or `V(s)` (FVI).
    pub values: Vec<f64>,
    /// The greedy policy (FVI: greedy with respect to one model step on `V_φ`).
    pub policy: Vec<usize>,
    /// `max |fitted − exact|` over the same table (Q* or V*).
    pub max_error: f64,
    /// Exact discounted value of the greedy policy from the start distribution.
    pub greedy_start_value: f64,
    /// The optimal policy's value from the start distribution.
    pub optimal_start_value: f64,
    /// Mean regression loss of each round.
    pub losses: Vec<f64>,
    /// Undiscounted returns of greedy evaluation episodes.
    pub eval_returns: Vec<f64>,
}

impl FittedReport {
    /// A few human-readable lines for the terminal.
    pub fn summary(&self) -> String {
        let table = if self.method == FittedMethod::FittedQIteration { "Q*" } else { "V*" };
        let mut out = format!(
            "{} on {}: {} rounds, max |fitted − {table}| = {:.4}\n",
            self.method.name(),
            self.env_id,
            self.losses.len(),
            self.max_error
        );
        out.push_str(&format!(
            "greedy policy value from the start distribution: {:.6} (optimal {:.6})\n",
            self.greedy_start_value, self.optimal_start_value
        ));
        if !self.eval_returns.is_empty() {
            let mean = self.eval_returns.iter().sum::<f64>() / self.eval_returns.len() as f64;
            out.push_str(&format!("mean greedy return over {} episodes: {mean:.4}\n", self.eval_returns.len()));
        }
        out
    }
}

/// Every `(s, a)` of `mdp` with one-hot states: one transition per outcome draw,
/// `samples_per_pair` draws where the outcome is random (one where it is not).
pub fn dataset_from_mdp(mdp: &TabularMdp, samples_per_pair: usize, rng: &mut DeepRng) -> Result<TransitionDataset> {
    let n = mdp.n_states;
    let features = one_hot_features(n);
    let row = |i: usize| &features[i * n..(i + 1) * n];
    let mut data = TransitionDataset::new(n, mdp.n_actions)?;
    for s in 0..n {
        for a in 0..mdp.n_actions {
            let outcomes: Vec<_> = mdp.transitions[s][a].iter().filter(|t| t.prob > 0.0).collect();
            let draws = if outcomes.len() == 1 { 1 } else { samples_per_pair.max(1) };
            for _ in 0..draws {
                let mut u = rng.random::<f64>();
                let t = outcomes.iter().find(|t| {
                    u -= t.prob;
                    u < 0.0
                });
                let Some(t) = t.or(outcomes.last()) else { continue };
                data.push(row(s), a, t.reward as f32, row(t.next_state), t.terminated)?;
            }
        }
    }
    Ok(data)
}

/// Fitted Q- or value iteration with one-hot features on a tabular environment's MDP (the
/// `deeprl tabular fitted-q-iteration` command), scored against value iteration and by
/// `eval_episodes` greedy rollouts.
pub fn run_fitted_tabular(
    method: FittedMethod,
    env: &mut dyn Env,
    config: &FqiConfig,
    samples_per_pair: usize,
    eval_episodes: usize,
    seed: u64,
) -> Result<FittedReport> {
    use deeprl_control::tabular::{StochasticPolicy, dp, greedy_rollouts};
    let tabular = |e: deeprl_control::tabular::TabularError| HarnessError::InvalidArgument(e.to_string());
    let env_id = env.spec().id.clone();
    let mdp = env.mdp().cloned().ok_or_else(|| {
        HarnessError::InvalidArgument(format!("{env_id} has no transition table (a tabular environment is needed)"))
    })?;
    let (n, m) = (mdp.n_states, mdp.n_actions);
    let exact = dp::value_iteration(&mdp, &dp::DpOptions { gamma: config.gamma, ..dp::DpOptions::default() })
        .map_err(tabular)?;
    let features = one_hot_features(n);
    let (values, policy, max_error, losses) = match method {
        FittedMethod::FittedQIteration => {
            let data = dataset_from_mdp(&mdp, samples_per_pair, &mut SeedSequence::new(seed).rng("fqi-dataset"))?;
            let mut fit = fitted_q_iteration(&data, config, seed)?;
            let q: Vec<f64> =
                fit.network.q_values(&features, n).map_err(nn("reading Q"))?.iter().map(|&v| f64::from(v)).collect();
            let policy: Vec<usize> = q.chunks_exact(m).map(argmax_f64).collect();
            let error = (0..n * m).map(|i| (q[i] - exact.q.get(i / m, i % m)).abs()).fold(0.0, f64::max);
            (q, policy, error, fit.losses)
        }
        FittedMethod::FittedValueIteration => {
            let mut fit = fitted_value_iteration(&mdp, &features, n, config, seed)?;
            let v: Vec<f64> =
                fit.network.q_values(&features, n).map_err(nn("reading V"))?.iter().map(|&v| f64::from(v)).collect();
            // π(s) = argmax_a Σ p (r + γ (1 − d) V_φ(s')): one model step on the fitted V.
            let policy = (0..n)
                .map(|s| {
                    let q: Vec<f64> = (0..m)
                        .map(|a| {
                            mdp.transitions[s][a]
                                .iter()
                                .map(|t| {
                                    t.prob
                                        * (t.reward + if t.terminated { 0.0 } else { config.gamma * v[t.next_state] })
                                })
                                .sum()
                        })
                        .collect();
                    argmax_f64(&q)
                })
                .collect();
            let error = (0..n).map(|s| (v[s] - exact.v[s]).abs()).fold(0.0, f64::max);
            (v, policy, error, fit.losses)
        }
    };
    let start_value = |values: &[f64]| values.iter().zip(&mdp.initial).map(|(v, p)| v * p).sum::<f64>();
    let greedy = StochasticPolicy::from_deterministic(&policy, m).map_err(tabular)?;
    let greedy_values = dp::evaluate_policy_exact(&mdp, &greedy, config.gamma).map_err(tabular)?;
    let limit = env.spec().max_episode_steps.unwrap_or(DEFAULT_MAX_EPISODE_STEPS);
    let eval_returns =
        greedy_rollouts(env, &policy, eval_episodes, seed, limit).map_err(tabular)?.into_iter().map(|r| r.0).collect();
    Ok(FittedReport {
        method,
        env_id,
        values,
        policy,
        max_error,
        greedy_start_value: start_value(&greedy_values),
        optimal_start_value: start_value(&exact.v),
        losses,
        eval_returns,
    })
}

fn argmax_f64(row: &[f64]) -> usize {
    (0..row.len()).max_by(|&a, &b| row[a].total_cmp(&row[b]).then(b.cmp(&a))).unwrap_or(0)
}
