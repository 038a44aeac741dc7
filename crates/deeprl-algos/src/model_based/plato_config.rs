//! Settings of PLATO ([`super::plato`]).

use serde::{Deserialize, Serialize};

use crate::harness::config::AlgoConfig;

/// Hyperparameters of [`Plato`](super::plato::Plato); the defaults learn Pendulum-v1's swing-up
/// in 4,000 steps (BENCHMARKS.md, `deeprl bench model-based`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlatoConfig {
    /// Step budget when the command line gives none.
    pub total_steps: u64,
    /// Planning horizon of both MPC teachers (iLQR on the environment's own dynamics).
    pub mpc_horizon: usize,
    /// iLQR iterations per step (the first step of an episode solves with 20 times as many).
    pub mpc_iterations: usize,
    /// Random restarts of an episode's first solve.
    pub restarts: usize,
    /// `λ`: the adaptive teacher's weight on `½ ‖u − π_θ(o(x))‖²` along its plan (the KL to a
    /// Gaussian learner of unit covariance).
    pub kl_weight: f64,
    /// Standard deviation of the Gaussian noise on the executed actions (the adaptive
    /// teacher's covariance).
    pub exploration_std: f64,
    /// Environment steps between policy fits on all the labels so far.
    pub fit_every: u64,
    /// Hidden widths of the policy.
    pub policy_hidden: Vec<usize>,
    /// Adam learning rate of the policy.
    pub learning_rate: f64,
    /// Passes over the aggregated labels per fit.
    pub epochs: usize,
    /// Regression minibatch.
    pub batch_size: usize,
    /// Policy layers the regression leaves as they are (`["policy.0"]`, or the whole
    /// `"policy"`), for fine-tuning a transferred policy (`--init-from`, notes §15.1).
    pub frozen_layers: Vec<String>,
}

impl Default for PlatoConfig {
    fn default() -> Self {
        Self {
            total_steps: 4_000,
            mpc_horizon: 40,
            mpc_iterations: 5,
            restarts: 4,
            kl_weight: 1.0,
            exploration_std: 0.1,
            fit_every: 200,
            policy_hidden: vec![64, 64],
            learning_rate: 1e-3,
            epochs: 10,
            batch_size: 64,
            frozen_layers: Vec::new(),
        }
    }
}

impl AlgoConfig for PlatoConfig {
    fn validate(&self) -> std::result::Result<(), String> {
        for (name, v) in [
            ("mpc_horizon", self.mpc_horizon),
            ("mpc_iterations", self.mpc_iterations),
            ("fit_every", self.fit_every as usize),
            ("epochs", self.epochs),
            ("batch_size", self.batch_size),
        ] {
            if v == 0 {
                return Err(format!("{name} must be at least 1"));
            }
        }
        if !(self.learning_rate.is_finite() && self.learning_rate > 0.0) {
            return Err(format!("learning_rate must be finite and > 0, got {}", self.learning_rate));
        }
        for (name, v) in [("kl_weight", self.kl_weight), ("exploration_std", self.exploration_std)] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("{name} must be finite and ≥ 0, got {v}"));
            }
        }
        if self.policy_hidden.contains(&0) {
            return Err("policy_hidden widths must be at least 1".into());
        }
        Ok(())
    }
}
