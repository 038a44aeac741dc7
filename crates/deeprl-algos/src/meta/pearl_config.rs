//! The settings of PEARL ([`super::pearl`]), with their defaults and checks. The defaults train
//! on 40 Navigation2D-v0 goals on the semicircle (the paper's point robot) in under a minute on
//! one core and adapt to a new goal after one episode of context.

use serde::{Deserialize, Serialize};

use crate::harness::AlgoConfig;

/// Where the tasks' goals lie.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum GoalFamily {
    /// Uniform on the upper half of the circle of radius 0.5 (the PEARL paper's point robot).
    #[default]
    Semicircle,
    /// Uniform in the unit square `[−0.5, 0.5]²` (MAML's navigation tasks).
    Square,
}

/// Settings of [`super::pearl::meta_train_pearl`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PearlConfig {
    /// The goals of the training and evaluation tasks.
    pub goals: GoalFamily,
    /// Dimension of the latent task variable z (the paper's 5; 2 here, the goals' dimension: a
    /// latent wider than the task family leaves prior samples that no task's posterior covers).
    pub latent_dim: usize,
    /// Hidden widths of the context encoder q_φ(z | c).
    pub encoder_hidden: Vec<usize>,
    /// Hidden widths of the actor π(a | s, z) and of each critic Q(s, a, z).
    pub hidden_sizes: Vec<usize>,
    /// Goals meta-training draws its data from (a fixed set, as the paper's training tasks).
    pub train_tasks: usize,
    /// Episodes collected on every training goal before the first update, z from the prior.
    pub initial_episodes: usize,
    /// Rounds of collection and updates.
    pub iterations: usize,
    /// Goals visited per round: one episode with z from the prior, one with z from the
    /// posterior given that episode.
    pub tasks_per_iteration: usize,
    /// Gradient steps per round.
    pub gradient_steps: usize,
    /// Goals per gradient step.
    pub meta_batch: usize,
    /// Transitions per goal in a gradient step's critic and actor batch.
    pub batch_size: usize,
    /// Context transitions per goal in a gradient step.
    pub context_size: usize,
    /// Context is drawn from this many of a goal's most recent transitions of prior-z episodes
    /// (the paper's encoder buffer: like the first context at test time).
    pub context_window: usize,
    /// Transitions kept per goal (oldest dropped first).
    pub buffer_size: usize,
    /// β of the KL term, summed over the meta-batch's goals (the paper's 0.1; 1 keeps the
    /// posteriors near the prior, so that a prior-z first episode behaves like some task's).
    pub kl_weight: f64,
    /// Discount.
    pub gamma: f64,
    /// Polyak rate of the target critics.
    pub tau: f64,
    /// Adam's step size for every network and log α.
    pub learning_rate: f64,
    /// Rewards are multiplied by this in the critics' targets (the paper scales them too; the
    /// navigation rewards are small against the entropy bonus).
    pub reward_scale: f64,
    /// Fresh goals of the final evaluation.
    pub eval_tasks: usize,
    /// Episodes per evaluation goal: the first with z from the prior, each later one with z
    /// from the posterior given the episodes before it.
    pub eval_episodes: usize,
}

impl Default for PearlConfig {
    fn default() -> Self {
        Self {
            goals: GoalFamily::Semicircle,
            latent_dim: 2,
            encoder_hidden: vec![64, 64],
            hidden_sizes: vec![64, 64],
            train_tasks: 40,
            initial_episodes: 2,
            iterations: 60,
            tasks_per_iteration: 5,
            gradient_steps: 100,
            meta_batch: 8,
            batch_size: 128,
            context_size: 64,
            context_window: 400,
            buffer_size: 20_000,
            kl_weight: 1.0,
            gamma: 0.9,
            tau: 0.02,
            learning_rate: 1e-3,
            reward_scale: 20.0,
            eval_tasks: 20,
            eval_episodes: 3,
        }
    }
}

impl AlgoConfig for PearlConfig {
    fn validate(&self) -> std::result::Result<(), String> {
        let counts = [
            ("latent_dim", self.latent_dim),
            ("train_tasks", self.train_tasks),
            ("initial_episodes", self.initial_episodes),
            ("tasks_per_iteration", self.tasks_per_iteration),
            ("meta_batch", self.meta_batch),
            ("batch_size", self.batch_size),
            ("context_size", self.context_size),
            ("context_window", self.context_window),
            ("buffer_size", self.buffer_size),
            ("eval_tasks", self.eval_tasks),
            ("eval_episodes", self.eval_episodes),
        ];
        for (name, v) in counts {
            if v == 0 {
                return Err(format!("{name} must be at least 1"));
            }
        }
        if self.context_window > self.buffer_size {
            return Err(format!(
                "context_window ({}) must not exceed buffer_size ({})",
                self.context_window, self.buffer_size
            ));
        }
        if self.encoder_hidden.contains(&0) || self.hidden_sizes.contains(&0) {
            return Err("encoder_hidden and hidden_sizes must all be positive".into());
        }
        for (name, v) in [("learning_rate", self.learning_rate), ("reward_scale", self.reward_scale)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("{name} must be a positive number, got {v}"));
            }
        }
        if !(self.kl_weight.is_finite() && self.kl_weight >= 0.0) {
            return Err(format!("kl_weight must be a number ≥ 0, got {}", self.kl_weight));
        }
        for (name, v) in [("gamma", self.gamma), ("tau", self.tau)] {
            if !(0.0..=1.0).contains(&v) {
                return Err(format!("{name} must be in [0, 1], got {v}"));
            }
        }
        Ok(())
    }
}
