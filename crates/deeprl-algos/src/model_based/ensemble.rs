//! A learned dynamics model with uncertainty (notes §10.3): an ensemble of networks, each
//! predicting a diagonal Gaussian over the state change and the reward,
//! `p_θk(Δs, r | s, a) = N(μ_θk(s, a), diag σ²_θk(s, a))`, trained by maximum likelihood.
//!
//! - Inputs `[s, a]` and targets `[s' − s, r]` are standardised with the data's mean and
//!   standard deviation (recomputed at every fit), so one learning rate suits every task.
//! - The log-variance is squashed softly into `[min_logvar, max_logvar]` (PETS's two
//!   softplus bounds, Chua et al. 2018), so a member cannot shrink its variance to zero on a few
//!   points and blow up the likelihood. Those two softplus functions collapse to
//!   `σ² = e^min + e^max · sigmoid(raw − max)`, which costs one `exp` instead of five
//!   transcendental calls in the planner's inner loop.
//! - Diversity (§10.3, "bootstrap ensembles"): each member starts from its own initialisation
//!   and draws its own mini-batches with replacement.
//!
//! [`ParticleModel`] puts the ensemble behind the planners' [`DynamicsModel`] trait: a plan's
//! state holds `P` particles, particle `p` is propagated by member `p mod K` for the whole
//! horizon, sampling each next state from that member's Gaussian, and a step's reward is the
//! particles' mean (§10.3's "sample θ, sample s_{t+1}, average the reward over samples";
//! PETS's TS∞ trajectory sampling).

use deeprl_core::seeding::DeepRng;
use deeprl_core::{CoreError, Space};
use deeprl_nn::fast::{self, FastMlp, Workspace};
use deeprl_nn::{Activation, AdamConfig, MlpConfig};
use rand::RngExt;

use crate::continuous::critic::{self, WeightSet};
use crate::harness::{HarnessError, Result};
use crate::planning::dynamics::{DynamicsModel, Transition};

/// Transitions `(s, a, r, s')` the model learns from, in flat row-major columns.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ModelData {
    obs_dim: usize,
    act_dim: usize,
    obs: Vec<f32>,
    actions: Vec<f32>,
    rewards: Vec<f32>,
    next_obs: Vec<f32>,
}

impl ModelData {
    /// An empty set of transitions with `obs_dim`-value states and `act_dim`-value actions.
    pub fn new(obs_dim: usize, act_dim: usize) -> Self {
        Self { obs_dim, act_dim, ..Self::default() }
    }

    /// Number of transitions.
    pub fn len(&self) -> usize {
        self.rewards.len()
    }

    /// Whether there is none.
    pub fn is_empty(&self) -> bool {
        self.rewards.is_empty()
    }

    /// Appends one transition; errors on a wrong length or a non-finite value.
    pub fn push(&mut self, obs: &[f32], action: &[f32], reward: f32, next_obs: &[f32]) -> Result<()> {
        if obs.len() != self.obs_dim || next_obs.len() != self.obs_dim || action.len() != self.act_dim {
            return Err(HarnessError::InvalidArgument(format!(
                "model data: expected states of {} and actions of {} values, got {}, {} and {}",
                self.obs_dim,
                self.act_dim,
                obs.len(),
                action.len(),
                next_obs.len()
            )));
        }
        let finite = obs.iter().chain(action).chain(next_obs).all(|v| v.is_finite()) && reward.is_finite();
        if !finite {
            return Err(HarnessError::InvalidArgument(
                "model data: a transition holds a NaN or infinite value (the environment diverged?)".into(),
            ));
        }
        self.obs.extend_from_slice(obs);
        self.actions.extend_from_slice(action);
        self.rewards.push(reward);
        self.next_obs.extend_from_slice(next_obs);
        Ok(())
    }

    /// Writes the model input `[s_i, a_i]` of transition `i` into `out`.
    fn input(&self, i: usize, out: &mut [f32]) {
        let (d, m) = (self.obs_dim, self.act_dim);
        out[..d].copy_from_slice(&self.obs[i * d..(i + 1) * d]);
        out[d..d + m].copy_from_slice(&self.actions[i * m..(i + 1) * m]);
    }

    /// Writes the model target `[s'_i − s_i, r_i]` of transition `i` into `out`.
    fn target(&self, i: usize, out: &mut [f32]) {
        let d = self.obs_dim;
        for (j, o) in out[..d].iter_mut().enumerate() {
            *o = self.next_obs[i * d + j] - self.obs[i * d + j];
        }
        out[d] = self.rewards[i];
    }

    /// Adds the columns to a checkpoint.
    pub(crate) fn save_into(&self, weights: WeightSet, prefix: &str) -> Result<WeightSet> {
        weights
            .vector(&format!("{prefix}.obs"), &self.obs)?
            .vector(&format!("{prefix}.actions"), &self.actions)?
            .vector(&format!("{prefix}.rewards"), &self.rewards)?
            .vector(&format!("{prefix}.next_obs"), &self.next_obs)
    }

    /// Replaces the columns with those of a checkpoint; errors if their lengths disagree.
    pub(crate) fn load_from(
        &mut self,
        obs: Vec<f32>,
        actions: Vec<f32>,
        rewards: Vec<f32>,
        next_obs: Vec<f32>,
    ) -> Result<()> {
        let n = rewards.len();
        if obs.len() != n * self.obs_dim || next_obs.len() != n * self.obs_dim || actions.len() != n * self.act_dim {
            return Err(HarnessError::InvalidArgument(format!(
                "checkpoint model data: {n} rewards but {} states, {} actions and {} next states",
                obs.len(),
                actions.len(),
                next_obs.len()
            )));
        }
        (self.obs, self.actions, self.rewards, self.next_obs) = (obs, actions, rewards, next_obs);
        Ok(())
    }
}

/// Settings of a [`ProbabilisticEnsemble`].
#[derive(Clone, Debug, PartialEq)]
pub struct EnsembleSettings {
    /// Number of members `K`.
    pub members: usize,
    /// Hidden widths of each member.
    pub hidden_sizes: Vec<usize>,
    /// Hidden activation.
    pub activation: Activation,
    /// Adam learning rate.
    pub learning_rate: f64,
    /// L2 penalty on the weights (Adam's coupled weight decay).
    pub weight_decay: f64,
    /// Mini-batch size of the likelihood fit.
    pub batch_size: usize,
    /// Upper bound of the predicted log-variance (standardised units).
    pub max_logvar: f32,
    /// Lower bound of the predicted log-variance (standardised units).
    pub min_logvar: f32,
}

/// Mean losses of one [`ProbabilisticEnsemble::fit`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FitReport {
    /// Gradient steps each member took.
    pub updates: usize,
    /// Mean Gaussian negative log-likelihood per target value (standardised, without the
    /// constant `½ log 2π`), over every member's mini-batches.
    pub nll: f64,
    /// Mean squared error of the predicted means (standardised units).
    pub mse: f64,
}

/// The bounded variance `e^min + e^max · sigmoid(raw − max)`: with `softplus(x) = log(1 + eˣ)`
/// this is `exp(min + softplus(max − softplus(max − raw) − min))`, PETS's bounded log-variance.
pub fn bounded_variance(raw: f32, min: f32, max: f32) -> f32 {
    min.exp() + max.exp() / (1.0 + (max - raw).exp())
}

/// The bounded log-variance `log(`[`bounded_variance`]`)` and its derivative with respect to `raw`.
pub fn bounded_logvar(raw: f32, min: f32, max: f32) -> (f32, f32) {
    let s = 1.0 / (1.0 + (max - raw).exp());
    let var = min.exp() + max.exp() * s;
    (var.ln(), max.exp() * s * (1.0 - s) / var)
}

/// Mean of `½ ((y − μ)² e^{−lv} + lv)` over the `rows × dim` targets and its gradient with
/// respect to the network's raw outputs `[μ, raw log-variance]` (`rows × 2 dim`).
pub fn gaussian_nll_and_grad(out: &[f32], y: &[f32], dim: usize, min: f32, max: f32, grad: &mut [f32]) -> (f64, f64) {
    let rows = y.len() / dim;
    let scale = 1.0 / (rows * dim) as f32;
    let (mut nll, mut se) = (0.0f64, 0.0f64);
    for ((o, t), g) in out.chunks_exact(2 * dim).zip(y.chunks_exact(dim)).zip(grad.chunks_exact_mut(2 * dim)) {
        for j in 0..dim {
            let (logvar, dlogvar) = bounded_logvar(o[dim + j], min, max);
            let inv_var = (-logvar).exp();
            let err = o[j] - t[j];
            nll += f64::from(0.5 * (err * err * inv_var + logvar));
            se += f64::from(err * err);
            g[j] = err * inv_var * scale;
            g[dim + j] = 0.5 * (1.0 - err * err * inv_var) * dlogvar * scale;
        }
    }
    let n = (rows * dim) as f64;
    (nll / n, se / n)
}

/// `K` Gaussian dynamics-and-reward networks with their optimisers and standardisation.
pub struct ProbabilisticEnsemble {
    settings: EnsembleSettings,
    obs_dim: usize,
    act_dim: usize,
    members: Vec<FastMlp>,
    adams: Vec<fast::Adam>,
    /// Standardisation of the inputs `[s, a]` and targets `[Δs, r]`.
    input_mean: Vec<f32>,
    input_std: Vec<f32>,
    target_mean: Vec<f32>,
    target_std: Vec<f32>,
    train_ws: Workspace,
    /// One forward workspace per member for planning, grown to the rows asked for.
    plan_ws: Vec<Workspace>,
    /// Standardised planning inputs.
    plan_x: Vec<f32>,
    grads: Vec<f32>,
    batch_x: Vec<f32>,
    batch_y: Vec<f32>,
    grad_out: Vec<f32>,
}

impl std::fmt::Debug for ProbabilisticEnsemble {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ProbabilisticEnsemble")
            .field("members", &self.members.len())
            .field("obs_dim", &self.obs_dim)
            .field("act_dim", &self.act_dim)
            .finish_non_exhaustive()
    }
}

impl ProbabilisticEnsemble {
    /// A fresh ensemble for `obs_dim`-value states and `act_dim`-value actions.
    pub fn new(settings: EnsembleSettings, obs_dim: usize, act_dim: usize, rng: &mut DeepRng) -> Result<Self> {
        if settings.members == 0 || settings.batch_size == 0 || settings.hidden_sizes.contains(&0) {
            return Err(HarnessError::InvalidConfig(format!(
                "the model ensemble needs members >= 1, batch_size >= 1 and positive hidden sizes, got {settings:?}"
            )));
        }
        if !(settings.min_logvar.is_finite()
            && settings.max_logvar.is_finite()
            && settings.min_logvar < settings.max_logvar)
        {
            return Err(HarnessError::InvalidConfig(format!(
                "the model's log-variance bounds need min_logvar < max_logvar, got {} and {}",
                settings.min_logvar, settings.max_logvar
            )));
        }
        let (in_dim, out_dim) = (obs_dim + act_dim, obs_dim + 1);
        let net = MlpConfig::new(in_dim, &settings.hidden_sizes, 2 * out_dim)
            .activation(settings.activation)
            .output_activation(Activation::Identity);
        let members = (0..settings.members)
            .map(|k| critic::build_net(&net, &format!("model member {k}"), rng))
            .collect::<Result<Vec<_>>>()?;
        let adam =
            AdamConfig { lr: settings.learning_rate, weight_decay: settings.weight_decay, ..AdamConfig::default() };
        let adams = members
            .iter()
            .map(|m| {
                fast::Adam::new(m.num_params(), adam)
                    .map_err(|e| HarnessError::algorithm("creating the model optimiser", e))
            })
            .collect::<Result<Vec<_>>>()?;
        let b = settings.batch_size;
        Ok(Self {
            train_ws: critic::workspace(&members[0], b, "model")?,
            plan_ws: Vec::new(),
            plan_x: Vec::new(),
            grads: members[0].zero_grads(),
            batch_x: vec![0.0; b * in_dim],
            batch_y: vec![0.0; b * out_dim],
            grad_out: vec![0.0; b * 2 * out_dim],
            input_mean: vec![0.0; in_dim],
            input_std: vec![1.0; in_dim],
            target_mean: vec![0.0; out_dim],
            target_std: vec![1.0; out_dim],
            members,
            adams,
            obs_dim,
            act_dim,
            settings,
        })
    }

    /// Number of members.
    pub fn len(&self) -> usize {
        self.members.len()
    }

    /// Whether the ensemble has no member (never: construction needs one).
    pub fn is_empty(&self) -> bool {
        self.members.is_empty()
    }

    /// State values per prediction.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    /// Action values per prediction.
    pub fn act_dim(&self) -> usize {
        self.act_dim
    }

    /// Recomputes the standardisation from `data` (a constant column keeps a unit scale).
    fn standardise(&mut self, data: &ModelData) {
        let (in_dim, out_dim) = (self.obs_dim + self.act_dim, self.obs_dim + 1);
        let n = data.len() as f64;
        let mut x = vec![0.0f32; in_dim];
        let mut y = vec![0.0f32; out_dim];
        let (mut sx, mut sxx) = (vec![0.0f64; in_dim], vec![0.0f64; in_dim]);
        let (mut sy, mut syy) = (vec![0.0f64; out_dim], vec![0.0f64; out_dim]);
        for i in 0..data.len() {
            data.input(i, &mut x);
            data.target(i, &mut y);
            for (j, &v) in x.iter().enumerate() {
                sx[j] += f64::from(v);
                sxx[j] += f64::from(v) * f64::from(v);
            }
            for (j, &v) in y.iter().enumerate() {
                sy[j] += f64::from(v);
                syy[j] += f64::from(v) * f64::from(v);
            }
        }
        let moments = |s: &[f64], ss: &[f64], mean: &mut [f32], std: &mut [f32]| {
            for j in 0..s.len() {
                let m = s[j] / n;
                let var = (ss[j] / n - m * m).max(0.0);
                mean[j] = m as f32;
                std[j] = if var.sqrt() > 1e-6 { var.sqrt() as f32 } else { 1.0 };
            }
        };
        moments(&sx, &sxx, &mut self.input_mean, &mut self.input_std);
        moments(&sy, &syy, &mut self.target_mean, &mut self.target_std);
    }

    /// Fits every member to `data` by maximum likelihood: `epochs` passes' worth of
    /// mini-batches (at least one), each member drawing its own rows with replacement.
    pub fn fit(&mut self, data: &ModelData, epochs: usize, rng: &mut DeepRng, step: u64) -> Result<FitReport> {
        if data.is_empty() {
            return Err(HarnessError::InvalidArgument("the dynamics model cannot be fitted to no data".into()));
        }
        if data.obs_dim != self.obs_dim || data.act_dim != self.act_dim {
            return Err(HarnessError::InvalidArgument(format!(
                "model data of {}-value states and {}-value actions for an ensemble of {} and {}",
                data.obs_dim, data.act_dim, self.obs_dim, self.act_dim
            )));
        }
        self.standardise(data);
        let (in_dim, out_dim) = (self.obs_dim + self.act_dim, self.obs_dim + 1);
        let b = self.settings.batch_size;
        let updates = (epochs * data.len()).div_ceil(b).max(1);
        let (mut nll_sum, mut mse_sum) = (0.0, 0.0);
        for k in 0..self.members.len() {
            for _ in 0..updates {
                for r in 0..b {
                    let i = rng.random_range(0..data.len());
                    let x = &mut self.batch_x[r * in_dim..(r + 1) * in_dim];
                    data.input(i, x);
                    for (j, v) in x.iter_mut().enumerate() {
                        *v = (*v - self.input_mean[j]) / self.input_std[j];
                    }
                    let y = &mut self.batch_y[r * out_dim..(r + 1) * out_dim];
                    data.target(i, y);
                    for (j, v) in y.iter_mut().enumerate() {
                        *v = (*v - self.target_mean[j]) / self.target_std[j];
                    }
                }
                let net = &mut self.members[k];
                // max_θ Σ log N(y; μ_θ(x), σ²_θ(x)): the Gaussian likelihood of §10.3's p(s'|s, a, θ).
                let out = critic::forward(net, &self.batch_x, b, &mut self.train_ws, "model")?;
                let (min, max) = (self.settings.min_logvar, self.settings.max_logvar);
                let (nll, mse) = gaussian_nll_and_grad(out, &self.batch_y, out_dim, min, max, &mut self.grad_out);
                critic::check_finite("dynamics model likelihood", nll, step)?;
                critic::backward(net, &mut self.train_ws, &self.grad_out, &mut self.grads, "model")?;
                critic::adam_step(&mut self.adams[k], net, &self.grads, "model")?;
                nll_sum += nll;
                mse_sum += mse;
            }
        }
        let count = (updates * self.members.len()) as f64;
        Ok(FitReport { updates, nll: nll_sum / count, mse: mse_sum / count })
    }

    /// Member `k`'s Gaussian for `rows` inputs `[s, a]` (raw units, `rows × (obs_dim +
    /// act_dim)`): writes the mean and standard deviation of `[Δs, r]` (raw units, `rows ×
    /// (obs_dim + 1)` each).
    pub fn predict(&mut self, k: usize, inputs: &[f32], rows: usize, mean: &mut [f32], std: &mut [f32]) -> Result<()> {
        let (in_dim, out_dim) = (self.obs_dim + self.act_dim, self.obs_dim + 1);
        if k >= self.members.len()
            || inputs.len() != rows * in_dim
            || mean.len() != rows * out_dim
            || std.len() != rows * out_dim
        {
            return Err(HarnessError::InvalidArgument(format!(
                "model prediction: member {k} of {}, {} input values for {rows} rows of {in_dim}, outputs {} and {} for {}",
                self.members.len(),
                inputs.len(),
                mean.len(),
                std.len(),
                rows * out_dim
            )));
        }
        if self.plan_ws.len() != self.members.len() || self.plan_ws.iter().any(|ws| ws.max_batch() < rows) {
            let capacity = rows.max(self.plan_ws.first().map_or(0, Workspace::max_batch));
            self.plan_ws =
                self.members.iter().map(|m| critic::workspace(m, capacity, "model")).collect::<Result<Vec<_>>>()?;
        }
        self.plan_x.resize(inputs.len(), 0.0);
        for (row, src) in self.plan_x.chunks_exact_mut(in_dim).zip(inputs.chunks_exact(in_dim)) {
            for (j, (v, &x)) in row.iter_mut().zip(src).enumerate() {
                *v = (x - self.input_mean[j]) / self.input_std[j];
            }
        }
        let out = critic::forward(&self.members[k], &self.plan_x, rows, &mut self.plan_ws[k], "model")?;
        let (min, max) = (self.settings.min_logvar, self.settings.max_logvar);
        for ((o, mu), sd) in
            out.chunks_exact(2 * out_dim).zip(mean.chunks_exact_mut(out_dim)).zip(std.chunks_exact_mut(out_dim))
        {
            for j in 0..out_dim {
                mu[j] = o[j] * self.target_std[j] + self.target_mean[j];
                sd[j] = bounded_variance(o[out_dim + j], min, max).sqrt() * self.target_std[j];
            }
        }
        Ok(())
    }

    /// Adds the members, their Adam moments and the standardisation to a checkpoint.
    pub(crate) fn save_into(&self, mut weights: WeightSet) -> Result<WeightSet> {
        for (k, (net, adam)) in self.members.iter().zip(&self.adams).enumerate() {
            weights = weights.net(&format!("model{k}"), net)?.adam(&format!("model{k}"), adam)?;
        }
        weights
            .vector("model.input_mean", &self.input_mean)?
            .vector("model.input_std", &self.input_std)?
            .vector("model.target_mean", &self.target_mean)?
            .vector("model.target_std", &self.target_std)
    }

    /// Restores what [`save_into`](Self::save_into) wrote (`adam_steps`: each member's Adam step count).
    pub(crate) fn load_from(&mut self, weights: &WeightSet, adam_steps: u64) -> Result<()> {
        for (k, (net, adam)) in self.members.iter_mut().zip(&mut self.adams).enumerate() {
            weights.load_net(&format!("model{k}"), net)?;
            weights.load_adam(&format!("model{k}"), adam, adam_steps)?;
        }
        let (in_dim, out_dim) = (self.obs_dim + self.act_dim, self.obs_dim + 1);
        for (name, dst, len) in [
            ("model.input_mean", &mut self.input_mean, in_dim),
            ("model.input_std", &mut self.input_std, in_dim),
            ("model.target_mean", &mut self.target_mean, out_dim),
            ("model.target_std", &mut self.target_std, out_dim),
        ] {
            let v = weights.load_vector(name)?;
            if v.len() != len {
                return Err(HarnessError::InvalidArgument(format!(
                    "checkpoint {name}: {} values, expected {len}",
                    v.len()
                )));
            }
            *dst = v;
        }
        Ok(())
    }

    /// Adam steps member 0 has taken (all members take the same number).
    pub fn adam_steps(&self) -> u64 {
        self.adams.first().map_or(0, fast::Adam::steps)
    }
}

/// The ensemble as a planning model over `particles` copies of the state (see the module
/// docs): the model state is `particles × obs_dim` values, the action that of the env.
pub struct ParticleModel<'a> {
    ensemble: &'a mut ProbabilisticEnsemble,
    action_space: &'a Space,
    particles: usize,
    /// Draws the next-state noise; `None` propagates the means.
    rng: Option<&'a mut DeepRng>,
    inputs: Vec<f32>,
    mean: Vec<f32>,
    std: Vec<f32>,
    /// N(0, 1) draws for one member's rows.
    noise: Vec<f32>,
    /// Where row `r` of a member's batch comes from: (plan row, particle).
    origin: Vec<(usize, usize)>,
}

impl<'a> ParticleModel<'a> {
    /// The planning model; `particles` must be a multiple of the ensemble's size.
    pub fn new(
        ensemble: &'a mut ProbabilisticEnsemble,
        action_space: &'a Space,
        particles: usize,
        rng: Option<&'a mut DeepRng>,
    ) -> Result<Self> {
        if particles == 0 || !particles.is_multiple_of(ensemble.len()) {
            return Err(HarnessError::InvalidConfig(format!(
                "particles ({particles}) must be a positive multiple of the ensemble size ({})",
                ensemble.len()
            )));
        }
        if action_space.flat_dim() != ensemble.act_dim {
            return Err(HarnessError::InvalidArgument(format!(
                "the model takes {}-value actions, the action space {action_space} has {}",
                ensemble.act_dim,
                action_space.flat_dim()
            )));
        }
        Ok(Self {
            ensemble,
            action_space,
            particles,
            rng,
            inputs: Vec::new(),
            mean: Vec::new(),
            std: Vec::new(),
            noise: Vec::new(),
            origin: Vec::new(),
        })
    }

    /// The plan start state of an observation: `particles` copies of it.
    pub fn start_state(&self, obs: &[f32]) -> Vec<f64> {
        obs.iter().map(|&v| f64::from(v)).collect::<Vec<_>>().repeat(self.particles)
    }
}

impl DynamicsModel for ParticleModel<'_> {
    fn state_dim(&self) -> usize {
        self.particles * self.ensemble.obs_dim
    }

    fn action_space(&self) -> &Space {
        self.action_space
    }

    fn step(&mut self, state: &[f64], action: &[f64], next_state: &mut [f64]) -> deeprl_core::Result<Transition> {
        let mut t = [Transition::default()];
        self.step_batch(state, action, next_state, &mut t)?;
        Ok(t[0])
    }

    fn step_batch(
        &mut self,
        states: &[f64],
        actions: &[f64],
        next_states: &mut [f64],
        transitions: &mut [Transition],
    ) -> deeprl_core::Result<()> {
        let (d, m, p) = (self.ensemble.obs_dim, self.ensemble.act_dim, self.particles);
        let n = transitions.len();
        if states.len() != n * p * d || next_states.len() != n * p * d || actions.len() != n * m {
            return Err(CoreError::Shape(format!(
                "particle model step of {n} rows: states {} and next states {} (want {}), actions {} (want {})",
                states.len(),
                next_states.len(),
                n * p * d,
                actions.len(),
                n * m
            )));
        }
        let members = self.ensemble.len();
        let rows = n * p / members;
        let out_dim = d + 1;
        self.inputs.resize(rows * (d + m), 0.0);
        self.mean.resize(rows * out_dim, 0.0);
        self.std.resize(rows * out_dim, 0.0);
        transitions.iter_mut().for_each(|t| *t = Transition::default());
        for k in 0..members {
            // Member k carries particles k, k + K, k + 2K, … of every plan row (TS∞).
            self.origin.clear();
            for i in 0..n {
                for particle in (k..p).step_by(members) {
                    self.origin.push((i, particle));
                }
            }
            for (r, &(i, particle)) in self.origin.iter().enumerate() {
                let row = &mut self.inputs[r * (d + m)..(r + 1) * (d + m)];
                let s = &states[(i * p + particle) * d..(i * p + particle + 1) * d];
                for (dst, &v) in row[..d].iter_mut().zip(s) {
                    *dst = v as f32;
                }
                for (dst, &v) in row[d..].iter_mut().zip(&actions[i * m..(i + 1) * m]) {
                    *dst = v as f32;
                }
            }
            self.ensemble
                .predict(k, &self.inputs, rows, &mut self.mean, &mut self.std)
                .map_err(|e| CoreError::InvalidArgument(format!("dynamics model: {e}")))?;
            // The sampled change: μ + σ ε, or μ alone when propagating means.
            self.noise.resize(rows * out_dim, 0.0);
            match self.rng.as_deref_mut() {
                Some(rng) => critic::fill_standard_normal(rng, &mut self.noise),
                None => self.noise.iter_mut().for_each(|e| *e = 0.0),
            }
            for (r, &(i, particle)) in self.origin.iter().enumerate() {
                let span = r * out_dim..(r + 1) * out_dim;
                let (mu, sd, eps) = (&self.mean[span.clone()], &self.std[span.clone()], &self.noise[span]);
                let change = |j: usize| f64::from(mu[j] + sd[j] * eps[j]);
                let base = (i * p + particle) * d;
                for j in 0..d {
                    next_states[base + j] = states[base + j] + change(j);
                }
                transitions[i].reward += change(d) / p as f64;
            }
        }
        Ok(())
    }
}
