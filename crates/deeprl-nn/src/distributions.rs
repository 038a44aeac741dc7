//! Action distributions over a batch.
//!
//! Conventions: the first dimension is the batch `B`; the event dimension (actions of one
//! sample) is the last one and is summed over, so `log_prob`, `entropy` and `kl` return `[B]`.
//! Sampling draws its noise from our [`DeepRng`] (never candle's generator), so it is
//! reproducible. `rsample` keeps gradients with respect to the distribution's parameters
//! (reparameterisation: mean + std·ε); `sample` returns a detached tensor.

use candle_core::{D, DType, Tensor};
use deeprl_core::seeding::DeepRng;
use rand::RngExt;

use crate::error::{CandleContext, NnError, Result};
use crate::init::standard_normal;

const LN_2PI: f64 = 1.837_877_066_409_345_5;
const LN_2: f64 = std::f64::consts::LN_2;

/// What every action distribution offers.
pub trait Distribution {
    /// Log-density (or log-mass) of `actions`, summed over the event dim: `[B]`.
    fn log_prob(&self, actions: &Tensor) -> Result<Tensor>;
    /// Entropy per batch element, `[B]` (closed form where one exists; see each type).
    fn entropy(&self) -> Result<Tensor>;
    /// A detached sample drawn with noise from `rng`.
    fn sample(&self, rng: &mut DeepRng) -> Result<Tensor>;
    /// The most likely action (deterministic policy).
    fn mode(&self) -> Result<Tensor>;
    /// KL(self ‖ other) per batch element, `[B]`.
    fn kl(&self, other: &Self) -> Result<Tensor>
    where
        Self: Sized;
}

/// softplus(x) = log(1 + eˣ), computed as max(x, 0) + log(1 + e^(−|x|)) so it never overflows.
pub fn softplus(x: &Tensor) -> Result<Tensor> {
    let run = || -> candle_core::Result<Tensor> {
        let pos = x.relu()?;
        let tail = (x.abs()?.neg()?.exp()? + 1.0)?.log()?;
        pos + tail
    };
    run().ctx(|| "softplus".into())
}

/// log σ(x) = −softplus(−x).
fn log_sigmoid(x: &Tensor) -> Result<Tensor> {
    Ok(softplus(&x.neg()?)?.neg()?)
}

fn batch_of(t: &Tensor, what: &str, rank: usize) -> Result<usize> {
    let dims = t.dims();
    if dims.len() != rank {
        return Err(NnError::Shape(format!("{what}: expected a rank-{rank} tensor, got shape {dims:?}")));
    }
    Ok(dims[0])
}

fn same_shape(a: &Tensor, b: &Tensor, what: &str) -> Result<()> {
    if a.dims() != b.dims() {
        return Err(NnError::Shape(format!("{what}: shapes {:?} and {:?} differ", a.dims(), b.dims())));
    }
    Ok(())
}

/// Inverse-CDF draws of one index per row of `probs` ([B, K], rows summing to 1).
fn sample_rows(probs: &[Vec<f64>], rng: &mut DeepRng) -> Vec<u32> {
    probs
        .iter()
        .map(|row| {
            let u: f64 = rng.random::<f64>();
            let mut cumulative = 0.0;
            let mut chosen = row.len().saturating_sub(1);
            for (k, p) in row.iter().enumerate() {
                cumulative += p;
                if u < cumulative {
                    chosen = k;
                    break;
                }
            }
            chosen as u32
        })
        .collect()
}

/// Row-wise softmax of logits in f64 on the host (for sampling only).
fn host_softmax(logits: &Tensor) -> Result<Vec<Vec<f64>>> {
    let rows: Vec<Vec<f64>> = logits.to_dtype(DType::F64).and_then(|t| t.to_vec2()).ctx(|| "reading logits".into())?;
    Ok(rows
        .into_iter()
        .map(|row| {
            let max = row.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            let exp: Vec<f64> = row.iter().map(|x| (x - max).exp()).collect();
            let total: f64 = exp.iter().sum();
            exp.into_iter().map(|e| e / total).collect()
        })
        .collect())
}

// ---------------------------------------------------------------------------------------------

/// A categorical distribution over `K` actions per batch element, from unnormalised logits `[B, K]`.
/// Actions are indices `[B]` (any integer or float dtype; sampled as `u32`).
#[derive(Clone, Debug)]
pub struct Categorical {
    log_probs: Tensor,
}

impl Categorical {
    /// From logits `[B, K]`.
    pub fn from_logits(logits: &Tensor) -> Result<Self> {
        batch_of(logits, "Categorical logits", 2)?;
        if logits.dims()[1] == 0 {
            return Err(NnError::Shape("Categorical logits: zero categories".into()));
        }
        let log_probs = candle_nn::ops::log_softmax(logits, D::Minus1).ctx(|| "Categorical log-softmax".into())?;
        Ok(Self { log_probs })
    }

    /// Normalised log-probabilities `[B, K]`.
    pub fn log_probs(&self) -> &Tensor {
        &self.log_probs
    }

    /// Probabilities `[B, K]`.
    pub fn probs(&self) -> Result<Tensor> {
        Ok(self.log_probs.exp()?)
    }

    /// Number of categories K.
    pub fn num_categories(&self) -> usize {
        self.log_probs.dims()[1]
    }
}

impl Distribution for Categorical {
    fn log_prob(&self, actions: &Tensor) -> Result<Tensor> {
        let (b, k) = (self.log_probs.dims()[0], self.num_categories());
        if actions.dims() != [b] {
            return Err(NnError::Shape(format!(
                "Categorical log_prob: actions of shape {:?}, expected [{b}]",
                actions.dims()
            )));
        }
        let index = actions.to_dtype(DType::U32).ctx(|| "Categorical actions to u32".into())?;
        let max = index.max_all()?.to_scalar::<u32>()? as usize;
        if max >= k {
            return Err(NnError::InvalidArgument(format!(
                "Categorical log_prob: action {max} out of range for {k} categories"
            )));
        }
        let picked = self.log_probs.gather(&index.unsqueeze(1)?, 1).ctx(|| "Categorical gather".into())?;
        Ok(picked.squeeze(1)?)
    }

    /// H = −Σ p log p.
    fn entropy(&self) -> Result<Tensor> {
        Ok((self.log_probs.exp()? * &self.log_probs)?.sum(D::Minus1)?.neg()?)
    }

    fn sample(&self, rng: &mut DeepRng) -> Result<Tensor> {
        let probs = host_softmax(&self.log_probs)?;
        let idx = sample_rows(&probs, rng);
        Ok(Tensor::from_vec(idx, probs.len(), self.log_probs.device())?)
    }

    fn mode(&self) -> Result<Tensor> {
        Ok(self.log_probs.argmax(D::Minus1)?)
    }

    /// Σ p (log p − log q).
    fn kl(&self, other: &Self) -> Result<Tensor> {
        same_shape(&self.log_probs, &other.log_probs, "Categorical kl")?;
        let diff = (&self.log_probs - &other.log_probs)?;
        Ok((self.log_probs.exp()? * diff)?.sum(D::Minus1)?)
    }
}

// ---------------------------------------------------------------------------------------------

/// A Gaussian with diagonal covariance over actions `[B, A]`: `mean [B, A]` and `log_std` either
/// state-dependent `[B, A]` or a state-independent parameter `[A]` (broadcast over the batch).
#[derive(Clone, Debug)]
pub struct DiagGaussian {
    mean: Tensor,
    log_std: Tensor,
}

impl DiagGaussian {
    /// From `mean [B, A]` and `log_std [B, A]` or `[A]`.
    pub fn new(mean: &Tensor, log_std: &Tensor) -> Result<Self> {
        batch_of(mean, "DiagGaussian mean", 2)?;
        let log_std = if log_std.dims() == mean.dims() {
            log_std.clone()
        } else if log_std.dims() == &mean.dims()[1..] {
            log_std.broadcast_as(mean.shape()).ctx(|| "DiagGaussian log_std broadcast".into())?
        } else {
            return Err(NnError::Shape(format!(
                "DiagGaussian: log_std of shape {:?} fits neither mean {:?} nor its last dim",
                log_std.dims(),
                mean.dims()
            )));
        };
        Ok(Self { mean: mean.clone(), log_std })
    }

    /// The mean `[B, A]`.
    pub fn mean(&self) -> &Tensor {
        &self.mean
    }

    /// log σ `[B, A]`.
    pub fn log_std(&self) -> &Tensor {
        &self.log_std
    }

    /// σ `[B, A]`.
    pub fn std(&self) -> Result<Tensor> {
        Ok(self.log_std.exp()?)
    }

    /// A reparameterised sample mean + σ·ε (ε from `rng`): gradients flow to mean and log σ.
    pub fn rsample(&self, rng: &mut DeepRng) -> Result<Tensor> {
        let eps = standard_normal(rng, self.mean.dims(), self.mean.dtype(), self.mean.device())?;
        Ok((&self.mean + (self.log_std.exp()? * eps)?)?)
    }

    /// Per-dimension log-density `[B, A]`: −(x−μ)²/(2σ²) − log σ − ½ log 2π.
    pub fn log_prob_per_dim(&self, actions: &Tensor) -> Result<Tensor> {
        same_shape(actions, &self.mean, "DiagGaussian log_prob")?;
        let z = ((actions - &self.mean)? / self.log_std.exp()?)?;
        Ok(((z.sqr()? * -0.5)? - &self.log_std)?.affine(1.0, -0.5 * LN_2PI)?)
    }
}

impl Distribution for DiagGaussian {
    fn log_prob(&self, actions: &Tensor) -> Result<Tensor> {
        Ok(self.log_prob_per_dim(actions)?.sum(D::Minus1)?)
    }

    /// Σ (½ log 2πe + log σ).
    fn entropy(&self) -> Result<Tensor> {
        Ok(self.log_std.affine(1.0, 0.5 * (LN_2PI + 1.0))?.sum(D::Minus1)?)
    }

    fn sample(&self, rng: &mut DeepRng) -> Result<Tensor> {
        Ok(self.rsample(rng)?.detach())
    }

    fn mode(&self) -> Result<Tensor> {
        Ok(self.mean.clone())
    }

    /// Σ [log σ_q − log σ_p + (σ_p² + (μ_p − μ_q)²) / (2σ_q²) − ½].
    fn kl(&self, other: &Self) -> Result<Tensor> {
        same_shape(&self.mean, &other.mean, "DiagGaussian kl")?;
        let var_p = (self.log_std.affine(2.0, 0.0)?).exp()?;
        let var_q = (other.log_std.affine(2.0, 0.0)?).exp()?;
        let num = (var_p + (&self.mean - &other.mean)?.sqr()?)?;
        let ratio = ((num / var_q)? * 0.5)?;
        let kl = ((&other.log_std - &self.log_std)? + ratio)?.affine(1.0, -0.5)?;
        Ok(kl.sum(D::Minus1)?)
    }
}

// ---------------------------------------------------------------------------------------------

/// A tanh-squashed diagonal Gaussian (SAC's policy): u ~ N(μ, σ²), a = tanh(u) ∈ (−1, 1)^A.
///
/// log p(a) = log N(u) − Σ log(1 − tanh²u), with the stable form
/// log(1 − tanh²u) = 2 (log 2 − u − softplus(−2u)).
#[derive(Clone, Debug)]
pub struct TanhGaussian {
    base: DiagGaussian,
}

/// Actions are clamped to ±(1 − this) before `atanh` in [`TanhGaussian::log_prob`].
const TANH_EDGE: f64 = 1e-6;

impl TanhGaussian {
    /// From the pre-squash `mean [B, A]` and `log_std [B, A]` or `[A]`.
    pub fn new(mean: &Tensor, log_std: &Tensor) -> Result<Self> {
        Ok(Self { base: DiagGaussian::new(mean, log_std)? })
    }

    /// The Gaussian before squashing.
    pub fn base(&self) -> &DiagGaussian {
        &self.base
    }

    /// Σ log(1 − tanh²u) over the last dim, in the stable form.
    pub fn log_det_jacobian(u: &Tensor) -> Result<Tensor> {
        let sp = softplus(&(u * -2.0)?)?;
        let per_dim = ((u.neg()? - sp)? + LN_2)?.affine(2.0, 0.0)?;
        Ok(per_dim.sum(D::Minus1)?)
    }

    /// A reparameterised action tanh(μ + σ·ε) and its log-probability (computed from u, which is
    /// exact; prefer this to `log_prob` of the action for SAC).
    pub fn rsample_with_log_prob(&self, rng: &mut DeepRng) -> Result<(Tensor, Tensor)> {
        let u = self.base.rsample(rng)?;
        let log_prob = (self.base.log_prob(&u)? - Self::log_det_jacobian(&u)?)?;
        Ok((u.tanh()?, log_prob))
    }

    /// A reparameterised action tanh(μ + σ·ε).
    pub fn rsample(&self, rng: &mut DeepRng) -> Result<Tensor> {
        Ok(self.base.rsample(rng)?.tanh()?)
    }

    /// A Monte-Carlo entropy estimate −mean log p(a) over `n` samples.
    pub fn entropy_mc(&self, rng: &mut DeepRng, n: usize) -> Result<Tensor> {
        if n == 0 {
            return Err(NnError::InvalidArgument("TanhGaussian entropy_mc: zero samples".into()));
        }
        let mut total: Option<Tensor> = None;
        for _ in 0..n {
            let (_, lp) = self.rsample_with_log_prob(rng)?;
            total = Some(match total {
                Some(t) => (t + lp)?,
                None => lp,
            });
        }
        let total = total.ok_or_else(|| NnError::InvalidArgument("no samples".into()))?;
        Ok((total * (-1.0 / n as f64))?)
    }
}

impl Distribution for TanhGaussian {
    /// Inverts the squash with atanh (actions clamped to ±(1 − 1e-6)), so values of exactly ±1
    /// are finite but approximate.
    fn log_prob(&self, actions: &Tensor) -> Result<Tensor> {
        let a = actions.clamp(-1.0 + TANH_EDGE, 1.0 - TANH_EDGE)?;
        // atanh(a) = ½ (log(1 + a) − log(1 − a))
        let u = (((&a + 1.0)?.log()? - (a.neg()? + 1.0)?.log()?)? * 0.5)?;
        Ok((self.base.log_prob(&u)? - Self::log_det_jacobian(&u)?)?)
    }

    /// No closed form: returns the deterministic approximation H(base) + Σ log(1 − tanh²μ)
    /// (the change-of-variables term at the mean). Use [`TanhGaussian::entropy_mc`] for an
    /// unbiased estimate; SAC uses −log p of its samples.
    fn entropy(&self) -> Result<Tensor> {
        Ok((self.base.entropy()? + Self::log_det_jacobian(self.base.mean())?)?)
    }

    fn sample(&self, rng: &mut DeepRng) -> Result<Tensor> {
        Ok(self.rsample(rng)?.detach())
    }

    /// tanh(μ).
    fn mode(&self) -> Result<Tensor> {
        Ok(self.base.mean().tanh()?)
    }

    /// KL is invariant under the bijection tanh, so this is the KL of the base Gaussians (exact).
    fn kl(&self, other: &Self) -> Result<Tensor> {
        self.base.kl(&other.base)
    }
}

// ---------------------------------------------------------------------------------------------

/// A Bernoulli per action dim from logits `[B, N]` (a MultiBinary action space); actions are
/// 0/1 in any float or integer dtype.
#[derive(Clone, Debug)]
pub struct Bernoulli {
    logits: Tensor,
}

impl Bernoulli {
    /// From logits `[B, N]`.
    pub fn from_logits(logits: &Tensor) -> Result<Self> {
        batch_of(logits, "Bernoulli logits", 2)?;
        Ok(Self { logits: logits.clone() })
    }

    /// The logits `[B, N]`.
    pub fn logits(&self) -> &Tensor {
        &self.logits
    }

    /// P(x = 1) `[B, N]`.
    pub fn probs(&self) -> Result<Tensor> {
        Ok(candle_nn::ops::sigmoid(&self.logits)?)
    }
}

impl Distribution for Bernoulli {
    /// Σ [x·l − softplus(l)].
    fn log_prob(&self, actions: &Tensor) -> Result<Tensor> {
        same_shape(actions, &self.logits, "Bernoulli log_prob")?;
        let x = actions.to_dtype(self.logits.dtype())?;
        Ok(((x * &self.logits)? - softplus(&self.logits)?)?.sum(D::Minus1)?)
    }

    /// Σ [softplus(l) − l·σ(l)].
    fn entropy(&self) -> Result<Tensor> {
        let p = self.probs()?;
        Ok((softplus(&self.logits)? - (p * &self.logits)?)?.sum(D::Minus1)?)
    }

    fn sample(&self, rng: &mut DeepRng) -> Result<Tensor> {
        let shape = self.logits.dims().to_vec();
        let probs: Vec<f64> = self.probs()?.to_dtype(DType::F64)?.flatten_all()?.to_vec1()?;
        let bits: Vec<f64> = probs.iter().map(|&p| if rng.random::<f64>() < p { 1.0 } else { 0.0 }).collect();
        Ok(Tensor::from_vec(bits, shape, self.logits.device())?.to_dtype(self.logits.dtype())?)
    }

    /// 1 where l > 0.
    fn mode(&self) -> Result<Tensor> {
        Ok(self.logits.gt(0.0)?.to_dtype(self.logits.dtype())?)
    }

    /// Σ [p (log σ(l_p) − log σ(l_q)) + (1 − p)(log σ(−l_p) − log σ(−l_q))].
    fn kl(&self, other: &Self) -> Result<Tensor> {
        same_shape(&self.logits, &other.logits, "Bernoulli kl")?;
        let p = self.probs()?;
        let one_minus_p = p.affine(-1.0, 1.0)?;
        let pos = (log_sigmoid(&self.logits)? - log_sigmoid(&other.logits)?)?;
        let neg = (log_sigmoid(&self.logits.neg()?)? - log_sigmoid(&other.logits.neg()?)?)?;
        Ok(((p * pos)? + (one_minus_p * neg)?)?.sum(D::Minus1)?)
    }
}

// ---------------------------------------------------------------------------------------------

/// A mixture of `K` diagonal Gaussians over actions `[B, A]`: component logits `[B, K]`, means
/// and log-stds `[B, K, A]` (log-stds may also be `[K, A]`).
#[derive(Clone, Debug)]
pub struct GaussianMixture {
    log_weights: Tensor,
    means: Tensor,
    log_stds: Tensor,
}

impl GaussianMixture {
    /// From component `logits [B, K]`, `means [B, K, A]` and `log_stds [B, K, A]` or `[K, A]`.
    pub fn new(logits: &Tensor, means: &Tensor, log_stds: &Tensor) -> Result<Self> {
        let b = batch_of(logits, "GaussianMixture logits", 2)?;
        batch_of(means, "GaussianMixture means", 3)?;
        let k = logits.dims()[1];
        if means.dims()[..2] != [b, k] {
            return Err(NnError::Shape(format!(
                "GaussianMixture: means of shape {:?} do not fit logits {:?}",
                means.dims(),
                logits.dims()
            )));
        }
        let log_stds = if log_stds.dims() == means.dims() {
            log_stds.clone()
        } else if log_stds.dims() == &means.dims()[1..] {
            log_stds.broadcast_as(means.shape())?
        } else {
            return Err(NnError::Shape(format!(
                "GaussianMixture: log_stds of shape {:?} fit neither means {:?} nor [K, A]",
                log_stds.dims(),
                means.dims()
            )));
        };
        let log_weights = candle_nn::ops::log_softmax(logits, D::Minus1)?;
        Ok(Self { log_weights, means: means.clone(), log_stds })
    }

    /// Normalised log mixture weights `[B, K]`.
    pub fn log_weights(&self) -> &Tensor {
        &self.log_weights
    }

    /// Component means `[B, K, A]`.
    pub fn means(&self) -> &Tensor {
        &self.means
    }

    /// Component log-stds `[B, K, A]`.
    pub fn log_stds(&self) -> &Tensor {
        &self.log_stds
    }

    /// Per-component log-densities of `actions [B, A]`: `[B, K]`.
    fn component_log_probs(&self, actions: &Tensor) -> Result<Tensor> {
        let (b, a) = (self.means.dims()[0], self.means.dims()[2]);
        if actions.dims() != [b, a] {
            return Err(NnError::Shape(format!(
                "GaussianMixture log_prob: actions of shape {:?}, expected [{b}, {a}]",
                actions.dims()
            )));
        }
        let x = actions.unsqueeze(1)?;
        let z = (x.broadcast_sub(&self.means)? / self.log_stds.exp()?)?;
        let per_dim = ((z.sqr()? * -0.5)? - &self.log_stds)?.affine(1.0, -0.5 * LN_2PI)?;
        Ok(per_dim.sum(D::Minus1)?)
    }

    /// Gathers component `idx [B]` from `t [B, K, A]` → `[B, A]`.
    fn pick(t: &Tensor, idx: &Tensor) -> Result<Tensor> {
        let a = t.dims()[2];
        let index = idx.reshape((idx.dims()[0], 1, 1))?.broadcast_as((idx.dims()[0], 1, a))?.contiguous()?;
        Ok(t.contiguous()?.gather(&index, 1)?.squeeze(1)?)
    }

    /// A sample whose component is drawn (not differentiable) and whose Gaussian part is
    /// reparameterised: gradients flow to the chosen component's mean and log-std.
    pub fn rsample(&self, rng: &mut DeepRng) -> Result<Tensor> {
        let probs = host_softmax(&self.log_weights)?;
        let idx = Tensor::from_vec(sample_rows(&probs, rng), probs.len(), self.means.device())?;
        let mean = Self::pick(&self.means, &idx)?;
        let log_std = Self::pick(&self.log_stds, &idx)?;
        let eps = standard_normal(rng, mean.dims(), mean.dtype(), mean.device())?;
        Ok((mean + (log_std.exp()? * eps)?)?)
    }

    /// A Monte-Carlo entropy estimate −mean log p(x) over `n` samples.
    pub fn entropy_mc(&self, rng: &mut DeepRng, n: usize) -> Result<Tensor> {
        if n == 0 {
            return Err(NnError::InvalidArgument("GaussianMixture entropy_mc: zero samples".into()));
        }
        let mut sum = self.log_weights.narrow(1, 0, 1)?.squeeze(1)?.zeros_like()?;
        for _ in 0..n {
            let x = self.sample(rng)?;
            sum = (sum + self.log_prob(&x)?)?;
        }
        Ok((sum * (-1.0 / n as f64))?)
    }
}

impl Distribution for GaussianMixture {
    /// log Σ_k w_k N(x; μ_k, σ_k) via log-sum-exp.
    fn log_prob(&self, actions: &Tensor) -> Result<Tensor> {
        let joint = (&self.log_weights + self.component_log_probs(actions)?)?;
        Ok(joint.log_sum_exp(D::Minus1)?)
    }

    /// No closed form: returns the upper bound H(w) + Σ_k w_k H(N_k) (exact when the components
    /// do not overlap). Use [`GaussianMixture::entropy_mc`] for an estimate.
    fn entropy(&self) -> Result<Tensor> {
        let w = self.log_weights.exp()?;
        let h_weights = (&w * &self.log_weights)?.sum(D::Minus1)?.neg()?;
        let h_components = self.log_stds.affine(1.0, 0.5 * (LN_2PI + 1.0))?.sum(D::Minus1)?;
        Ok((h_weights + (w * h_components)?.sum(D::Minus1)?)?)
    }

    fn sample(&self, rng: &mut DeepRng) -> Result<Tensor> {
        Ok(self.rsample(rng)?.detach())
    }

    /// The mean of the most likely component.
    fn mode(&self) -> Result<Tensor> {
        let idx = self.log_weights.argmax(D::Minus1)?;
        Self::pick(&self.means, &idx)
    }

    /// No closed form: the variational approximation of Hershey & Olsen (2007),
    /// Σ_a w_a log(Σ_a' w_a' e^(−KL(f_a‖f_a')) / Σ_b v_b e^(−KL(f_a‖g_b))), which is exact for
    /// single components. The two mixtures may differ in K but need the same batch and action width.
    fn kl(&self, other: &Self) -> Result<Tensor> {
        let (b, a) = (self.means.dims()[0], self.means.dims()[2]);
        if other.means.dims()[0] != b || other.means.dims()[2] != a {
            return Err(NnError::Shape(format!(
                "GaussianMixture kl: means {:?} and {:?} differ in batch or action width",
                self.means.dims(),
                other.means.dims()
            )));
        }
        // Pairwise KL(f_a ‖ h_c) for every component a of self and c of `to`: [B, K, K'].
        let pairwise = |to: &GaussianMixture| -> Result<Tensor> {
            let mp = self.means.unsqueeze(2)?;
            let lp = self.log_stds.unsqueeze(2)?;
            let mq = to.means.unsqueeze(1)?;
            let lq = to.log_stds.unsqueeze(1)?;
            let var_p = lp.affine(2.0, 0.0)?.exp()?;
            let var_q = lq.affine(2.0, 0.0)?.exp()?;
            let num = var_p.broadcast_add(&mp.broadcast_sub(&mq)?.sqr()?)?;
            let ratio = (num.broadcast_div(&var_q)? * 0.5)?;
            Ok(lq.broadcast_sub(&lp)?.add(&ratio)?.affine(1.0, -0.5)?.sum(D::Minus1)?)
        };
        let own = pairwise(self)?.neg()?.broadcast_add(&self.log_weights.unsqueeze(1)?)?.log_sum_exp(D::Minus1)?;
        let cross = pairwise(other)?.neg()?.broadcast_add(&other.log_weights.unsqueeze(1)?)?.log_sum_exp(D::Minus1)?;
        Ok((self.log_weights.exp()? * (own - cross)?)?.sum(D::Minus1)?)
    }
}

// ---------------------------------------------------------------------------------------------

/// The policy distribution of an actor-critic over any supported action space, so one algorithm
/// handles discrete, continuous and multi-binary actions. `kl` errors if the families differ.
#[derive(Clone, Debug)]
pub enum ActionDistribution {
    /// Discrete actions.
    Categorical(Categorical),
    /// Unbounded continuous actions.
    DiagGaussian(DiagGaussian),
    /// Continuous actions squashed into (−1, 1).
    TanhGaussian(TanhGaussian),
    /// Multi-binary actions.
    Bernoulli(Bernoulli),
}

impl ActionDistribution {
    fn family(&self) -> &'static str {
        match self {
            Self::Categorical(_) => "Categorical",
            Self::DiagGaussian(_) => "DiagGaussian",
            Self::TanhGaussian(_) => "TanhGaussian",
            Self::Bernoulli(_) => "Bernoulli",
        }
    }
}

impl Distribution for ActionDistribution {
    fn log_prob(&self, actions: &Tensor) -> Result<Tensor> {
        match self {
            Self::Categorical(d) => d.log_prob(actions),
            Self::DiagGaussian(d) => d.log_prob(actions),
            Self::TanhGaussian(d) => d.log_prob(actions),
            Self::Bernoulli(d) => d.log_prob(actions),
        }
    }

    fn entropy(&self) -> Result<Tensor> {
        match self {
            Self::Categorical(d) => d.entropy(),
            Self::DiagGaussian(d) => d.entropy(),
            Self::TanhGaussian(d) => d.entropy(),
            Self::Bernoulli(d) => d.entropy(),
        }
    }

    fn sample(&self, rng: &mut DeepRng) -> Result<Tensor> {
        match self {
            Self::Categorical(d) => d.sample(rng),
            Self::DiagGaussian(d) => d.sample(rng),
            Self::TanhGaussian(d) => d.sample(rng),
            Self::Bernoulli(d) => d.sample(rng),
        }
    }

    fn mode(&self) -> Result<Tensor> {
        match self {
            Self::Categorical(d) => d.mode(),
            Self::DiagGaussian(d) => d.mode(),
            Self::TanhGaussian(d) => d.mode(),
            Self::Bernoulli(d) => d.mode(),
        }
    }

    fn kl(&self, other: &Self) -> Result<Tensor> {
        match (self, other) {
            (Self::Categorical(p), Self::Categorical(q)) => p.kl(q),
            (Self::DiagGaussian(p), Self::DiagGaussian(q)) => p.kl(q),
            (Self::TanhGaussian(p), Self::TanhGaussian(q)) => p.kl(q),
            (Self::Bernoulli(p), Self::Bernoulli(q)) => p.kl(q),
            (p, q) => Err(NnError::InvalidArgument(format!("kl between {} and {}", p.family(), q.family()))),
        }
    }
}
