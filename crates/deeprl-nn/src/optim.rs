//! Optimisers, learning-rate schedules, gradient clipping, target-network updates and
//! flattening of parameter sets.
//!
//! The optimisers follow torch's definitions exactly (so hyperparameters from papers and SB3
//! carry over) and are written here rather than taken from candle-nn, whose `AdamW` decays
//! weights by 0.01 by default.

use candle_core::backprop::GradStore;
use candle_core::{DType, Tensor, Var};
use serde::{Deserialize, Serialize};

use crate::error::{CandleContext, NnError, Result};
use crate::params::ParamStore;

/// A first-order optimiser over a fixed list of parameters.
pub trait Optimizer {
    /// Applies one update from `grads`; parameters without a gradient are left untouched.
    fn step(&mut self, grads: &GradStore) -> Result<()>;
    /// The current learning rate.
    fn learning_rate(&self) -> f64;
    /// Sets the learning rate (for schedules).
    fn set_learning_rate(&mut self, lr: f64);
    /// Back-propagates `loss` and applies one update.
    fn backward_step(&mut self, loss: &Tensor) -> Result<()> {
        let grads = loss.backward().ctx(|| "backward pass".into())?;
        self.step(&grads)
    }
}

fn named_vars(params: &ParamStore) -> Vec<(String, Var)> {
    params.iter().map(|(n, v)| (n.to_string(), v.clone())).collect()
}

fn check_lr(lr: f64, what: &str) -> Result<()> {
    if !(lr.is_finite() && lr >= 0.0) {
        return Err(NnError::InvalidArgument(format!("{what}: learning rate {lr} must be finite and >= 0")));
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------

/// Adam's hyperparameters (torch defaults).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AdamConfig {
    /// Learning rate.
    pub lr: f64,
    /// First-moment decay β₁.
    pub beta1: f64,
    /// Second-moment decay β₂.
    pub beta2: f64,
    /// ε added to √v̂.
    pub eps: f64,
    /// L2 penalty added to the gradient (torch `Adam`'s `weight_decay`, not decoupled).
    pub weight_decay: f64,
}

impl Default for AdamConfig {
    fn default() -> Self {
        Self { lr: 1e-3, beta1: 0.9, beta2: 0.999, eps: 1e-8, weight_decay: 0.0 }
    }
}

/// Adam's moment estimates: host vectors for f32 CPU parameters (one fused loop instead of a
/// dozen small tensor ops, which dominate the cost on RL-sized networks), tensors otherwise.
enum AdamMoments {
    Host { m: Vec<f32>, v: Vec<f32> },
    Tensors { m: Tensor, v: Tensor },
}

struct AdamSlot {
    name: String,
    var: Var,
    moments: AdamMoments,
    step: i32,
}

impl AdamSlot {
    fn new(name: String, var: Var) -> candle_core::Result<Self> {
        let moments = if var.device().is_cpu() && var.dtype() == DType::F32 {
            AdamMoments::Host { m: vec![0.0; var.elem_count()], v: vec![0.0; var.elem_count()] }
        } else {
            AdamMoments::Tensors { m: var.zeros_like()?, v: var.zeros_like()? }
        };
        Ok(Self { name, var, moments, step: 0 })
    }

    fn update(&mut self, g: &Tensor, c: &AdamConfig) -> candle_core::Result<()> {
        self.step += 1;
        let bias1 = 1.0 - c.beta1.powi(self.step);
        let bias2 = 1.0 - c.beta2.powi(self.step);
        let theta = self.var.as_tensor();
        match &mut self.moments {
            AdamMoments::Host { m, v } => {
                let grad: Vec<f32> = g.flatten_all()?.to_vec1()?;
                let mut values: Vec<f32> = theta.flatten_all()?.to_vec1()?;
                let (b1, b2, eps, wd) = (c.beta1 as f32, c.beta2 as f32, c.eps as f32, c.weight_decay as f32);
                let step_size = (c.lr / bias1) as f32;
                let inv_sqrt_bias2 = (1.0 / bias2.sqrt()) as f32;
                for i in 0..values.len() {
                    let gi = grad[i] + wd * values[i];
                    m[i] = b1 * m[i] + (1.0 - b1) * gi;
                    v[i] = b2 * v[i] + (1.0 - b2) * gi * gi;
                    values[i] -= step_size * m[i] / (v[i].sqrt() * inv_sqrt_bias2 + eps);
                }
                self.var.set(&Tensor::from_vec(values, theta.shape(), theta.device())?)
            }
            AdamMoments::Tensors { m, v } => {
                let g = if c.weight_decay != 0.0 { (g + (theta * c.weight_decay)?)? } else { g.clone() };
                *m = ((&*m * c.beta1)? + (&g * (1.0 - c.beta1))?)?;
                *v = ((&*v * c.beta2)? + (g.sqr()? * (1.0 - c.beta2))?)?;
                let denom = (v.sqrt()? * (1.0 / bias2.sqrt()))?.affine(1.0, c.eps)?;
                let update = ((&*m / denom)? * (c.lr / bias1))?;
                self.var.set(&(theta - update)?)
            }
        }
    }
}

/// Adam (Kingma & Ba) with bias correction, as torch computes it:
/// m ← β₁m + (1−β₁)g, v ← β₂v + (1−β₂)g², θ ← θ − (lr/(1−β₁ᵗ)) · m / (√v/√(1−β₂ᵗ) + ε).
pub struct Adam {
    config: AdamConfig,
    slots: Vec<AdamSlot>,
}

impl Adam {
    /// Adam over every parameter of `params`.
    pub fn new(params: &ParamStore, config: AdamConfig) -> Result<Self> {
        check_lr(config.lr, "Adam")?;
        if !(0.0..1.0).contains(&config.beta1) || !(0.0..1.0).contains(&config.beta2) || config.eps < 0.0 {
            return Err(NnError::InvalidArgument(format!(
                "Adam: betas must be in [0, 1) and eps >= 0, got {config:?}"
            )));
        }
        let slots = named_vars(params)
            .into_iter()
            .map(|(name, var)| AdamSlot::new(name, var))
            .collect::<candle_core::Result<Vec<_>>>()?;
        Ok(Self { config, slots })
    }

    /// Adam with torch's defaults and the given learning rate.
    pub fn with_lr(params: &ParamStore, lr: f64) -> Result<Self> {
        Self::new(params, AdamConfig { lr, ..AdamConfig::default() })
    }

    /// The hyperparameters.
    pub fn config(&self) -> &AdamConfig {
        &self.config
    }

    /// Writes every parameter's moments and step count (for an exact resume).
    pub fn save_snapshot(&self, out: &mut deeprl_core::snapshot::SnapshotWriter) -> Result<()> {
        out.section("Adam");
        out.usize(self.slots.len());
        for slot in &self.slots {
            out.u64(slot.step as u64);
            let (m, v) = match &slot.moments {
                AdamMoments::Host { m, v } => (m.clone(), v.clone()),
                AdamMoments::Tensors { m, v } => (
                    m.flatten_all()?.to_dtype(DType::F32)?.to_vec1()?,
                    v.flatten_all()?.to_dtype(DType::F32)?.to_vec1()?,
                ),
            };
            out.f32s(&m);
            out.f32s(&v);
        }
        Ok(())
    }

    /// Restores what [`save_snapshot`](Self::save_snapshot) wrote, for the same parameters.
    pub fn load_snapshot(&mut self, input: &mut deeprl_core::snapshot::SnapshotReader<'_>) -> Result<()> {
        input.section("Adam")?;
        let n = input.usize()?;
        input.check_len(n, self.slots.len(), "Adam parameter slots")?;
        for slot in &mut self.slots {
            let step = i32::try_from(input.u64()?)
                .map_err(|_| NnError::InvalidArgument("Adam step count out of range".into()))?;
            let (m, v) = (input.f32s()?, input.f32s()?);
            let count = slot.var.elem_count();
            input.check_len(m.len(), count, &slot.name)?;
            input.check_len(v.len(), count, &slot.name)?;
            slot.moments = match &slot.moments {
                AdamMoments::Host { .. } => AdamMoments::Host { m, v },
                AdamMoments::Tensors { m: old, .. } => {
                    let (shape, dtype, device) = (old.shape().clone(), old.dtype(), old.device().clone());
                    AdamMoments::Tensors {
                        m: Tensor::from_vec(m, shape.clone(), &device)?.to_dtype(dtype)?,
                        v: Tensor::from_vec(v, shape, &device)?.to_dtype(dtype)?,
                    }
                }
            };
            slot.step = step;
        }
        Ok(())
    }
}

impl Optimizer for Adam {
    fn step(&mut self, grads: &GradStore) -> Result<()> {
        let c = self.config;
        for slot in &mut self.slots {
            let Some(g) = grads.get(slot.var.as_tensor()) else { continue };
            let result = slot.update(g, &c);
            result.ctx(|| format!("Adam step on {:?}", slot.name))?;
        }
        Ok(())
    }

    fn learning_rate(&self) -> f64 {
        self.config.lr
    }

    fn set_learning_rate(&mut self, lr: f64) {
        self.config.lr = lr;
    }
}

// ---------------------------------------------------------------------------------------------

/// Stochastic gradient descent with optional (heavy-ball, torch-style) momentum:
/// b ← μb + g (b = g on the first step), θ ← θ − lr·b (Nesterov: θ ← θ − lr(g + μb)).
pub struct Sgd {
    lr: f64,
    momentum: f64,
    nesterov: bool,
    slots: Vec<(String, Var, Option<Tensor>)>,
}

impl Sgd {
    /// SGD over `params`; `momentum` 0 disables momentum.
    pub fn new(params: &ParamStore, lr: f64, momentum: f64, nesterov: bool) -> Result<Self> {
        check_lr(lr, "SGD")?;
        if !(0.0..1.0).contains(&momentum) || (nesterov && momentum == 0.0) {
            return Err(NnError::InvalidArgument(format!(
                "SGD: momentum {momentum} must be in [0, 1) and > 0 for Nesterov"
            )));
        }
        let slots = named_vars(params).into_iter().map(|(n, v)| (n, v, None)).collect();
        Ok(Self { lr, momentum, nesterov, slots })
    }
}

impl Optimizer for Sgd {
    fn step(&mut self, grads: &GradStore) -> Result<()> {
        let (lr, mu, nesterov) = (self.lr, self.momentum, self.nesterov);
        for (name, var, buf) in &mut self.slots {
            let Some(g) = grads.get(var.as_tensor()) else { continue };
            let mut run = || -> candle_core::Result<()> {
                let direction = if mu == 0.0 {
                    g.clone()
                } else {
                    let b = match buf.take() {
                        Some(b) => ((b * mu)? + g)?,
                        None => g.clone(),
                    };
                    *buf = Some(b.clone());
                    if nesterov { (g + (b * mu)?)? } else { b }
                };
                var.set(&(var.as_tensor() - (direction * lr)?)?)
            };
            run().ctx(|| format!("SGD step on {name:?}"))?;
        }
        Ok(())
    }

    fn learning_rate(&self) -> f64 {
        self.lr
    }

    fn set_learning_rate(&mut self, lr: f64) {
        self.lr = lr;
    }
}

// ---------------------------------------------------------------------------------------------

/// RMSprop as torch defines it (ε outside the square root, not centred):
/// v ← αv + (1−α)g², θ ← θ − lr · g / (√v + ε); with momentum μ > 0, b ← μb + g/(√v + ε),
/// θ ← θ − lr·b.
pub struct RmsProp {
    lr: f64,
    alpha: f64,
    eps: f64,
    momentum: f64,
    slots: Vec<(String, Var, Tensor, Option<Tensor>)>,
}

impl RmsProp {
    /// RMSprop over `params` (torch defaults: alpha 0.99, eps 1e-8, momentum 0).
    pub fn new(params: &ParamStore, lr: f64, alpha: f64, eps: f64, momentum: f64) -> Result<Self> {
        check_lr(lr, "RMSprop")?;
        if !(0.0..1.0).contains(&alpha) || eps < 0.0 || !(0.0..1.0).contains(&momentum) {
            return Err(NnError::InvalidArgument(format!(
                "RMSprop: alpha {alpha} and momentum {momentum} must be in [0, 1), eps {eps} >= 0"
            )));
        }
        let slots = named_vars(params)
            .into_iter()
            .map(|(n, v)| Ok((n, v.clone(), v.zeros_like()?, None)))
            .collect::<candle_core::Result<Vec<_>>>()?;
        Ok(Self { lr, alpha, eps, momentum, slots })
    }
}

impl Optimizer for RmsProp {
    fn step(&mut self, grads: &GradStore) -> Result<()> {
        let (lr, alpha, eps, mu) = (self.lr, self.alpha, self.eps, self.momentum);
        for (name, var, sq, buf) in &mut self.slots {
            let Some(g) = grads.get(var.as_tensor()) else { continue };
            let mut run = || -> candle_core::Result<()> {
                *sq = ((&*sq * alpha)? + (g.sqr()? * (1.0 - alpha))?)?;
                let scaled = (g / sq.sqrt()?.affine(1.0, eps)?)?;
                let direction = if mu == 0.0 {
                    scaled
                } else {
                    let b = match buf.take() {
                        Some(b) => ((b * mu)? + scaled)?,
                        None => scaled,
                    };
                    *buf = Some(b.clone());
                    b
                };
                var.set(&(var.as_tensor() - (direction * lr)?)?)
            };
            run().ctx(|| format!("RMSprop step on {name:?}"))?;
        }
        Ok(())
    }

    fn learning_rate(&self) -> f64 {
        self.lr
    }

    fn set_learning_rate(&mut self, lr: f64) {
        self.lr = lr;
    }
}

// ---------------------------------------------------------------------------------------------

/// A value (learning rate, clip range, ε, ...) that changes over training.
///
/// `value(fraction_done)` takes the fraction of the training budget used so far, 0 at the start
/// and 1 at the end (SB3's `progress_remaining` is `1 − fraction_done`). In a config it is written
/// as a plain number (constant) or a table: `{ kind = "linear", start = 1e-3, end = 0.0 }`,
/// `{ kind = "cosine", start = 1e-3, end = 1e-5 }`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
#[serde(untagged)]
pub enum Schedule {
    /// Always the same value.
    Constant(f64),
    /// A tagged schedule.
    Varying(VaryingSchedule),
}

/// The schedules that change with training progress.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum VaryingSchedule {
    /// A constant, written as a table.
    Constant {
        /// The value.
        value: f64,
    },
    /// start + (end − start) · f.
    Linear {
        /// Value at the start.
        start: f64,
        /// Value at the end.
        end: f64,
    },
    /// end + ½ (start − end)(1 + cos πf).
    Cosine {
        /// Value at the start.
        start: f64,
        /// Value at the end.
        end: f64,
    },
}

impl Schedule {
    /// A constant schedule.
    pub fn constant(value: f64) -> Self {
        Schedule::Constant(value)
    }

    /// Linear from `start` to `end`.
    pub fn linear(start: f64, end: f64) -> Self {
        Schedule::Varying(VaryingSchedule::Linear { start, end })
    }

    /// Cosine from `start` to `end`.
    pub fn cosine(start: f64, end: f64) -> Self {
        Schedule::Varying(VaryingSchedule::Cosine { start, end })
    }

    /// The value when `fraction_done` (clamped to [0, 1]) of training is over.
    pub fn value(&self, fraction_done: f64) -> f64 {
        let f = if fraction_done.is_nan() { 0.0 } else { fraction_done.clamp(0.0, 1.0) };
        match *self {
            Schedule::Constant(v) | Schedule::Varying(VaryingSchedule::Constant { value: v }) => v,
            Schedule::Varying(VaryingSchedule::Linear { start, end }) => start + (end - start) * f,
            Schedule::Varying(VaryingSchedule::Cosine { start, end }) => {
                end + 0.5 * (start - end) * (1.0 + (std::f64::consts::PI * f).cos())
            }
        }
    }
}

impl<'de> Deserialize<'de> for Schedule {
    fn deserialize<De: serde::Deserializer<'de>>(deserializer: De) -> std::result::Result<Self, De::Error> {
        struct Visitor;
        impl<'de> serde::de::Visitor<'de> for Visitor {
            type Value = Schedule;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("a number or a table with kind = \"constant\" | \"linear\" | \"cosine\"")
            }
            fn visit_f64<E: serde::de::Error>(self, v: f64) -> std::result::Result<Schedule, E> {
                Ok(Schedule::Constant(v))
            }
            fn visit_i64<E: serde::de::Error>(self, v: i64) -> std::result::Result<Schedule, E> {
                Ok(Schedule::Constant(v as f64))
            }
            fn visit_u64<E: serde::de::Error>(self, v: u64) -> std::result::Result<Schedule, E> {
                Ok(Schedule::Constant(v as f64))
            }
            fn visit_map<M: serde::de::MapAccess<'de>>(self, map: M) -> std::result::Result<Schedule, M::Error> {
                // Deserialising from the map itself keeps serde's precise errors (unknown kind or key).
                VaryingSchedule::deserialize(serde::de::value::MapAccessDeserializer::new(map)).map(Schedule::Varying)
            }
        }
        deserializer.deserialize_any(Visitor)
    }
}

// ---------------------------------------------------------------------------------------------

/// The global L2 norm of the gradients of `params` (missing gradients count as zero).
pub fn grad_norm(grads: &GradStore, params: &ParamStore) -> Result<f64> {
    let mut total = 0.0f64;
    for (name, var) in params.iter() {
        if let Some(g) = grads.get(var.as_tensor()) {
            let sq = g
                .to_dtype(DType::F64)
                .and_then(|g| g.sqr())
                .and_then(|g| g.sum_all())
                .and_then(|s| s.to_scalar::<f64>())
                .ctx(|| format!("gradient norm of {name:?}"))?;
            total += sq;
        }
    }
    Ok(total.sqrt())
}

/// Scales the gradients of `params` in `grads` so that their global L2 norm is at most
/// `max_norm`, and returns the norm before clipping. Unlike torch (which divides by norm + 1e-6),
/// the clipped norm equals `max_norm` exactly (up to rounding).
pub fn clip_grad_norm(grads: &mut GradStore, params: &ParamStore, max_norm: f64) -> Result<f64> {
    if !(max_norm.is_finite() && max_norm > 0.0) {
        return Err(NnError::InvalidArgument(format!("clip_grad_norm: max_norm {max_norm} must be finite and > 0")));
    }
    let norm = grad_norm(grads, params)?;
    if norm.is_finite() && norm > max_norm {
        let scale = max_norm / norm;
        for (name, var) in params.iter() {
            if let Some(g) = grads.remove(var.as_tensor()) {
                let scaled = (g * scale).ctx(|| format!("clipping gradient of {name:?}"))?;
                grads.insert(var.as_tensor(), scaled);
            }
        }
    }
    Ok(norm)
}

// ---------------------------------------------------------------------------------------------

/// Copies every parameter of `source` into the parameter of the same name in `target`
/// (a hard target-network update). Names, shapes and dtypes must match.
pub fn hard_update(target: &ParamStore, source: &ParamStore) -> Result<()> {
    target.check_same_layout(source)?;
    for ((name, t), (_, s)) in target.iter().zip(source.iter()) {
        t.set(s.as_tensor()).ctx(|| format!("hard update of {name:?}"))?;
    }
    Ok(())
}

/// Polyak averaging θ_target ← (1 − τ) θ_target + τ θ_source for every parameter of the same name.
/// τ = 1 is a hard copy (bit for bit), τ = 0 leaves the target unchanged.
pub fn polyak_update(target: &ParamStore, source: &ParamStore, tau: f64) -> Result<()> {
    if !(0.0..=1.0).contains(&tau) {
        return Err(NnError::InvalidArgument(format!("polyak_update: tau {tau} must be in [0, 1]")));
    }
    target.check_same_layout(source)?;
    for ((name, t), (_, s)) in target.iter().zip(source.iter()) {
        let mixed = (t.as_tensor() * (1.0 - tau))
            .and_then(|a| a + (s.as_tensor() * tau)?)
            .and_then(|m| t.set(&m))
            .ctx(|| format!("Polyak update of {name:?}"));
        mixed?;
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------------

/// All parameters concatenated into one vector `[N]`, in name order (detached).
pub fn flatten_params(params: &ParamStore) -> Result<Tensor> {
    let parts: Vec<Tensor> =
        params.iter().map(|(_, v)| v.as_detached_tensor().flatten_all()).collect::<candle_core::Result<_>>()?;
    if parts.is_empty() {
        return Err(NnError::InvalidArgument("flatten_params: empty parameter set".into()));
    }
    Tensor::cat(&parts, 0).ctx(|| "flattening parameters".into())
}

/// The gradients of `params` concatenated into one vector `[N]` in the same order as
/// [`flatten_params`]; parameters without a gradient contribute zeros.
pub fn flatten_grads(grads: &GradStore, params: &ParamStore) -> Result<Tensor> {
    let mut parts = Vec::with_capacity(params.len());
    for (name, var) in params.iter() {
        let part = match grads.get(var.as_tensor()) {
            Some(g) => g.flatten_all(),
            None => var.zeros_like().and_then(|z| z.flatten_all()),
        };
        parts.push(part.ctx(|| format!("flattening gradient of {name:?}"))?);
    }
    if parts.is_empty() {
        return Err(NnError::InvalidArgument("flatten_grads: empty parameter set".into()));
    }
    Tensor::cat(&parts, 0).ctx(|| "flattening gradients".into())
}

/// Writes the vector `flat [N]` (as from [`flatten_params`]) back into `params`, in place.
pub fn unflatten_into(params: &ParamStore, flat: &Tensor) -> Result<()> {
    let expected = params.num_scalars();
    if flat.dims() != [expected] {
        return Err(NnError::Shape(format!(
            "unflatten_into: vector of shape {:?}, the parameters need [{expected}]",
            flat.dims()
        )));
    }
    let mut offset = 0;
    for (name, var) in params.iter() {
        let n = var.elem_count();
        let value = flat
            .narrow(0, offset, n)
            .and_then(|v| v.reshape(var.shape()))
            .and_then(|v| v.to_dtype(var.dtype()))
            .and_then(|v| var.set(&v))
            .ctx(|| format!("unflattening into {name:?}"));
        value?;
        offset += n;
    }
    Ok(())
}
