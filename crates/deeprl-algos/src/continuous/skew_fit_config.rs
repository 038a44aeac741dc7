//! Skew-Fit's settings ([`crate::continuous::skew_fit`]): the goal VAE, its skewed refits, the
//! relabelling, and the SAC learner of `π(a | x, x_g)` (`--set sac.KEY=...`).

use serde::{Deserialize, Serialize};

use crate::continuous::sac_config::SacConfig;
use crate::harness::config::AlgoConfig;
use crate::nets::bonus::ExplorationBonus;

/// Skew-Fit's settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SkewFitConfig {
    /// Step budget when the command line gives none.
    pub total_steps: u64,
    /// The skew exponent α of `w = p_θ(x)^α` (§19.2: `[−1, 0)` raises the goals' entropy; 0 is
    /// plain maximum likelihood, RIG's proposer).
    pub skew_alpha: f64,
    /// Latent dimensions of the goal VAE.
    pub vae_latent: usize,
    /// Hidden widths of the VAE's encoder and decoder.
    pub vae_hidden: Vec<usize>,
    /// Adam learning rate of the VAE.
    pub vae_learning_rate: f64,
    /// Environment steps between refits of the VAE (and refills of the goal pool).
    pub vae_every: u64,
    /// VAE gradient steps per refit.
    pub vae_steps: usize,
    /// Rows of each VAE minibatch.
    pub vae_batch_size: usize,
    /// Replayed states scored by `log p_θ` and resampled at each refit.
    pub vae_candidates: usize,
    /// Importance samples per state of the `log p_θ` estimate.
    pub iw_samples: usize,
    /// Proposed goals held for the next episodes and the relabelling.
    pub goal_pool: usize,
    /// Share of each replayed minibatch relabelled with proposed goals.
    pub relabel_fraction: f64,
    /// The goal pursued on the plain environment (evaluation); the default is the U maze's
    /// goal cell.
    pub eval_goal: Vec<f32>,
    /// The SAC learner (its `total_steps` is unused; no exploration bonus: rewards are the
    /// goal distance).
    pub sac: SacConfig,
}

impl Default for SkewFitConfig {
    fn default() -> Self {
        Self {
            total_steps: 20_000,
            skew_alpha: -1.0,
            vae_latent: 2,
            vae_hidden: vec![64, 64],
            vae_learning_rate: 1e-3,
            vae_every: 1000,
            vae_steps: 100,
            vae_batch_size: 128,
            vae_candidates: 1024,
            iw_samples: 10,
            goal_pool: 256,
            relabel_fraction: 0.5,
            eval_goal: vec![1.5, 3.5],
            sac: SacConfig {
                learning_starts: 1000,
                actor_hidden: vec![64, 64],
                critic_hidden: vec![64, 64],
                ..SacConfig::default()
            },
        }
    }
}

impl AlgoConfig for SkewFitConfig {
    fn validate(&self) -> std::result::Result<(), String> {
        if !(-1.0..=0.0).contains(&self.skew_alpha) {
            return Err(format!("skew_alpha must lie in [-1, 0], got {}", self.skew_alpha));
        }
        let counts = [
            ("vae_latent", self.vae_latent as u64),
            ("vae_every", self.vae_every),
            ("vae_steps", self.vae_steps as u64),
            ("vae_batch_size", self.vae_batch_size as u64),
            ("vae_candidates", self.vae_candidates as u64),
            ("iw_samples", self.iw_samples as u64),
            ("goal_pool", self.goal_pool as u64),
        ];
        if let Some((key, _)) = counts.iter().find(|(_, v)| *v == 0) {
            return Err(format!("{key} must be at least 1"));
        }
        if self.vae_hidden.contains(&0) {
            return Err(format!("vae_hidden must be positive, got {:?}", self.vae_hidden));
        }
        if !(self.vae_learning_rate.is_finite() && self.vae_learning_rate > 0.0) {
            return Err(format!("vae_learning_rate must be > 0, got {}", self.vae_learning_rate));
        }
        if !(0.0..=1.0).contains(&self.relabel_fraction) {
            return Err(format!("relabel_fraction must lie in [0, 1], got {}", self.relabel_fraction));
        }
        if self.eval_goal.iter().any(|v| !v.is_finite()) {
            return Err(format!("eval_goal must be finite, got {:?}", self.eval_goal));
        }
        if self.sac.exploration_bonus != ExplorationBonus::None {
            return Err("sac.exploration_bonus must be \"none\": Skew-Fit's reward is the goal distance".into());
        }
        self.sac.validate().map_err(|e| format!("sac: {e}"))
    }
}
