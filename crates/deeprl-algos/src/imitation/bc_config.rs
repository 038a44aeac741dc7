//! Behaviour cloning's hyperparameters: the likelihood model it fits and the network that
//! reads the observations (notes §2).

use deeprl_nn::Activation;
use serde::{Deserialize, Serialize};

use crate::harness::AlgoConfig;

/// The likelihood model behaviour cloning fits.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BcLoss {
    /// Cross-entropy for `Discrete` actions, Gaussian NLL for `Box` actions.
    #[default]
    Auto,
    /// Categorical cross-entropy (`Discrete` actions).
    CrossEntropy,
    /// Negative log-likelihood of a Gaussian with state-independent log-std (`Box` actions).
    GaussianNll,
    /// Mean-squared error of the predicted mean (`Box` actions); acting returns the mean.
    Mse,
    /// Negative log-likelihood of a state-dependent mixture of Gaussians (`Box` actions).
    Mixture,
}

/// The network that reads the observations.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum BcPolicy {
    /// An MLP on the current observation (a Markovian policy).
    #[default]
    Mlp,
    /// A GRU over the episode's observations, then the MLP head on its hidden state (§2.3.1).
    Gru,
}

/// Behaviour-cloning hyperparameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BcConfig {
    /// Widths of the hidden layers.
    pub hidden_sizes: Vec<usize>,
    /// Hidden activation.
    pub activation: Activation,
    /// Likelihood model.
    pub loss: BcLoss,
    /// Number of mixture components (for `loss = "mixture"`).
    pub mixture_components: usize,
    /// Adam learning rate.
    pub learning_rate: f64,
    /// Minibatch size (drawn uniformly with replacement).
    pub batch_size: usize,
    /// Gradient updates per [`Bc::fit_config`](crate::imitation::bc::Bc::fit_config) call (and per DAgger iteration).
    pub gradient_steps: usize,
    /// Global gradient-norm clip; 0 turns clipping off.
    pub max_grad_norm: f64,
    /// Adam's L2 penalty.
    pub weight_decay: f64,
    /// Demonstrations file that [`Agent::learn`](crate::harness::Agent::learn) trains on (empty: set one with [`Bc::set_dataset`](crate::imitation::bc::Bc::set_dataset));
    /// a comma-separated list pools several experts' files (policy distillation, notes §15.2).
    pub dataset: String,
    /// `"mlp"` (the current observation) or `"gru"` (the episode so far; not with `mixture`).
    pub policy: BcPolicy,
    /// Hidden width of the GRU (`policy = "gru"`).
    pub gru_hidden_size: usize,
    /// Steps per truncated-BPTT chunk (`policy = "gru"`).
    pub sequence_length: usize,
    /// Parallel streams of episodes per GRU minibatch (`policy = "gru"`; `batch_size` is unused).
    pub sequences_per_batch: usize,
}

impl Default for BcConfig {
    fn default() -> Self {
        Self {
            hidden_sizes: vec![64, 64],
            activation: Activation::Tanh,
            loss: BcLoss::Auto,
            mixture_components: 5,
            learning_rate: 1e-3,
            batch_size: 64,
            gradient_steps: 2000,
            max_grad_norm: 0.0,
            weight_decay: 0.0,
            dataset: String::new(),
            policy: BcPolicy::Mlp,
            gru_hidden_size: 64,
            sequence_length: 32,
            sequences_per_batch: 16,
        }
    }
}

impl AlgoConfig for BcConfig {
    fn validate(&self) -> std::result::Result<(), String> {
        if self.hidden_sizes.contains(&0) {
            return Err(format!("hidden_sizes {:?}: every width must be positive", self.hidden_sizes));
        }
        if !(self.learning_rate.is_finite() && self.learning_rate > 0.0) {
            return Err(format!("learning_rate {} must be finite and > 0", self.learning_rate));
        }
        if self.batch_size == 0 {
            return Err("batch_size must be at least 1".into());
        }
        if self.mixture_components == 0 {
            return Err("mixture_components must be at least 1".into());
        }
        if !(self.max_grad_norm.is_finite() && self.max_grad_norm >= 0.0) {
            return Err(format!("max_grad_norm {} must be finite and >= 0", self.max_grad_norm));
        }
        if !(self.weight_decay.is_finite() && self.weight_decay >= 0.0) {
            return Err(format!("weight_decay {} must be finite and >= 0", self.weight_decay));
        }
        if self.policy == BcPolicy::Gru {
            if self.loss == BcLoss::Mixture {
                return Err("policy = \"gru\" does not support loss = \"mixture\"".into());
            }
            if self.gru_hidden_size == 0 || self.sequence_length == 0 || self.sequences_per_batch == 0 {
                return Err(format!(
                    "gru_hidden_size {}, sequence_length {} and sequences_per_batch {} must be positive",
                    self.gru_hidden_size, self.sequence_length, self.sequences_per_batch
                ));
            }
        }
        Ok(())
    }
}
