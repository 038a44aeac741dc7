//! The settings of RL² ([`super::rl2`]), with their defaults and checks.

use serde::{Deserialize, Serialize};

use crate::harness::AlgoConfig;

/// Settings of [`super::rl2::meta_train_bandits`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Rl2Config {
    /// Arms K of every bandit.
    pub arms: usize,
    /// Pulls per trial (the horizon the policy learns to explore within).
    pub pulls: usize,
    /// Width of the GRU's hidden state.
    pub hidden_size: usize,
    /// Trials (fresh bandits) per PPO iteration.
    pub trials_per_batch: usize,
    /// PPO iterations.
    pub iterations: usize,
    /// Adam's step size.
    pub learning_rate: f64,
    /// Discount within a trial.
    pub gamma: f64,
    /// GAE's λ.
    pub gae_lambda: f64,
    /// PPO's ε.
    pub clip_range: f64,
    /// Passes over each batch.
    pub n_epochs: usize,
    /// Minibatches (of whole trials) per pass.
    pub n_minibatches: usize,
    /// c_v.
    pub vf_coef: f64,
    /// c_H.
    pub ent_coef: f64,
    /// Global gradient-norm limit.
    pub max_grad_norm: f64,
    /// Fresh bandits of the final evaluation.
    pub eval_trials: usize,
}

impl Default for Rl2Config {
    fn default() -> Self {
        Self {
            arms: 5,
            pulls: 10,
            hidden_size: 64,
            trials_per_batch: 256,
            iterations: 300,
            learning_rate: 3e-3,
            gamma: 1.0,
            gae_lambda: 0.3,
            clip_range: 0.2,
            n_epochs: 4,
            n_minibatches: 4,
            vf_coef: 0.5,
            ent_coef: 0.01,
            max_grad_norm: 0.5,
            eval_trials: 2000,
        }
    }
}

impl AlgoConfig for Rl2Config {
    fn validate(&self) -> std::result::Result<(), String> {
        if self.arms < 2 {
            return Err(format!("arms must be at least 2, got {}", self.arms));
        }
        for (name, v) in [
            ("pulls", self.pulls),
            ("hidden_size", self.hidden_size),
            ("n_epochs", self.n_epochs),
            ("n_minibatches", self.n_minibatches),
            ("eval_trials", self.eval_trials),
        ] {
            if v == 0 {
                return Err(format!("{name} must be at least 1"));
            }
        }
        if self.trials_per_batch < 2 * self.n_minibatches {
            return Err(format!(
                "trials_per_batch ({}) must hold at least two trials per minibatch (n_minibatches = {})",
                self.trials_per_batch, self.n_minibatches
            ));
        }
        for (name, v) in [("learning_rate", self.learning_rate), ("clip_range", self.clip_range)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("{name} must be a positive number, got {v}"));
            }
        }
        if !(self.max_grad_norm.is_finite() && self.max_grad_norm > 0.0) {
            return Err(format!("max_grad_norm must be a positive number, got {}", self.max_grad_norm));
        }
        for (name, v) in [("gamma", self.gamma), ("gae_lambda", self.gae_lambda)] {
            if !(0.0..=1.0).contains(&v) {
                return Err(format!("{name} must be in [0, 1], got {v}"));
            }
        }
        for (name, v) in [("vf_coef", self.vf_coef), ("ent_coef", self.ent_coef)] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("{name} must be a number ≥ 0, got {v}"));
            }
        }
        Ok(())
    }
}
