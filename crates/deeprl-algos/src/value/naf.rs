//! Normalized Advantage Functions (NAF, Gu et al. 2016; notes §7.5, "structured function
//! classes"): Q-learning for continuous actions with a Q-function whose maximum over actions is
//! known in closed form,
//!
//! ```text
//! Q(s, a) = V(s) + A(s, a),   A(s, a) = −½ (a − μ(s))ᵀ P(s) (a − μ(s)),   P(s) = L(s) L(s)ᵀ,
//! ```
//!
//! so `argmax_a Q(s, a) = μ(s)` and `max_a Q(s, a) = V(s)`. One network maps the observation to
//! `1 + A + A(A+1)/2` raw outputs: V, the pre-tanh mean (μ = tanh(m) lives in the unit box
//! (−1, 1)^A and is scaled to the env's bounds when stepping), and the lower triangle of L
//! row by row, its diagonal made positive by `exp` or `softplus` (so P is positive definite and
//! A ≤ 0 with equality exactly at μ).
//!
//! Training is DQN's (notes §7.2–7.3): a replay buffer, the target `y = r + γ (1 − terminated)
//! V'(s')` from a Polyak-averaged target network, and a Huber or squared loss; the behaviour
//! policy is μ(s) plus Gaussian or Ornstein–Uhlenbeck noise, after uniform random warm-up
//! actions. The head's forward and backward passes are written by hand (checked against finite
//! differences in the tests) and the trunk is a [`FastMlp`].

use deeprl_core::snapshot::{SnapshotReader, SnapshotWriter};
use std::path::Path;

use deeprl_core::seeding::{DeepRng, SeedSequence};
use deeprl_core::{Action, Env};
use deeprl_nn::fast::{self, FastMlp, Workspace};
use deeprl_nn::{Activation, AdamConfig};
use serde::{Deserialize, Serialize};

use crate::harness::Agent;
use crate::harness::callbacks::TrainContext;
use crate::harness::config::{AlgoConfig, config_to_toml};
use crate::harness::error::{HarnessError, Result};
use crate::nets::bonus::{BonusSettings, ExplorationBonus};
use crate::nets::critic;
use crate::off_policy;
use crate::off_policy::collect::{LossMeans, TrainFreqUnit, TrainSchedule};
use crate::off_policy::{OffPolicyAgent, OffPolicyCore, OffPolicySettings};
use crate::value::dqn::{QLoss, huber, huber_grad};

// ---------------------------------------------------------------------------------------------
// Config

/// How the diagonal of L is made positive.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DiagonalTransform {
    /// `L_ii = exp(l_ii)` (Gu et al.), the raw value clamped to ±[`MAX_LOG_DIAGONAL`].
    Exp,
    /// `L_ii = softplus(l_ii) + 1e-4`: the default. With `exp`, P can shrink towards 0
    /// early on, where exp's gradient vanishes with it and μ stops learning (measured on
    /// Pendulum-v1: exp stalls near −1100, softplus reaches −150 in 6000 steps); softplus
    /// keeps a gradient of at least ½ for a positive raw value.
    #[default]
    Softplus,
}

/// The raw diagonal entry of L is clamped to ±this before `exp`, so P stays finite
/// (`exp(10)² ≈ 5·10⁸`, far beyond any curvature a return scale needs).
pub const MAX_LOG_DIAGONAL: f32 = 10.0;

/// The exploration noise added to the greedy unit-box action.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum NoiseKind {
    /// Independent N(0, σ²) per step.
    #[default]
    Gaussian,
    /// Ornstein–Uhlenbeck `x ← (1 − θ) x + σ ε`, ε ~ N(0, 1), reset to 0 at each episode start
    /// (temporally correlated, for momentum tasks such as MountainCarContinuous).
    OrnsteinUhlenbeck,
}

/// NAF's hyperparameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct NafConfig {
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
    /// Hidden widths of the network (ReLU).
    pub hidden: Vec<usize>,
    /// How L's diagonal is made positive: `"exp"` or `"softplus"`.
    pub diagonal: DiagonalTransform,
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

impl Default for NafConfig {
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
            diagonal: DiagonalTransform::Softplus,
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

impl NafConfig {
    /// The exploration-bonus keys (a replay bonus has no extrinsic weight or intrinsic discount).
    pub fn bonus_settings(&self) -> BonusSettings<'_> {
        BonusSettings::replay(self.exploration_bonus, self.intrinsic_coef, &self.rnd_hidden_sizes).with_rnd(
            self.rnd_output_dim,
            self.rnd_learning_rate,
            self.count_bits,
        )
    }

    /// The keys every off-policy agent shares (NAF's one network stands for actor and critic).
    fn settings(&self) -> OffPolicySettings<'_> {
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
}

impl AlgoConfig for NafConfig {
    fn validate(&self) -> std::result::Result<(), String> {
        self.settings().validate()?;
        self.bonus_settings().validate()?;
        validate_loss_and_noise(self.loss, self.huber_delta, self.max_grad_norm, self.exploration_noise, self.ou_theta)
    }
}

/// Checks the regression-loss and exploration-noise keys NAF and CEM-Q share, naming them.
pub(crate) fn validate_loss_and_noise(
    loss: QLoss,
    huber_delta: f64,
    max_grad_norm: f64,
    exploration_noise: f64,
    ou_theta: f64,
) -> std::result::Result<(), String> {
    for (key, v) in
        [("huber_delta", huber_delta), ("max_grad_norm", max_grad_norm), ("exploration_noise", exploration_noise)]
    {
        if !(v.is_finite() && v >= 0.0) {
            return Err(format!("{key} must be finite and >= 0, got {v}"));
        }
    }
    if loss == QLoss::Huber && huber_delta <= 0.0 {
        return Err("huber_delta must be positive with loss = \"huber\"".into());
    }
    if !(ou_theta > 0.0 && ou_theta <= 1.0) {
        return Err(format!("ou_theta must be in (0, 1], got {ou_theta}"));
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------
// The quadratic head

/// The NAF head on one row of raw network outputs `[v, m₀…m_{A−1}, l₀₀, l₁₀, l₁₁, l₂₀, …]`
/// (L's lower triangle row by row), with scratch buffers so evaluation allocates nothing.
#[derive(Clone, Debug)]
pub struct NafHead {
    act_dim: usize,
    diagonal: DiagonalTransform,
    /// L, dense `[A × A]` row-major (upper triangle zero).
    l: Vec<f32>,
    /// d = a − μ.
    d: Vec<f32>,
    /// w = Lᵀ d, so that (a − μ)ᵀ P (a − μ) = |w|².
    w: Vec<f32>,
    /// μ = tanh(m).
    mu: Vec<f32>,
}

impl NafHead {
    /// The head for `act_dim`-dimensional actions.
    pub fn new(act_dim: usize, diagonal: DiagonalTransform) -> Self {
        Self {
            act_dim,
            diagonal,
            l: vec![0.0; act_dim * act_dim],
            d: vec![0.0; act_dim],
            w: vec![0.0; act_dim],
            mu: vec![0.0; act_dim],
        }
    }

    /// The number of raw outputs for `act_dim`: `1 + A + A(A+1)/2`.
    pub fn raw_dim(act_dim: usize) -> usize {
        1 + act_dim + act_dim * (act_dim + 1) / 2
    }

    /// Action dimension.
    pub fn act_dim(&self) -> usize {
        self.act_dim
    }

    /// V(s) = max_a Q(s, a), the first raw output.
    pub fn value(raw: &[f32]) -> f32 {
        raw[0]
    }

    /// μ(s) = tanh(m) = argmax_a Q(s, a), in the unit box.
    pub fn mean_action(&self, raw: &[f32], out: &mut [f32]) {
        for (o, &m) in out.iter_mut().zip(&raw[1..1 + self.act_dim]) {
            *o = m.tanh();
        }
    }

    /// `(L_ii, dL_ii/dl_ii)` for the raw diagonal entry `raw`.
    fn diagonal_entry(&self, raw: f32) -> (f32, f32) {
        match self.diagonal {
            DiagonalTransform::Exp => {
                let clamped = raw.clamp(-MAX_LOG_DIAGONAL, MAX_LOG_DIAGONAL);
                let e = clamped.exp();
                (e, if clamped == raw { e } else { 0.0 })
            }
            DiagonalTransform::Softplus => {
                // softplus(x) = max(x, 0) + ln(1 + e^{−|x|}), stable for large |x|.
                let sp = raw.max(0.0) + (-raw.abs()).exp().ln_1p();
                let sigmoid = 1.0 / (1.0 + (-raw).exp());
                (sp + 1e-4, sigmoid)
            }
        }
    }

    /// Fills L, μ, d = a − μ and w = Lᵀ d from `raw` and `action`; returns A = −½ |w|².
    fn prepare(&mut self, raw: &[f32], action: &[f32]) -> f32 {
        let n = self.act_dim;
        let tri = &raw[1 + n..];
        for i in 0..n {
            for j in 0..n {
                self.l[i * n + j] = if j < i {
                    tri[i * (i + 1) / 2 + j]
                } else if j == i {
                    self.diagonal_entry(tri[i * (i + 1) / 2 + i]).0
                } else {
                    0.0
                };
            }
        }
        for ((mu, d), (&m, &a)) in self.mu.iter_mut().zip(self.d.iter_mut()).zip(raw[1..=n].iter().zip(action)) {
            *mu = m.tanh();
            *d = a - *mu;
        }
        let (l, d) = (&self.l, &self.d);
        let mut quad = 0.0;
        for (j, w) in self.w.iter_mut().enumerate() {
            // w_j = Σ_{i ≥ j} L_ij d_i
            *w = (j..n).map(|i| l[i * n + j] * d[i]).sum();
            quad += *w * *w;
        }
        -0.5 * quad
    }

    /// The advantage A(s, a) = −½ (a − μ)ᵀ L Lᵀ (a − μ) ≤ 0 (notes §7.5).
    pub fn advantage(&mut self, raw: &[f32], action: &[f32]) -> f32 {
        self.prepare(raw, action)
    }

    /// Q(s, a) = V(s) + A(s, a) (notes §7.5).
    pub fn q_value(&mut self, raw: &[f32], action: &[f32]) -> f32 {
        raw[0] + self.prepare(raw, action)
    }

    /// Q(s, a), and `grad_raw = dq · ∂Q/∂raw` (overwritten) for the loss gradient `dq = ∂L/∂Q`.
    ///
    /// With d = a − μ, w = Lᵀ d: ∂Q/∂v = 1, ∂Q/∂μ = L w (then through tanh: × (1 − μ²)),
    /// ∂Q/∂L_ij = −w_j d_i (i ≥ j; the diagonal then through exp or softplus).
    pub fn q_and_grad(&mut self, raw: &[f32], action: &[f32], dq: f32, grad_raw: &mut [f32]) -> f32 {
        let q = raw[0] + self.prepare(raw, action);
        let n = self.act_dim;
        grad_raw[0] = dq;
        for (i, (g, &mu)) in grad_raw[1..=n].iter_mut().zip(&self.mu).enumerate() {
            let lw: f32 = (0..=i).map(|j| self.l[i * n + j] * self.w[j]).sum();
            *g = dq * lw * (1.0 - mu * mu);
        }
        let tri_raw = &raw[1 + n..];
        let tri_grad = &mut grad_raw[1 + n..];
        for i in 0..n {
            for j in 0..=i {
                let k = i * (i + 1) / 2 + j;
                let dl = -self.w[j] * self.d[i];
                tri_grad[k] = if i == j { dq * dl * self.diagonal_entry(tri_raw[k]).1 } else { dq * dl };
            }
        }
        q
    }
}

// ---------------------------------------------------------------------------------------------
// Exploration noise

/// Gaussian or Ornstein–Uhlenbeck exploration noise on unit-box actions.
#[derive(Clone, Debug)]
pub struct ExplorationNoise {
    kind: NoiseKind,
    sigma: f32,
    theta: f32,
    state: Vec<f32>,
    draw: Vec<f32>,
}

impl ExplorationNoise {
    /// Writes the Ornstein–Uhlenbeck state (it carries over between steps).
    pub fn save_snapshot(&self, out: &mut SnapshotWriter) {
        out.f32s(&self.state);
    }

    /// Reads what [`save_snapshot`](Self::save_snapshot) wrote.
    pub fn load_snapshot(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        Ok(input.f32s_into(&mut self.state, "exploration noise state")?)
    }

    /// Noise of `kind` with standard deviation `sigma` (and OU mean reversion `theta`) for
    /// `act_dim`-dimensional actions.
    pub fn new(kind: NoiseKind, sigma: f64, theta: f64, act_dim: usize) -> Self {
        Self { kind, sigma: sigma as f32, theta: theta as f32, state: vec![0.0; act_dim], draw: vec![0.0; act_dim] }
    }

    /// Resets the Ornstein–Uhlenbeck state to 0 (at an episode start).
    pub fn reset(&mut self) {
        self.state.fill(0.0);
    }

    /// Adds the next noise sample to `action` and clips it to the unit box.
    pub fn perturb(&mut self, rng: &mut DeepRng, action: &mut [f32]) {
        if self.sigma <= 0.0 {
            return;
        }
        critic::fill_standard_normal(rng, &mut self.draw);
        for ((a, x), &e) in action.iter_mut().zip(self.state.iter_mut()).zip(&self.draw) {
            let n = match self.kind {
                NoiseKind::Gaussian => self.sigma * e,
                NoiseKind::OrnsteinUhlenbeck => {
                    *x = (1.0 - self.theta) * *x + self.sigma * e;
                    *x
                }
            };
            *a = (*a + n).clamp(-1.0, 1.0);
        }
    }

    /// Adds independent N(0, σ²) draws to `action` and clips it to the unit box, leaving the
    /// Ornstein–Uhlenbeck state alone (it belongs to the training episode): the noise of
    /// stochastic actions asked for outside the training loop.
    pub fn perturb_independent(&self, rng: &mut DeepRng, action: &mut [f32]) {
        let mut draw = [0.0f32; 1];
        for a in action {
            critic::fill_standard_normal(rng, &mut draw);
            *a = (*a + self.sigma * draw[0]).clamp(-1.0, 1.0);
        }
    }
}

// ---------------------------------------------------------------------------------------------
// The agent

/// Preallocated minibatch buffers of one gradient step.
struct Scratch {
    next_values: Vec<f32>,
    target: Vec<f32>,
    grad_raw: Vec<f32>,
    grads: Vec<f32>,
}

/// A NAF agent.
pub struct Naf {
    config: NafConfig,
    /// Environment, replay buffer, counters, schedule and generators (the acting action in the
    /// unit box is its `unit_action`).
    core: OffPolicyCore,
    net: FastMlp,
    target_net: FastMlp,
    adam: fast::Adam,
    head: NafHead,
    ws: Workspace,
    target_ws: Workspace,
    act_ws: Workspace,
    noise: ExplorationNoise,
    scratch: Scratch,
}

impl Naf {
    /// A NAF agent for `env` (a bounded `Box` action space), seeded by `seed`.
    pub fn new(config: NafConfig, env: Box<dyn Env>, seed: u64) -> Result<Self> {
        config.validate().map_err(HarnessError::InvalidConfig)?;
        let seeds = SeedSequence::new(seed);
        let core = OffPolicyCore::new("naf", env, &seeds, &config.settings())?.with_bonus(
            &config.bonus_settings(),
            config.intrinsic_anneal_steps,
            &seeds,
        )?;
        let (obs_dim, act_dim) = (core.obs_dim, core.act_dim);
        let raw_dim = NafHead::raw_dim(act_dim);
        let net_cfg = critic::relu_mlp(obs_dim, &config.hidden, raw_dim, Activation::Identity);
        let net = critic::build_net(&net_cfg, "NAF", &mut seeds.rng("naf-init"))?;
        let adam = fast::Adam::new(net.num_params(), AdamConfig { lr: config.learning_rate, ..AdamConfig::default() })
            .map_err(|e| HarnessError::algorithm("creating the optimiser", e))?;
        let b = config.batch_size;
        let scratch = Scratch {
            next_values: vec![0.0; b],
            target: vec![0.0; b],
            grad_raw: vec![0.0; b * raw_dim],
            grads: net.zero_grads(),
        };
        Ok(Self {
            ws: critic::workspace(&net, b, "NAF")?,
            target_ws: critic::workspace(&net, b, "target NAF")?,
            act_ws: critic::workspace(&net, 1, "NAF")?,
            head: NafHead::new(act_dim, config.diagonal),
            noise: ExplorationNoise::new(config.noise, config.exploration_noise, config.ou_theta, act_dim),
            target_net: net.clone(),
            net,
            adam,
            scratch,
            core,
            config,
        })
    }

    /// [`Naf::new`] with the env from a factory (the registry's signature).
    pub fn from_factory(config: NafConfig, env_fn: &crate::common::EnvFn, seed: u64) -> Result<Self> {
        Self::new(config, env_fn()?, seed)
    }

    /// [`Naf::load`] with the env from a factory (the registry's signature).
    pub fn load_from_factory(dir: &Path, env_fn: &crate::common::EnvFn) -> Result<Self> {
        Self::load(dir, env_fn()?)
    }

    /// The config.
    pub fn config(&self) -> &NafConfig {
        &self.config
    }

    /// Environment steps taken so far.
    pub fn steps(&self) -> u64 {
        self.core.step
    }

    /// Gradient updates so far.
    pub fn updates(&self) -> u64 {
        self.core.n_updates
    }

    /// The network (observation → `[V, m, L's lower triangle]`, see [`NafHead`]).
    pub fn network(&self) -> &FastMlp {
        &self.net
    }

    /// The head that turns the network's raw outputs into V, μ, A and Q.
    pub fn head(&self) -> &NafHead {
        &self.head
    }

    /// Loads an agent saved by [`Agent::save`] from checkpoint folder `dir`, for `env`.
    pub fn load(dir: &Path, env: Box<dyn Env>) -> Result<Self> {
        let (config, seed) = off_policy::checkpoint_config::<NafConfig>(dir, "naf")?;
        let mut agent = Self::new(config, env, seed)?;
        let meta = off_policy::load_q_weights(
            dir,
            "naf",
            "naf",
            (&mut agent.net, &mut agent.target_net, &mut agent.adam),
            agent.core.bonus.as_mut(),
        )?;
        agent.core.restore(&meta)?;
        Ok(agent)
    }

    /// μ(s) in the unit box, into the core's `unit_action`.
    fn greedy_action(&mut self, obs: &[f32]) -> Result<()> {
        let raw = critic::forward(&self.net, obs, 1, &mut self.act_ws, "NAF")?;
        self.head.mean_action(raw, &mut self.core.unit_action);
        Ok(())
    }
}

impl OffPolicyAgent for Naf {
    fn core(&mut self) -> &mut OffPolicyCore {
        &mut self.core
    }

    /// μ(s) plus the exploration noise.
    fn explore(&mut self) -> Result<()> {
        let obs = self.core.collector.observation()?;
        let raw = critic::forward(&self.net, obs, 1, &mut self.act_ws, "NAF")?;
        self.head.mean_action(raw, &mut self.core.unit_action);
        self.noise.perturb(&mut self.core.explore_rng, &mut self.core.unit_action);
        Ok(())
    }

    /// The Ornstein–Uhlenbeck state restarts from zero with each episode.
    fn after_env_step(&mut self, episode_ended: bool) {
        if episode_ended {
            self.noise.reset();
        }
    }

    /// One gradient step on a minibatch; logs the loss and the batch's mean Q(s, a).
    fn gradient_step(&mut self, losses: &mut LossMeans) -> Result<()> {
        let Self { config, core, scratch: s, net, target_net, adam, head, ws, target_ws, .. } = self;
        let (b, ad) = (config.batch_size, core.act_dim);
        let raw_dim = NafHead::raw_dim(ad);
        core.sample(b)?;
        let OffPolicyCore { batch, step, n_updates, .. } = core;

        // y = r + γ (1 − terminated) max_a' Q'(s', a') = r + γ (1 − terminated) V'(s') (notes §7.5).
        let raw_next = critic::forward(target_net, &batch.next_obs, b, target_ws, "target NAF")?;
        for (v, row) in s.next_values.iter_mut().zip(raw_next.chunks_exact(raw_dim)) {
            *v = NafHead::value(row);
        }
        critic::bellman_target(&batch.rewards, &batch.terminated, &s.next_values, config.gamma, &mut s.target);

        // Regression of Q(s, a) on y (notes §7.2), the gradient through the quadratic head by hand.
        let raw = critic::forward(net, &batch.obs, b, ws, "NAF")?;
        let delta_h = config.huber_delta as f32;
        let (mut loss, mut q_sum) = (0.0f64, 0.0f64);
        for (i, (row, grad_row)) in raw.chunks_exact(raw_dim).zip(s.grad_raw.chunks_exact_mut(raw_dim)).enumerate() {
            let action = &batch.actions[i * ad..(i + 1) * ad];
            let q = head.q_value(row, action);
            let delta = q - s.target[i];
            let (l, g) = match config.loss {
                QLoss::Huber => (huber(delta, delta_h), huber_grad(delta, delta_h)),
                QLoss::Mse => (0.5 * delta * delta, delta),
            };
            loss += f64::from(l);
            q_sum += f64::from(q);
            head.q_and_grad(row, action, g / b as f32, grad_row);
        }
        let loss = loss / b as f64;
        crate::harness::error::check_finite("NAF loss", loss, *step)?;
        critic::backward(net, ws, &s.grad_raw, &mut s.grads, "NAF")?;
        if config.max_grad_norm > 0.0 {
            fast::clip_grad_norm(&mut s.grads, config.max_grad_norm)
                .map_err(|e| HarnessError::algorithm("clipping the NAF gradient", e))?;
        }
        critic::adam_step(adam, net, &s.grads, "NAF")?;
        critic::polyak(target_net, net, config.tau)?;
        *n_updates += 1;
        losses.add("train/loss", loss);
        losses.add("train/q_mean", q_sum / b as f64);
        Ok(())
    }
}

impl Agent for Naf {
    fn algo_name(&self) -> &'static str {
        "naf"
    }

    fn act(&mut self, obs: &[f32], deterministic: bool) -> Result<Action> {
        self.core.check_obs(obs)?;
        self.greedy_action(obs)?;
        if !deterministic {
            self.noise.perturb_independent(&mut self.core.explore_rng, &mut self.core.unit_action);
        }
        Ok(self.core.env_action())
    }

    fn learn(&mut self, total_steps: u64, ctx: &mut TrainContext) -> Result<()> {
        off_policy::learn(self, total_steps, ctx)
    }

    fn save(&self, dir: &Path) -> Result<()> {
        let weights = off_policy::q_weight_set("naf", &self.net, &self.target_net, &self.adam)?;
        let weights = self.core.bonus_weights(weights)?;
        self.core.save(dir, &weights, &config_to_toml(&self.config)?, off_policy::adam_steps_extra(&self.adam))
    }

    fn save_resume_state(&self, out: &mut SnapshotWriter) -> Result<()> {
        self.core.save_snapshot(out)?;
        self.noise.save_snapshot(out);
        Ok(())
    }

    fn load_resume_state(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        self.core.load_snapshot(input)?;
        self.noise.load_snapshot(input)
    }
}
