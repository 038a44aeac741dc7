//! Soft Q-learning for discrete actions (notes §13, control as inference; Haarnoja et al., 2017).
//!
//! The maximum-entropy objective Σ_t E[r_t + α H(π(·|s_t))] has the soft Bellman backup
//! (notes §13.5–13.6, the "soft max" replacing the max of Q-learning):
//!
//! - `Q(s, a) ← r + γ (1 − terminated) V(s')`, with the soft value
//!   `V(s') = α log Σ_a' exp(Q_target(s', a') / α)`, which tends to `max_a' Q_target(s', a')`
//!   as α → 0 (hard Q-learning) and exceeds it by at most `α log |A|`;
//! - the optimal policy is the Boltzmann policy `π(a|s) = exp((Q(s, a) − V(s)) / α)`, i.e.
//!   `softmax(Q(s, ·) / α)`; the agent explores by sampling it and acts greedily when asked for
//!   the deterministic action (the mode).
//!
//! The temperature α is fixed or annealed linearly (`alpha_initial` → `alpha_final` over the
//! first `alpha_fraction` of the budget). The rest follows [`super::dqn`] (SB3's DQN loop): a
//! replay buffer (§7.1), a target network updated every `target_update_interval` environment
//! steps by Polyak averaging (τ = 1: a copy, §7.2), the Huber or squared loss and gradient-norm
//! clipping (§7.6). Truncated transitions bootstrap from their real final observation. The
//! Q-network is a [`FastMlp`] (observations must be a `Box`).
//!
//! Two DQN extensions carry over: n-step returns (§7.4, `n_steps`), whose target
//! `Σ_k γ^k r_k + γ^m V(s_{t+m})` leaves out the entropy bonuses of the intermediate steps (the
//! usual uncorrected n-step return; they vanish as α falls), and a learning rate falling
//! linearly over the budget (`learning_rate_end`).

use deeprl_core::snapshot::{SnapshotReader, SnapshotWriter};
use std::path::Path;

use deeprl_core::buffers::{Batch, NStepConfig, NStepReplayBuffer, Transition};
use deeprl_core::seeding::{DeepRng, SeedSequence};
use deeprl_core::{Action, Env};
use deeprl_nn::fast::{self, FastMlp, Workspace};
use deeprl_nn::{Activation, AdamConfig, MlpConfig};
use rand::RngExt;

use super::dqn::{q_loss_and_gradient, td_targets};
use crate::common::EnvFn;
use crate::common::checkpoint::RngState;
use crate::common::checkpoint::{load_single_env, save_single_env};
use crate::common::schedule::linear_schedule;
use crate::harness::config::{AlgoConfig, config_to_toml};
use crate::harness::{Agent, HarnessError, Result, TrainContext};
use crate::nets::critic;
use crate::nets::qnet::argmax;
use crate::nets::replay_bonus::{ReplayBonus, anneal_weight};
use crate::off_policy::collect::LossMeans;
use crate::off_policy::{load_q_weights, q_weight_set};

pub use crate::value::soft_q_config::SoftQConfig;

// ---------------------------------------------------------------------------------------------
// The soft backup and the Boltzmann policy, as plain functions (unit-tested by hand).

/// The soft value `α log Σ_a exp(q_a / α)` of one row of Q-values (notes §13.6), computed as
/// `m + α log Σ_a exp((q_a − m) / α)` with `m = max_a q_a`, so it neither overflows nor loses
/// the max as α → 0. An empty row gives −∞.
pub fn soft_value(q_row: &[f32], alpha: f32) -> f32 {
    let max = q_row.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    if q_row.is_empty() || !max.is_finite() {
        return max;
    }
    let sum: f64 = q_row.iter().map(|&q| (f64::from(q - max) / f64::from(alpha)).exp()).sum();
    max + (f64::from(alpha) * sum.ln()) as f32
}

/// [`soft_value`] of each row of `n_actions` Q-values, into `out`.
pub fn soft_values(q: &[f32], n_actions: usize, alpha: f32, out: &mut [f32]) {
    for (row, o) in q.chunks_exact(n_actions).zip(out.iter_mut()) {
        *o = soft_value(row, alpha);
    }
}

/// The Boltzmann policy `π(a|s) = softmax(Q(s, ·) / α)` of one row of Q-values (notes §13.6),
/// into `probs`.
pub fn boltzmann_probs(q_row: &[f32], alpha: f32, probs: &mut [f64]) {
    let max = q_row.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let mut sum = 0.0f64;
    for (p, &q) in probs.iter_mut().zip(q_row) {
        *p = (f64::from(q - max) / f64::from(alpha)).exp();
        sum += *p;
    }
    for p in probs.iter_mut() {
        *p /= sum;
    }
}

/// Draws an action from the Boltzmann policy of `q_row` (inverse CDF of one uniform draw);
/// `probs` is scratch of `q_row.len()` values.
pub fn sample_boltzmann(q_row: &[f32], alpha: f32, rng: &mut DeepRng, probs: &mut [f64]) -> usize {
    boltzmann_probs(q_row, alpha, probs);
    let u: f64 = rng.random();
    let mut cumulative = 0.0;
    for (a, &p) in probs.iter().enumerate() {
        cumulative += p;
        if u < cumulative {
            return a;
        }
    }
    // Rounding can leave the sum a hair below 1: the last action with mass takes the rest.
    probs.iter().rposition(|&p| p > 0.0).unwrap_or(0)
}

// ---------------------------------------------------------------------------------------------

/// Buffers of one gradient step, allocated once.
#[derive(Debug, Default)]
struct Scratch {
    batch: Batch,
    actions: Vec<usize>,
    next_values: Vec<f32>,
    targets: Vec<f32>,
    grad_q: Vec<f32>,
    td_errors: Vec<f32>,
    grads: Vec<f32>,
    q_target: Vec<f32>,
}

/// A soft Q-learning agent on one environment with discrete actions.
pub struct SoftQ {
    config: SoftQConfig,
    config_toml: String,
    env: Box<dyn Env>,
    env_id: String,
    n_actions: usize,
    obs_dim: usize,
    q: FastMlp,
    q_target: FastMlp,
    adam: fast::Adam,
    /// The parameter ranges `frozen_layers` names; their gradients are zeroed before each step.
    frozen: critic::FrozenLayers,
    train_ws: Workspace,
    target_ws: Workspace,
    act_ws: Workspace,
    buffer: NStepReplayBuffer,
    /// Warm-up and Boltzmann action draws.
    explore_rng: DeepRng,
    /// Minibatch indices.
    update_rng: DeepRng,
    seed: u64,
    step: u64,
    n_updates: u64,
    /// The budget the α schedule is laid over (the `total_steps` of the first `learn`).
    schedule_total: u64,
    /// Environment steps since the last training round.
    since_train: u64,
    needs_reset: bool,
    next_reset_seed: Option<u64>,
    obs: Vec<f32>,
    next_obs: Vec<f32>,
    episode_return: f64,
    episode_length: usize,
    probs: Vec<f64>,
    scratch: Scratch,
    /// The exploration bonus added to sampled rewards (`exploration_bonus`), if any.
    bonus: Option<ReplayBonus>,
}

impl std::fmt::Debug for SoftQ {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SoftQ").field("env_id", &self.env_id).field("step", &self.step).finish_non_exhaustive()
    }
}

impl SoftQ {
    /// A fresh agent on `env` (discrete actions, `Box` observations), all randomness derived
    /// from `seed`.
    pub fn new(config: SoftQConfig, env: Box<dyn Env>, seed: u64) -> Result<Self> {
        config.validate().map_err(HarnessError::InvalidConfig)?;
        let config_toml = config_to_toml(&config)?;
        let env_id = env.spec().id.clone();
        let n_actions = env.action_space().n().ok_or_else(|| {
            HarnessError::InvalidArgument(format!(
                "soft Q-learning needs a discrete action space; {env_id} has {}",
                env.action_space()
            ))
        })?;
        if env.observation_space().as_box().is_none() {
            return Err(HarnessError::InvalidArgument(format!(
                "soft Q-learning needs a Box observation space; {env_id} has {}",
                env.observation_space()
            )));
        }
        let obs_dim = env.observation_space().flat_dim();
        let seeds = SeedSequence::new(seed);
        let mut init_rng = seeds.rng("q-init");
        let net_config = MlpConfig::new(obs_dim, &config.hidden_sizes, n_actions)
            .activation(config.activation)
            .output_activation(Activation::Identity);
        let q = critic::build_net(&net_config, "Q", &mut init_rng)?;
        let frozen = critic::FrozenLayers::new(&config.frozen_layers, &[("q", &q)])?;
        let adam = AdamConfig { lr: config.learning_rate, ..AdamConfig::default() };
        let adam = fast::Adam::new(q.num_params(), adam)
            .map_err(|e| HarnessError::algorithm("creating the Q-network optimiser", e))?;
        let b = config.batch_size;
        let mut bonus_rng = seeds.rng("exploration-bonus");
        let bonus = ReplayBonus::new(env.observation_space(), &config.bonus_settings(), b, &mut bonus_rng)?;
        let scratch = Scratch {
            actions: vec![0; b],
            next_values: vec![0.0; b],
            targets: vec![0.0; b],
            grad_q: vec![0.0; b * n_actions],
            td_errors: vec![0.0; b],
            grads: q.zero_grads(),
            q_target: vec![0.0; b * n_actions],
            ..Scratch::default()
        };
        Ok(Self {
            buffer: NStepReplayBuffer::new(
                config.buffer_size,
                obs_dim,
                1,
                NStepConfig { n: config.n_steps, gamma: config.gamma as f32, num_envs: 1 },
            )?,
            train_ws: critic::workspace(&q, b, "Q")?,
            target_ws: critic::workspace(&q, b, "target Q")?,
            act_ws: critic::workspace(&q, 1, "Q")?,
            q_target: q.clone(),
            q,
            adam,
            frozen,
            explore_rng: seeds.rng("exploration"),
            update_rng: seeds.rng("replay"),
            next_reset_seed: Some(seeds.env_seed(0)),
            env,
            env_id,
            n_actions,
            obs_dim,
            seed,
            step: 0,
            n_updates: 0,
            schedule_total: 0,
            since_train: 0,
            needs_reset: true,
            obs: vec![0.0; obs_dim],
            next_obs: vec![0.0; obs_dim],
            episode_return: 0.0,
            episode_length: 0,
            probs: vec![0.0; n_actions],
            scratch,
            bonus,
            config,
            config_toml,
        })
    }

    /// [`SoftQ::new`] on an environment made by `env_fn` (the registry's form).
    pub fn from_factory(config: SoftQConfig, env_fn: &EnvFn, seed: u64) -> Result<Self> {
        Self::new(config, env_fn()?, seed)
    }

    /// [`SoftQ::load`] on an environment made by `env_fn` (the registry's form).
    pub fn load_from_factory(dir: &Path, env_fn: &EnvFn) -> Result<Self> {
        Self::load(dir, env_fn()?)
    }

    /// The config.
    pub fn config(&self) -> &SoftQConfig {
        &self.config
    }

    /// Environment steps taken so far.
    pub fn steps(&self) -> u64 {
        self.step
    }

    /// Gradient steps so far.
    pub fn updates(&self) -> u64 {
        self.n_updates
    }

    /// The temperature α at the current step.
    pub fn alpha(&self) -> f64 {
        self.alpha_at(self.step)
    }

    /// The learning rate at the current step (linear in the budget's progress when
    /// `learning_rate_end` is set).
    pub fn learning_rate(&self) -> f64 {
        let c = &self.config;
        match c.learning_rate_end {
            Some(end) if self.schedule_total > 0 => {
                let progress = (self.step as f64 / self.schedule_total as f64).min(1.0);
                c.learning_rate + (end - c.learning_rate) * progress
            }
            _ => c.learning_rate,
        }
    }

    /// The temperature α at environment step `step` of the schedule (laid over the budget of
    /// the first [`Agent::learn`] call; `alpha_initial` before any).
    pub fn alpha_at(&self, step: u64) -> f64 {
        let progress = if self.schedule_total == 0 { 0.0 } else { step as f64 / self.schedule_total as f64 };
        linear_schedule(self.config.alpha_initial, self.config.alpha_final, self.config.alpha_fraction, progress)
    }

    /// `Q(s, ·)` of the online network for one observation.
    pub fn q_values(&mut self, obs: &[f32]) -> Result<Vec<f32>> {
        self.check_obs(obs)?;
        Ok(critic::forward(&self.q, obs, 1, &mut self.act_ws, "Q")?.to_vec())
    }

    /// The Boltzmann policy `softmax(Q(s, ·) / α)` at the current α, for one observation.
    pub fn policy_probs(&mut self, obs: &[f32]) -> Result<Vec<f64>> {
        let q = self.q_values(obs)?;
        let mut probs = vec![0.0; self.n_actions];
        boltzmann_probs(&q, self.alpha() as f32, &mut probs);
        Ok(probs)
    }

    fn check_obs(&self, obs: &[f32]) -> Result<()> {
        if obs.len() != self.obs_dim {
            return Err(HarnessError::InvalidArgument(format!(
                "soft_q: observation of {} values, the agent expects {} ({})",
                obs.len(),
                self.obs_dim,
                self.env_id
            )));
        }
        Ok(())
    }

    /// Loads an agent saved by [`Agent::save`] in `dir`, to act or to resume training on `env`.
    pub fn load(dir: &Path, env: Box<dyn Env>) -> Result<Self> {
        let (meta, config): (_, SoftQConfig) =
            crate::common::checkpoint::read_meta_and_config(dir, "soft_q", env.as_ref())?;
        let seed = crate::common::checkpoint::extra_field(&meta.extra, "seed")?;
        let mut agent = Self::new(config, env, seed)?;
        let nets = (&mut agent.q, &mut agent.q_target, &mut agent.adam);
        let meta = load_q_weights(dir, "soft_q", "q", nets, agent.bonus.as_mut())?;
        let extra = &meta.extra;
        agent.step = meta.step;
        agent.n_updates = crate::common::checkpoint::extra_field(extra, "n_updates")?;
        agent.schedule_total = crate::common::checkpoint::extra_field(extra, "schedule_total")?;
        agent.since_train = crate::common::checkpoint::extra_field(extra, "since_train")?;
        agent.explore_rng = crate::common::checkpoint::extra_field::<RngState>(extra, "explore_rng")?.restore()?;
        agent.update_rng = crate::common::checkpoint::extra_field::<RngState>(extra, "update_rng")?.restore()?;
        // The buffer is not saved: a resumed run refills it and starts a fresh episode.
        agent.next_reset_seed = Some(deeprl_core::seeding::mix64(agent.seed ^ agent.step));
        Ok(agent)
    }

    /// One gradient step on a uniform minibatch; returns the loss.
    fn gradient_step(&mut self, alpha: f32) -> Result<f64> {
        let Self {
            config,
            buffer,
            scratch: s,
            q,
            q_target,
            adam,
            frozen,
            train_ws,
            target_ws,
            update_rng,
            n_actions,
            step,
            n_updates,
            bonus,
            ..
        } = self;
        let (b, n) = (config.batch_size, *n_actions);
        buffer.sample_into(b, update_rng, &mut s.batch)?;
        if let Some(bonus) = bonus {
            // Notes §17.2.2: r⁺ = r + c_I · b(s') on the sampled successors.
            let weight = anneal_weight(*step, config.intrinsic_anneal_steps);
            bonus.add_to(&s.batch.next_obs, &mut s.batch.rewards, weight)?;
        }
        for (a, &v) in s.actions.iter_mut().zip(&s.batch.actions) {
            *a = v as usize;
        }
        // y = r + γ (1 − terminated) α log Σ_a' exp(Q_target(s', a') / α)  (notes §13.6), with
        // r the m-step discounted sum and γ^m in place of γ for n-step rows (§7.4).
        let q_next = critic::forward(q_target, &s.batch.next_obs, b, target_ws, "target Q")?;
        s.q_target.copy_from_slice(q_next);
        soft_values(&s.q_target, n, alpha, &mut s.next_values);
        td_targets(&s.batch, config.gamma as f32, &s.next_values, &mut s.targets);

        let q_now = critic::forward(q, &s.batch.obs, b, train_ws, "Q")?;
        let loss = q_loss_and_gradient(
            q_now,
            &s.actions,
            &s.targets,
            &[],
            config.loss,
            config.huber_delta as f32,
            &mut s.grad_q,
            &mut s.td_errors,
        );
        crate::harness::error::check_finite("soft Q loss", loss, *step)?;
        critic::backward(q, train_ws, &s.grad_q, &mut s.grads, "Q")?;
        frozen.zero(0, &mut s.grads);
        if config.max_grad_norm > 0.0 {
            fast::clip_grad_norm(&mut s.grads, config.max_grad_norm)
                .map_err(|e| HarnessError::algorithm("clipping the Q gradient", e))?;
        }
        critic::adam_step(adam, q, &s.grads, "Q")?;
        *n_updates += 1;
        Ok(loss)
    }

    /// Steps the env once with `action`, stores the transition (the real final observation on
    /// truncation), records a finished episode; returns whether the episode ended.
    fn env_step(&mut self, action: usize, ctx: &mut TrainContext) -> Result<bool> {
        let outcome = self.env.step_into(&Action::Discrete(action), &mut self.next_obs)?;
        if let Some(bonus) = &mut self.bonus {
            bonus.observe(&self.next_obs)?;
        }
        self.buffer.add(
            0,
            &Transition {
                obs: &self.obs,
                action: &[action as f32],
                reward: outcome.reward as f32,
                next_obs: &self.next_obs,
                terminated: outcome.terminated,
                truncated: outcome.truncated,
            },
        )?;
        self.episode_return += outcome.reward;
        self.episode_length += 1;
        std::mem::swap(&mut self.obs, &mut self.next_obs);
        if outcome.done() {
            ctx.record_episode(self.step, self.episode_return, self.episode_length)?;
            self.needs_reset = true;
        }
        Ok(outcome.done())
    }
}

impl Agent for SoftQ {
    fn algo_name(&self) -> &'static str {
        "soft_q"
    }

    fn act(&mut self, obs: &[f32], deterministic: bool) -> Result<Action> {
        self.check_obs(obs)?;
        let alpha = self.alpha() as f32;
        let q = critic::forward(&self.q, obs, 1, &mut self.act_ws, "Q")?;
        let a =
            if deterministic { argmax(q) } else { sample_boltzmann(q, alpha, &mut self.explore_rng, &mut self.probs) };
        Ok(Action::Discrete(a))
    }

    fn learn(&mut self, total_steps: u64, ctx: &mut TrainContext) -> Result<()> {
        if self.schedule_total == 0 {
            self.schedule_total = total_steps.max(1);
        }
        let mut losses = LossMeans::default();
        while self.step < total_steps && !ctx.should_stop() {
            if self.needs_reset {
                self.env.reset_into(self.next_reset_seed.take(), &mut self.obs)?;
                self.needs_reset = false;
                self.episode_return = 0.0;
                self.episode_length = 0;
            }
            let alpha = self.alpha() as f32;
            let action = if self.step < self.config.learning_starts {
                self.explore_rng.random_range(0..self.n_actions)
            } else {
                let q = critic::forward(&self.q, &self.obs, 1, &mut self.act_ws, "Q")?;
                sample_boltzmann(q, alpha, &mut self.explore_rng, &mut self.probs)
            };
            self.step += 1;
            self.since_train += 1;
            self.env_step(action, ctx)?;
            if self.since_train >= self.config.train_freq {
                let n =
                    if self.config.gradient_steps < 0 { self.since_train } else { self.config.gradient_steps as u64 };
                self.since_train = 0;
                if self.step > self.config.learning_starts && !self.buffer.is_empty() {
                    if self.config.learning_rate_end.is_some() {
                        self.adam.set_learning_rate(self.learning_rate());
                    }
                    for _ in 0..n {
                        let loss = self.gradient_step(alpha)?;
                        losses.add("train/loss", loss);
                    }
                    if let Some(sums) = self.bonus.as_mut().map(ReplayBonus::take_stats).filter(|s| s.batches > 0) {
                        losses.add_sum("train/intrinsic_reward", sums.reward, sums.batches);
                        if let Some((key, loss)) = sums.rnd_loss {
                            losses.add_sum(key, loss, sums.batches);
                        }
                    }
                    losses.add("train/alpha", f64::from(alpha));
                    losses.add("train/learning_rate", self.learning_rate());
                    losses.flush(ctx, self.step)?;
                }
            }
            // Target updates count environment steps, as SB3's DQN (notes §7.2).
            if self.step.is_multiple_of(self.config.target_update_interval) {
                critic::polyak(&mut self.q_target, &self.q, self.config.tau)?;
            }
            let step = self.step;
            if ctx.on_step(self, step)?.is_break() {
                break;
            }
        }
        losses.flush(ctx, self.step)?;
        Ok(())
    }

    fn save(&self, dir: &Path) -> Result<()> {
        let extra = serde_json::json!({
            "bonus_adam_steps": self.bonus.as_ref().map_or(0, ReplayBonus::adam_steps),
            "seed": self.seed,
            "n_updates": self.n_updates,
            "schedule_total": self.schedule_total,
            "since_train": self.since_train,
            "explore_rng": RngState::capture(&self.explore_rng),
            "update_rng": RngState::capture(&self.update_rng),
            "adam_steps": self.adam.steps(),
        });
        let mut weights = q_weight_set("q", &self.q, &self.q_target, &self.adam)?;
        if let Some(bonus) = &self.bonus {
            weights = bonus.weights(weights)?;
        }
        crate::common::checkpoint::save_weights(
            dir,
            &weights,
            "soft_q",
            &self.env_id,
            self.step,
            &self.config_toml,
            extra,
        )
    }

    fn save_resume_state(&self, out: &mut SnapshotWriter) -> Result<()> {
        let episode = (self.episode_return, self.episode_length);
        save_single_env(out, self.env.as_ref(), &self.obs, episode, self.needs_reset, self.next_reset_seed)?;
        self.buffer.save_snapshot(out);
        if let Some(bonus) = &self.bonus {
            bonus.save_snapshot(out)?;
        }
        Ok(())
    }

    fn load_resume_state(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        let episode = (&mut self.episode_return, &mut self.episode_length);
        let (obs, needs_reset, seed) = (&mut self.obs, &mut self.needs_reset, &mut self.next_reset_seed);
        load_single_env(input, self.env.as_mut(), obs, episode, needs_reset, seed)?;
        self.buffer.load_snapshot(input)?;
        if let Some(bonus) = &mut self.bonus {
            bonus.load_snapshot(input)?;
        }
        Ok(())
    }
}
