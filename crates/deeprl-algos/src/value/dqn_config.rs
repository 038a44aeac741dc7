//! DQN's hyperparameters (SB3's names and defaults, so RL-Zoo presets carry over) and the
//! choices among its variants: double Q in both forms of notes §7.3, ε-greedy or Boltzmann
//! exploration (§6.4), n-step returns (§7.4), prioritized replay and the dueling head.

use deeprl_nn::Activation;
use serde::{Deserialize, Serialize};

use crate::harness::config::AlgoConfig;
use crate::nets::bonus::{BonusSettings, ExplorationBonus};
use crate::nets::q_loss::QLoss;
use crate::nets::qnet::EncoderKind;

/// How the bootstrap action of the target is chosen and evaluated (notes §7.3).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum DoubleQ {
    /// `y = r + γ max_a' Q_φ'(s', a')`: the target network selects and evaluates.
    #[default]
    None,
    /// `y = r + γ Q_φ'(s', argmax_a' Q_φ(s', a'))`: the online network selects, the target
    /// network evaluates (double DQN).
    Target,
    /// Two networks A and B trained in turn, `Q_A ← r + γ Q_B'(s', argmax Q_A(s', ·))` and the
    /// mirror update for B; actions are greedy in `Q_A + Q_B`. `Q_B'` is B's target copy,
    /// updated like DQN's target: evaluating with the live B, as the notes write it, diverged
    /// (Q-values growing without bound) at RL-Zoo step sizes on CartPole.
    TwoNetwork,
}

/// How exploratory actions are drawn (notes §6.4).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Exploration {
    /// Uniform with probability ε, else greedy.
    #[default]
    EpsilonGreedy,
    /// `π(a|s) ∝ exp(Q(s, a) / T)`, the temperature T annealed like ε.
    Boltzmann,
}

/// DQN hyperparameters; defaults are Stable-Baselines3's.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DqnConfig {
    /// Step budget of `deeprl train` when `--steps` is not given.
    pub total_steps: u64,
    /// Adam learning rate (at the start of training).
    pub learning_rate: f64,
    /// If set, the learning rate falls linearly from `learning_rate` to this value over the
    /// budget, set once per training phase (RL-Zoo's `lin_` schedules); unset: constant.
    pub learning_rate_end: Option<f64>,
    /// Replay buffer capacity (transitions).
    pub buffer_size: usize,
    /// Environment steps of uniform random actions before learning starts.
    pub learning_starts: u64,
    /// Mini-batch size.
    pub batch_size: usize,
    /// Target update coefficient: `θ' ← (1 − τ)θ' + τθ` (1: hard copy).
    pub tau: f64,
    /// Discount γ.
    pub gamma: f64,
    /// Environment steps between training phases.
    pub train_freq: u64,
    /// Gradient steps per training phase (−1: as many as environment steps collected).
    pub gradient_steps: i64,
    /// Environment steps between target-network updates.
    pub target_update_interval: u64,
    /// Fraction of the budget over which ε (or the temperature) falls to its final value.
    pub exploration_fraction: f64,
    /// Initial ε.
    pub exploration_initial_eps: f64,
    /// Final ε.
    pub exploration_final_eps: f64,
    /// Exploration rule.
    pub exploration: Exploration,
    /// Initial Boltzmann temperature.
    pub boltzmann_initial_temperature: f64,
    /// Final Boltzmann temperature.
    pub boltzmann_final_temperature: f64,
    /// Clip the global gradient norm to this (0 disables).
    pub max_grad_norm: f64,
    /// Regression loss.
    pub loss: QLoss,
    /// Huber threshold.
    pub huber_delta: f64,
    /// Double Q-learning variant.
    pub double_q: DoubleQ,
    /// Steps summed in the return before bootstrapping (1: one-step Q-learning).
    pub n_steps: usize,
    /// Prioritized experience replay.
    pub prioritized_replay: bool,
    /// Priority exponent α.
    pub prioritized_alpha: f64,
    /// Initial importance-sampling exponent β, annealed linearly to 1 over the budget.
    pub prioritized_beta0: f64,
    /// ε added to |δ| in priorities.
    pub prioritized_eps: f64,
    /// Dueling head `Q = V + A − mean A`.
    pub dueling: bool,
    /// Hidden widths of the MLP.
    pub hidden_sizes: Vec<usize>,
    /// Hidden activation of the MLP.
    pub activation: Activation,
    /// Observation encoder (`auto`: MLP for vectors, CNN for `[C, H, W]` images).
    pub encoder: EncoderKind,
    /// Layers training leaves as they are (`["mlp.0"]`; dueling: `["body", "head.0"]`: the
    /// checkpoint's part names, a whole part without the index), for fine-tuning a transferred
    /// Q-network (`--init-from`).
    pub frozen_layers: Vec<String>,
    /// Exploration bonus added to the sampled rewards (notes §17.2): `"none"`, `"rnd"`,
    /// `"counts"` (SimHash visit counts), `"ex2"` (EX2's exemplar model) or `"density"` (a mixture density's pseudo-counts); see [`crate::nets::replay_bonus`].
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

impl Default for DqnConfig {
    fn default() -> Self {
        Self {
            total_steps: 100_000,
            learning_rate: 1e-4,
            learning_rate_end: None,
            buffer_size: 1_000_000,
            learning_starts: 100,
            batch_size: 32,
            tau: 1.0,
            gamma: 0.99,
            train_freq: 4,
            gradient_steps: 1,
            target_update_interval: 10_000,
            exploration_fraction: 0.1,
            exploration_initial_eps: 1.0,
            exploration_final_eps: 0.05,
            exploration: Exploration::EpsilonGreedy,
            boltzmann_initial_temperature: 1.0,
            boltzmann_final_temperature: 0.01,
            max_grad_norm: 10.0,
            loss: QLoss::Huber,
            huber_delta: 1.0,
            double_q: DoubleQ::None,
            n_steps: 1,
            prioritized_replay: false,
            prioritized_alpha: 0.6,
            prioritized_beta0: 0.4,
            prioritized_eps: 1e-6,
            dueling: false,
            hidden_sizes: vec![64, 64],
            activation: Activation::Relu,
            encoder: EncoderKind::Auto,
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

impl DqnConfig {
    /// The exploration-bonus keys (a replay bonus has no extrinsic weight or intrinsic discount).
    pub fn bonus_settings(&self) -> BonusSettings<'_> {
        BonusSettings::replay(self.exploration_bonus, self.intrinsic_coef, &self.rnd_hidden_sizes).with_rnd(
            self.rnd_output_dim,
            self.rnd_learning_rate,
            self.count_bits,
        )
    }
}

impl AlgoConfig for DqnConfig {
    fn validate(&self) -> std::result::Result<(), String> {
        let unit = |name: &str, v: f64| {
            if (0.0..=1.0).contains(&v) { Ok(()) } else { Err(format!("{name} must lie in [0, 1], got {v}")) }
        };
        if !(self.learning_rate.is_finite() && self.learning_rate > 0.0) {
            return Err(format!("learning_rate must be finite and > 0, got {}", self.learning_rate));
        }
        if let Some(end) = self.learning_rate_end
            && !(end.is_finite() && end >= 0.0)
        {
            return Err(format!("learning_rate_end must be finite and >= 0, got {end}"));
        }
        for (name, v) in [("buffer_size", self.buffer_size), ("batch_size", self.batch_size), ("n_steps", self.n_steps)]
        {
            if v == 0 {
                return Err(format!("{name} must be at least 1"));
            }
        }
        if self.train_freq == 0 || self.target_update_interval == 0 {
            return Err("train_freq and target_update_interval must be at least 1".into());
        }
        if self.gradient_steps == 0 || self.gradient_steps < -1 {
            return Err(format!("gradient_steps must be >= 1 or -1, got {}", self.gradient_steps));
        }
        unit("gamma", self.gamma)?;
        unit("exploration_fraction", self.exploration_fraction)?;
        unit("exploration_initial_eps", self.exploration_initial_eps)?;
        unit("exploration_final_eps", self.exploration_final_eps)?;
        unit("prioritized_alpha", self.prioritized_alpha)?;
        unit("prioritized_beta0", self.prioritized_beta0)?;
        if !(self.tau > 0.0 && self.tau <= 1.0) {
            return Err(format!("tau must lie in (0, 1], got {}", self.tau));
        }
        for (name, v) in [
            ("boltzmann_initial_temperature", self.boltzmann_initial_temperature),
            ("boltzmann_final_temperature", self.boltzmann_final_temperature),
            ("huber_delta", self.huber_delta),
            ("prioritized_eps", self.prioritized_eps),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("{name} must be finite and > 0, got {v}"));
            }
        }
        if !(self.max_grad_norm.is_finite() && self.max_grad_norm >= 0.0) {
            return Err(format!("max_grad_norm must be finite and >= 0 (0 disables), got {}", self.max_grad_norm));
        }
        if self.hidden_sizes.contains(&0) {
            return Err(format!("hidden_sizes must be positive, got {:?}", self.hidden_sizes));
        }
        if self.dueling && self.hidden_sizes.is_empty() && self.encoder == EncoderKind::Mlp {
            return Err("dueling needs at least one hidden layer (hidden_sizes) to share".into());
        }
        self.bonus_settings().validate()
    }
}
