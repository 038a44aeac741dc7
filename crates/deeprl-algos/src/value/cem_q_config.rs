//! CEM-Q's configuration ([`super::cem_q`]): DQN's replay keys, the argmax search, the
//! exploration noise and the exploration-bonus keys (notes §17.2) every replay learner shares.

use serde::{Deserialize, Serialize};

use super::naf::{NoiseKind, validate_loss_and_noise};
use crate::harness::config::AlgoConfig;
use crate::nets::bonus::{BonusSettings, ExplorationBonus};
use crate::off_policy::OffPolicySettings;
use crate::off_policy::collect::{TrainFreqUnit, TrainSchedule};
use crate::value::dqn::QLoss;

/// How `max_a Q(s, a)` is searched for.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ArgmaxMethod {
    /// The best of `n_samples` uniform actions in the box.
    Sampling,
    /// The cross-entropy method (`cem_iterations` rounds of `cem_population` Gaussian samples,
    /// refitting to the best `cem_elites`).
    #[default]
    Cem,
}

/// Hyperparameters of Q-learning with a sampled or CEM argmax.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CemQConfig {
    /// Step budget when the command line gives none.
    pub total_steps: u64,
    /// Adam learning rate.
    pub learning_rate: f64,
    /// Replay buffer capacity (transitions).
    pub buffer_size: usize,
    /// Steps of uniform random actions before training starts.
    pub learning_starts: u64,
    /// Minibatch size.
    pub batch_size: usize,
    /// Polyak coefficient of the target network: θ' ← (1 − τ) θ' + τ θ.
    pub tau: f64,
    /// Discount factor.
    pub gamma: f64,
    /// Train every this many steps (or episodes, see `train_freq_unit`).
    pub train_freq: u64,
    /// What `train_freq` counts: `"step"` or `"episode"`.
    pub train_freq_unit: TrainFreqUnit,
    /// Gradient steps per training round; −1: as many as environment steps since the last one.
    pub gradient_steps: i64,
    /// Regression loss on the TD error: `"huber"` or `"mse"` (δ²/2).
    pub loss: QLoss,
    /// Huber threshold.
    pub huber_delta: f64,
    /// Gradient-norm clip (0: no clipping).
    pub max_grad_norm: f64,
    /// Hidden widths of the Q-network (ReLU).
    pub hidden: Vec<usize>,
    /// The argmax search: `"sampling"` or `"cem"`.
    pub argmax: ArgmaxMethod,
    /// Uniform samples per state with `argmax = "sampling"`.
    pub n_samples: usize,
    /// CEM rounds.
    pub cem_iterations: usize,
    /// CEM samples per state and round.
    pub cem_population: usize,
    /// CEM samples kept to refit the Gaussian.
    pub cem_elites: usize,
    /// Standard deviation of CEM's first Gaussian (unit-box actions; its mean is the centre).
    pub cem_init_std: f64,
    /// Lower bound on CEM's refitted standard deviations.
    pub cem_min_std: f64,
    /// Exploration noise process: `"gaussian"` or `"ornstein_uhlenbeck"`.
    pub noise: NoiseKind,
    /// Standard deviation σ of the exploration noise (unit-box actions).
    pub exploration_noise: f64,
    /// Mean reversion θ of the Ornstein–Uhlenbeck noise (per step, in (0, 1]).
    pub ou_theta: f64,
    /// Exploration bonus added to the sampled rewards (notes §17.2): `"none"`, `"rnd"`,
    /// `"counts"`, `"ex2"` or `"density"`; see [`crate::nets::replay_bonus`].
    pub exploration_bonus: ExplorationBonus,
    /// Weight `c_I` of the bonus: `r + c_I · b(s')`.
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

impl Default for CemQConfig {
    fn default() -> Self {
        Self {
            total_steps: 20_000,
            learning_rate: 1e-3,
            buffer_size: 1_000_000,
            learning_starts: 1000,
            batch_size: 128,
            tau: 0.005,
            gamma: 0.99,
            train_freq: 1,
            train_freq_unit: TrainFreqUnit::Step,
            gradient_steps: 1,
            loss: QLoss::Mse,
            huber_delta: 1.0,
            max_grad_norm: 0.0,
            hidden: vec![64, 64],
            argmax: ArgmaxMethod::Cem,
            n_samples: 64,
            cem_iterations: 2,
            cem_population: 32,
            cem_elites: 4,
            cem_init_std: 1.0,
            cem_min_std: 0.05,
            noise: NoiseKind::Gaussian,
            exploration_noise: 0.2,
            ou_theta: 0.15,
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

impl CemQConfig {
    /// The exploration-bonus keys (a replay bonus has no extrinsic weight or intrinsic discount).
    pub fn bonus_settings(&self) -> BonusSettings<'_> {
        BonusSettings::replay(self.exploration_bonus, self.intrinsic_coef, &self.rnd_hidden_sizes).with_rnd(
            self.rnd_output_dim,
            self.rnd_learning_rate,
            self.count_bits,
        )
    }

    /// The keys every off-policy agent shares (the one Q-network stands for actor and critic).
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
            actor_hidden: &self.hidden,
            critic_hidden: &self.hidden,
        }
    }

    /// The search settings of this config.
    pub fn argmax_settings(&self) -> ArgmaxSettings {
        ArgmaxSettings {
            method: self.argmax,
            n_samples: self.n_samples,
            cem_iterations: self.cem_iterations,
            cem_population: self.cem_population,
            cem_elites: self.cem_elites,
            cem_init_std: self.cem_init_std,
            cem_min_std: self.cem_min_std,
        }
    }
}

impl AlgoConfig for CemQConfig {
    fn validate(&self) -> std::result::Result<(), String> {
        self.settings().validate()?;
        self.bonus_settings().validate()?;
        validate_loss_and_noise(
            self.loss,
            self.huber_delta,
            self.max_grad_norm,
            self.exploration_noise,
            self.ou_theta,
        )?;
        self.argmax_settings().validate()
    }
}

/// The settings of an [`ActionMaximizer`](super::cem_q::ActionMaximizer).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ArgmaxSettings {
    /// Sampling or CEM.
    pub method: ArgmaxMethod,
    /// Uniform samples per row (sampling).
    pub n_samples: usize,
    /// CEM rounds.
    pub cem_iterations: usize,
    /// CEM samples per row and round.
    pub cem_population: usize,
    /// CEM elites.
    pub cem_elites: usize,
    /// CEM's initial standard deviation (the initial mean is the box centre, 0).
    pub cem_init_std: f64,
    /// CEM's standard-deviation floor.
    pub cem_min_std: f64,
}

impl ArgmaxSettings {
    /// Checks the fields, naming the config keys.
    pub fn validate(&self) -> std::result::Result<(), String> {
        match self.method {
            ArgmaxMethod::Sampling if self.n_samples == 0 => Err("n_samples must be at least 1".into()),
            ArgmaxMethod::Cem if self.cem_iterations == 0 || self.cem_population == 0 => {
                Err("cem_iterations and cem_population must be at least 1".into())
            }
            ArgmaxMethod::Cem if self.cem_elites == 0 || self.cem_elites > self.cem_population => Err(format!(
                "cem_elites must be in 1..=cem_population ({}), got {}",
                self.cem_population, self.cem_elites
            )),
            ArgmaxMethod::Cem
                if !(self.cem_init_std.is_finite()
                    && self.cem_init_std > 0.0
                    && self.cem_min_std.is_finite()
                    && self.cem_min_std >= 0.0) =>
            {
                Err(format!(
                    "cem_init_std must be positive and cem_min_std >= 0, got {} and {}",
                    self.cem_init_std, self.cem_min_std
                ))
            }
            _ => Ok(()),
        }
    }

    /// Candidates evaluated per row and round.
    pub fn population(&self) -> usize {
        match self.method {
            ArgmaxMethod::Sampling => self.n_samples,
            ArgmaxMethod::Cem => self.cem_population,
        }
    }

    /// Rounds.
    pub fn iterations(&self) -> usize {
        match self.method {
            ArgmaxMethod::Sampling => 1,
            ArgmaxMethod::Cem => self.cem_iterations,
        }
    }
}
