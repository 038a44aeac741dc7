//! The settings of RL² ([`super::rl2`]), with their defaults and checks. A task is a random
//! finite MDP of `states × actions` (each `P(· | s, a)` from a flat Dirichlet, Bernoulli rewards
//! with means from U(0, 1)) and a trial is `episodes` episodes of `episode_steps` steps of one;
//! with one state and one-step episodes it is a Bernoulli bandit of `actions` arms pulled
//! `episodes` times ([`Rl2Config::bandit`], the default).

use serde::{Deserialize, Serialize};

use std::path::Path;

use crate::harness::config::config_to_toml;
use crate::harness::{AlgoConfig, HarnessError, Result, load_config};

/// Settings of [`super::rl2::meta_train`].
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Rl2Config {
    /// States of every task (1: a bandit).
    pub states: usize,
    /// Actions of every task (a bandit's arms).
    pub actions: usize,
    /// Steps per episode (1: a bandit's pulls).
    pub episode_steps: usize,
    /// Episodes per trial (a bandit's pulls): the horizon the policy learns to explore within.
    pub episodes: usize,
    /// Width of the GRU's hidden state.
    pub hidden_size: usize,
    /// Trials (fresh tasks) per PPO iteration.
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
    /// Fresh tasks of the final evaluation.
    pub eval_trials: usize,
}

impl Default for Rl2Config {
    fn default() -> Self {
        Self::bandit()
    }
}

impl Rl2Config {
    /// The settings of the `bandit` or `mdp` family: its preset, then `file`, then `overrides`
    /// (`key=value`), as `deeprl meta bandit|mdp --config --set` reads them.
    pub fn load(mdp: bool, file: Option<&Path>, overrides: &[String]) -> Result<Self> {
        let base = if mdp { Self::tabular_mdp() } else { Self::bandit() };
        let preset: toml::Table = toml::from_str(&config_to_toml(&base)?)
            .map_err(|e| HarnessError::InvalidArgument(format!("RL²'s preset: {e}")))?;
        load_config(Some(&preset), file, overrides)
    }

    /// 5-armed Bernoulli bandits, 10 pulls a trial (Duan et al. 2016's smallest bandit setting).
    pub fn bandit() -> Self {
        Self {
            states: 1,
            actions: 5,
            episode_steps: 1,
            episodes: 10,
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

    /// Random MDPs of 3 states and 2 actions, 10 episodes of 3 steps a trial.
    pub fn tabular_mdp() -> Self {
        Self {
            states: 3,
            actions: 2,
            episode_steps: 3,
            episodes: 10,
            trials_per_batch: 128,
            iterations: 500,
            eval_trials: 1000,
            ..Self::bandit()
        }
    }

    /// One state and one-step episodes: a bandit.
    pub fn is_bandit(&self) -> bool {
        self.states == 1 && self.episode_steps == 1
    }

    /// Steps of a whole trial.
    pub fn trial_steps(&self) -> usize {
        self.episodes * self.episode_steps
    }
}

impl AlgoConfig for Rl2Config {
    fn validate(&self) -> std::result::Result<(), String> {
        if self.actions < 2 {
            return Err(format!("actions must be at least 2, got {}", self.actions));
        }
        if self.states.saturating_mul(self.states).saturating_mul(self.actions) > 1 << 24 {
            return Err(format!(
                "states² × actions = {}² × {} transition probabilities per task is more than RL²'s tabular tasks hold (2^24)",
                self.states, self.actions
            ));
        }
        for (name, v) in [
            ("states", self.states),
            ("episode_steps", self.episode_steps),
            ("episodes", self.episodes),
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
