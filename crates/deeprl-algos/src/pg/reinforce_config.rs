//! REINFORCE's hyperparameters and its baselines (notes §4.3.1).

use deeprl_nn::Activation;
use serde::{Deserialize, Serialize};

use crate::harness::config::AlgoConfig;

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
        }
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
        Ok(())
    }
}
