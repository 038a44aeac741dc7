//! SAC's hyperparameters and their checks (the algorithm is in [`crate::continuous::sac`]).

use serde::{Deserialize, Serialize};

use crate::harness::config::AlgoConfig;
use crate::nets::bonus::{BonusSettings, ExplorationBonus};
use crate::off_policy::OffPolicySettings;
use crate::off_policy::collect::{TrainFreqUnit, TrainSchedule};

/// SAC's hyperparameters (SB3's names and defaults where SB3 has them).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SacConfig {
    /// Step budget when the command line gives none (RL-Zoo's `n_timesteps`).
    pub total_steps: u64,
    /// Adam learning rate of the actor, the critics and the temperature.
    pub learning_rate: f64,
    /// Replay buffer capacity (transitions).
    pub buffer_size: usize,
    /// Steps of uniform random actions before training starts.
    pub learning_starts: u64,
    /// Minibatch size.
    pub batch_size: usize,
    /// Polyak coefficient of the target critics: θ' ← (1 − τ) θ' + τ θ.
    pub tau: f64,
    /// Discount factor.
    pub gamma: f64,
    /// Train every this many steps (or episodes, see `train_freq_unit`).
    pub train_freq: u64,
    /// What `train_freq` counts: `"step"` or `"episode"`.
    pub train_freq_unit: TrainFreqUnit,
    /// Gradient steps per training round; −1: as many as environment steps since the last one.
    pub gradient_steps: i64,
    /// Gradient steps between target-critic updates.
    pub target_update_interval: u64,
    /// Initial temperature α (the fixed α when `auto_ent_coef` is false).
    pub ent_coef_init: f64,
    /// Tune α towards the target entropy.
    pub auto_ent_coef: bool,
    /// Target entropy per action dimension: H̄ = this × |A| (−1: SB3's `"auto"`, −|A|).
    pub target_entropy_per_dim: f64,
    /// Hidden widths of the actor (the mean and log σ heads share them).
    pub actor_hidden: Vec<usize>,
    /// Hidden widths of each critic.
    pub critic_hidden: Vec<usize>,
    /// Explore with gSDE (generalized state-dependent exploration, SB3's `use_sde`): noise
    /// h(s) W from the actor's last hidden features h and a matrix W ~ N(0, exp(L)²) resampled
    /// every `sde_sample_freq` steps, instead of the state-dependent Gaussian head.
    pub use_sde: bool,
    /// Initial value of every entry of gSDE's log-std matrix L (SB3's `log_std_init`).
    pub log_std_init: f64,
    /// Steps between resamplings of gSDE's exploration matrix; −1: once per training round
    /// (SB3 resamples at the start of each rollout).
    pub sde_sample_freq: i64,
    /// A demonstration file (the format of [`crate::common::demonstrations`]) whose transitions
    /// are kept permanently in a buffer of their own and mixed into every minibatch (notes
    /// §17.4); none by default.
    pub demo_path: Option<String>,
    /// Share of each minibatch drawn from the demonstrations (with `demo_path`).
    pub demo_ratio: f64,
    /// Weight of the auxiliary behaviour-cloning loss −log π(a_demo | s_demo) on the
    /// demonstration rows, added to the actor loss (0: none).
    pub bc_coef: f64,
    /// Layers training leaves as they are (`["actor.0", "critic0"]`: the checkpoint's network
    /// names, a whole network without the index), for fine-tuning a transferred policy.
    pub frozen_layers: Vec<String>,
    /// Exploration bonus added to the sampled rewards (notes §17.2): `"none"`, `"rnd"`,
    /// `"counts"` (SimHash visit counts), `"ex2"` (EX2's exemplar model) or `"density"` (a mixture density's pseudo-counts); see [`crate::nets::replay_bonus`].
    pub exploration_bonus: ExplorationBonus,
    /// Weight `c_I` of the bonus: `r + c_I · b(s')` (RND's bonuses have unit running RMS).
    pub intrinsic_coef: f64,
    /// Environment steps over which `intrinsic_coef` falls linearly to 0, so the policy turns
    /// from exploring to exploiting what it found (0: constant).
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

impl Default for SacConfig {
    fn default() -> Self {
        Self {
            total_steps: 100_000,
            learning_rate: 3e-4,
            buffer_size: 1_000_000,
            learning_starts: 100,
            batch_size: 256,
            tau: 0.005,
            gamma: 0.99,
            train_freq: 1,
            train_freq_unit: TrainFreqUnit::Step,
            gradient_steps: 1,
            target_update_interval: 1,
            ent_coef_init: 1.0,
            auto_ent_coef: true,
            target_entropy_per_dim: -1.0,
            actor_hidden: vec![256, 256],
            critic_hidden: vec![256, 256],
            use_sde: false,
            log_std_init: -3.0,
            sde_sample_freq: -1,
            demo_path: None,
            demo_ratio: 0.25,
            bc_coef: 0.0,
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

impl SacConfig {
    /// The exploration-bonus keys (a replay bonus has no extrinsic weight or intrinsic discount).
    pub fn bonus_settings(&self) -> BonusSettings<'_> {
        BonusSettings::replay(self.exploration_bonus, self.intrinsic_coef, &self.rnd_hidden_sizes).with_rnd(
            self.rnd_output_dim,
            self.rnd_learning_rate,
            self.count_bits,
        )
    }

    /// The keys every off-policy agent shares.
    pub(crate) fn settings(&self) -> OffPolicySettings<'_> {
        OffPolicySettings {
            learning_rate: self.learning_rate,
            buffer_size: self.buffer_size,
            batch_size: self.batch_size,
            learning_starts: self.learning_starts,
            tau: self.tau,
            gamma: self.gamma,
            schedule: TrainSchedule {
                every: self.train_freq,
                unit: self.train_freq_unit,
                gradient_steps: self.gradient_steps,
            },
            actor_hidden: &self.actor_hidden,
            critic_hidden: &self.critic_hidden,
        }
    }
}

impl AlgoConfig for SacConfig {
    fn validate(&self) -> std::result::Result<(), String> {
        self.settings().validate()?;
        self.bonus_settings().validate()?;
        if self.target_update_interval == 0 {
            return Err("target_update_interval must be at least 1".into());
        }
        if !(self.ent_coef_init.is_finite() && self.ent_coef_init > 0.0) {
            return Err(format!("ent_coef_init must be positive, got {}", self.ent_coef_init));
        }
        if !self.target_entropy_per_dim.is_finite() {
            return Err(format!("target_entropy_per_dim must be finite, got {}", self.target_entropy_per_dim));
        }
        if self.use_sde && self.actor_hidden.is_empty() {
            return Err("use_sde needs at least one actor hidden layer (its features drive the noise)".into());
        }
        if !self.log_std_init.is_finite() {
            return Err(format!("log_std_init must be finite, got {}", self.log_std_init));
        }
        if self.sde_sample_freq == 0 || self.sde_sample_freq < -1 {
            return Err(format!("sde_sample_freq must be -1 or at least 1, got {}", self.sde_sample_freq));
        }
        if !(0.0..1.0).contains(&self.demo_ratio) {
            return Err(format!("demo_ratio must lie in [0, 1), got {}", self.demo_ratio));
        }
        if !(self.bc_coef.is_finite() && self.bc_coef >= 0.0) {
            return Err(format!("bc_coef must be finite and >= 0, got {}", self.bc_coef));
        }
        if self.bc_coef > 0.0 && self.use_sde {
            return Err("bc_coef with use_sde is not supported (the BC loss uses the Gaussian head)".into());
        }
        Ok(())
    }
}
