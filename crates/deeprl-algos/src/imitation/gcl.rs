//! Guided cost learning: sample-based maximum-entropy IRL (notes §14.4 and §14.7).
//!
//! A learned reward r_ψ(s, a) — an MLP on the observation and the encoded action, or with no
//! hidden layer a linear function of those features — is fitted by maximum likelihood under the
//! MaxEnt trajectory model p(τ | O, ψ) ∝ p(τ) exp(r_ψ(τ)) (notes §14.3–14.4). The partition
//! function is estimated with trajectories sampled from the current policy q, importance weighted
//! (notes §14.7):
//!
//! w_j ∝ exp(r_ψ(τ_j)) / q(τ_j) = exp(Σ_t r_ψ(s_t, a_t) − Σ_t log q(a_t | s_t)),
//!
//! self-normalised (w̃_j = w_j / Σ_k w_k, a softmax of the log-weights), so the gradient is
//!
//! ∇ψ L ≈ (1/N) Σ_i ∇ψ r_ψ(τ_i) − Σ_j w̃_j ∇ψ r_ψ(τ_j)      (expert τ_i, sampled τ_j),
//!
//! the gradient of L̂ = mean_i r_ψ(τ_i) − log((1/M) Σ_j w_j), which is logged as the negative
//! log-likelihood estimate `train/irl_loss` (with the L2 penalty). With `mix_demos`, the
//! demonstrations join the sampled set as in Finn et al. (2016), their proposal density taken as
//! the current policy's (the density of the demonstrator is unknown).
//!
//! Each iteration: sample whole episodes (at least `steps_per_iter` steps, the last episode
//! finished) with the policy; take `reward_steps` Adam steps on ψ; relabel the episodes with
//! r_ψ; improve the policy against that reward by PPO epochs (notes §8.6, with GAE eq. 51–52 and
//! an entropy bonus, the "soft" optimal policy the MaxEnt model asks for).

use deeprl_core::snapshot::{SnapshotReader, SnapshotWriter};
use std::path::Path;

use deeprl_core::seeding::{DeepRng, SeedSequence, mix64};
use deeprl_core::space::Space;
use deeprl_core::{Action, Env};
use deeprl_nn::fast::{Adam as FastAdam, FastMlp, Workspace};
use deeprl_nn::{Activation, AdamConfig, CheckpointMeta, MlpConfig, ParamStore};
use deeprl_nn::{load_checkpoint, read_checkpoint_meta, save_checkpoint};
use serde::{Deserialize, Serialize};

use super::gail::{
    PolicyLearner, PpoSettings, action_encoding_dim, encode_pairs, flat_to_action, restore_adam, store_adam,
};
use crate::common::EnvFn;
use crate::common::checkpoint::RngState;
use crate::common::demonstrations::Demonstrations;
use crate::common::rollout::{RolloutBuffer, RolloutPolicy};
use crate::harness::config::{ConfigBuilder, config_to_toml};
use crate::harness::error::check_finite;
use crate::harness::evaluate::DEFAULT_MAX_EPISODE_STEPS;
use crate::harness::{Agent, AlgoConfig, HarnessError, Result, TrainContext};
use crate::nets::actor_critic::{ActorCritic, LossCoefs, NetSpec, PolicyHead, PolicyObjective};

// =============================================================================================
// The importance-weighted MaxEnt gradient
// =============================================================================================

/// Self-normalised importance weights w̃_j = exp(ℓ_j) / Σ_k exp(ℓ_k) of log-weights
/// ℓ_j = r_ψ(τ_j) − log q(τ_j), computed stably (max subtracted); returns log Σ_k exp(ℓ_k).
pub fn self_normalized_weights(log_weights: &[f64], out: &mut [f64]) -> Result<f64> {
    if log_weights.is_empty() || out.len() != log_weights.len() {
        return Err(HarnessError::InvalidArgument(format!(
            "importance weights of {} samples into {} slots (need at least one sample)",
            log_weights.len(),
            out.len()
        )));
    }
    let max = log_weights.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    if !max.is_finite() {
        return Err(HarnessError::InvalidArgument(format!("importance log-weights have maximum {max}")));
    }
    let mut sum = 0.0;
    for (w, &l) in out.iter_mut().zip(log_weights) {
        *w = (l - max).exp();
        sum += *w;
    }
    for w in out.iter_mut() {
        *w /= sum;
    }
    Ok(max + sum.ln())
}

/// The sample-based MaxEnt IRL gradient for a reward linear in trajectory features,
/// r_ψ(τ) = ψ·F(τ) (notes §14.7):
///
/// ∇ψ L ≈ (1/N) Σ_i F(τ_i) − Σ_j w̃_j F(τ_j),   w̃ ∝ exp(ψ·F(τ_j) − log q(τ_j)).
///
/// `expert_features [N × K]` and `sample_features [M × K]` are row-major; `sample_log_q [M]` is
/// log q(τ_j) under the sampling distribution; `psi [K]`.
pub fn importance_weighted_gradient(
    psi: &[f64],
    expert_features: &[f64],
    sample_features: &[f64],
    sample_log_q: &[f64],
) -> Result<Vec<f64>> {
    let k = psi.len();
    let m = sample_log_q.len();
    if k == 0
        || expert_features.is_empty()
        || !expert_features.len().is_multiple_of(k)
        || sample_features.len() != m * k
    {
        return Err(HarnessError::InvalidArgument(format!(
            "importance-weighted gradient: {} expert and {} sample feature values for {k} features and {m} samples",
            expert_features.len(),
            sample_features.len()
        )));
    }
    let n = expert_features.len() / k;
    let log_w: Vec<f64> = sample_features
        .chunks_exact(k)
        .zip(sample_log_q)
        .map(|(f, lq)| f.iter().zip(psi).map(|(a, b)| a * b).sum::<f64>() - lq)
        .collect();
    let mut w = vec![0.0; m];
    self_normalized_weights(&log_w, &mut w)?;
    let mut grad = vec![0.0; k];
    for f in expert_features.chunks_exact(k) {
        for (g, x) in grad.iter_mut().zip(f) {
            *g += x / n as f64;
        }
    }
    for (f, wj) in sample_features.chunks_exact(k).zip(&w) {
        for (g, x) in grad.iter_mut().zip(f) {
            *g -= wj * x;
        }
    }
    Ok(grad)
}

// =============================================================================================
// The agent
// =============================================================================================

/// Guided cost learning's hyperparameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GclConfig {
    /// Demonstrations file (safetensors, see [`Demonstrations`]); required for training.
    pub demo_path: String,
    /// Environment steps of a run when `deeprl train` is given no `--steps`.
    pub total_steps: u64,
    /// Environment steps sampled per iteration (whole episodes: the last one is finished).
    pub steps_per_iter: usize,
    /// Cap on a sampled episode's length (0: the env's time limit, else 1000).
    pub max_episode_steps: usize,
    /// Reward-parameter Adam steps per iteration.
    pub reward_steps: usize,
    /// Hidden widths of the reward network (empty: linear in `[obs, encoded action]`).
    pub reward_hidden_sizes: Vec<usize>,
    /// Hidden activation of the reward network.
    pub reward_activation: Activation,
    /// Reward Adam learning rate.
    pub reward_learning_rate: f64,
    /// Weight of the penalty mean(r_ψ(s, a)²) over all pairs of a reward step.
    pub reward_l2: f64,
    /// Add the demonstrations to the importance-sampled set (Finn et al.'s fused samples).
    pub mix_demos: bool,
    /// PPO minibatch size.
    pub batch_size: usize,
    /// PPO passes per iteration.
    pub n_epochs: usize,
    /// Discount γ.
    pub gamma: f64,
    /// GAE λ.
    pub gae_lambda: f64,
    /// Policy Adam learning rate.
    pub learning_rate: f64,
    /// Surrogate clip range ε.
    pub clip_range: f64,
    /// Entropy coefficient c₂.
    pub ent_coef: f64,
    /// Value-loss coefficient c₁.
    pub vf_coef: f64,
    /// Global gradient-norm clip of the policy update.
    pub max_grad_norm: f64,
    /// Hidden widths of the policy and value networks.
    pub hidden_sizes: Vec<usize>,
    /// Hidden activation of the policy and value networks.
    pub activation: Activation,
    /// Initial log-std of a Gaussian policy.
    pub log_std_init: f64,
}

impl Default for GclConfig {
    fn default() -> Self {
        Self {
            demo_path: String::new(),
            total_steps: 100_000,
            steps_per_iter: 1024,
            max_episode_steps: 0,
            reward_steps: 5,
            reward_hidden_sizes: vec![32, 32],
            reward_activation: Activation::Tanh,
            reward_learning_rate: 1e-3,
            reward_l2: 1e-2,
            mix_demos: false,
            batch_size: 256,
            n_epochs: 10,
            gamma: 0.99,
            gae_lambda: 0.95,
            learning_rate: 1e-3,
            clip_range: 0.2,
            ent_coef: 0.0,
            vf_coef: 0.5,
            max_grad_norm: 0.5,
            hidden_sizes: vec![64, 64],
            activation: Activation::Tanh,
            log_std_init: 0.0,
        }
    }
}

impl AlgoConfig for GclConfig {
    fn validate(&self) -> std::result::Result<(), String> {
        if self.steps_per_iter == 0 || self.reward_steps == 0 || self.n_epochs == 0 || self.batch_size == 0 {
            return Err("steps_per_iter, reward_steps, n_epochs and batch_size must be at least 1".into());
        }
        if !(0.0..=1.0).contains(&self.gamma) || !(0.0..=1.0).contains(&self.gae_lambda) {
            return Err(format!("gamma {} and gae_lambda {} must lie in [0, 1]", self.gamma, self.gae_lambda));
        }
        for (name, v) in [
            ("learning_rate", self.learning_rate),
            ("reward_learning_rate", self.reward_learning_rate),
            ("clip_range", self.clip_range),
            ("max_grad_norm", self.max_grad_norm),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("{name} must be finite and > 0, got {v}"));
            }
        }
        for (name, v) in [("ent_coef", self.ent_coef), ("vf_coef", self.vf_coef), ("reward_l2", self.reward_l2)] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("{name} must be finite and >= 0, got {v}"));
            }
        }
        if self.hidden_sizes.contains(&0) || self.reward_hidden_sizes.contains(&0) {
            return Err(format!(
                "hidden_sizes {:?} and reward_hidden_sizes {:?} must be positive",
                self.hidden_sizes, self.reward_hidden_sizes
            ));
        }
        Ok(())
    }
}

/// What the GCL checkpoint keeps besides the weights.
#[derive(Clone, Debug, Serialize, Deserialize)]
struct GclExtra {
    seed: u64,
    adam_steps: u64,
    reward_adam_steps: u64,
    iteration: u64,
    action_rng: RngState,
    minibatch_rng: RngState,
}

/// Scalars of one reward update.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct RewardUpdateStats {
    /// −mean_i r_ψ(τ_i) + log((1/M) Σ_j w_j) + L2 penalty (last step).
    pub irl_loss: f64,
    /// Effective sample size 1 / Σ w̃_j² of the importance weights (last step).
    pub effective_sample_size: f64,
    /// Mean r_ψ over expert pairs (last step).
    pub expert_reward: f64,
    /// Mean r_ψ over sampled pairs (last step).
    pub sample_reward: f64,
}

/// The learned reward r_ψ(s, a) with its Adam and a workspace for all pairs of an iteration.
struct RewardNet {
    net: FastMlp,
    adam: FastAdam,
    grads: Vec<f32>,
    ws: Workspace,
    capacity: usize,
}

/// A guided-cost-learning agent.
pub struct Gcl {
    config: GclConfig,
    seed: u64,
    env_id: String,
    env: Box<dyn Env>,
    action_space: Space,
    obs_dim: usize,
    learner: PolicyLearner,
    reward: RewardNet,
    /// Encoded demonstration pairs, their episode ranges and their raw obs/actions.
    demos: Option<DemoData>,
    action_rng: DeepRng,
    eval_rng: DeepRng,
    step: u64,
    iteration: u64,
    buffer: RolloutBuffer,
    /// (start, length) of each sampled episode in the buffer.
    episodes: Vec<(usize, usize)>,
    rows: Vec<f32>,
    row_rewards: Vec<f32>,
    row_grads: Vec<f32>,
    obs_scratch: Vec<f32>,
    next_obs: Vec<f32>,
    action_scratch: Vec<f32>,
}

struct DemoData {
    rows: Vec<f32>,
    obs: Vec<f32>,
    actions: Vec<f32>,
    episodes: Vec<(usize, usize)>,
}

impl Gcl {
    /// An agent on one environment made by `env_fn`, trained on the demonstrations of
    /// `config.demo_path` (an error if it is empty, unreadable or does not fit the env).
    pub fn from_factory(config: GclConfig, env_fn: &EnvFn, seed: u64) -> Result<Self> {
        if config.demo_path.is_empty() {
            return Err(HarnessError::InvalidConfig(
                "GCL needs demonstrations: set `demo_path` to a file written by `deeprl record` \
                 (e.g. `--set demo_path=demos.safetensors`)"
                    .into(),
            ));
        }
        let mut agent = Self::build(config, env_fn()?, seed)?;
        agent.load_demo_file()?;
        Ok(agent)
    }

    /// An agent on `env` trained on `demos` (in memory; `config.demo_path` is ignored).
    pub fn with_demonstrations(
        config: GclConfig,
        env: Box<dyn Env>,
        demos: &Demonstrations,
        seed: u64,
    ) -> Result<Self> {
        let mut agent = Self::build(config, env, seed)?;
        agent.set_demonstrations(demos)?;
        Ok(agent)
    }

    fn episode_cap(&self) -> usize {
        match self.config.max_episode_steps {
            0 => self.env.spec().max_episode_steps.unwrap_or(DEFAULT_MAX_EPISODE_STEPS),
            n => n,
        }
    }

    fn build(config: GclConfig, env: Box<dyn Env>, seed: u64) -> Result<Self> {
        config.validate().map_err(HarnessError::InvalidConfig)?;
        let seeds = SeedSequence::new(seed);
        let action_space = env.action_space().clone();
        let head = PolicyHead::for_space(&action_space)?;
        let obs_dim = env.observation_space().flat_dim();
        let spec = NetSpec {
            hidden: config.hidden_sizes.clone(),
            activation: config.activation,
            ortho_init: true,
            log_std_init: config.log_std_init,
            shared: false,
        };
        let adam = AdamConfig { lr: config.learning_rate, eps: 1e-5, ..AdamConfig::default() };
        let learner = PolicyLearner::new(obs_dim, head, &spec, &seeds, 1, config.batch_size, adam)?;
        let nn = |e| HarnessError::algorithm("building the reward network", e);
        let width = obs_dim + action_encoding_dim(&action_space)?;
        let reward_config = MlpConfig::new(width, &config.reward_hidden_sizes, 1)
            .activation(config.reward_activation)
            .orthogonal(std::f64::consts::SQRT_2, 1.0);
        let net = FastMlp::new(&reward_config, &mut seeds.rng("reward-init")).map_err(nn)?;
        let reward_adam =
            FastAdam::new(net.num_params(), AdamConfig { lr: config.reward_learning_rate, ..AdamConfig::default() })
                .map_err(nn)?;
        let reward = RewardNet {
            grads: net.zero_grads(),
            ws: net.workspace(1).map_err(nn)?,
            adam: reward_adam,
            net,
            capacity: 1,
        };
        let env_id = env.spec().id.clone();
        Ok(Self {
            seed,
            env_id,
            env,
            obs_dim,
            learner,
            reward,
            demos: None,
            action_rng: seeds.rng("action"),
            eval_rng: seeds.rng("eval-action"),
            step: 0,
            iteration: 0,
            buffer: RolloutBuffer::new(0, 1, obs_dim, head.act_dim()),
            episodes: Vec::new(),
            rows: Vec::new(),
            row_rewards: Vec::new(),
            row_grads: Vec::new(),
            obs_scratch: vec![0.0; obs_dim],
            next_obs: vec![0.0; obs_dim],
            action_scratch: vec![0.0; head.act_dim()],
            action_space,
            config,
        })
    }

    /// Sets the demonstrations the reward is fitted to (checked against the spaces).
    pub fn set_demonstrations(&mut self, demos: &Demonstrations) -> Result<()> {
        if demos.is_empty() {
            return Err(HarnessError::InvalidArgument("GCL: the demonstrations hold no step".into()));
        }
        if demos.action_space() != &self.action_space || demos.obs_dim() != self.obs_dim {
            return Err(HarnessError::InvalidArgument(format!(
                "GCL: demonstrations of {} with {}-value observations and actions in {} do not fit {} ({}-value \
                 observations, actions in {})",
                demos.env_id(),
                demos.obs_dim(),
                demos.action_space(),
                self.env_id,
                self.obs_dim,
                self.action_space
            )));
        }
        let width = self.reward.net.input_dim();
        let mut rows = vec![0.0; demos.len() * width];
        encode_pairs(&self.action_space, demos.obs(), demos.actions(), self.obs_dim, &mut rows)?;
        let mut episodes: Vec<(usize, usize)> = Vec::new();
        for (t, &start) in demos.episode_starts().iter().enumerate() {
            match episodes.last_mut() {
                Some(last) if start == 0 => last.1 += 1,
                _ => episodes.push((t, 1)),
            }
        }
        // Room for every demonstration pair and a full iteration of samples in one pass.
        let capacity = demos.len() + self.config.steps_per_iter + self.episode_cap();
        self.reward.ws = self
            .reward
            .net
            .workspace(capacity)
            .map_err(|e| HarnessError::algorithm("building the reward network", e))?;
        self.reward.capacity = capacity;
        self.demos = Some(DemoData { rows, obs: demos.obs().to_vec(), actions: demos.actions().to_vec(), episodes });
        Ok(())
    }

    fn load_demo_file(&mut self) -> Result<()> {
        let path = Path::new(&self.config.demo_path);
        let demos = Demonstrations::load(path)?;
        if demos.env_id() != self.env_id {
            return Err(HarnessError::parse(
                path,
                format!("holds demonstrations of {}, training is on {}", demos.env_id(), self.env_id),
            ));
        }
        self.set_demonstrations(&demos)
    }

    /// The config.
    pub fn config(&self) -> &GclConfig {
        &self.config
    }

    /// Environment steps trained.
    pub fn step(&self) -> u64 {
        self.step
    }

    /// The policy and value networks.
    pub fn actor_critic(&self) -> &ActorCritic {
        self.learner.net()
    }

    /// The learned reward r_ψ(s, a) of one observation and action.
    pub fn learned_reward(&mut self, obs: &[f32], action: &Action) -> Result<f64> {
        let mut flat = vec![0.0; self.action_space.flat_dim()];
        self.action_space
            .check(action)
            .map_err(|e| HarnessError::InvalidArgument(format!("GCL learned_reward: {e}")))?;
        action.write_flat(&mut flat);
        let mut row = vec![0.0; self.reward.net.input_dim()];
        encode_pairs(&self.action_space, obs, &flat, obs.len(), &mut row)?;
        let mut out = [0.0f32];
        let mut ws = self.reward.net.workspace(1).map_err(|e| HarnessError::algorithm("reward forward pass", e))?;
        self.reward
            .net
            .forward(&row, 1, &mut ws, &mut out)
            .map_err(|e| HarnessError::algorithm("reward forward pass", e))?;
        Ok(f64::from(out[0]))
    }

    /// Samples whole episodes (at least `steps_per_iter` steps) into the buffer; returns the
    /// (return, length) of each.
    fn sample_episodes(&mut self) -> Result<Vec<(f64, usize)>> {
        let (d, a) = (self.obs_dim, self.action_space.flat_dim());
        let cap = self.episode_cap();
        let b = &mut self.buffer;
        for v in [&mut b.obs, &mut b.actions, &mut b.log_probs, &mut b.values, &mut b.rewards, &mut b.final_values] {
            v.clear();
        }
        b.terminated.clear();
        b.truncated.clear();
        self.episodes.clear();
        let mut finished = Vec::new();
        let (mut lp, mut v) = ([0.0f32], [0.0f32]);
        while b.log_probs.len() < self.config.steps_per_iter {
            let reset_seed =
                mix64(self.seed ^ mix64(self.iteration.wrapping_mul(1 << 20) + self.episodes.len() as u64));
            self.env.reset_into(Some(reset_seed), &mut self.obs_scratch)?;
            let start = b.log_probs.len();
            let mut episode_return = 0.0;
            for t in 0..cap {
                let net = self.learner.net_mut();
                net.act_and_value(
                    &self.obs_scratch,
                    1,
                    &mut self.action_rng,
                    &mut self.action_scratch,
                    &mut lp,
                    &mut v,
                )?;
                b.obs.extend_from_slice(&self.obs_scratch);
                b.actions.extend_from_slice(&self.action_scratch);
                b.log_probs.push(lp[0]);
                b.values.push(v[0]);
                let action = flat_to_action(&self.action_space, &mut self.action_scratch)?;
                let outcome = self.env.step_into(&action, &mut self.next_obs)?;
                episode_return += outcome.reward;
                let truncated = !outcome.terminated && (outcome.truncated || t + 1 == cap);
                b.rewards.push(0.0);
                b.terminated.push(outcome.terminated);
                b.truncated.push(truncated);
                let mut final_value = 0.0;
                if truncated {
                    net.values(&self.next_obs, 1, &mut v)?;
                    final_value = v[0];
                }
                b.final_values.push(final_value);
                if outcome.terminated || truncated {
                    break;
                }
                std::mem::swap(&mut self.obs_scratch, &mut self.next_obs);
            }
            let length = b.log_probs.len() - start;
            self.episodes.push((start, length));
            finished.push((episode_return, length));
        }
        let n = b.log_probs.len();
        b.n_steps = n;
        b.last_values = vec![0.0];
        b.advantages.resize(n, 0.0);
        b.returns.resize(n, 0.0);
        debug_assert_eq!(b.obs.len(), n * d);
        debug_assert_eq!(b.actions.len(), n * a);
        Ok(finished)
    }

    /// `reward_steps` Adam steps on ψ with the importance-weighted MaxEnt gradient, then the
    /// buffer's rewards set to r_ψ of the sampled pairs.
    fn reward_phase(&mut self) -> Result<RewardUpdateStats> {
        let Some(demos) = self.demos.as_ref() else {
            return Err(HarnessError::InvalidConfig(
                "GCL needs demonstrations: set `demo_path` in the config (or call set_demonstrations)".into(),
            ));
        };
        let nn = |e| HarnessError::algorithm("reward update", e);
        let w = self.reward.net.input_dim();
        let n_demo = demos.rows.len() / w;
        let n_sample = self.buffer.len();
        let total = n_demo + n_sample;
        if total > self.reward.capacity {
            return Err(HarnessError::InvalidArgument(format!(
                "GCL: {total} pairs exceed the reward network's capacity {}",
                self.reward.capacity
            )));
        }
        // Rows: demonstrations first, then this iteration's samples.
        self.rows.resize(total * w, 0.0);
        self.rows[..n_demo * w].copy_from_slice(&demos.rows);
        encode_pairs(
            &self.action_space,
            &self.buffer.obs,
            &self.buffer.actions,
            self.obs_dim,
            &mut self.rows[n_demo * w..],
        )?;
        self.row_rewards.resize(total, 0.0);
        self.row_grads.resize(total, 0.0);
        // log q(τ) of each sampled trajectory: Σ_t log π_old(a_t | s_t) at collection.
        let mut log_q: Vec<f64> = self
            .episodes
            .iter()
            .map(|&(s, l)| self.buffer.log_probs[s..s + l].iter().map(|&x| f64::from(x)).sum())
            .collect();
        let mut background: Vec<(usize, usize)> = self.episodes.iter().map(|&(s, l)| (n_demo + s, l)).collect();
        if self.config.mix_demos {
            let mut demo_lp = vec![0.0f32; n_demo];
            self.learner.net_mut().log_probs(&demos.obs, &demos.actions, &mut demo_lp)?;
            for &(s, l) in &demos.episodes {
                log_q.push(demo_lp[s..s + l].iter().map(|&x| f64::from(x)).sum());
                background.push((s, l));
            }
        }
        let n_expert = demos.episodes.len() as f64;
        let l2 = self.config.reward_l2 as f32;
        let mut stats = RewardUpdateStats::default();
        let mut log_w = vec![0.0f64; background.len()];
        let mut weights = vec![0.0f64; background.len()];
        for _ in 0..self.config.reward_steps {
            self.reward.net.forward(&self.rows, total, &mut self.reward.ws, &mut self.row_rewards).map_err(nn)?;
            let traj_return =
                |&(s, l): &(usize, usize), r: &[f32]| r[s..s + l].iter().map(|&x| f64::from(x)).sum::<f64>();
            let expert_mean = demos.episodes.iter().map(|e| traj_return(e, &self.row_rewards)).sum::<f64>() / n_expert;
            for ((lw, traj), lq) in log_w.iter_mut().zip(&background).zip(&log_q) {
                *lw = traj_return(traj, &self.row_rewards) - lq;
            }
            // Notes §14.7: w_j ∝ exp(r_ψ(τ_j)) / q(τ_j), self-normalised.
            let log_sum = self_normalized_weights(&log_w, &mut weights)?;
            let penalty = self.row_rewards.iter().map(|&r| f64::from(r * r)).sum::<f64>() / total as f64;
            stats.irl_loss = -expert_mean + log_sum - (background.len() as f64).ln() + f64::from(l2) * penalty;
            stats.effective_sample_size = 1.0 / weights.iter().map(|w| w * w).sum::<f64>();
            stats.expert_reward = self.row_rewards[..n_demo].iter().map(|&r| f64::from(r)).sum::<f64>() / n_demo as f64;
            stats.sample_reward =
                self.row_rewards[n_demo..].iter().map(|&r| f64::from(r)).sum::<f64>() / n_sample as f64;
            check_finite("the GCL reward loss", stats.irl_loss, self.step)?;
            // ∂(−L̂)/∂r(s, a): −1/N on expert pairs, +w̃_j on the pairs of sample j, + the L2 term.
            for (g, &r) in self.row_grads.iter_mut().zip(&self.row_rewards) {
                *g = 2.0 * l2 * r / total as f32;
            }
            for &(s, l) in &demos.episodes {
                self.row_grads[s..s + l].iter_mut().for_each(|g| *g -= (1.0 / n_expert) as f32);
            }
            for (&(s, l), &wj) in background.iter().zip(&weights) {
                self.row_grads[s..s + l].iter_mut().for_each(|g| *g += wj as f32);
            }
            self.reward.net.backward(&mut self.reward.ws, &self.row_grads, &mut self.reward.grads, None).map_err(nn)?;
            self.reward.adam.step(self.reward.net.params_mut(), &self.reward.grads).map_err(nn)?;
        }
        // Relabel the samples with the updated reward.
        self.reward.net.forward(&self.rows, total, &mut self.reward.ws, &mut self.row_rewards).map_err(nn)?;
        self.buffer.rewards.copy_from_slice(&self.row_rewards[n_demo..]);
        Ok(stats)
    }

    fn ppo_settings(&self) -> PpoSettings {
        let c = &self.config;
        PpoSettings {
            n_epochs: c.n_epochs,
            batch_size: c.batch_size,
            objective: PolicyObjective::Clipped { clip: c.clip_range as f32 },
            coefs: LossCoefs { vf_coef: c.vf_coef as f32, ent_coef: c.ent_coef as f32, clip_range_vf: None },
            normalize_advantage: true,
            target_kl: 0.0,
            max_grad_norm: c.max_grad_norm,
            learning_rate: c.learning_rate,
        }
    }

    /// Loads an agent saved by [`Agent::save`] from `dir`, on an environment made by `env_fn`.
    /// The demonstrations are not needed to act; [`Agent::learn`] reloads them from `demo_path`.
    pub fn load_from_factory(dir: &Path, env_fn: &EnvFn) -> Result<Self> {
        let meta = read_checkpoint_meta(dir).map_err(|e| HarnessError::algorithm("reading the GCL checkpoint", e))?;
        if meta.algorithm != "gcl" {
            return Err(HarnessError::InvalidArgument(format!(
                "{} holds a {} checkpoint, not a GCL one",
                dir.display(),
                meta.algorithm
            )));
        }
        let config: GclConfig =
            ConfigBuilder::new()?.toml_str(&meta.config, &dir.join("meta.json").display().to_string())?.build()?;
        let extra: GclExtra = serde_json::from_value(meta.extra.clone())
            .map_err(|e| HarnessError::parse(dir.join("meta.json"), format!("GCL state: {e}")))?;
        let mut agent = Self::build(config, env_fn()?, extra.seed)?;
        let store = agent.checkpoint_store()?;
        load_checkpoint(dir, &store).map_err(|e| HarnessError::algorithm("loading the GCL weights", e))?;
        agent.learner.restore(&store, extra.adam_steps, extra.minibatch_rng.restore()?)?;
        agent
            .reward
            .net
            .load_from_store(&store, "reward")
            .map_err(|e| HarnessError::algorithm("loading the GCL reward", e))?;
        restore_adam(&store, "reward_adam", &mut agent.reward.adam, extra.reward_adam_steps)?;
        agent.step = meta.step;
        agent.iteration = extra.iteration;
        agent.action_rng = extra.action_rng.restore()?;
        Ok(agent)
    }

    fn checkpoint_store(&self) -> Result<ParamStore> {
        let nn = |e| HarnessError::algorithm("saving the GCL reward", e);
        let mut store = ParamStore::cpu();
        self.learner.write_store(&mut store)?;
        store.extend(&self.reward.net.to_param_store("reward").map_err(nn)?).map_err(nn)?;
        store_adam(&mut store, "reward_adam", &self.reward.adam)?;
        Ok(store)
    }
}

impl Agent for Gcl {
    fn algo_name(&self) -> &'static str {
        "gcl"
    }

    fn act(&mut self, obs: &[f32], deterministic: bool) -> Result<Action> {
        if obs.len() != self.obs_dim {
            return Err(HarnessError::InvalidArgument(format!(
                "GCL act: observation of {} values, the policy takes {}",
                obs.len(),
                self.obs_dim
            )));
        }
        let (net, action) = (self.learner.net_mut(), &mut self.action_scratch);
        net.act_one(obs, deterministic, &mut self.eval_rng, action)?;
        flat_to_action(&self.action_space, &mut self.action_scratch)
    }

    fn learn(&mut self, total_steps: u64, ctx: &mut TrainContext) -> Result<()> {
        if self.demos.is_none() {
            if self.config.demo_path.is_empty() {
                return Err(HarnessError::InvalidConfig(
                    "GCL needs demonstrations: set `demo_path` in the config (or call set_demonstrations)".into(),
                ));
            }
            self.load_demo_file()?;
        }
        while self.step < total_steps && !ctx.should_stop() {
            let finished = self.sample_episodes()?;
            let mut at = self.step;
            for &(episode_return, length) in &finished {
                at += length as u64;
                ctx.record_episode(at, episode_return, length)?;
            }
            self.step = at;
            let reward = self.reward_phase()?;
            self.buffer.compute_gae(self.config.gamma as f32, self.config.gae_lambda as f32)?;
            let settings = self.ppo_settings();
            let stats = self.learner.update(&self.buffer, &settings, self.step)?;
            self.iteration += 1;
            let step = self.step;
            for (key, value) in [
                ("train/policy_loss", stats.loss.policy_loss),
                ("train/value_loss", stats.loss.value_loss),
                ("train/entropy", stats.loss.entropy),
                ("train/approx_kl", stats.loss.approx_kl),
                ("train/grad_norm", stats.grad_norm),
                ("train/irl_loss", reward.irl_loss),
                ("train/effective_sample_size", reward.effective_sample_size),
                ("train/reward_expert", reward.expert_reward),
                ("train/reward_sample", reward.sample_reward),
            ] {
                ctx.log(step, key, value)?;
            }
            if ctx.on_step(self, step)?.is_break() {
                break;
            }
        }
        Ok(())
    }

    fn save_resume_state(&self, out: &mut SnapshotWriter) -> Result<()> {
        // Whole episodes per iteration: the environment's generator decides the next resets.
        self.env.save_snapshot(out)?;
        out.rng(&self.eval_rng);
        self.learner.save_snapshot(out);
        Ok(())
    }

    fn load_resume_state(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        self.env.load_snapshot(input)?;
        self.eval_rng = input.rng()?;
        self.learner.load_snapshot(input)
    }

    fn save(&self, dir: &Path) -> Result<()> {
        let store = self.checkpoint_store()?;
        let mut meta = CheckpointMeta::new("gcl", &self.env_id, self.step, &config_to_toml(&self.config)?);
        let json = |e: serde_json::Error| HarnessError::InvalidArgument(format!("serialising GCL state: {e}"));
        let extra = GclExtra {
            seed: self.seed,
            adam_steps: self.learner.adam_steps(),
            reward_adam_steps: self.reward.adam.steps(),
            iteration: self.iteration,
            action_rng: RngState::capture(&self.action_rng),
            minibatch_rng: RngState::capture(self.learner.minibatch_rng()),
        };
        meta.extra = serde_json::to_value(&extra).map_err(json)?;
        save_checkpoint(dir, &store, &meta).map_err(|e| HarnessError::algorithm("saving the GCL checkpoint", e))
    }
}
