//! PPO's configuration (notes §8.6; defaults: SB3's PPO), with the exploration bonus keys
//! (notes §17.2, RND) that add an intrinsic return to its advantages.

use deeprl_nn::{Activation, Schedule};
use serde::{Deserialize, Serialize};

use crate::common::schedule::{ScheduleKind, check_schedule};
use crate::harness::AlgoConfig;
use crate::nets::bonus::{BonusSettings, ExplorationBonus};

/// PPO's policy objective.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PpoObjective {
    /// The clipped surrogate (notes eq. 58).
    #[default]
    Clip,
    /// The KL-penalised surrogate with dual gradient descent on the penalty (§8.4.1).
    KlPenalty,
}

/// PPO's hyperparameters (defaults: SB3's PPO).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PpoConfig {
    /// Step budget when the command line gives none (RL-Zoo's `n_timesteps`).
    pub total_steps: u64,
    /// Number of synchronous environments.
    pub n_envs: usize,
    /// Steps per environment per rollout.
    pub n_steps: usize,
    /// Minibatch size.
    pub batch_size: usize,
    /// Passes over each rollout.
    pub n_epochs: usize,
    /// Discount γ.
    pub gamma: f64,
    /// GAE λ.
    pub gae_lambda: f64,
    /// Adam learning rate at the start of training.
    pub learning_rate: f64,
    /// How the learning rate changes over training: `"constant"`, `"linear"` or `"cosine"`
    /// (from `learning_rate` to `learning_rate_end`).
    pub learning_rate_schedule: ScheduleKind,
    /// Learning rate at the end of training (for a varying schedule).
    pub learning_rate_end: f64,
    /// Adam ε.
    pub adam_eps: f64,
    /// Surrogate clip range ε at the start of training.
    pub clip_range: f64,
    /// How the clip range changes: `"constant"`, `"linear"` or `"cosine"` (to `clip_range_end`).
    pub clip_range_schedule: ScheduleKind,
    /// Clip range at the end of training (for a varying schedule).
    pub clip_range_end: f64,
    /// Value clip range around the old prediction; 0 disables value clipping.
    pub clip_range_vf: f64,
    /// Normalise advantages per minibatch.
    pub normalize_advantage: bool,
    /// Entropy coefficient c₂.
    pub ent_coef: f64,
    /// Value-loss coefficient c₁.
    pub vf_coef: f64,
    /// Global gradient-norm clip.
    pub max_grad_norm: f64,
    /// Layers that training leaves as they are (`["pi.0", "vf.0"]`, or a whole network `"pi"`):
    /// fine-tuning only the rest of a transferred policy (`--init-from`, notes §15.1).
    pub frozen_layers: Vec<String>,
    /// Stop an update's epochs once the approximate KL exceeds 1.5 × this; 0 disables.
    pub target_kl: f64,
    /// `"clip"` (eq. 58) or `"kl_penalty"` (§8.4.1, dual gradient descent on the penalty).
    pub objective: PpoObjective,
    /// KL limit ε of the penalty objective's dual update.
    pub kl_target: f64,
    /// Initial penalty weight λ of the penalty objective.
    pub kl_coef_init: f64,
    /// Step size of the dual update λ ← max(0, λ + α(KL − ε)).
    pub kl_coef_lr: f64,
    /// Hidden widths of the policy and value networks.
    pub hidden_sizes: Vec<usize>,
    /// Hidden activation.
    pub activation: Activation,
    /// Orthogonal initialisation.
    pub ortho_init: bool,
    /// Initial log-std of a Gaussian policy.
    pub log_std_init: f64,
    /// Share one trunk between policy and value (notes §5.4).
    pub shared_trunk: bool,
    /// Normalise observations with running statistics (saved in checkpoints).
    pub normalize_obs: bool,
    /// Scale rewards by the running std of the discounted return.
    pub normalize_reward: bool,
    /// Bound of normalised observations.
    pub clip_obs: f64,
    /// Bound of normalised rewards.
    pub clip_reward: f64,
    /// Demonstrations file (the `deeprl record` format) for behaviour-cloning pre-training and
    /// the imitation loss (notes §17.4); empty: none. Its spaces must match the environment.
    /// Demonstration observations go through the same observation normalisation as the policy's.
    pub demo_path: String,
    /// Passes of behaviour cloning over the demonstrations, on the actor only, before the first
    /// rollout (0: none).
    pub bc_pretrain_epochs: usize,
    /// Weight λ₀ of the imitation loss λ · (−mean log π(a_demo|s_demo)) added to every PPO
    /// minibatch step on a demonstration minibatch (0: none).
    pub bc_coef: f64,
    /// Decay of the imitation weight per PPO update: λ_k = λ₀ · bc_coef_decay^k (1: constant).
    pub bc_coef_decay: f64,
    /// Demonstration minibatch size for pre-training and the imitation loss (0: `batch_size`).
    pub bc_batch_size: usize,
    /// Exploration bonus added as an intrinsic return (notes §17.2): `"none"`, `"rnd"`,
    /// `"counts"` (SimHash visit counts), `"ex2"` (EX2's exemplar model) or `"density"` (a mixture density's pseudo-counts).
    pub exploration_bonus: ExplorationBonus,
    /// Weight of the intrinsic advantages (with a bonus; its bonuses have unit std per rollout).
    pub intrinsic_coef: f64,
    /// Weight of the extrinsic advantages (with a bonus; the RND paper's 2).
    pub extrinsic_coef: f64,
    /// Discount of the (non-episodic) intrinsic return.
    pub intrinsic_gamma: f64,
    /// Output width of RND's target and predictor networks.
    pub rnd_output_dim: usize,
    /// Hidden widths of RND's networks and the intrinsic value network.
    pub rnd_hidden_sizes: Vec<usize>,
    /// Adam learning rate of RND's predictor and the intrinsic value network.
    pub rnd_learning_rate: f64,
    /// Bits of the SimHash code the `"counts"` bonus counts.
    pub count_bits: usize,
}

impl Default for PpoConfig {
    fn default() -> Self {
        Self {
            total_steps: 100_000,
            n_envs: 8,
            n_steps: 256,
            batch_size: 64,
            n_epochs: 10,
            gamma: 0.99,
            gae_lambda: 0.95,
            learning_rate: 3e-4,
            learning_rate_schedule: ScheduleKind::Constant,
            learning_rate_end: 0.0,
            adam_eps: 1e-5,
            clip_range: 0.2,
            clip_range_schedule: ScheduleKind::Constant,
            clip_range_end: 0.0,
            clip_range_vf: 0.0,
            normalize_advantage: true,
            ent_coef: 0.0,
            vf_coef: 0.5,
            max_grad_norm: 0.5,
            frozen_layers: Vec::new(),
            target_kl: 0.0,
            objective: PpoObjective::Clip,
            kl_target: 0.01,
            kl_coef_init: 1.0,
            kl_coef_lr: 1.0,
            hidden_sizes: vec![64, 64],
            activation: Activation::Tanh,
            ortho_init: true,
            log_std_init: 0.0,
            shared_trunk: false,
            normalize_obs: false,
            normalize_reward: false,
            clip_obs: 10.0,
            clip_reward: 10.0,
            demo_path: String::new(),
            bc_pretrain_epochs: 0,
            bc_coef: 0.0,
            bc_coef_decay: 1.0,
            bc_batch_size: 0,
            exploration_bonus: ExplorationBonus::None,
            intrinsic_coef: 0.1,
            extrinsic_coef: 2.0,
            intrinsic_gamma: 0.99,
            rnd_output_dim: 64,
            rnd_hidden_sizes: vec![64, 64],
            rnd_learning_rate: 1e-3,
            count_bits: 16,
        }
    }
}

impl PpoConfig {
    /// The learning-rate schedule.
    pub fn lr_schedule(&self) -> Schedule {
        self.learning_rate_schedule.schedule(self.learning_rate, self.learning_rate_end)
    }

    /// The clip-range schedule.
    pub fn clip_schedule(&self) -> Schedule {
        self.clip_range_schedule.schedule(self.clip_range, self.clip_range_end)
    }

    /// Whether demonstrations are used (pre-training or the imitation loss).
    pub fn uses_demos(&self) -> bool {
        self.bc_pretrain_epochs > 0 || self.bc_coef > 0.0
    }

    /// The demonstration minibatch size.
    pub fn demo_batch_size(&self) -> usize {
        if self.bc_batch_size == 0 { self.batch_size } else { self.bc_batch_size }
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

    /// The imitation weight λ_k = λ₀ · decay^k after `updates` PPO updates.
    pub fn bc_coef_at(&self, updates: u64) -> f64 {
        self.bc_coef * self.bc_coef_decay.powf(updates as f64)
    }
}

impl AlgoConfig for PpoConfig {
    fn validate(&self) -> std::result::Result<(), String> {
        let rollout = self.n_envs * self.n_steps;
        if self.n_envs == 0 || self.n_steps == 0 {
            return Err("n_envs and n_steps must be at least 1".into());
        }
        if self.batch_size == 0 || self.batch_size > rollout {
            return Err(format!("batch_size {} must be in 1..={rollout} (n_envs × n_steps)", self.batch_size));
        }
        if self.n_epochs == 0 {
            return Err("n_epochs must be at least 1".into());
        }
        if !(0.0..=1.0).contains(&self.gamma) || !(0.0..=1.0).contains(&self.gae_lambda) {
            return Err(format!("gamma {} and gae_lambda {} must lie in [0, 1]", self.gamma, self.gae_lambda));
        }
        check_schedule("learning_rate", self.learning_rate, self.learning_rate_end)?;
        check_schedule("clip_range", self.clip_range, self.clip_range_end)?;
        for (name, v) in [
            ("clip_range_vf", self.clip_range_vf),
            ("ent_coef", self.ent_coef),
            ("vf_coef", self.vf_coef),
            ("target_kl", self.target_kl),
            ("kl_target", self.kl_target),
            ("kl_coef_init", self.kl_coef_init),
            ("kl_coef_lr", self.kl_coef_lr),
            ("adam_eps", self.adam_eps),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("{name} must be finite and >= 0, got {v}"));
            }
        }
        if !(self.max_grad_norm.is_finite() && self.max_grad_norm > 0.0) {
            return Err(format!("max_grad_norm must be positive, got {}", self.max_grad_norm));
        }
        if self.hidden_sizes.contains(&0) || (self.shared_trunk && self.hidden_sizes.is_empty()) {
            return Err(format!(
                "hidden_sizes {:?} must be positive (and non-empty with shared_trunk)",
                self.hidden_sizes
            ));
        }
        if !(self.clip_obs > 0.0 && self.clip_reward > 0.0) {
            return Err("clip_obs and clip_reward must be positive".into());
        }
        if !(self.bc_coef.is_finite() && self.bc_coef >= 0.0) {
            return Err(format!("bc_coef must be finite and >= 0, got {}", self.bc_coef));
        }
        if !(0.0..=1.0).contains(&self.bc_coef_decay) {
            return Err(format!("bc_coef_decay must lie in [0, 1], got {}", self.bc_coef_decay));
        }
        if self.uses_demos() && self.demo_path.is_empty() {
            return Err("bc_pretrain_epochs > 0 or bc_coef > 0 needs demo_path (a demonstrations file)".into());
        }
        self.bonus_settings().validate()
    }
}
