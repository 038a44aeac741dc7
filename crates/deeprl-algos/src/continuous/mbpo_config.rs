//! MBPO's hyperparameters and their checks (the algorithm is in [`crate::continuous::mbpo`]).

use serde::{Deserialize, Serialize};

use crate::continuous::sac_config::SacConfig;
use crate::harness::config::AlgoConfig;

/// MBPO's hyperparameters: SAC's (the model-free learner) and the model's and rollouts'
/// (MBPO's names where the paper's code has them). The defaults reach −200 on Pendulum-v1
/// within 5,000 real steps (BENCHMARKS.md, `deeprl bench mbpo`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MbpoConfig {
    /// Step budget when the command line gives none.
    pub total_steps: u64,
    /// Real steps of uniform random actions before the first model fit.
    pub learning_starts: u64,
    /// Capacity of the real replay buffer `D_env`.
    pub buffer_size: usize,
    /// SAC minibatch size.
    pub batch_size: usize,
    /// Adam learning rate of the actor, critics and temperature.
    pub learning_rate: f64,
    /// Polyak coefficient of the target critics.
    pub tau: f64,
    /// Discount factor.
    pub gamma: f64,
    /// SAC updates per real step (MBPO's G; the model data let it be well above 1).
    pub gradient_steps: u64,
    /// Hidden widths of the actor.
    pub actor_hidden: Vec<usize>,
    /// Hidden widths of each critic.
    pub critic_hidden: Vec<usize>,
    /// SAC's layers that training leaves as they are (`["actor.0", "critic0"]`: the checkpoint's
    /// names), for fine-tuning a transferred policy (`--init-from`); the model trains in full.
    pub frozen_layers: Vec<String>,
    /// Initial entropy coefficient α.
    pub ent_coef_init: f64,
    /// Tune α towards the target entropy.
    pub auto_ent_coef: bool,
    /// Target entropy per action dimension.
    pub target_entropy_per_dim: f64,
    /// Ensemble members.
    pub ensemble_size: usize,
    /// Hidden widths of each member.
    pub model_hidden: Vec<usize>,
    /// Adam learning rate of the model.
    pub model_learning_rate: f64,
    /// L2 weight penalty of the model.
    pub model_weight_decay: f64,
    /// Mini-batch size of the model fit.
    pub model_batch_size: usize,
    /// Passes over `D_env` per fit (in mini-batches drawn with replacement).
    pub model_epochs: usize,
    /// Real steps between model fits (and rollout rounds).
    pub model_train_freq: u64,
    /// Bounds of the predicted log-variance (standardised units).
    pub max_logvar: f32,
    /// See `max_logvar`.
    pub min_logvar: f32,
    /// Branched rollouts per real step (MBPO's M): each round starts
    /// `rollouts_per_step × model_train_freq` of them.
    pub rollouts_per_step: usize,
    /// Branch length `k` up to `rollout_schedule_start`.
    pub rollout_length_start: usize,
    /// Branch length from `rollout_schedule_end` on (linear in between).
    pub rollout_length_end: usize,
    /// Real step where the branch length starts to grow.
    pub rollout_schedule_start: u64,
    /// Real step where it reaches `rollout_length_end`.
    pub rollout_schedule_end: u64,
    /// Rounds of rollouts `D_model` keeps.
    pub model_retain_rounds: usize,
    /// Fraction of each minibatch drawn from the real data.
    pub real_ratio: f64,
}

impl Default for MbpoConfig {
    fn default() -> Self {
        Self {
            total_steps: 5_000,
            learning_starts: 250,
            buffer_size: 1_000_000,
            batch_size: 256,
            learning_rate: 1e-3,
            tau: 0.005,
            gamma: 0.99,
            gradient_steps: 10,
            frozen_layers: Vec::new(),
            actor_hidden: vec![128, 128],
            critic_hidden: vec![128, 128],
            ent_coef_init: 1.0,
            auto_ent_coef: true,
            target_entropy_per_dim: -1.0,
            ensemble_size: 5,
            model_hidden: vec![200, 200],
            model_learning_rate: 1e-3,
            model_weight_decay: 5e-5,
            model_batch_size: 256,
            model_epochs: 5,
            model_train_freq: 250,
            max_logvar: 0.5,
            min_logvar: -10.0,
            rollouts_per_step: 400,
            rollout_length_start: 1,
            rollout_length_end: 1,
            rollout_schedule_start: 0,
            rollout_schedule_end: 0,
            model_retain_rounds: 4,
            real_ratio: 0.05,
        }
    }
}

impl MbpoConfig {
    /// The SAC learner's config: SAC's keys from this one, one training round per real step.
    pub fn sac_config(&self) -> SacConfig {
        SacConfig {
            total_steps: self.total_steps,
            learning_rate: self.learning_rate,
            buffer_size: self.buffer_size,
            learning_starts: self.learning_starts,
            batch_size: self.batch_size,
            tau: self.tau,
            gamma: self.gamma,
            gradient_steps: self.gradient_steps as i64,
            ent_coef_init: self.ent_coef_init,
            auto_ent_coef: self.auto_ent_coef,
            target_entropy_per_dim: self.target_entropy_per_dim,
            actor_hidden: self.actor_hidden.clone(),
            critic_hidden: self.critic_hidden.clone(),
            frozen_layers: self.frozen_layers.clone(),
            ..SacConfig::default()
        }
    }

    /// Capacity of `D_model`: `model_retain_rounds` rounds of the longest branches.
    pub fn model_buffer_capacity(&self) -> usize {
        let per_round = self.rollouts_per_step * self.model_train_freq as usize;
        per_round * self.rollout_length_start.max(self.rollout_length_end) * self.model_retain_rounds
    }
}

impl AlgoConfig for MbpoConfig {
    fn validate(&self) -> std::result::Result<(), String> {
        self.sac_config().validate()?;
        for (name, v) in [
            ("gradient_steps", self.gradient_steps as usize),
            ("ensemble_size", self.ensemble_size),
            ("model_batch_size", self.model_batch_size),
            ("model_epochs", self.model_epochs),
            ("model_train_freq", self.model_train_freq as usize),
            ("rollouts_per_step", self.rollouts_per_step),
            ("rollout_length_start", self.rollout_length_start),
            ("rollout_length_end", self.rollout_length_end),
            ("model_retain_rounds", self.model_retain_rounds),
        ] {
            if v == 0 {
                return Err(format!("{name} must be at least 1"));
            }
        }
        if self.model_hidden.contains(&0) {
            return Err("model_hidden widths must be at least 1".into());
        }
        if self.rollout_schedule_end < self.rollout_schedule_start {
            return Err(format!(
                "rollout_schedule_end ({}) must not come before rollout_schedule_start ({})",
                self.rollout_schedule_end, self.rollout_schedule_start
            ));
        }
        for (name, v) in
            [("model_learning_rate", self.model_learning_rate), ("model_weight_decay", self.model_weight_decay)]
        {
            if !(v.is_finite() && v >= 0.0) || (name == "model_learning_rate" && v == 0.0) {
                return Err(format!("{name} must be finite and positive (weight decay may be 0), got {v}"));
            }
        }
        if !(self.min_logvar.is_finite() && self.max_logvar.is_finite() && self.min_logvar < self.max_logvar) {
            return Err(format!("need min_logvar < max_logvar, got {} and {}", self.min_logvar, self.max_logvar));
        }
        if !(0.0..=1.0).contains(&self.real_ratio) {
            return Err(format!("real_ratio must lie in [0, 1], got {}", self.real_ratio));
        }
        Ok(())
    }
}
