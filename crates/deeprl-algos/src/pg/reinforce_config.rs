//! REINFORCE's hyperparameters and its baselines (notes §4.3.1), with the exploration-bonus
//! keys (notes §17.2) that add an intrinsic return to its advantages, as A2C's and PPO's do.

use deeprl_nn::Activation;
use serde::{Deserialize, Serialize};

use crate::harness::config::AlgoConfig;
use crate::nets::bonus::{BonusSettings, ExplorationBonus};

/// What is subtracted from the step weights (§4.3.1).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Baseline {
    /// No baseline.
    None,
    /// The mean weight of the batch (eq. 21).
    Mean,
    /// A learned state value V(s), fitted by regression on the rewards-to-go.
    Value,
}

/// REINFORCE hyperparameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ReinforceConfig {
    /// Training budget in environment steps when the command line gives none.
    pub total_steps: u64,
    /// Environments stepped together.
    pub num_envs: usize,
    /// Steps per update (all environments together), when `episodes_per_batch` is 0.
    pub steps_per_batch: usize,
    /// Whole episodes per update (0: batches of `steps_per_batch` steps).
    pub episodes_per_batch: usize,
    /// Discount factor γ (eq. 46).
    pub gamma: f64,
    /// Weight each step by its reward-to-go (eq. 19) rather than the whole episode return (eq. 16).
    pub reward_to_go: bool,
    /// Baseline: `none`, `mean` or `value`.
    pub baseline: Baseline,
    /// Normalise the advantages of each batch to mean 0, std 1.
    pub normalize_advantages: bool,
    /// Adam learning rate of the policy.
    pub learning_rate: f64,
    /// Adam learning rate of the value baseline.
    pub value_learning_rate: f64,
    /// Full-batch gradient steps of the value regression per update.
    pub value_steps: usize,
    /// Hidden layer widths of the policy and value networks.
    pub hidden_sizes: Vec<usize>,
    /// Layers training leaves as they are (`["pi.0"]`, `["vf"]`: the checkpoint's names, a whole
    /// network without the index), for fine-tuning a transferred policy (`--init-from`, §15.1).
    pub frozen_layers: Vec<String>,
    /// Hidden activation (`tanh`, `relu`, `elu`).
    pub activation: Activation,
    /// Global gradient-norm clip (0 disables).
    pub max_grad_norm: f64,
    /// Weight of the entropy bonus.
    pub entropy_coef: f64,
    /// Gradient steps per batch; beyond the first they are importance-sampled (eq. 26).
    pub policy_epochs: usize,
    /// Upper bound of the per-decision importance weights of off-policy epochs.
    pub importance_weight_clip: f64,
    /// Safety cap on the steps of one environment within a batch of whole episodes.
    pub max_batch_steps_per_env: usize,
    /// Exploration bonus added as an intrinsic return (notes §17.2): `"none"`, `"rnd"`,
    /// `"counts"` (SimHash visit counts), `"ex2"` (EX2's exemplar model) or `"density"` (a
    /// mixture density's pseudo-counts); see [`crate::nets::intrinsic_critic::IntrinsicCritic`]. The
    /// intrinsic return runs on across episodes, in batches of whole episodes too (down each
    /// environment's part of the batch).
    pub exploration_bonus: ExplorationBonus,
    /// Weight of the intrinsic advantages (with a bonus; its bonuses have unit std per batch).
    pub intrinsic_coef: f64,
    /// Weight of the extrinsic advantages (with a bonus).
    pub extrinsic_coef: f64,
    /// Discount of the (non-episodic) intrinsic return.
    pub intrinsic_gamma: f64,
    /// Passes over each batch fitting the intrinsic value and the bonus model.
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

impl Default for ReinforceConfig {
    fn default() -> Self {
        Self {
            total_steps: 200_000,
            num_envs: 8,
            steps_per_batch: 4000,
            episodes_per_batch: 0,
            gamma: 0.99,
            reward_to_go: true,
            baseline: Baseline::Value,
            normalize_advantages: true,
            learning_rate: 0.005,
            value_learning_rate: 0.005,
            value_steps: 10,
            hidden_sizes: vec![64, 64],
            frozen_layers: Vec::new(),
            activation: Activation::Tanh,
            max_grad_norm: 0.0,
            entropy_coef: 0.0,
            policy_epochs: 1,
            importance_weight_clip: 10.0,
            max_batch_steps_per_env: 100_000,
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

impl ReinforceConfig {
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

    /// Steps each environment takes per batch of `steps_per_batch` steps.
    pub fn steps_per_env(&self) -> usize {
        self.steps_per_batch.div_ceil(self.num_envs.max(1))
    }
}

impl AlgoConfig for ReinforceConfig {
    fn validate(&self) -> std::result::Result<(), String> {
        let positive = |v: f64| v.is_finite() && v > 0.0;
        if self.num_envs == 0 {
            return Err("num_envs must be at least 1".into());
        }
        if self.episodes_per_batch == 0 && self.steps_per_batch < self.num_envs {
            return Err(format!(
                "steps_per_batch ({}) must be at least num_envs ({}) (or set episodes_per_batch)",
                self.steps_per_batch, self.num_envs
            ));
        }
        if !(0.0..=1.0).contains(&self.gamma) {
            return Err(format!("gamma must be in [0, 1], got {}", self.gamma));
        }
        if !positive(self.learning_rate) || !positive(self.value_learning_rate) {
            return Err("learning_rate and value_learning_rate must be positive".into());
        }
        if !(self.max_grad_norm.is_finite() && self.max_grad_norm >= 0.0) {
            return Err(format!("max_grad_norm must be >= 0 (0 disables clipping), got {}", self.max_grad_norm));
        }
        if !self.entropy_coef.is_finite() {
            return Err("entropy_coef must be finite".into());
        }
        if self.policy_epochs == 0 {
            return Err("policy_epochs must be at least 1".into());
        }
        if !(self.importance_weight_clip.is_finite() && self.importance_weight_clip >= 1.0) {
            return Err(format!("importance_weight_clip must be >= 1, got {}", self.importance_weight_clip));
        }
        if self.baseline == Baseline::Value && self.value_steps == 0 {
            return Err("baseline = \"value\" needs value_steps >= 1".into());
        }
        if self.hidden_sizes.contains(&0) {
            return Err(format!("hidden_sizes must be positive, got {:?}", self.hidden_sizes));
        }
        if self.max_batch_steps_per_env == 0 {
            return Err("max_batch_steps_per_env must be at least 1".into());
        }
        if self.exploration_bonus != ExplorationBonus::None && self.intrinsic_epochs == 0 {
            return Err("intrinsic_epochs must be at least 1 with an exploration bonus".into());
        }
        self.bonus_settings().validate()
    }
}
