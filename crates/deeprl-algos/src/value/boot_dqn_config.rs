//! Bootstrapped DQN's configuration (defaults: bsuite's `boot_dqn` agent).

use deeprl_nn::Activation;
use serde::{Deserialize, Serialize};

use crate::harness::config::AlgoConfig;
use crate::nets::bonus::{BonusSettings, ExplorationBonus};

/// Bootstrapped DQN hyperparameters (defaults: bsuite's `boot_dqn` agent).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BootDqnConfig {
    /// Step budget when the command line gives none.
    pub total_steps: u64,
    /// Ensemble members K.
    pub n_heads: usize,
    /// K heads on one shared torso instead of K separate networks.
    pub shared_torso: bool,
    /// Scale β of the fixed random prior networks (0: plain bootstrapped DQN).
    pub prior_scale: f64,
    /// Probability that a transition trains a given member (1: no bootstrap).
    pub mask_prob: f64,
    /// Adam learning rate.
    pub learning_rate: f64,
    /// Replay buffer capacity (transitions).
    pub buffer_size: usize,
    /// Transitions stored before the first gradient step.
    pub learning_starts: u64,
    /// Minibatch size.
    pub batch_size: usize,
    /// Discount factor.
    pub gamma: f64,
    /// Gradient steps every this many environment steps.
    pub train_freq: u64,
    /// Gradient steps between copies of the online networks into the targets.
    pub target_update_interval: u64,
    /// ε = h / (h + t) at environment step t on top of the sampled member (0: none).
    pub epsilon_halflife: f64,
    /// Largest gradient L2 norm of each network (0 disables clipping).
    pub max_grad_norm: f64,
    /// Hidden widths of each network.
    pub hidden_sizes: Vec<usize>,
    /// Hidden activation.
    pub activation: Activation,
    /// Exploration bonus added to the sampled rewards of every member (notes §17.2): `"none"`,
    /// `"rnd"`, `"counts"`, `"ex2"` or `"density"`; see [`crate::nets::replay_bonus`].
    pub exploration_bonus: ExplorationBonus,
    /// Weight `c_I` of the bonus: `r + c_I · b(s')`.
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
}

impl BootDqnConfig {
    /// The exploration-bonus keys (a replay bonus has no extrinsic weight or intrinsic discount).
    pub fn bonus_settings(&self) -> BonusSettings<'_> {
        BonusSettings::replay(self.exploration_bonus, self.intrinsic_coef, &self.rnd_hidden_sizes).with_rnd(
            self.rnd_output_dim,
            self.rnd_learning_rate,
            self.count_bits,
        )
    }
}

impl Default for BootDqnConfig {
    fn default() -> Self {
        Self {
            total_steps: 20_000,
            n_heads: 20,
            shared_torso: false,
            prior_scale: 3.0,
            mask_prob: 0.5,
            learning_rate: 1e-3,
            buffer_size: 10_000,
            learning_starts: 128,
            batch_size: 128,
            gamma: 0.99,
            train_freq: 1,
            target_update_interval: 4,
            epsilon_halflife: 10.0,
            max_grad_norm: 0.0,
            hidden_sizes: vec![50, 50],
            activation: Activation::Relu,
            exploration_bonus: ExplorationBonus::None,
            intrinsic_coef: 0.1,
            intrinsic_anneal_steps: 0,
            rnd_output_dim: 64,
            rnd_hidden_sizes: vec![64, 64],
            rnd_learning_rate: 1e-3,
            count_bits: 16,
        }
    }
}

impl AlgoConfig for BootDqnConfig {
    fn validate(&self) -> std::result::Result<(), String> {
        if !(1..=256).contains(&self.n_heads) {
            return Err(format!("n_heads must lie in 1..=256, got {}", self.n_heads));
        }
        if !(self.mask_prob > 0.0 && self.mask_prob <= 1.0) {
            return Err(format!("mask_prob must lie in (0, 1], got {}", self.mask_prob));
        }
        for (name, v) in [("prior_scale", self.prior_scale), ("epsilon_halflife", self.epsilon_halflife)] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("{name} must be finite and >= 0, got {v}"));
            }
        }
        if !(self.learning_rate.is_finite() && self.learning_rate > 0.0) {
            return Err(format!("learning_rate must be finite and > 0, got {}", self.learning_rate));
        }
        if !(0.0..=1.0).contains(&self.gamma) {
            return Err(format!("gamma must lie in [0, 1], got {}", self.gamma));
        }
        if self.buffer_size == 0 || self.batch_size == 0 || self.train_freq == 0 || self.target_update_interval == 0 {
            return Err("buffer_size, batch_size, train_freq and target_update_interval must be at least 1".into());
        }
        if !(self.max_grad_norm.is_finite() && self.max_grad_norm >= 0.0) {
            return Err(format!("max_grad_norm must be finite and >= 0 (0 disables), got {}", self.max_grad_norm));
        }
        if self.hidden_sizes.contains(&0) {
            return Err(format!("hidden_sizes must be positive, got {:?}", self.hidden_sizes));
        }
        self.bonus_settings().validate()
    }
}
