//! Model-based RL version 2.0 (notes §11.2): backpropagate the return through a learned model
//! into a policy.
//!
//! 1. run the policy (uniform actions for the first `initial_random_steps`) and add the
//!    transitions to `D`;
//! 2. every `train_freq` steps fit the dynamics-and-reward model to `D` (§10.3's ensemble,
//!    [`ProbabilisticEnsemble`], its means used as a deterministic model `f`);
//! 3. then take `policy_updates` gradient steps on
//!    `J(θ) = (1/B) Σ_b Σ_{t<H} γ^t r̂(s_t, a_t)`, `a_t = π_θ(s_t)`, `s_{t+1} = f(s_t, a_t)`,
//!    from `B` states drawn from `D`, each batch through one member drawn at random; the
//!    gradient is exact backpropagation through time (the chain of §11.2:
//!    `dJ/dθ = Σ_t ∂r_t/∂a_t · da_t/dθ + ∂r_t/∂s_t · ds_t/dθ`, with
//!    `ds_{t+1}/dθ = ∂f/∂s_t · ds_t/dθ + ∂f/∂a_t · da_t/dθ`), checked against finite
//!    differences in the tests.
//!
//! The notes' warning holds: the product of Jacobians over the horizon is ill-conditioned
//! (exploding or vanishing like an unrolled RNN), so the horizon is short and the gradient
//! clipped (`max_grad_norm`). The policy is `a = tanh(MLP(s))` scaled into the action box, with
//! Gaussian exploration noise of `exploration_std` (a fraction of the half range) in the real
//! environment.

use std::path::Path;

use deeprl_core::seeding::{DeepRng, SeedSequence};
use deeprl_core::snapshot::{SnapshotReader, SnapshotWriter};
use deeprl_core::{Action, Env, Space};
use deeprl_nn::fast::{self, FastMlp, Workspace};
use deeprl_nn::{Activation, AdamConfig};
use rand::RngExt;
use serde::{Deserialize, Serialize};

use crate::common::EnvFn;
use crate::common::checkpoint::{RngState, WeightSet, load_single_env, save_single_env};
use crate::harness::config::{AlgoConfig, ConfigBuilder, config_to_toml};
use crate::harness::{Agent, HarnessError, Result, TrainContext};
use crate::nets::critic;
use crate::nets::ensemble::{EnsembleSettings, MeanStep, ModelData, ProbabilisticEnsemble};
use crate::off_policy::collect::LossMeans;

/// Hyperparameters of [`ModelBackprop`]; the defaults learn Pendulum-v1 in 3,000 steps
/// (BENCHMARKS.md, `deeprl bench model-based`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ModelBackpropConfig {
    /// Step budget when the command line gives none.
    pub total_steps: u64,
    /// Steps of uniform random actions before the first fit.
    pub initial_random_steps: u64,
    /// Environment steps between model fits (each followed by the policy updates).
    pub train_freq: u64,
    /// Passes over the data per fit.
    pub model_epochs: usize,
    /// Ensemble members.
    pub ensemble_size: usize,
    /// Hidden widths of each member.
    pub model_hidden: Vec<usize>,
    /// Adam learning rate of the model.
    pub model_learning_rate: f64,
    /// Policy gradient steps after each fit.
    pub policy_updates: usize,
    /// Start states per policy step.
    pub batch_size: usize,
    /// Steps the return is backpropagated through. 20 on Pendulum swings up on seeds 0-2
    /// (−224 / −296 / −186); 30 did better on two seeds (−196 / −175) and lost the third to the
    /// ill-conditioned long chain (−1355).
    pub horizon: usize,
    /// Discount of the model return.
    pub gamma: f64,
    /// Hidden widths of the policy.
    pub policy_hidden: Vec<usize>,
    /// Adam learning rate of the policy.
    pub learning_rate: f64,
    /// Clip of the policy gradient's norm.
    pub max_grad_norm: f64,
    /// Exploration noise in the real environment (fraction of each action's half range).
    pub exploration_std: f64,
    /// Policy layers training leaves as they are (`["policy.0"]`, or the whole `"policy"`), for
    /// fine-tuning a transferred policy (`--init-from`, notes §15.1); the model trains in full.
    pub frozen_layers: Vec<String>,
}

impl Default for ModelBackpropConfig {
    fn default() -> Self {
        Self {
            total_steps: 3_000,
            initial_random_steps: 400,
            train_freq: 200,
            model_epochs: 5,
            ensemble_size: 5,
            model_hidden: vec![64, 64],
            model_learning_rate: 1e-3,
            policy_updates: 300,
            batch_size: 256,
            horizon: 20,
            gamma: 0.99,
            policy_hidden: vec![64, 64],
            learning_rate: 1e-3,
            max_grad_norm: 10.0,
            exploration_std: 0.1,
            frozen_layers: Vec::new(),
        }
    }
}

impl AlgoConfig for ModelBackpropConfig {
    fn validate(&self) -> std::result::Result<(), String> {
        for (name, v) in [
            ("train_freq", self.train_freq as usize),
            ("model_epochs", self.model_epochs),
            ("ensemble_size", self.ensemble_size),
            ("batch_size", self.batch_size),
            ("horizon", self.horizon),
        ] {
            if v == 0 {
                return Err(format!("{name} must be at least 1"));
            }
        }
        for (name, v) in [("learning_rate", self.learning_rate), ("model_learning_rate", self.model_learning_rate)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("{name} must be finite and > 0, got {v}"));
            }
        }
        if !(0.0..=1.0).contains(&self.gamma) {
            return Err(format!("gamma must lie in [0, 1], got {}", self.gamma));
        }
        if !(self.max_grad_norm > 0.0 && self.exploration_std >= 0.0 && self.exploration_std.is_finite()) {
            return Err("max_grad_norm must be > 0 and exploration_std finite and >= 0".into());
        }
        if self.model_hidden.contains(&0) || self.policy_hidden.contains(&0) {
            return Err("hidden widths must be at least 1".into());
        }
        Ok(())
    }
}

/// The policy and the buffers of its backpropagation through `horizon` model steps.
struct Unroll {
    /// Per step: the policy's and the model's workspaces.
    policy_ws: Vec<Workspace>,
    model_steps: Vec<MeanStep>,
    /// Per step: states `s_t` and the policy's tanh outputs, `B × obs_dim` and `B × act_dim`.
    states: Vec<Vec<f32>>,
    squashed: Vec<Vec<f32>>,
    inputs: Vec<f32>,
    mean: Vec<f32>,
    grad_state: Vec<f32>,
    grad_mean: Vec<f32>,
    grad_input: Vec<f32>,
    grad_out: Vec<f32>,
    grad_policy_in: Vec<f32>,
    grads: Vec<f32>,
    step_grads: Vec<f32>,
}

/// The model-based policy learner of the module docs.
pub struct ModelBackprop {
    config: ModelBackpropConfig,
    config_toml: String,
    env: Box<dyn Env>,
    env_id: String,
    low: Vec<f32>,
    high: Vec<f32>,
    obs_dim: usize,
    act_dim: usize,
    ensemble: ProbabilisticEnsemble,
    data: ModelData,
    policy: FastMlp,
    adam: fast::Adam,
    /// `frozen_layers` of the policy.
    frozen: critic::FrozenLayers,
    act_ws: Workspace,
    unroll: Unroll,
    explore_rng: DeepRng,
    fit_rng: DeepRng,
    seed: u64,
    step: u64,
    fits: u64,
    needs_reset: bool,
    next_reset_seed: Option<u64>,
    obs: Vec<f32>,
    next_obs: Vec<f32>,
    episode: (f64, usize),
    losses: LossMeans,
}

impl ModelBackprop {
    /// A fresh agent on `env` (`Box` observations, bounded `Box` actions), seeded by `seed`.
    pub fn new(config: ModelBackpropConfig, env: Box<dyn Env>, seed: u64) -> Result<Self> {
        config.validate().map_err(HarnessError::InvalidConfig)?;
        let config_toml = config_to_toml(&config)?;
        let env_id = env.spec().id.clone();
        let (low, high) = match env.action_space() {
            Space::Box(b) if b.is_bounded() => (b.low.clone(), b.high.clone()),
            other => {
                return Err(HarnessError::InvalidArgument(format!(
                    "model_backprop needs bounded Box actions; {env_id} has {other}"
                )));
            }
        };
        if env.observation_space().as_box().is_none() {
            return Err(HarnessError::InvalidArgument(format!(
                "model_backprop needs Box observations; {env_id} has {}",
                env.observation_space()
            )));
        }
        let (obs_dim, act_dim) = (env.observation_space().flat_dim(), low.len());
        let seeds = SeedSequence::new(seed);
        let settings = EnsembleSettings {
            members: config.ensemble_size,
            hidden_sizes: config.model_hidden.clone(),
            activation: Activation::Relu,
            learning_rate: config.model_learning_rate,
            weight_decay: 5e-5,
            batch_size: 64,
            max_logvar: 0.5,
            min_logvar: -10.0,
        };
        let ensemble = ProbabilisticEnsemble::new(settings, obs_dim, act_dim, &mut seeds.rng("model-init"))?;
        let policy_cfg = critic::relu_mlp(obs_dim, &config.policy_hidden, act_dim, Activation::Identity);
        let policy = critic::build_net(&policy_cfg, "policy", &mut seeds.rng("policy-init"))?;
        let adam =
            fast::Adam::new(policy.num_params(), AdamConfig { lr: config.learning_rate, ..AdamConfig::default() })
                .map_err(|e| HarnessError::algorithm("policy Adam", e))?;
        let frozen = critic::FrozenLayers::new(&config.frozen_layers, &[("policy", &policy)])?;
        let (b, h) = (config.batch_size, config.horizon);
        let unroll = Unroll {
            policy_ws: (0..h).map(|_| critic::workspace(&policy, b, "policy")).collect::<Result<_>>()?,
            model_steps: (0..h).map(|_| ensemble.mean_workspace(b)).collect::<Result<_>>()?,
            states: vec![vec![0.0; b * obs_dim]; h + 1],
            squashed: vec![vec![0.0; b * act_dim]; h],
            inputs: vec![0.0; b * (obs_dim + act_dim)],
            mean: vec![0.0; b * (obs_dim + 1)],
            grad_state: vec![0.0; b * obs_dim],
            grad_mean: vec![0.0; b * (obs_dim + 1)],
            grad_input: vec![0.0; b * (obs_dim + act_dim)],
            grad_out: vec![0.0; b * act_dim],
            grad_policy_in: vec![0.0; b * obs_dim],
            grads: policy.zero_grads(),
            step_grads: policy.zero_grads(),
        };
        Ok(Self {
            act_ws: critic::workspace(&policy, 1, "policy")?,
            data: ModelData::new(obs_dim, act_dim),
            explore_rng: seeds.rng("exploration"),
            fit_rng: seeds.rng("model-fit"),
            next_reset_seed: Some(seeds.env_seed(0)),
            obs: vec![0.0; obs_dim],
            next_obs: vec![0.0; obs_dim],
            policy,
            adam,
            frozen,
            unroll,
            ensemble,
            env,
            env_id,
            low,
            high,
            obs_dim,
            act_dim,
            seed,
            step: 0,
            fits: 0,
            needs_reset: true,
            episode: (0.0, 0),
            losses: LossMeans::default(),
            config,
            config_toml,
        })
    }

    /// [`ModelBackprop::new`] with the env from a factory (the registry's signature).
    pub fn from_factory(config: ModelBackpropConfig, env_fn: &EnvFn, seed: u64) -> Result<Self> {
        Self::new(config, env_fn()?, seed)
    }

    /// [`ModelBackprop::load`] with the env from a factory (the registry's signature).
    pub fn load_from_factory(dir: &Path, env_fn: &EnvFn) -> Result<Self> {
        Self::load(dir, env_fn()?)
    }

    /// Environment steps so far.
    pub fn steps(&self) -> u64 {
        self.step
    }

    /// The policy's parameters.
    pub fn policy_params(&self) -> &[f32] {
        self.policy.params()
    }

    /// Mutable policy parameters (finite-difference checks).
    pub fn policy_params_mut(&mut self) -> &mut [f32] {
        self.policy.params_mut()
    }

    /// Fits the model to the data so far (step 2 of the module docs).
    pub fn fit_model(&mut self) -> Result<()> {
        let report = self.ensemble.fit(&self.data, self.config.model_epochs, &mut self.fit_rng, self.step)?;
        self.fits += 1;
        self.losses.add("train/model_nll", report.nll);
        self.losses.add("train/model_mse", report.mse);
        Ok(())
    }

    /// `J(θ)` from the `batch_size` start states `starts` through member `k` (module docs,
    /// step 3), with `∂J/∂θ` left in the unroll's gradient buffer.
    pub fn model_return_and_grad(&mut self, starts: &[f32], k: usize) -> Result<f64> {
        let (d, m, b, h) = (self.obs_dim, self.act_dim, self.config.batch_size, self.config.horizon);
        if starts.len() != b * d {
            return Err(HarnessError::InvalidArgument(format!("{} start values for {b} states of {d}", starts.len())));
        }
        let Self { unroll: u, policy, ensemble, low, high, config, .. } = self;
        let gamma = config.gamma as f32;
        u.states[0].copy_from_slice(starts);
        let mut total = 0.0f64;
        // Forward: a_t = scale(tanh(π(s_t))), [Δs, r] = f(s_t, a_t), s_{t+1} = s_t + Δs.
        for t in 0..h {
            let out = critic::forward(policy, &u.states[t], b, &mut u.policy_ws[t], "policy")?;
            for (q, &o) in u.squashed[t].iter_mut().zip(out) {
                *q = o.tanh();
            }
            for r in 0..b {
                let row = &mut u.inputs[r * (d + m)..(r + 1) * (d + m)];
                row[..d].copy_from_slice(&u.states[t][r * d..(r + 1) * d]);
                for j in 0..m {
                    row[d + j] = low[j] + 0.5 * (u.squashed[t][r * m + j] + 1.0) * (high[j] - low[j]);
                }
            }
            ensemble.mean_forward(k, &u.inputs, b, &mut u.model_steps[t], &mut u.mean)?;
            let (now, next) = u.states.split_at_mut(t + 1);
            for r in 0..b {
                for j in 0..d {
                    next[0][r * d + j] = now[t][r * d + j] + u.mean[r * (d + 1) + j];
                }
                total += f64::from(gamma.powi(t as i32) * u.mean[r * (d + 1) + d]);
            }
        }
        // Backward through time: λ_t = ∂J/∂s_t, starting from λ_H = 0.
        u.grads.fill(0.0);
        u.grad_state.fill(0.0);
        let inv_b = 1.0 / b as f32;
        for t in (0..h).rev() {
            for r in 0..b {
                let g = &mut u.grad_mean[r * (d + 1)..(r + 1) * (d + 1)];
                g[..d].copy_from_slice(&u.grad_state[r * d..(r + 1) * d]);
                g[d] = gamma.powi(t as i32) * inv_b;
            }
            ensemble.mean_input_gradient(k, &mut u.model_steps[t], &u.grad_mean, &mut u.grad_input)?;
            for r in 0..b {
                for j in 0..m {
                    let q = u.squashed[t][r * m + j];
                    let da = u.grad_input[r * (d + m) + d + j];
                    u.grad_out[r * m + j] = da * 0.5 * (high[j] - low[j]) * (1.0 - q * q);
                }
            }
            policy
                .backward(&mut u.policy_ws[t], &u.grad_out, &mut u.step_grads, Some(&mut u.grad_policy_in))
                .map_err(|e| HarnessError::algorithm("policy backward", e))?;
            for (g, &s) in u.grads.iter_mut().zip(&u.step_grads) {
                *g += s;
            }
            // s_{t+1} = s_t + Δs: λ_t = λ_{t+1} + ∂f/∂s_t λ + the policy's path.
            for r in 0..b {
                for j in 0..d {
                    let i = r * d + j;
                    u.grad_state[i] += u.grad_input[r * (d + m) + j] + u.grad_policy_in[i];
                }
            }
        }
        Ok(total / b as f64)
    }

    /// The gradient of the last [`model_return_and_grad`](Self::model_return_and_grad).
    pub fn policy_grad(&self) -> &[f32] {
        &self.unroll.grads
    }

    /// `policy_updates` ascent steps on `J` (step 3 of the module docs).
    fn improve_policy(&mut self) -> Result<()> {
        let (d, b) = (self.obs_dim, self.config.batch_size);
        let mut starts = vec![0.0f32; b * d];
        for _ in 0..self.config.policy_updates {
            for row in starts.chunks_exact_mut(d) {
                let i = self.fit_rng.random_range(0..self.data.len());
                row.copy_from_slice(self.data.observation(i));
            }
            let k = self.fit_rng.random_range(0..self.ensemble.len());
            let value = self.model_return_and_grad(&starts, k)?;
            crate::harness::error::check_finite("model return", value, self.step)?;
            // Ascent: Adam minimises −J.
            let grads = &mut self.unroll.grads;
            grads.iter_mut().for_each(|g| *g = -*g);
            self.frozen.zero(0, grads);
            let norm = fast::clip_grad_norm(grads, self.config.max_grad_norm)
                .map_err(|e| HarnessError::algorithm("policy gradient clip", e))?;
            critic::adam_step(&mut self.adam, &mut self.policy, grads, "policy")?;
            self.losses.add("train/model_return", value);
            self.losses.add("train/policy_grad_norm", norm);
        }
        Ok(())
    }

    /// The policy's action for `obs` into `out` (env units), with exploration noise if asked.
    fn policy_action(&mut self, obs: &[f32], noise: bool, out: &mut [f32]) -> Result<()> {
        let raw = critic::forward(&self.policy, obs, 1, &mut self.act_ws, "policy")?;
        for j in 0..self.act_dim {
            let mut q = raw[j].tanh();
            if noise {
                let mut e = [0.0f32];
                critic::fill_standard_normal(&mut self.explore_rng, &mut e);
                q = (q + self.config.exploration_std as f32 * e[0]).clamp(-1.0, 1.0);
            }
            out[j] = self.low[j] + 0.5 * (q + 1.0) * (self.high[j] - self.low[j]);
        }
        Ok(())
    }

    fn weights(&self) -> Result<WeightSet> {
        let w = WeightSet::new().net("policy", &self.policy)?.adam("policy", &self.adam)?;
        let w = self.ensemble.save_into(w)?;
        if self.data.is_empty() { Ok(w) } else { self.data.save_into(w, "data") }
    }

    /// Loads an agent saved by [`Agent::save`] in `dir`, for `env`.
    pub fn load(dir: &Path, env: Box<dyn Env>) -> Result<Self> {
        let meta = crate::common::checkpoint::read_meta(dir, "model_backprop")?;
        let config: ModelBackpropConfig = ConfigBuilder::new()?.toml_str(&meta.config, "checkpoint config")?.build()?;
        let extra = &meta.extra;
        let field = |key| crate::common::checkpoint::extra_field::<u64>(extra, key);
        let mut agent = Self::new(config, env, field("seed")?)?;
        let data_len = field("data_len")? as usize;
        let mut weights = agent.weights()?;
        if data_len > 0 {
            weights = agent.data.layout_into(weights, "data", data_len)?;
        }
        let meta = crate::common::checkpoint::load_weights(dir, &weights, "model_backprop")?;
        weights.load_net("policy", &mut agent.policy)?;
        weights.load_adam("policy", &mut agent.adam, field("policy_adam_steps")?)?;
        agent.ensemble.load_from(&weights, field("model_adam_steps")?)?;
        if data_len > 0 {
            agent.data.load_from(&weights, "data")?;
        }
        agent.ensemble.set_terminations_seen(agent.data.any_terminated());
        agent.step = meta.step;
        agent.fits = field("fits")?;
        let rng = |key| crate::common::checkpoint::extra_field::<RngState>(&meta.extra, key)?.restore();
        agent.explore_rng = rng("explore_rng")?;
        agent.fit_rng = rng("fit_rng")?;
        agent.next_reset_seed = Some(deeprl_core::seeding::mix64(agent.seed ^ agent.step));
        Ok(agent)
    }
}

impl Agent for ModelBackprop {
    fn algo_name(&self) -> &'static str {
        "model_backprop"
    }

    fn act(&mut self, obs: &[f32], _deterministic: bool) -> Result<Action> {
        if obs.len() != self.obs_dim {
            return Err(HarnessError::InvalidArgument(format!(
                "model_backprop: observation of {} values, the agent expects {} ({})",
                obs.len(),
                self.obs_dim,
                self.env_id
            )));
        }
        let mut action = vec![0.0f32; self.act_dim];
        self.policy_action(obs, false, &mut action)?;
        Ok(Action::Continuous(action))
    }

    fn learn(&mut self, total_steps: u64, ctx: &mut TrainContext) -> Result<()> {
        let mut action = vec![0.0f32; self.act_dim];
        while self.step < total_steps && !ctx.should_stop() {
            if self.needs_reset {
                self.env.reset_into(self.next_reset_seed.take(), &mut self.obs)?;
                (self.needs_reset, self.episode) = (false, (0.0, 0));
            }
            if self.step < self.config.initial_random_steps {
                for (j, a) in action.iter_mut().enumerate() {
                    *a = self.explore_rng.random_range(self.low[j]..=self.high[j]);
                }
            } else {
                let obs = std::mem::take(&mut self.obs);
                let acted = self.policy_action(&obs, true, &mut action);
                self.obs = obs;
                acted?;
            }
            let outcome = self.env.step_into(&Action::Continuous(action.clone()), &mut self.next_obs)?;
            self.data.push(&self.obs, &action, outcome.reward as f32, &self.next_obs, outcome.terminated)?;
            self.step += 1;
            self.episode = (self.episode.0 + outcome.reward, self.episode.1 + 1);
            std::mem::swap(&mut self.obs, &mut self.next_obs);
            if outcome.done() {
                ctx.record_episode(self.step, self.episode.0, self.episode.1)?;
                self.needs_reset = true;
            }
            let warm = self.step >= self.config.initial_random_steps;
            if warm && self.step.is_multiple_of(self.config.train_freq) {
                self.fit_model()?;
                self.improve_policy()?;
                self.losses.flush(ctx, self.step)?;
            }
            let step = self.step;
            if ctx.on_step(self, step)?.is_break() {
                break;
            }
        }
        Ok(())
    }

    fn save(&self, dir: &Path) -> Result<()> {
        let extra = serde_json::json!({
            "seed": self.seed,
            "fits": self.fits,
            "data_len": self.data.len(),
            "policy_adam_steps": self.adam.steps(),
            "model_adam_steps": self.ensemble.adam_steps(),
            "explore_rng": RngState::capture(&self.explore_rng),
            "fit_rng": RngState::capture(&self.fit_rng),
        });
        let (id, step, config) = (&self.env_id, self.step, &self.config_toml);
        crate::common::checkpoint::save_weights(dir, &self.weights()?, "model_backprop", id, step, config, extra)
    }

    fn save_resume_state(&self, out: &mut SnapshotWriter) -> Result<()> {
        save_single_env(out, self.env.as_ref(), &self.obs, self.episode, self.needs_reset, self.next_reset_seed)?;
        self.losses.save_snapshot(out);
        Ok(())
    }

    fn load_resume_state(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        let episode = (&mut self.episode.0, &mut self.episode.1);
        let (obs, needs_reset, seed) = (&mut self.obs, &mut self.needs_reset, &mut self.next_reset_seed);
        load_single_env(input, self.env.as_mut(), obs, episode, needs_reset, seed)?;
        self.losses.load_snapshot(input)
    }
}
