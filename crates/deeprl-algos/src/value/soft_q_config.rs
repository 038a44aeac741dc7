//! Soft Q-learning's hyperparameters (the DQN-shaped ones default to SB3's DQN values), with
//! the exploration-bonus keys (notes §17.2) of the replay learners.

use deeprl_nn::Activation;
use serde::{Deserialize, Serialize};

use crate::harness::config::AlgoConfig;
use crate::nets::bonus::{BonusSettings, ExplorationBonus};
use crate::nets::q_loss::QLoss;

/// Soft Q-learning hyperparameters; the DQN-shaped ones default to SB3's DQN values.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SoftQConfig {
    /// Step budget when the command line gives none.
    pub total_steps: u64,
    /// Adam learning rate.
    pub learning_rate: f64,
    /// If set, the learning rate falls linearly from `learning_rate` to this value over the
    /// budget, set once per training round; unset: constant.
    pub learning_rate_end: Option<f64>,
    /// Steps summed per target (§7.4); 1: the one-step soft backup.
    pub n_steps: usize,
    /// Replay buffer capacity (transitions).
    pub buffer_size: usize,
    /// Steps of uniform random actions before training starts.
    pub learning_starts: u64,
    /// Minibatch size.
    pub batch_size: usize,
    /// Target-network Polyak coefficient: θ' ← (1 − τ) θ' + τ θ (1: a hard copy).
    pub tau: f64,
    /// Discount factor.
    pub gamma: f64,
    /// Train every this many environment steps.
    pub train_freq: u64,
    /// Gradient steps per training round; −1: one per environment step since the last round.
    pub gradient_steps: i64,
    /// Environment steps between target-network updates.
    pub target_update_interval: u64,
    /// Temperature α at the start of training.
    pub alpha_initial: f64,
    /// Temperature α after annealing (equal to `alpha_initial` for a fixed α).
    pub alpha_final: f64,
    /// Fraction of the budget over which α falls linearly from `alpha_initial` to `alpha_final`.
    pub alpha_fraction: f64,
    /// Largest global gradient L2 norm (0 disables clipping).
    pub max_grad_norm: f64,
    /// Regression loss on the soft TD error.
    pub loss: QLoss,
    /// Threshold of the Huber loss.
    pub huber_delta: f64,
    /// Hidden widths of the Q-network.
    pub hidden_sizes: Vec<usize>,
    /// Hidden activation of the Q-network.
    pub activation: Activation,
    /// Layers training leaves as they are (`["q.0"]`, or the whole network `["q"]`), for
    /// fine-tuning a transferred Q-network (`--init-from`, notes §15.1).
    pub frozen_layers: Vec<String>,
    /// Exploration bonus added to the sampled rewards (notes §17.2): `"none"`, `"rnd"`,
    /// `"counts"` (SimHash visit counts), `"ex2"` (EX2's exemplar model) or `"density"` (a mixture density's pseudo-counts); see [`crate::nets::replay_bonus`].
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
}

impl Default for SoftQConfig {
    fn default() -> Self {
        Self {
            total_steps: 100_000,
            learning_rate: 1e-4,
            learning_rate_end: None,
            n_steps: 1,
            buffer_size: 1_000_000,
            learning_starts: 100,
            batch_size: 32,
            tau: 1.0,
            gamma: 0.99,
            train_freq: 4,
            gradient_steps: 1,
            target_update_interval: 10_000,
            alpha_initial: 0.1,
            alpha_final: 0.1,
            alpha_fraction: 0.1,
            max_grad_norm: 10.0,
            loss: QLoss::Huber,
            huber_delta: 1.0,
            hidden_sizes: vec![64, 64],
            activation: Activation::Relu,
            frozen_layers: Vec::new(),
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

impl SoftQConfig {
    /// The exploration-bonus keys (a replay bonus has no extrinsic weight or intrinsic discount).
    pub fn bonus_settings(&self) -> BonusSettings<'_> {
        BonusSettings::replay(self.exploration_bonus, self.intrinsic_coef, &self.rnd_hidden_sizes).with_rnd(
            self.rnd_output_dim,
            self.rnd_learning_rate,
            self.count_bits,
        )
    }
}

impl AlgoConfig for SoftQConfig {
    fn validate(&self) -> std::result::Result<(), String> {
        if !(self.learning_rate.is_finite() && self.learning_rate > 0.0) {
            return Err(format!("learning_rate must be finite and > 0, got {}", self.learning_rate));
        }
        if let Some(end) = self.learning_rate_end
            && !(end.is_finite() && end >= 0.0)
        {
            return Err(format!("learning_rate_end must be finite and >= 0, got {end}"));
        }
        if self.buffer_size == 0 || self.batch_size == 0 || self.n_steps == 0 {
            return Err("buffer_size, batch_size and n_steps must be at least 1".into());
        }
        if self.train_freq == 0 || self.target_update_interval == 0 {
            return Err("train_freq and target_update_interval must be at least 1".into());
        }
        if self.gradient_steps == 0 || self.gradient_steps < -1 {
            return Err(format!("gradient_steps must be >= 1 or -1, got {}", self.gradient_steps));
        }
        if !(self.tau > 0.0 && self.tau <= 1.0) {
            return Err(format!("tau must lie in (0, 1], got {}", self.tau));
        }
        for (name, v) in [("gamma", self.gamma), ("alpha_fraction", self.alpha_fraction)] {
            if !(0.0..=1.0).contains(&v) {
                return Err(format!("{name} must lie in [0, 1], got {v}"));
            }
        }
        for (name, v) in [
            ("alpha_initial", self.alpha_initial),
            ("alpha_final", self.alpha_final),
            ("huber_delta", self.huber_delta),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("{name} must be finite and > 0, got {v}"));
            }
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
