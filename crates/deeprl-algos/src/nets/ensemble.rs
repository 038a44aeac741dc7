//! A learned dynamics model with uncertainty (notes §10.3): an ensemble of networks, each
//! predicting a diagonal Gaussian over the state change and the reward,
//! `p_θk(Δs, r | s, a) = N(μ_θk(s, a), diag σ²_θk(s, a))`, and the probability that the
//! transition terminates the episode (a Bernoulli logit), trained by maximum likelihood.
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
//! The model-based learners use it two ways: PETS plans through it (`model_based::particles`),
//! MBPO rolls the policy out in it to fill a replay buffer (`continuous::mbpo`).

use deeprl_core::buffers::ReplayBuffer;
use deeprl_core::seeding::DeepRng;
use deeprl_nn::fast::{self, FastMlp, Workspace};
use deeprl_nn::{Activation, AdamConfig, MlpConfig};
use rand::RngExt;

use crate::common::checkpoint::WeightSet;
use crate::harness::{HarnessError, Result};
use crate::nets::critic;

/// Transitions `(s, a, r, s')` the model learns from, in flat row-major columns.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ModelData {
    obs_dim: usize,
    act_dim: usize,
    obs: Vec<f32>,
    actions: Vec<f32>,
    rewards: Vec<f32>,
    next_obs: Vec<f32>,
    /// 1 where the transition terminated the episode, else 0.
    terminated: Vec<f32>,
}

impl ModelData {
    /// An empty set of transitions with `obs_dim`-value states and `act_dim`-value actions.
    pub fn new(obs_dim: usize, act_dim: usize) -> Self {
        Self { obs_dim, act_dim, ..Self::default() }
    }

    /// Replaces the transitions with those of a replay buffer (actions as the buffer stores
    /// them: the off-policy learners' unit box), keeping the allocations.
    pub fn fill_from_replay(&mut self, buffer: &ReplayBuffer) -> Result<()> {
        if buffer.obs_dim() != self.obs_dim || buffer.action_dim() != self.act_dim {
            return Err(HarnessError::InvalidArgument(format!(
                "model data of {}-value states and {}-value actions from a buffer of {} and {}",
                self.obs_dim,
                self.act_dim,
                buffer.obs_dim(),
                buffer.action_dim()
            )));
        }
        for column in [&mut self.obs, &mut self.actions, &mut self.rewards, &mut self.next_obs, &mut self.terminated] {
            column.clear();
        }
        for t in (0..buffer.len()).filter_map(|i| buffer.get(i)) {
            self.push(t.obs, t.action, t.reward, t.next_obs, t.terminated)?;
        }
        Ok(())
    }

    /// The state of transition `i` (panics past the end, like indexing).
    pub fn observation(&self, i: usize) -> &[f32] {
        &self.obs[i * self.obs_dim..(i + 1) * self.obs_dim]
    }

    /// Number of transitions.
    pub fn len(&self) -> usize {
        self.rewards.len()
    }

    /// Whether there is none.
    pub fn is_empty(&self) -> bool {
        self.rewards.is_empty()
    }

    /// Appends one transition (`terminated`: the MDP ended there; a time limit is not an
    /// end); errors on a wrong length or a non-finite value.
    pub fn push(&mut self, obs: &[f32], action: &[f32], reward: f32, next_obs: &[f32], terminated: bool) -> Result<()> {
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
        self.terminated.push(if terminated { 1.0 } else { 0.0 });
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
            .vector(&format!("{prefix}.next_obs"), &self.next_obs)?
            .vector(&format!("{prefix}.terminated"), &self.terminated)
    }

    /// Replaces the columns with those a checkpoint holds under `prefix`; errors if their
    /// lengths disagree.
    pub(crate) fn load_from(&mut self, weights: &WeightSet, prefix: &str) -> Result<()> {
        let column = |name: &str| weights.load_vector(&format!("{prefix}.{name}"));
        let (obs, actions, rewards) = (column("obs")?, column("actions")?, column("rewards")?);
        let (next_obs, terminated) = (column("next_obs")?, column("terminated")?);
        let n = rewards.len();
        if obs.len() != n * self.obs_dim
            || next_obs.len() != n * self.obs_dim
            || actions.len() != n * self.act_dim
            || terminated.len() != n
        {
            return Err(HarnessError::InvalidArgument(format!(
                "checkpoint model data: {n} rewards but {} states, {} actions, {} next states and {} flags",
                obs.len(),
                actions.len(),
                next_obs.len(),
                terminated.len()
            )));
        }
        (self.obs, self.actions, self.rewards, self.next_obs, self.terminated) =
            (obs, actions, rewards, next_obs, terminated);
        Ok(())
    }

    /// Whether any transition terminated its episode.
    pub fn any_terminated(&self) -> bool {
        self.terminated.iter().any(|&t| t > 0.5)
    }

    /// Adds zero columns of `len` transitions under `prefix`: the layout the checkpoint
    /// loader fills.
    pub(crate) fn layout_into(&self, weights: WeightSet, prefix: &str, len: usize) -> Result<WeightSet> {
        let (d, m) = (self.obs_dim, self.act_dim);
        weights
            .vector(&format!("{prefix}.obs"), &vec![0.0; len * d])?
            .vector(&format!("{prefix}.actions"), &vec![0.0; len * m])?
            .vector(&format!("{prefix}.rewards"), &vec![0.0; len])?
            .vector(&format!("{prefix}.next_obs"), &vec![0.0; len * d])?
            .vector(&format!("{prefix}.terminated"), &vec![0.0; len])
    }
}

/// `(x − mean) / std` column by column of the row-major `inputs` into `out` (the ensemble's
/// input standardisation, shared by planning and the differentiable step).
fn standardise_rows(inputs: &[f32], mean: &[f32], std: &[f32], out: &mut Vec<f32>) {
    out.clear();
    let width = mean.len().max(1);
    out.extend(inputs.iter().enumerate().map(|(i, &x)| (x - mean[i % width]) / std[i % width]));
}

/// The workspace of one differentiable model step ([`ProbabilisticEnsemble::mean_forward`]).
pub struct MeanStep {
    ws: Workspace,
    x: Vec<f32>,
    grad_out: Vec<f32>,
    grads: Vec<f32>,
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
    /// Mean binary cross-entropy of the termination predictions.
    pub termination_bce: f64,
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

/// Mean binary cross-entropy `softplus(z) − y z` of termination logits `z` against flags `y`,
/// and its gradient `(sigmoid(z) − y) · scale` written into `grad`.
pub fn bernoulli_bce_and_grad(logits: &[f32], flags: &[f32], scale: f32, grad: &mut [f32]) -> f64 {
    let mut sum = 0.0f64;
    for ((&z, &y), g) in logits.iter().zip(flags).zip(grad.iter_mut()) {
        let softplus = z.max(0.0) + (-z.abs()).exp().ln_1p();
        sum += f64::from(softplus - y * z);
        *g = (1.0 / (1.0 + (-z).exp()) - y) * scale;
    }
    sum / logits.len().max(1) as f64
}

/// `K` Gaussian dynamics-and-reward networks with termination heads, their optimisers and
/// standardisation. Each network's output is `[μ (d + 1), raw log-variance (d + 1), logit]`.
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
    /// Whether the data fitted so far ever terminated: until it has, predictions say "never"
    /// (a head fitted to all-zero flags still says a percent or two, which compounds over a
    /// horizon like an unwanted discount).
    terminations_seen: bool,
    grads: Vec<f32>,
    /// Layers every fit leaves as they are (`freeze`).
    frozen: critic::FrozenLayers,
    batch_x: Vec<f32>,
    batch_y: Vec<f32>,
    batch_done: Vec<f32>,
    gauss_out: Vec<f32>,
    gauss_grad: Vec<f32>,
    logits: Vec<f32>,
    logit_grad: Vec<f32>,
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
        let net = MlpConfig::new(in_dim, &settings.hidden_sizes, 2 * out_dim + 1)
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
            terminations_seen: false,
            grads: members[0].zero_grads(),
            frozen: critic::FrozenLayers::default(),
            batch_x: vec![0.0; b * in_dim],
            batch_y: vec![0.0; b * out_dim],
            batch_done: vec![0.0; b],
            gauss_out: vec![0.0; b * 2 * out_dim],
            gauss_grad: vec![0.0; b * 2 * out_dim],
            logits: vec![0.0; b],
            logit_grad: vec![0.0; b],
            grad_out: vec![0.0; b * (2 * out_dim + 1)],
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

    /// Keeps the layers `names` of the members (`"model0.1"`, or a whole member `"model2"`) as
    /// they are in every later fit, for fine-tuning a transferred model (notes §15.1); an
    /// unknown name is an error listing the layers.
    pub fn freeze(&mut self, names: &[String]) -> Result<()> {
        let labels: Vec<String> = (0..self.members.len()).map(|k| format!("model{k}")).collect();
        let nets: Vec<(&str, &FastMlp)> = labels.iter().map(String::as_str).zip(&self.members).collect();
        self.frozen = critic::FrozenLayers::new(names, &nets)?;
        Ok(())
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
        self.terminations_seen = data.any_terminated();
        let (in_dim, out_dim) = (self.obs_dim + self.act_dim, self.obs_dim + 1);
        let b = self.settings.batch_size;
        let updates = (epochs * data.len()).div_ceil(b).max(1);
        let (mut nll_sum, mut mse_sum, mut bce_sum) = (0.0, 0.0, 0.0);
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
                    self.batch_done[r] = data.terminated[i];
                }
                let net = &mut self.members[k];
                // max_θ Σ log N(y; μ_θ(x), σ²_θ(x)): the Gaussian likelihood of §10.3's p(s'|s, a, θ).
                // Plus the Bernoulli likelihood of the termination flags.
                let out = critic::forward(net, &self.batch_x, b, &mut self.train_ws, "model")?;
                let width = 2 * out_dim + 1;
                for ((row, gauss), logit) in
                    out.chunks_exact(width).zip(self.gauss_out.chunks_exact_mut(2 * out_dim)).zip(&mut self.logits)
                {
                    gauss.copy_from_slice(&row[..2 * out_dim]);
                    *logit = row[2 * out_dim];
                }
                let (min, max) = (self.settings.min_logvar, self.settings.max_logvar);
                let (nll, mse) =
                    gaussian_nll_and_grad(&self.gauss_out, &self.batch_y, out_dim, min, max, &mut self.gauss_grad);
                let bce = bernoulli_bce_and_grad(&self.logits, &self.batch_done, 1.0 / b as f32, &mut self.logit_grad);
                for ((row, gauss), g) in self
                    .grad_out
                    .chunks_exact_mut(width)
                    .zip(self.gauss_grad.chunks_exact(2 * out_dim))
                    .zip(&self.logit_grad)
                {
                    row[..2 * out_dim].copy_from_slice(gauss);
                    row[2 * out_dim] = *g;
                }
                crate::harness::error::check_finite("dynamics model likelihood", nll + bce, step)?;
                critic::backward(net, &mut self.train_ws, &self.grad_out, &mut self.grads, "model")?;
                self.frozen.zero(k, &mut self.grads);
                // The weight penalty inside Adam's gradient would still shrink a frozen layer.
                let kept = self.frozen.save(k, net.params());
                critic::adam_step(&mut self.adams[k], net, &self.grads, "model")?;
                self.frozen.restore(k, &kept, net.params_mut());
                nll_sum += nll;
                mse_sum += mse;
                bce_sum += bce;
            }
        }
        let count = (updates * self.members.len()) as f64;
        Ok(FitReport { updates, nll: nll_sum / count, mse: mse_sum / count, termination_bce: bce_sum / count })
    }

    /// Member `k`'s prediction for `rows` inputs `[s, a]` (raw units, `rows × (obs_dim +
    /// act_dim)`): writes the mean and standard deviation of `[Δs, r]` (raw units, `rows ×
    /// (obs_dim + 1)` each) and the probability that each transition terminates (`rows`; 0
    /// while the fitted data never terminated).
    pub fn predict(
        &mut self,
        k: usize,
        inputs: &[f32],
        rows: usize,
        mean: &mut [f32],
        std: &mut [f32],
        p_terminated: &mut [f32],
    ) -> Result<()> {
        let (in_dim, out_dim) = (self.obs_dim + self.act_dim, self.obs_dim + 1);
        if k >= self.members.len()
            || inputs.len() != rows * in_dim
            || mean.len() != rows * out_dim
            || std.len() != rows * out_dim
            || p_terminated.len() != rows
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
        standardise_rows(inputs, &self.input_mean, &self.input_std, &mut self.plan_x);
        let out = critic::forward(&self.members[k], &self.plan_x, rows, &mut self.plan_ws[k], "model")?;
        let (min, max) = (self.settings.min_logvar, self.settings.max_logvar);
        let rows_out = out.chunks_exact(2 * out_dim + 1);
        for (((o, mu), sd), done) in
            rows_out.zip(mean.chunks_exact_mut(out_dim)).zip(std.chunks_exact_mut(out_dim)).zip(p_terminated.iter_mut())
        {
            for j in 0..out_dim {
                mu[j] = o[j] * self.target_std[j] + self.target_mean[j];
                sd[j] = bounded_variance(o[out_dim + j], min, max).sqrt() * self.target_std[j];
            }
            *done = if self.terminations_seen { 1.0 / (1.0 + (-o[2 * out_dim]).exp()) } else { 0.0 };
        }
        Ok(())
    }

    /// A workspace for [`mean_forward`](Self::mean_forward) on up to `rows` rows.
    pub fn mean_workspace(&self, rows: usize) -> Result<MeanStep> {
        let net = self.members.first().ok_or_else(|| HarnessError::InvalidArgument("an empty ensemble".into()))?;
        Ok(MeanStep {
            ws: critic::workspace(net, rows, "model")?,
            x: Vec::new(),
            grad_out: Vec::new(),
            grads: Vec::new(),
        })
    }

    /// Member `k`'s mean `[Δs, r]` for `rows` raw inputs `[s, a]` into `mean` (raw units),
    /// keeping what [`mean_input_gradient`](Self::mean_input_gradient) needs in `step`: the
    /// differentiable model of backpropagation through a learned model (notes §11.2).
    pub fn mean_forward(
        &self,
        k: usize,
        inputs: &[f32],
        rows: usize,
        step: &mut MeanStep,
        mean: &mut [f32],
    ) -> Result<()> {
        let (in_dim, out_dim) = (self.obs_dim + self.act_dim, self.obs_dim + 1);
        let net = self.members.get(k).ok_or_else(|| HarnessError::InvalidArgument(format!("no member {k}")))?;
        if inputs.len() != rows * in_dim || mean.len() != rows * out_dim {
            return Err(HarnessError::InvalidArgument(format!(
                "model mean step: {} inputs and {} outputs for {rows} rows of {in_dim} -> {out_dim}",
                inputs.len(),
                mean.len()
            )));
        }
        standardise_rows(inputs, &self.input_mean, &self.input_std, &mut step.x);
        let out = critic::forward(net, &step.x, rows, &mut step.ws, "model")?;
        for (o, m) in out.chunks_exact(2 * out_dim + 1).zip(mean.chunks_exact_mut(out_dim)) {
            for j in 0..out_dim {
                m[j] = o[j] * self.target_std[j] + self.target_mean[j];
            }
        }
        Ok(())
    }

    /// `∂J/∂[s, a]` (raw units, `rows × (obs_dim + act_dim)`) of the last
    /// [`mean_forward`](Self::mean_forward) of member `k` in `step`, given `∂J/∂[Δs, r]`.
    pub fn mean_input_gradient(
        &self,
        k: usize,
        step: &mut MeanStep,
        grad_mean: &[f32],
        grad_input: &mut [f32],
    ) -> Result<()> {
        let (in_dim, out_dim) = (self.obs_dim + self.act_dim, self.obs_dim + 1);
        let net = self.members.get(k).ok_or_else(|| HarnessError::InvalidArgument(format!("no member {k}")))?;
        let rows = grad_mean.len() / out_dim;
        step.grad_out.clear();
        for g in grad_mean.chunks_exact(out_dim) {
            // Through the de-standardisation of the mean; the variance and termination heads get none.
            step.grad_out.extend(g.iter().zip(&self.target_std).map(|(&g, &s)| g * s));
            step.grad_out.extend(std::iter::repeat_n(0.0, out_dim + 1));
        }
        step.grads.resize(net.num_params(), 0.0);
        net.backward(&mut step.ws, &step.grad_out, &mut step.grads, Some(&mut grad_input[..rows * in_dim]))
            .map_err(|e| HarnessError::algorithm("model input gradient", e))?;
        for row in grad_input.chunks_exact_mut(in_dim) {
            for (g, &s) in row.iter_mut().zip(&self.input_std) {
                *g /= s;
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

    /// Whether the fitted data ever terminated (else the termination head predicts 0).
    pub fn terminations_seen(&self) -> bool {
        self.terminations_seen
    }

    /// Tells the ensemble whether its data ever terminated (after loading weights without a fit).
    pub fn set_terminations_seen(&mut self, seen: bool) {
        self.terminations_seen = seen;
    }

    /// Adam steps member 0 has taken (all members take the same number).
    pub fn adam_steps(&self) -> u64 {
        self.adams.first().map_or(0, fast::Adam::steps)
    }
}
