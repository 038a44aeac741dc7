//! DDPG (Lillicrap et al., 2016; notes §7.5 "Actor-Critic for Continuous Actions"): a
//! deterministic actor μ_θ(s) trained to maximise a learned Q_φ(s, μ_θ(s)), so that
//! μ_θ(s) ≈ argmax_a Q_φ(s, a), with ∂Q/∂θ = ∂μ/∂θ · ∂Q/∂a; the critic regresses on
//! `y = r + γ (1 − terminated) Q_φ'(s', μ_θ'(s'))` with Polyak-averaged targets (§7.2), from a
//! replay buffer (§7.1); exploration adds N(0, σ²) to μ(s).
//!
//! This is TD3 with one critic, no target smoothing and no update delay (as SB3 defines DDPG),
//! so the agent is a [`Td3`] built with those settings; its config has only DDPG's keys.

use deeprl_core::snapshot::{SnapshotReader, SnapshotWriter};
use std::path::Path;

use deeprl_core::{Action, Env};
use serde::{Deserialize, Serialize};

use super::noise::NoiseType;
use super::td3::{Td3, Td3Config};
use super::td3_config::validate_common;
use crate::harness::Agent;
use crate::harness::callbacks::TrainContext;
use crate::harness::config::{AlgoConfig, config_to_toml};
use crate::harness::error::Result;
use crate::nets::bonus::ExplorationBonus;
use crate::off_policy;
use crate::off_policy::collect::TrainFreqUnit;

/// DDPG's hyperparameters (SB3's names and defaults).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DdpgConfig {
    /// Step budget when the command line gives none (RL-Zoo's `n_timesteps`).
    pub total_steps: u64,
    /// Adam learning rate of the actor and the critic.
    pub learning_rate: f64,
    /// Replay buffer capacity (transitions).
    pub buffer_size: usize,
    /// Steps of uniform random actions before training starts.
    pub learning_starts: u64,
    /// Minibatch size.
    pub batch_size: usize,
    /// Polyak coefficient of the target networks: θ' ← (1 − τ) θ' + τ θ.
    pub tau: f64,
    /// Discount factor.
    pub gamma: f64,
    /// Train every this many steps (or episodes, see `train_freq_unit`).
    pub train_freq: u64,
    /// What `train_freq` counts: `"step"` or `"episode"`.
    pub train_freq_unit: TrainFreqUnit,
    /// Gradient steps per training round; −1: as many as environment steps since the last one.
    pub gradient_steps: i64,
    /// Scale σ of the exploration noise added to μ(s) (unit-box actions): the standard
    /// deviation of the Gaussian, or the Ornstein–Uhlenbeck process's σ.
    pub exploration_noise: f64,
    /// `"normal"` (independent Gaussian draws) or `"ornstein_uhlenbeck"` (temporally
    /// correlated, θ = 0.15, dt = 0.01, reset at each episode's start; RL-Zoo's `noise_type`).
    pub noise_type: NoiseType,
    /// Hidden widths of the actor.
    pub actor_hidden: Vec<usize>,
    /// Hidden widths of the critic.
    pub critic_hidden: Vec<usize>,
    /// Exploration bonus added to the sampled rewards (notes §17.2): `"none"`, `"rnd"`,
    /// `"counts"`, `"ex2"` or `"density"`; see [`crate::nets::replay_bonus`].
    pub exploration_bonus: ExplorationBonus,
    /// Weight `c_I` of the bonus: `r + c_I · b(s')` (RND's bonuses have unit running RMS).
    pub intrinsic_coef: f64,
    /// Environment steps over which `intrinsic_coef` falls linearly to 0 (0: constant).
    pub intrinsic_anneal_steps: u64,
    /// Output width of RND's target and predictor networks.
    pub rnd_output_dim: usize,
    /// Hidden widths of RND's networks.
    pub rnd_hidden_sizes: Vec<usize>,
    /// Adam learning rate of RND's predictor.
    pub rnd_learning_rate: f64,
    /// Bits of the SimHash code the `"counts"` bonus counts.
    pub count_bits: usize,
    /// Layers training leaves as they are (`["actor.0", "critic0"]`), as TD3's key.
    pub frozen_layers: Vec<String>,
}

impl Default for DdpgConfig {
    fn default() -> Self {
        let t = Td3Config::default();
        Self {
            total_steps: t.total_steps,
            learning_rate: t.learning_rate,
            buffer_size: t.buffer_size,
            learning_starts: t.learning_starts,
            batch_size: t.batch_size,
            tau: t.tau,
            gamma: t.gamma,
            train_freq: t.train_freq,
            train_freq_unit: t.train_freq_unit,
            gradient_steps: t.gradient_steps,
            exploration_noise: t.exploration_noise,
            noise_type: t.noise_type,
            actor_hidden: t.actor_hidden,
            critic_hidden: t.critic_hidden,
            exploration_bonus: t.exploration_bonus,
            intrinsic_coef: t.intrinsic_coef,
            intrinsic_anneal_steps: t.intrinsic_anneal_steps,
            rnd_output_dim: t.rnd_output_dim,
            rnd_hidden_sizes: t.rnd_hidden_sizes,
            rnd_learning_rate: t.rnd_learning_rate,
            count_bits: t.count_bits,
            frozen_layers: Vec::new(),
        }
    }
}

impl DdpgConfig {
    /// The equivalent TD3 settings: one critic, no smoothing, no delay.
    pub fn to_td3(&self) -> Td3Config {
        Td3Config {
            total_steps: self.total_steps,
            learning_rate: self.learning_rate,
            buffer_size: self.buffer_size,
            learning_starts: self.learning_starts,
            batch_size: self.batch_size,
            tau: self.tau,
            gamma: self.gamma,
            train_freq: self.train_freq,
            train_freq_unit: self.train_freq_unit,
            gradient_steps: self.gradient_steps,
            policy_delay: 1,
            target_policy_noise: 0.0,
            target_noise_clip: 0.0,
            exploration_noise: self.exploration_noise,
            noise_type: self.noise_type,
            n_critics: 1,
            actor_hidden: self.actor_hidden.clone(),
            critic_hidden: self.critic_hidden.clone(),
            exploration_bonus: self.exploration_bonus,
            intrinsic_coef: self.intrinsic_coef,
            intrinsic_anneal_steps: self.intrinsic_anneal_steps,
            rnd_output_dim: self.rnd_output_dim,
            rnd_hidden_sizes: self.rnd_hidden_sizes.clone(),
            rnd_learning_rate: self.rnd_learning_rate,
            count_bits: self.count_bits,
            frozen_layers: self.frozen_layers.clone(),
        }
    }
}

impl AlgoConfig for DdpgConfig {
    fn validate(&self) -> std::result::Result<(), String> {
        validate_common(&self.to_td3())
    }
}

/// A DDPG agent.
pub struct Ddpg {
    config: DdpgConfig,
    inner: Td3,
}

impl Ddpg {
    /// A DDPG agent for `env` (a bounded `Box` action space), seeded by `seed`.
    pub fn new(config: DdpgConfig, env: Box<dyn Env>, seed: u64) -> Result<Self> {
        let toml = config_to_toml(&config)?;
        let inner = Td3::build(config.to_td3(), env, seed, "ddpg", toml)?;
        Ok(Self { config, inner })
    }

    /// Loads an agent saved by [`Agent::save`] from checkpoint folder `dir`, for `env`.
    pub fn load(dir: &Path, env: Box<dyn Env>) -> Result<Self> {
        let (config, seed) = off_policy::checkpoint_config::<DdpgConfig>(dir, "ddpg")?;
        let mut agent = Self::new(config, env, seed)?;
        agent.inner.restore(dir)?;
        Ok(agent)
    }

    /// [`Ddpg::new`] with the env from a factory (the registry's signature).
    pub fn from_factory(config: DdpgConfig, env_fn: &crate::common::EnvFn, seed: u64) -> Result<Self> {
        Self::new(config, env_fn()?, seed)
    }

    /// [`Ddpg::load`] with the env from a factory (the registry's signature).
    pub fn load_from_factory(dir: &Path, env_fn: &crate::common::EnvFn) -> Result<Self> {
        Self::load(dir, env_fn()?)
    }

    /// The config.
    pub fn config(&self) -> &DdpgConfig {
        &self.config
    }

    /// The underlying actor-critic (a single-critic, undelayed [`Td3`]).
    pub fn inner(&self) -> &Td3 {
        &self.inner
    }
}

impl Agent for Ddpg {
    fn algo_name(&self) -> &'static str {
        "ddpg"
    }

    fn act(&mut self, obs: &[f32], deterministic: bool) -> Result<Action> {
        self.inner.act(obs, deterministic)
    }

    fn learn(&mut self, total_steps: u64, ctx: &mut TrainContext) -> Result<()> {
        self.inner.learn(total_steps, ctx)
    }

    fn save(&self, dir: &Path) -> Result<()> {
        self.inner.save(dir)
    }

    fn save_resume_state(&self, out: &mut SnapshotWriter) -> Result<()> {
        self.inner.save_resume_state(out)
    }

    fn load_resume_state(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        self.inner.load_resume_state(input)
    }
}
