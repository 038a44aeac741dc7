//! PlaNet's hyperparameters ([`super::planet`]).

use serde::{Deserialize, Serialize};

use crate::harness::config::AlgoConfig;
use crate::nets::rssm::RssmSpec;

/// PlaNet hyperparameters; the defaults are sized for 32×32 grey frames on two CPU cores
/// (BENCHMARKS.md, "Model-based RL from pixels").
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PlanetConfig {
    /// Environment-step budget when the command line gives none.
    pub total_steps: u64,
    /// Episodes of uniform random actions before the first model update.
    pub seed_episodes: usize,
    /// Environment steps each chosen action is held for (the model sees every `action_repeat`-th
    /// frame and the summed reward).
    pub action_repeat: usize,
    /// Gradient steps on the model after each collected episode.
    pub updates_per_episode: usize,
    /// Sequences per gradient step.
    pub batch_size: usize,
    /// Steps (decisions) per training sequence.
    pub sequence_length: usize,
    /// Adam learning rate.
    pub learning_rate: f64,
    /// Gradient-norm clip (0: none).
    pub max_grad_norm: f64,
    /// Nats of KL per step the ELBO does not charge (PlaNet's free nats).
    pub free_nats: f64,
    /// Weight of the reward's log-likelihood in the ELBO (rewards whose useful differences are
    /// small against their unit-variance Gaussian, like distances of a few tenths, need more).
    pub reward_weight: f64,
    /// Width of the deterministic state.
    pub deter_size: usize,
    /// Width of the stochastic state.
    pub stoch_size: usize,
    /// Hidden width of the model's networks.
    pub hidden_size: usize,
    /// Width of the observation embedding.
    pub embed_size: usize,
    /// Lower bound on the latent standard deviations.
    pub min_std: f32,
    /// Planning horizon (decisions).
    pub horizon: usize,
    /// CEM candidates per iteration.
    pub population: usize,
    /// Fraction of the candidates kept as elites.
    pub elite_fraction: f64,
    /// CEM iterations per decision.
    pub cem_iterations: usize,
    /// Weight of the elites' fit in CEM's update.
    pub cem_smoothing: f64,
    /// CEM's initial standard deviation, as a fraction of each action's half range.
    pub cem_initial_std: f64,
    /// Gaussian noise added to the planned action while collecting data (fraction of the half
    /// range), then clipped.
    pub exploration_noise: f64,
}

impl Default for PlanetConfig {
    fn default() -> Self {
        Self {
            total_steps: 20_000,
            seed_episodes: 5,
            action_repeat: 2,
            updates_per_episode: 100,
            batch_size: 16,
            sequence_length: 32,
            learning_rate: 1e-3,
            max_grad_norm: 100.0,
            free_nats: 3.0,
            reward_weight: 1.0,
            deter_size: 64,
            stoch_size: 16,
            hidden_size: 128,
            embed_size: 64,
            min_std: 0.1,
            horizon: 12,
            population: 200,
            elite_fraction: 0.1,
            cem_iterations: 6,
            cem_smoothing: 1.0,
            cem_initial_std: 1.0,
            exploration_noise: 0.3,
        }
    }
}

impl AlgoConfig for PlanetConfig {
    fn validate(&self) -> std::result::Result<(), String> {
        for (name, v) in [
            ("action_repeat", self.action_repeat),
            ("batch_size", self.batch_size),
            ("sequence_length", self.sequence_length),
            ("deter_size", self.deter_size),
            ("stoch_size", self.stoch_size),
            ("hidden_size", self.hidden_size),
            ("embed_size", self.embed_size),
            ("horizon", self.horizon),
            ("population", self.population),
            ("cem_iterations", self.cem_iterations),
        ] {
            if v == 0 {
                return Err(format!("{name} must be at least 1"));
            }
        }
        if self.sequence_length < 2 {
            return Err(format!(
                "sequence_length must be at least 2 (a reward is read from the state after its action), got {}",
                self.sequence_length
            ));
        }
        for (name, v) in [("learning_rate", self.learning_rate), ("cem_initial_std", self.cem_initial_std)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("{name} must be finite and > 0, got {v}"));
            }
        }
        for (name, v) in [
            ("max_grad_norm", self.max_grad_norm),
            ("free_nats", self.free_nats),
            ("reward_weight", self.reward_weight),
            ("exploration_noise", self.exploration_noise),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("{name} must be finite and >= 0, got {v}"));
            }
        }
        for (name, v) in [("elite_fraction", self.elite_fraction), ("cem_smoothing", self.cem_smoothing)] {
            if !(v > 0.0 && v <= 1.0) {
                return Err(format!("{name} must lie in (0, 1], got {v}"));
            }
        }
        if !(self.min_std.is_finite() && self.min_std > 0.0) {
            return Err(format!("min_std must be finite and > 0, got {}", self.min_std));
        }
        Ok(())
    }
}

impl PlanetConfig {
    /// The latent model's shape for observations of `obs_dim` and actions of `act_dim` values.
    pub fn rssm_spec(&self, obs_dim: usize, act_dim: usize) -> RssmSpec {
        RssmSpec {
            obs_dim,
            act_dim,
            deter: self.deter_size,
            stoch: self.stoch_size,
            hidden: self.hidden_size,
            embed: self.embed_size,
            min_std: self.min_std,
        }
    }
}
