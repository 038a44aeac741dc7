//! TRPO's (and NPG's) settings ([`crate::pg::trpo`]), exploration-bonus keys included.

use deeprl_nn::Activation;
use serde::{Deserialize, Serialize};

use crate::harness::AlgoConfig;
use crate::nets::bonus::{BonusSettings, ExplorationBonus};
use crate::nets::natural_gradient::{StepOptions, StepRule};

/// TRPO's (and NPG's) hyperparameters (defaults: sb3-contrib's TRPO).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrpoConfig {
    /// Step budget when the command line gives none.
    pub total_steps: u64,
    /// `"trpo"` (line search, notes §8.5) or `"npg"` (the natural-gradient step, §8.4.2).
    pub mode: StepRule,
    /// Number of synchronous environments.
    pub n_envs: usize,
    /// Steps per environment per rollout (one policy step per rollout).
    pub n_steps: usize,
    /// Minibatch size of the critic fit.
    pub batch_size: usize,
    /// Passes of the critic fit over each rollout.
    pub n_critic_updates: usize,
    /// Discount γ.
    pub gamma: f64,
    /// GAE λ.
    pub gae_lambda: f64,
    /// Adam learning rate of the critic.
    pub learning_rate: f64,
    /// Adam ε of the critic.
    pub adam_eps: f64,
    /// The KL limit ε on mean KL(π_old ‖ π_new).
    pub max_kl: f64,
    /// Conjugate-gradient iterations.
    pub cg_iters: usize,
    /// Damping λ of the Fisher (`F + λI`).
    pub cg_damping: f64,
    /// Candidates tried by the line search.
    pub line_search_max_iter: usize,
    /// Shrink factor of each line-search candidate, in (0, 1).
    pub line_search_shrink: f64,
    /// NPG only: fixed step size α of θ + α F⁻¹g; 0 uses √(2ε / gᵀF⁻¹g).
    pub npg_learning_rate: f64,
    /// Normalise the advantages of each rollout.
    pub normalize_advantage: bool,
    /// Hidden widths of the policy and value networks.
    pub hidden_sizes: Vec<usize>,
    /// Hidden activation.
    pub activation: Activation,
    /// Orthogonal initialisation.
    pub ortho_init: bool,
    /// Initial log-std of a Gaussian policy.
    pub log_std_init: f64,
    /// Normalise observations with running statistics (saved in checkpoints).
    pub normalize_obs: bool,
    /// Scale rewards by the running std of the discounted return.
    pub normalize_reward: bool,
    /// Bound of normalised observations.
    pub clip_obs: f64,
    /// Bound of normalised rewards.
    pub clip_reward: f64,
    /// Layers that training leaves as they are (`["pi.0", "vf"]`: the checkpoint's names, a
    /// whole network without the index), for fine-tuning a transferred policy (`--init-from`);
    /// the natural-gradient step is then solved over the other policy parameters only.
    pub frozen_layers: Vec<String>,
    /// Exploration bonus added as an intrinsic return (notes §17.2): `"none"`, `"rnd"`,
    /// `"counts"` (SimHash visit counts), `"ex2"` (EX2's exemplar model) or `"density"` (a
    /// mixture density's pseudo-counts); its advantages join the surrogate's.
    pub exploration_bonus: ExplorationBonus,
    /// Weight of the intrinsic advantages (with a bonus; its bonuses have unit std per rollout).
    pub intrinsic_coef: f64,
    /// Weight of the extrinsic advantages (with a bonus; the RND paper's 2).
    pub extrinsic_coef: f64,
    /// Discount of the (non-episodic) intrinsic return.
    pub intrinsic_gamma: f64,
    /// Passes over each rollout fitting the intrinsic value and the bonus model.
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

impl Default for TrpoConfig {
    fn default() -> Self {
        Self {
            total_steps: 100_000,
            mode: StepRule::Trpo,
            n_envs: 1,
            n_steps: 2048,
            batch_size: 128,
            n_critic_updates: 10,
            gamma: 0.99,
            gae_lambda: 0.95,
            learning_rate: 1e-3,
            adam_eps: 1e-5,
            max_kl: 0.01,
            cg_iters: 15,
            cg_damping: 0.1,
            line_search_max_iter: 10,
            line_search_shrink: 0.8,
            npg_learning_rate: 0.0,
            normalize_advantage: true,
            hidden_sizes: vec![64, 64],
            activation: Activation::Tanh,
            ortho_init: true,
            log_std_init: 0.0,
            normalize_obs: false,
            normalize_reward: false,
            clip_obs: 10.0,
            clip_reward: 10.0,
            frozen_layers: Vec::new(),
            exploration_bonus: ExplorationBonus::None,
            intrinsic_coef: 0.1,
            extrinsic_coef: 2.0,
            intrinsic_gamma: 0.99,
            intrinsic_epochs: 10,
            rnd_output_dim: 64,
            rnd_hidden_sizes: vec![64, 64],
            rnd_learning_rate: 1e-3,
            count_bits: 16,
        }
    }
}

impl TrpoConfig {
    /// The policy-step options this config describes.
    pub fn step_options(&self) -> StepOptions {
        StepOptions {
            rule: self.mode,
            max_kl: self.max_kl,
            cg_iters: self.cg_iters,
            cg_damping: self.cg_damping,
            line_search_max_iter: self.line_search_max_iter,
            line_search_shrink: self.line_search_shrink,
            npg_learning_rate: self.npg_learning_rate,
            step_scale: 1.0,
        }
    }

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
}

impl AlgoConfig for TrpoConfig {
    fn validate(&self) -> std::result::Result<(), String> {
        let rollout = self.n_envs * self.n_steps;
        if self.n_envs == 0 || self.n_steps == 0 {
            return Err("n_envs and n_steps must be at least 1".into());
        }
        if self.batch_size == 0 || self.batch_size > rollout {
            return Err(format!("batch_size {} must be in 1..={rollout} (n_envs × n_steps)", self.batch_size));
        }
        if !(0.0..=1.0).contains(&self.gamma) || !(0.0..=1.0).contains(&self.gae_lambda) {
            return Err(format!("gamma {} and gae_lambda {} must lie in [0, 1]", self.gamma, self.gae_lambda));
        }
        for (name, v) in [("learning_rate", self.learning_rate), ("max_kl", self.max_kl), ("adam_eps", self.adam_eps)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("{name} must be finite and positive, got {v}"));
            }
        }
        for (name, v) in [("cg_damping", self.cg_damping), ("npg_learning_rate", self.npg_learning_rate)] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("{name} must be finite and >= 0, got {v}"));
            }
        }
        if self.cg_iters == 0 || self.line_search_max_iter == 0 {
            return Err(format!(
                "cg_iters ({}) and line_search_max_iter ({}) must be at least 1",
                self.cg_iters, self.line_search_max_iter
            ));
        }
        if !(self.line_search_shrink > 0.0 && self.line_search_shrink < 1.0) {
            return Err(format!("line_search_shrink must lie in (0, 1), got {}", self.line_search_shrink));
        }
        if self.hidden_sizes.contains(&0) {
            return Err(format!("hidden_sizes {:?} must be positive", self.hidden_sizes));
        }
        if !(self.clip_obs > 0.0 && self.clip_reward > 0.0) {
            return Err("clip_obs and clip_reward must be positive".into());
        }
        if self.exploration_bonus != ExplorationBonus::None && self.intrinsic_epochs == 0 {
            return Err("intrinsic_epochs must be at least 1 with an exploration bonus".into());
        }
        self.bonus_settings().validate()
    }
}
