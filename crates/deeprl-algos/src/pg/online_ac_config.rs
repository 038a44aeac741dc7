//! The online actor-critic's settings ([`super::online_ac`]): networks, learning rates and
//! optimiser, the I-factor, normalisation, frozen layers, and the exploration-bonus keys
//! (notes §17.2) it shares with the replay learners.

use deeprl_nn::Activation;
use serde::{Deserialize, Serialize};

use crate::harness::AlgoConfig;
use crate::nets::bonus::{BonusSettings, ExplorationBonus};

/// The online actor-critic's optimiser.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum OnlineAcOptimizer {
    /// Adam.
    #[default]
    Adam,
    /// Plain θ ← θ − lr·g, as in the notes.
    Sgd,
}

/// Online actor-critic hyperparameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OnlineAcConfig {
    /// Parallel environments stepped once per update (1: the pure online algorithm).
    pub n_envs: usize,
    /// Discount γ.
    pub gamma: f64,
    /// Learning rate of the actor (policy network and log-std).
    pub actor_learning_rate: f64,
    /// Learning rate of the critic (value network).
    pub critic_learning_rate: f64,
    /// `"adam"` or `"sgd"` (plain θ ← θ − lr·g, as in the notes).
    pub optimizer: OnlineAcOptimizer,
    /// Adam ε.
    pub adam_eps: f64,
    /// Entropy bonus coefficient.
    pub ent_coef: f64,
    /// Global gradient-norm clip over actor and critic together (0: no clipping).
    pub max_grad_norm: f64,
    /// Scale the actor's step by γ^t, t the state's step within its episode (the I-factor).
    pub discount_actor: bool,
    /// Hidden widths of both networks (empty: linear function approximators).
    pub hidden_sizes: Vec<usize>,
    /// Hidden activation.
    pub activation: Activation,
    /// Orthogonal initialisation (gains √2 hidden, 0.01 policy output, 1 value output).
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
    /// Layers that training leaves as they are (`["pi.0", "vf.0"]`, or a whole network `"pi"`):
    /// fine-tuning only the rest of a transferred policy (`--init-from`, notes §15.1).
    pub frozen_layers: Vec<String>,
    /// Exploration bonus added to each step's reward (notes §17.2): `"none"`, `"rnd"`,
    /// `"counts"` (SimHash visit counts), `"ex2"` or `"density"`; see
    /// [`crate::nets::replay_bonus`] (an online step is a minibatch of its `n_envs` transitions).
    pub exploration_bonus: ExplorationBonus,
    /// Weight `c_I` of the bonus: `r + c_I · b(s')` (RND's bonuses have unit running RMS).
    pub intrinsic_coef: f64,
    /// Environment steps over which `intrinsic_coef` falls linearly to 0 (0: constant).
    pub intrinsic_anneal_steps: u64,
    /// Output width of RND's target and predictor networks.
    pub rnd_output_dim: usize,
    /// Hidden widths of RND's networks.
    pub rnd_hidden_sizes: Vec<usize>,
    /// Adam learning rate of RND's predictor.
    pub rnd_learning_rate: f64,
    /// Bits of the SimHash code the `"counts"` bonus counts.
    pub count_bits: usize,
}

impl OnlineAcConfig {
    /// The exploration-bonus keys (a reward bonus: no extrinsic weight or intrinsic discount).
    pub fn bonus_settings(&self) -> BonusSettings<'_> {
        BonusSettings::replay(self.exploration_bonus, self.intrinsic_coef, &self.rnd_hidden_sizes).with_rnd(
            self.rnd_output_dim,
            self.rnd_learning_rate,
            self.count_bits,
        )
    }
}

impl Default for OnlineAcConfig {
    fn default() -> Self {
        Self {
            n_envs: 1,
            gamma: 0.99,
            actor_learning_rate: 3e-4,
            critic_learning_rate: 1e-3,
            optimizer: OnlineAcOptimizer::Adam,
            adam_eps: 1e-8,
            ent_coef: 0.0,
            max_grad_norm: 0.0,
            discount_actor: false,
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
            intrinsic_anneal_steps: 0,
            rnd_output_dim: 64,
            rnd_hidden_sizes: vec![64, 64],
            rnd_learning_rate: 1e-3,
            count_bits: 16,
        }
    }
}

impl AlgoConfig for OnlineAcConfig {
    fn validate(&self) -> std::result::Result<(), String> {
        if self.n_envs == 0 {
            return Err("n_envs must be at least 1".into());
        }
        if !(0.0..=1.0).contains(&self.gamma) {
            return Err(format!("gamma {} must lie in [0, 1]", self.gamma));
        }
        for (name, v) in [
            ("actor_learning_rate", self.actor_learning_rate),
            ("critic_learning_rate", self.critic_learning_rate),
            ("adam_eps", self.adam_eps),
            ("ent_coef", self.ent_coef),
            ("max_grad_norm", self.max_grad_norm),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("{name} must be finite and >= 0, got {v}"));
            }
        }
        if self.hidden_sizes.contains(&0) {
            return Err(format!("hidden_sizes {:?} must be positive", self.hidden_sizes));
        }
        if !(self.log_std_init.is_finite()) {
            return Err(format!("log_std_init must be finite, got {}", self.log_std_init));
        }
        if !(self.clip_obs > 0.0 && self.clip_reward > 0.0) {
            return Err("clip_obs and clip_reward must be positive".into());
        }
        self.bonus_settings().validate()
    }
}
