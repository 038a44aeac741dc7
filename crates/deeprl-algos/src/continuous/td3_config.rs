//! TD3's hyperparameters and the checks DDPG shares (the algorithm is in
//! [`crate::continuous::td3`]).

use serde::{Deserialize, Serialize};

use super::noise::NoiseType;
use crate::harness::config::AlgoConfig;
use crate::nets::bonus::{BonusSettings, ExplorationBonus};
use crate::off_policy::OffPolicySettings;
use crate::off_policy::collect::{TrainFreqUnit, TrainSchedule};

/// TD3's hyperparameters (SB3's names and defaults where SB3 has them).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Td3Config {
    /// Step budget when the command line gives none (RL-Zoo's `n_timesteps`).
    pub total_steps: u64,
    /// Adam learning rate of the actor and the critics.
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
    /// Critic updates per actor (and target) update.
    pub policy_delay: u64,
    /// Standard deviation of the target policy smoothing noise (unit-box actions).
    pub target_policy_noise: f64,
    /// The smoothing noise is clipped to ±this.
    pub target_noise_clip: f64,
    /// Scale σ of the exploration noise added to μ(s) (unit-box actions): the standard
    /// deviation of the Gaussian, or the Ornstein–Uhlenbeck process's σ.
    pub exploration_noise: f64,
    /// `"normal"` (independent Gaussian draws) or `"ornstein_uhlenbeck"` (temporally
    /// correlated, θ = 0.15, dt = 0.01, reset at each episode's start; RL-Zoo's `noise_type`).
    pub noise_type: NoiseType,
    /// Number of critics: 2 (clipped double Q) or 1 (DDPG's single critic).
    pub n_critics: usize,
    /// Hidden widths of the actor.
    pub actor_hidden: Vec<usize>,
    /// Hidden widths of each critic.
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
    /// Layers training leaves as they are (`["actor.0", "critic0"]`: the checkpoint's network
    /// names, a whole network without the index), for fine-tuning a transferred policy.
    pub frozen_layers: Vec<String>,
}

impl Default for Td3Config {
    fn default() -> Self {
        Self {
            total_steps: 100_000,
            learning_rate: 1e-3,
            buffer_size: 1_000_000,
            learning_starts: 100,
            batch_size: 256,
            tau: 0.005,
            gamma: 0.99,
            train_freq: 1,
            train_freq_unit: TrainFreqUnit::Step,
            gradient_steps: 1,
            policy_delay: 2,
            target_policy_noise: 0.2,
            target_noise_clip: 0.5,
            exploration_noise: 0.1,
            noise_type: NoiseType::Normal,
            n_critics: 2,
            actor_hidden: vec![400, 300],
            critic_hidden: vec![400, 300],
            exploration_bonus: ExplorationBonus::None,
            intrinsic_coef: 0.1,
            intrinsic_anneal_steps: 0,
            rnd_output_dim: 64,
            rnd_hidden_sizes: vec![64, 64],
            rnd_learning_rate: 1e-3,
            count_bits: 16,
            frozen_layers: Vec::new(),
        }
    }
}

impl Td3Config {
    /// The exploration-bonus keys (a replay bonus has no extrinsic weight or intrinsic discount).
    pub fn bonus_settings(&self) -> BonusSettings<'_> {
        BonusSettings::replay(self.exploration_bonus, self.intrinsic_coef, &self.rnd_hidden_sizes).with_rnd(
            self.rnd_output_dim,
            self.rnd_learning_rate,
            self.count_bits,
        )
    }

    /// The keys every off-policy agent shares.
    pub(crate) fn settings(&self) -> OffPolicySettings<'_> {
        OffPolicySettings {
            learning_rate: self.learning_rate,
            buffer_size: self.buffer_size,
            batch_size: self.batch_size,
            learning_starts: self.learning_starts,
            tau: self.tau,
            gamma: self.gamma,
            schedule: TrainSchedule {
                every: self.train_freq,
                unit: self.train_freq_unit,
                gradient_steps: self.gradient_steps,
            },
            actor_hidden: &self.actor_hidden,
            critic_hidden: &self.critic_hidden,
        }
    }
}

impl AlgoConfig for Td3Config {
    fn validate(&self) -> std::result::Result<(), String> {
        validate_common(self)?;
        if !(1..=2).contains(&self.n_critics) {
            return Err(format!("n_critics must be 1 or 2, got {}", self.n_critics));
        }
        if self.policy_delay == 0 {
            return Err("policy_delay must be at least 1".into());
        }
        for (key, v) in
            [("target_policy_noise", self.target_policy_noise), ("target_noise_clip", self.target_noise_clip)]
        {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("{key} must be finite and >= 0, got {v}"));
            }
        }
        Ok(())
    }
}

/// The checks TD3 and DDPG share.
pub(crate) fn validate_common(c: &Td3Config) -> std::result::Result<(), String> {
    if !(c.exploration_noise.is_finite() && c.exploration_noise >= 0.0) {
        return Err(format!("exploration_noise must be finite and >= 0, got {}", c.exploration_noise));
    }
    c.settings().validate()?;
    c.bonus_settings().validate()
}
