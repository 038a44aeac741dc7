//! A2C's configuration (defaults: SB3's A2C), with the exploration-bonus keys (notes §17.2)
//! that add an intrinsic return to its advantages, as PPO's do.

use deeprl_nn::{Activation, Schedule};
use serde::{Deserialize, Serialize};

use crate::common::schedule::{ScheduleKind, check_schedule};
use crate::harness::AlgoConfig;
use crate::nets::bonus::{BonusSettings, ExplorationBonus};

/// How A2C estimates advantages.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum A2cAdvantage {
    /// GAE(λ) (notes eq. 51–52, with `gae_lambda`).
    #[default]
    Gae,
    /// n-step returns minus the value (eq. 50, with `n_step_horizon`).
    NStep,
}

/// A2C's optimiser.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum A2cOptimizer {
    /// RMSprop with SB3's settings (α, ε).
    #[default]
    Rmsprop,
    /// Adam.
    Adam,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct A2cConfig {
    /// Step budget of `deeprl train` when `--steps` is not given.
    pub total_steps: u64,
    /// Number of synchronous environments.
    pub n_envs: usize,
    /// Steps per environment per update.
    pub n_steps: usize,
    /// Discount γ.
    pub gamma: f64,
    /// `"gae"` (eq. 51–52, with `gae_lambda`) or `"n_step"` (eq. 50, with `n_step_horizon`).
    pub advantage: A2cAdvantage,
    /// GAE λ (1.0: bootstrapped returns to the end of the rollout).
    pub gae_lambda: f64,
    /// Horizon n of the n-step advantages (at most `n_steps`).
    pub n_step_horizon: usize,
    /// Learning rate at the start of training.
    pub learning_rate: f64,
    /// `"constant"`, `"linear"` or `"cosine"` from `learning_rate` to `learning_rate_end`.
    pub learning_rate_schedule: ScheduleKind,
    /// Learning rate at the end of training (for a varying schedule).
    pub learning_rate_end: f64,
    /// `"rmsprop"` or `"adam"`.
    pub optimizer: A2cOptimizer,
    /// RMSprop smoothing α.
    pub rms_prop_alpha: f64,
    /// RMSprop (or Adam) ε.
    pub optimizer_eps: f64,
    /// Entropy coefficient c₂.
    pub ent_coef: f64,
    /// Value-loss coefficient c₁.
    pub vf_coef: f64,
    /// Global gradient-norm clip.
    pub max_grad_norm: f64,
    /// Normalise the advantages of each batch.
    pub normalize_advantage: bool,
    /// Hidden widths.
    pub hidden_sizes: Vec<usize>,
    /// Hidden activation.
    pub activation: Activation,
    /// Orthogonal initialisation.
    pub ortho_init: bool,
    /// Initial log-std of a Gaussian policy.
    pub log_std_init: f64,
    /// Share one trunk between actor and critic (notes §5.4).
    pub shared_trunk: bool,
    /// Normalise observations with running statistics (saved in checkpoints).
    pub normalize_obs: bool,
    /// Scale rewards by the running std of the discounted return.
    pub normalize_reward: bool,
    /// Bound of normalised observations.
    pub clip_obs: f64,
    /// Bound of normalised rewards.
    pub clip_reward: f64,
    /// Layers that training leaves as they are (`["pi.0", "vf.0"]`, or a whole network `"pi"`):
    /// fine-tuning only the rest of a transferred policy (`--init-from`, notes §15.1).
    pub frozen_layers: Vec<String>,
    /// Exploration bonus added as an intrinsic return (notes §17.2): `"none"`, `"rnd"`,
    /// `"counts"` (SimHash visit counts), `"ex2"` (EX2's exemplar model) or `"density"` (a mixture density's pseudo-counts); see [`crate::nets::intrinsic_critic::IntrinsicCritic`].
    pub exploration_bonus: ExplorationBonus,
    /// Weight of the intrinsic advantages (with a bonus; its bonuses have unit std per rollout).
    pub intrinsic_coef: f64,
    /// Weight of the extrinsic advantages (with a bonus).
    pub extrinsic_coef: f64,
    /// Discount of the (non-episodic) intrinsic return.
    pub intrinsic_gamma: f64,
    /// Passes over each rollout fitting the intrinsic value and RND's predictor.
    pub intrinsic_epochs: usize,
    /// Output width of RND's target and predictor networks.
    pub rnd_output_dim: usize,
    /// Hidden widths of RND's networks and the intrinsic value network.
    pub rnd_hidden_sizes: Vec<usize>,
    /// Adam learning rate of RND's predictor and the intrinsic value network.
    pub rnd_learning_rate: f64,
    /// Bits of the SimHash code the `"counts"` bonus counts.
    pub count_bits: usize,
}

impl Default for A2cConfig {
    fn default() -> Self {
        Self {
            total_steps: 100_000,
            n_envs: 8,
            n_steps: 5,
            gamma: 0.99,
            advantage: A2cAdvantage::Gae,
            gae_lambda: 1.0,
            n_step_horizon: 5,
            learning_rate: 7e-4,
            learning_rate_schedule: ScheduleKind::Constant,
            learning_rate_end: 0.0,
            optimizer: A2cOptimizer::Rmsprop,
            rms_prop_alpha: 0.99,
            optimizer_eps: 1e-5,
            ent_coef: 0.0,
            vf_coef: 0.5,
            max_grad_norm: 0.5,
            normalize_advantage: false,
            hidden_sizes: vec![64, 64],
            activation: Activation::Tanh,
            ortho_init: true,
            log_std_init: 0.0,
            shared_trunk: false,
            normalize_obs: false,
            normalize_reward: false,
            clip_obs: 10.0,
            clip_reward: 10.0,
            frozen_layers: Vec::new(),
            exploration_bonus: ExplorationBonus::None,
            intrinsic_coef: 0.1,
            extrinsic_coef: 2.0,
            intrinsic_gamma: 0.99,
            intrinsic_epochs: 1,
            rnd_output_dim: 64,
            rnd_hidden_sizes: vec![64, 64],
            rnd_learning_rate: 1e-3,
            count_bits: 16,
        }
    }
}

impl A2cConfig {
    /// The learning-rate schedule.
    pub fn lr_schedule(&self) -> Schedule {
        self.learning_rate_schedule.schedule(self.learning_rate, self.learning_rate_end)
    }

    /// The exploration-bonus keys.
    pub fn bonus_settings(&self) -> BonusSettings<'_> {
        BonusSettings {
            kind: self.exploration_bonus,
            intrinsic_coef: self.intrinsic_coef,
            extrinsic_coef: self.extrinsic_coef,
            gamma: self.intrinsic_gamma,
            output_dim: self.rnd_output_dim,
            hidden: &self.rnd_hidden_sizes,
            learning_rate: self.rnd_learning_rate,
            count_bits: self.count_bits,
        }
    }
}

impl AlgoConfig for A2cConfig {
    fn validate(&self) -> std::result::Result<(), String> {
        if self.n_envs == 0 || self.n_steps == 0 {
            return Err("n_envs and n_steps must be at least 1".into());
        }
        if !(0.0..=1.0).contains(&self.gamma) || !(0.0..=1.0).contains(&self.gae_lambda) {
            return Err(format!("gamma {} and gae_lambda {} must lie in [0, 1]", self.gamma, self.gae_lambda));
        }
        if self.n_step_horizon == 0 || self.n_step_horizon > self.n_steps {
            return Err(format!("n_step_horizon {} must be in 1..={} (n_steps)", self.n_step_horizon, self.n_steps));
        }
        check_schedule("learning_rate", self.learning_rate, self.learning_rate_end)?;
        if !(0.0..1.0).contains(&self.rms_prop_alpha) {
            return Err(format!("rms_prop_alpha {} must lie in [0, 1)", self.rms_prop_alpha));
        }
        for (name, v) in [("optimizer_eps", self.optimizer_eps), ("ent_coef", self.ent_coef), ("vf_coef", self.vf_coef)]
        {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("{name} must be finite and >= 0, got {v}"));
            }
        }
        if !(self.max_grad_norm.is_finite() && self.max_grad_norm > 0.0) {
            return Err(format!("max_grad_norm must be positive, got {}", self.max_grad_norm));
        }
        if self.hidden_sizes.contains(&0) || (self.shared_trunk && self.hidden_sizes.is_empty()) {
            return Err(format!(
                "hidden_sizes {:?} must be positive (and non-empty with shared_trunk)",
                self.hidden_sizes
            ));
        }
        if !(self.clip_obs > 0.0 && self.clip_reward > 0.0) {
            return Err("clip_obs and clip_reward must be positive".into());
        }
        if self.exploration_bonus != ExplorationBonus::None && self.intrinsic_epochs == 0 {
            return Err("intrinsic_epochs must be at least 1 with an exploration bonus".into());
        }
        self.bonus_settings().validate()
    }
}
