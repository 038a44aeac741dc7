//! Proximal Policy Optimization (notes §8.6), with the KL-penalty variant (§8.4.1) as an option.
//!
//! Each iteration collects `n_steps` steps from `n_envs` synchronous environments
//! ([`RolloutCollector`]), computes GAE(λ) advantages (eq. 51–52), then runs `n_epochs` passes of
//! shuffled minibatches over the clipped surrogate (eq. 58), the value loss (eq. 59) and the
//! entropy bonus (eq. 60), with global gradient-norm clipping and Adam.
//!
//! The networks are [`ActorCritic`]: hand-written fused MLPs ([`deeprl_nn::fast`]) whose loss
//! gradients with respect to the policy head (logits, or Gaussian means and the
//! state-independent log-std) and the values are derived by hand in
//! [`actor_critic_gradients`] (checked against candle autograd in `tests/ppo.rs`). On RL-sized
//! networks this avoids candle's per-op overhead, which dominates a PPO update. A2C and TRPO use
//! the same networks.

use std::path::Path;

use deeprl_core::returns::normalize_advantages;
use deeprl_core::seeding::{DeepRng, SeedSequence, mix64};
use deeprl_core::space::Space;
use deeprl_core::vec_env::{SyncVecEnv, VecEnv};
use deeprl_core::{Action, Env};
use deeprl_nn::fast::{Adam as FastAdam, FastMlp, Workspace};
use deeprl_nn::{Activation, AdamConfig, CheckpointMeta, MlpConfig, ParamStore, Schedule};
use deeprl_nn::{load_checkpoint, read_checkpoint_meta, save_checkpoint};
use rand::{RngExt, SeedableRng};
use serde::{Deserialize, Serialize};

use crate::common::EnvFn;
use crate::common::rollout::{
    EpisodeEnd, NormalizationState, ObsNormalizer, RewardNormalizer, RolloutBuffer, RolloutCollector, RolloutPolicy,
};
use crate::harness::config::{ConfigBuilder, config_to_toml};
use crate::harness::{Agent, AlgoConfig, HarnessError, Result, TrainContext};
use crate::imitation::dataset::Demonstrations;

const LN_2PI: f32 = 1.837_877_1;

// =============================================================================================
// Actor-critic networks and their loss gradients (shared with A2C and TRPO)
// =============================================================================================

/// What the policy network's output parameterises.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PolicyHead {
    /// Logits of a categorical distribution over `n` actions.
    Categorical {
        /// Number of actions.
        n: usize,
    },
    /// Means of a diagonal Gaussian with a state-independent log-std parameter.
    Gaussian {
        /// Action dimension.
        dim: usize,
    },
}

impl PolicyHead {
    /// The head for an action space (`Discrete` or `Box`).
    pub fn for_space(space: &Space) -> Result<Self> {
        match space {
            Space::Discrete(n) if *n > 0 => Ok(PolicyHead::Categorical { n: *n }),
            Space::Box(b) if b.dim() > 0 => Ok(PolicyHead::Gaussian { dim: b.dim() }),
            other => Err(HarnessError::InvalidArgument(format!(
                "actor-critic policies support Discrete and Box action spaces, not {other}"
            ))),
        }
    }

    /// Width of the network output (logits or means).
    pub fn out_dim(&self) -> usize {
        match *self {
            PolicyHead::Categorical { n } => n,
            PolicyHead::Gaussian { dim } => dim,
        }
    }

    /// Values per flat action (1 for a discrete index).
    pub fn act_dim(&self) -> usize {
        match *self {
            PolicyHead::Categorical { .. } => 1,
            PolicyHead::Gaussian { dim } => dim,
        }
    }
}

/// Shape of the actor-critic networks.
#[derive(Clone, Debug, PartialEq)]
pub struct NetSpec {
    /// Hidden widths (of each network, or of the shared trunk).
    pub hidden: Vec<usize>,
    /// Hidden activation.
    pub activation: Activation,
    /// Orthogonal init (gains √2 hidden, 0.01 policy output, 1 value output) instead of torch's
    /// default.
    pub ortho_init: bool,
    /// Initial log-std of a Gaussian policy.
    pub log_std_init: f64,
    /// One trunk with a policy head and a value head (notes §5.4) instead of two networks.
    pub shared: bool,
}

/// The policy-gradient objective of an actor-critic update.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum PolicyObjective {
    /// PPO's clipped surrogate −min(r·A, clip(r, 1 ± ε)·A) (notes eq. 58).
    Clipped {
        /// ε.
        clip: f32,
    },
    /// The surrogate with a KL penalty −r·A + β·KL̂ (notes §8.4.1), KL̂ = (r − 1) − log r.
    KlPenalty {
        /// The penalty weight β (the dual variable λ).
        beta: f32,
    },
    /// The plain policy gradient −log π(a|s)·A (actor-critic, notes eq. 48).
    Vanilla,
}

/// Coefficients of the value and entropy terms.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LossCoefs {
    /// Weight c₁ of the value loss mean((V − V_target)²) (notes eq. 59).
    pub vf_coef: f32,
    /// Weight c₂ of the entropy bonus (notes eq. 60).
    pub ent_coef: f32,
    /// If set, the value loss is max((V − R)², (V_old + clip(V − V_old, ±c) − R)²).
    pub clip_range_vf: Option<f32>,
}

/// The per-sample data of a minibatch, rows aligned.
#[derive(Clone, Copy, Debug)]
pub struct MinibatchView<'a> {
    /// Actions `[B × act_dim]`.
    pub actions: &'a [f32],
    /// Log-probabilities under the policy that collected them, `[B]`.
    pub old_log_probs: &'a [f32],
    /// Advantages `[B]`.
    pub advantages: &'a [f32],
    /// Values predicted at collection, `[B]` (for value clipping).
    pub old_values: &'a [f32],
    /// Value targets `[B]`.
    pub returns: &'a [f32],
}

/// What the networks produced for a minibatch.
#[derive(Clone, Copy, Debug)]
pub struct NetOutputs<'a> {
    /// Policy head outputs (logits or means), `[B × out_dim]`.
    pub head: &'a [f32],
    /// log σ of a Gaussian policy, `[dim]` (empty for a categorical one).
    pub log_std: &'a [f32],
    /// Values `[B]`.
    pub values: &'a [f32],
}

/// Where [`actor_critic_gradients`] writes: gradients of the total loss.
#[derive(Debug)]
pub struct LossGrads<'a> {
    /// ∂L/∂(head output) `[B × out_dim]` (overwritten).
    pub head: &'a mut [f32],
    /// ∂L/∂log σ `[dim]` (overwritten; empty for a categorical head).
    pub log_std: &'a mut [f32],
    /// ∂L/∂V `[B]` (overwritten).
    pub values: &'a mut [f32],
}

/// Scalars of one loss evaluation.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct LossStats {
    /// Policy loss (the negated objective).
    pub policy_loss: f64,
    /// Mean squared value error (before `vf_coef`).
    pub value_loss: f64,
    /// Mean policy entropy.
    pub entropy: f64,
    /// Mean of (r − 1) − log r, an estimate of KL(π_old ‖ π) (non-negative).
    pub approx_kl: f64,
    /// Fraction of samples whose ratio lies outside 1 ± ε.
    pub clip_fraction: f64,
    /// policy_loss + vf_coef · value_loss − ent_coef · entropy.
    pub total: f64,
}

/// Log-probability and entropy of one sample, and what the chain rule needs.
fn categorical_row(logits: &[f32], action: f32, probs: &mut [f32], log_probs: &mut [f32]) -> (f32, f32) {
    let max = logits.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    // One exp per logit: p_j = e^{z_j − max} / Σ, log p_j = (z_j − max) − log Σ.
    let mut sum = 0.0f32;
    for (p, z) in probs.iter_mut().zip(logits) {
        *p = (z - max).exp();
        sum += *p;
    }
    let (log_sum, inv_sum) = (sum.ln(), 1.0 / sum);
    let mut entropy = 0.0;
    for ((p, lp), z) in probs.iter_mut().zip(log_probs.iter_mut()).zip(logits) {
        *lp = (z - max) - log_sum;
        *p *= inv_sum;
        entropy -= *p * *lp;
    }
    let a = (action as usize).min(logits.len() - 1);
    (log_probs[a], entropy)
}

/// The hand-derived gradients of the actor-critic loss
/// `L = policy_loss + vf_coef · mean((V − R)²) − ent_coef · mean(H)` with respect to the
/// policy head's outputs, the log-std and the values, and its scalars.
///
/// With g = ∂L/∂log π(a|s): a categorical head gets ∂L/∂z_j = g(1[j = a] − p_j) +
/// (c₂/B) p_j (log p_j + H); a Gaussian head ∂L/∂μ = g(a − μ)/σ² and
/// ∂L/∂log σ = Σ_b g((a − μ)²/σ² − 1) − c₂.
pub fn actor_critic_gradients(
    head: PolicyHead,
    outputs: NetOutputs<'_>,
    batch: &MinibatchView<'_>,
    objective: PolicyObjective,
    coefs: &LossCoefs,
    grads: LossGrads<'_>,
) -> Result<LossStats> {
    let NetOutputs { head: head_out, log_std, values } = outputs;
    let b = batch.old_log_probs.len();
    let k = head.out_dim();
    let shapes_ok = head_out.len() == b * k
        && values.len() == b
        && batch.actions.len() == b * head.act_dim()
        && batch.advantages.len() == b
        && batch.old_values.len() == b
        && batch.returns.len() == b
        && grads.head.len() == b * k
        && grads.values.len() == b
        && grads.log_std.len() == log_std.len()
        && (matches!(head, PolicyHead::Categorical { .. }) || log_std.len() == k);
    if b == 0 || !shapes_ok {
        return Err(HarnessError::InvalidArgument(format!(
            "actor-critic loss: inconsistent minibatch of {b} samples (head {k} wide, {} log-stds)",
            log_std.len()
        )));
    }
    let inv_b = 1.0 / b as f32;
    let mut stats = LossStats::default();
    let mut clipped = 0usize;
    grads.log_std.fill(0.0);
    // Scratch for one categorical row (K is small; no allocation per sample).
    let mut probs = vec![0.0f32; if let PolicyHead::Categorical { n } = head { n } else { 0 }];
    let mut row_log_probs = probs.clone();
    let inv_var: Vec<f32> = log_std.iter().map(|s| (-2.0 * s).exp()).collect();
    let gauss_const: f32 = log_std.iter().sum::<f32>() + 0.5 * LN_2PI * log_std.len() as f32;
    for i in 0..b {
        let out = &head_out[i * k..(i + 1) * k];
        let (log_prob, entropy) = match head {
            PolicyHead::Categorical { .. } => categorical_row(out, batch.actions[i], &mut probs, &mut row_log_probs),
            PolicyHead::Gaussian { dim } => {
                let act = &batch.actions[i * dim..(i + 1) * dim];
                let quad: f32 = act.iter().zip(out).zip(&inv_var).map(|((a, m), iv)| (a - m) * (a - m) * iv).sum();
                (-0.5 * quad - gauss_const, gauss_const + 0.5 * dim as f32)
            }
        };
        let adv = batch.advantages[i];
        let log_ratio = log_prob - batch.old_log_probs[i];
        let ratio = log_ratio.exp();
        stats.approx_kl += f64::from((ratio - 1.0) - log_ratio);
        stats.entropy += f64::from(entropy);
        // g = ∂L/∂log π(a|s) for this sample.
        let g = match objective {
            PolicyObjective::Clipped { clip } => {
                // Notes eq. 58: the min picks the clipped term (zero gradient) exactly when the
                // ratio has left 1 ± ε in the direction the advantage pushes it.
                let surr = (ratio * adv).min(ratio.clamp(1.0 - clip, 1.0 + clip) * adv);
                stats.policy_loss -= f64::from(surr);
                if (ratio - 1.0).abs() > clip {
                    clipped += 1;
                }
                let frozen = (adv > 0.0 && ratio > 1.0 + clip) || (adv < 0.0 && ratio < 1.0 - clip);
                if frozen { 0.0 } else { -ratio * adv * inv_b }
            }
            PolicyObjective::KlPenalty { beta } => {
                // Notes §8.4.1: the Lagrangian −(r·A) + β·KL̂ for a fixed β.
                stats.policy_loss += f64::from(-ratio * adv + beta * ((ratio - 1.0) - log_ratio));
                (-ratio * adv + beta * (ratio - 1.0)) * inv_b
            }
            PolicyObjective::Vanilla => {
                // Notes eq. 48: ∇J ≈ mean ∇log π(a|s)·Â.
                stats.policy_loss -= f64::from(log_prob * adv);
                -adv * inv_b
            }
        };
        let d_out = &mut grads.head[i * k..(i + 1) * k];
        match head {
            PolicyHead::Categorical { .. } => {
                let a = (batch.actions[i] as usize).min(k - 1);
                let ent_scale = coefs.ent_coef * inv_b;
                for j in 0..k {
                    let onehot = if j == a { 1.0 } else { 0.0 };
                    d_out[j] = g * (onehot - probs[j]) + ent_scale * probs[j] * (row_log_probs[j] + entropy);
                }
            }
            PolicyHead::Gaussian { dim } => {
                let act = &batch.actions[i * dim..(i + 1) * dim];
                for d in 0..dim {
                    let z = (act[d] - out[d]) * inv_var[d];
                    d_out[d] = g * z;
                    grads.log_std[d] += g * (z * (act[d] - out[d]) - 1.0);
                }
            }
        }
        // Value loss (notes eq. 59), optionally clipped around the old prediction.
        let (v, target) = (values[i], batch.returns[i]);
        let err = v - target;
        let (sq, dv) = match coefs.clip_range_vf {
            Some(c) => {
                let delta = v - batch.old_values[i];
                let v_clipped = batch.old_values[i] + delta.clamp(-c, c);
                let err_clipped = v_clipped - target;
                if err * err >= err_clipped * err_clipped {
                    (err * err, 2.0 * err)
                } else if delta.abs() < c {
                    (err_clipped * err_clipped, 2.0 * err_clipped)
                } else {
                    (err_clipped * err_clipped, 0.0)
                }
            }
            None => (err * err, 2.0 * err),
        };
        stats.value_loss += f64::from(sq);
        grads.values[i] = coefs.vf_coef * dv * inv_b;
    }
    if let PolicyHead::Gaussian { .. } = head {
        // The entropy Σ log σ + const does not depend on the sample: ∂(−c₂ mean H)/∂log σ = −c₂.
        for d in grads.log_std.iter_mut() {
            *d -= coefs.ent_coef;
        }
    }
    let n = b as f64;
    stats.policy_loss /= n;
    stats.value_loss /= n;
    stats.entropy /= n;
    stats.approx_kl /= n;
    stats.clip_fraction = clipped as f64 / n;
    stats.total =
        stats.policy_loss + f64::from(coefs.vf_coef) * stats.value_loss - f64::from(coefs.ent_coef) * stats.entropy;
    Ok(stats)
}

/// log π(act | row) for one row of head outputs.
fn log_prob_of(head: PolicyHead, log_std: &[f32], row: &[f32], act: &[f32]) -> f32 {
    match head {
        PolicyHead::Categorical { .. } => {
            let max = row.iter().copied().fold(f32::NEG_INFINITY, f32::max);
            let lse = max + row.iter().map(|z| (z - max).exp()).sum::<f32>().ln();
            row[(act[0] as usize).min(row.len() - 1)] - lse
        }
        PolicyHead::Gaussian { .. } => row
            .iter()
            .zip(act)
            .zip(log_std)
            .map(|((m, x), s)| {
                let z = (x - m) * (-s).exp();
                -0.5 * z * z - s - 0.5 * LN_2PI
            })
            .sum(),
    }
}

/// The imitation term `L_bc = coef · (−mean_j log π(a_j|s_j))` on a minibatch of demonstration
/// pairs (notes §17.4: an auxiliary behaviour-cloning loss on demonstrations) and its gradients
/// with respect to the policy head's outputs and the log-std; returns mean_j −log π(a_j|s_j)
/// (before `coef`).
///
/// A categorical head gets ∂L/∂z_j = (coef/B)(p_j − 1[j = a]); a Gaussian head ∂L/∂μ =
/// −(coef/B)(a − μ)/σ² and ∂L/∂log σ = (coef/B) Σ_b (1 − (a − μ)²/σ²). `d_head` and `d_log_std`
/// are overwritten.
pub fn bc_gradients(
    head: PolicyHead,
    head_out: &[f32],
    log_std: &[f32],
    actions: &[f32],
    coef: f32,
    d_head: &mut [f32],
    d_log_std: &mut [f32],
) -> Result<f64> {
    let (k, a) = (head.out_dim(), head.act_dim());
    let b = actions.len() / a;
    let shapes_ok = b > 0
        && actions.len() == b * a
        && head_out.len() == b * k
        && d_head.len() == b * k
        && d_log_std.len() == log_std.len()
        && (matches!(head, PolicyHead::Categorical { .. }) || log_std.len() == k);
    if !shapes_ok {
        return Err(HarnessError::InvalidArgument(format!(
            "imitation loss: {} action values, {} head outputs ({k} wide) and {} log-stds do not form a batch",
            actions.len(),
            head_out.len(),
            log_std.len()
        )));
    }
    let scale = coef / b as f32;
    let mut nll = 0.0f64;
    d_log_std.fill(0.0);
    for i in 0..b {
        let out = &head_out[i * k..(i + 1) * k];
        let act = &actions[i * a..(i + 1) * a];
        nll -= f64::from(log_prob_of(head, log_std, out, act));
        let d_out = &mut d_head[i * k..(i + 1) * k];
        match head {
            PolicyHead::Categorical { .. } => {
                let max = out.iter().copied().fold(f32::NEG_INFINITY, f32::max);
                let sum: f32 = out.iter().map(|z| (z - max).exp()).sum();
                let chosen = (act[0] as usize).min(k - 1);
                for (j, (d, z)) in d_out.iter_mut().zip(out).enumerate() {
                    let p = (z - max).exp() / sum;
                    *d = scale * (p - if j == chosen { 1.0 } else { 0.0 });
                }
            }
            PolicyHead::Gaussian { .. } => {
                for d in 0..k {
                    let (err, inv_var) = (act[d] - out[d], (-2.0 * log_std[d]).exp());
                    d_out[d] = -scale * err * inv_var;
                    d_log_std[d] += scale * (1.0 - err * err * inv_var);
                }
            }
        }
    }
    Ok(nll / b as f64)
}

/// A standard normal draw (Box–Muller) from our generator.
fn standard_normal(rng: &mut DeepRng) -> f32 {
    let u1: f64 = 1.0 - rng.random::<f64>();
    let u2: f64 = rng.random::<f64>();
    ((-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()) as f32
}

/// Policy and value networks on [`FastMlp`]s: two separate MLPs, or a shared trunk with a
/// linear policy head and a linear value head; plus the log-std of a Gaussian policy.
pub struct ActorCritic {
    head: PolicyHead,
    obs_dim: usize,
    shared: bool,
    /// Separate: `[policy, value]`; shared: `[trunk, policy head, value head]`.
    nets: Vec<FastMlp>,
    grads: Vec<Vec<f32>>,
    log_std: Vec<f32>,
    log_std_grad: Vec<f32>,
    act_ws: Vec<Workspace>,
    train_ws: Vec<Workspace>,
    act_batch: usize,
    train_batch: usize,
    head_out: Vec<f32>,
    value_out: Vec<f32>,
    d_head: Vec<f32>,
    d_value: Vec<f32>,
    d_trunk: [Vec<f32>; 2],
    probs: Vec<f32>,
    /// Workspaces and buffers of the imitation term (empty until [`ActorCritic::enable_bc`]).
    bc: BcScratch,
}

/// Scratch of the imitation term's forward and backward passes through the policy, separate
/// from the training workspaces so it can run after the RL minibatch's backward pass.
#[derive(Default)]
struct BcScratch {
    ws: Vec<Workspace>,
    batch: usize,
    head_out: Vec<f32>,
    d_head: Vec<f32>,
    d_trunk: Vec<f32>,
    d_log_std: Vec<f32>,
}

impl ActorCritic {
    /// Networks for `obs_dim` observations and `head`, initialised from `rng`, with
    /// workspaces for acting on up to `act_batch` rows and training on up to `train_batch`.
    pub fn new(
        obs_dim: usize,
        head: PolicyHead,
        spec: &NetSpec,
        rng: &mut DeepRng,
        act_batch: usize,
        train_batch: usize,
    ) -> Result<Self> {
        let nn = |e| HarnessError::algorithm("building the actor-critic networks", e);
        let sqrt2 = std::f64::consts::SQRT_2;
        let with_init = |c: MlpConfig, out_gain: f64| {
            if spec.ortho_init { c.orthogonal(sqrt2, out_gain) } else { c.torch_default_init() }
        };
        let nets = if spec.shared {
            let Some(&width) = spec.hidden.last() else {
                return Err(HarnessError::InvalidArgument("a shared trunk needs at least one hidden layer".into()));
            };
            let trunk_hidden = &spec.hidden[..spec.hidden.len() - 1];
            let trunk = with_init(MlpConfig::new(obs_dim, trunk_hidden, width), sqrt2)
                .activation(spec.activation)
                .output_activation(spec.activation);
            let pi = with_init(MlpConfig::new(width, &[], head.out_dim()), 0.01);
            let vf = with_init(MlpConfig::new(width, &[], 1), 1.0);
            vec![
                FastMlp::new(&trunk, rng).map_err(nn)?,
                FastMlp::new(&pi, rng).map_err(nn)?,
                FastMlp::new(&vf, rng).map_err(nn)?,
            ]
        } else {
            let pi = with_init(MlpConfig::new(obs_dim, &spec.hidden, head.out_dim()), 0.01).activation(spec.activation);
            let vf = with_init(MlpConfig::new(obs_dim, &spec.hidden, 1), 1.0).activation(spec.activation);
            vec![FastMlp::new(&pi, rng).map_err(nn)?, FastMlp::new(&vf, rng).map_err(nn)?]
        };
        let workspaces = |batch: usize| -> Result<Vec<Workspace>> {
            nets.iter().map(|n| n.workspace(batch.max(1)).map_err(nn)).collect()
        };
        let (act_batch, train_batch) = (act_batch.max(1), train_batch.max(1));
        let act_ws = workspaces(act_batch)?;
        let train_ws = workspaces(train_batch)?;
        let log_std = match head {
            PolicyHead::Gaussian { dim } => vec![spec.log_std_init as f32; dim],
            PolicyHead::Categorical { .. } => Vec::new(),
        };
        let rows = act_batch.max(train_batch);
        let trunk_width = if spec.shared { spec.hidden.last().copied().unwrap_or(1) } else { 0 };
        Ok(Self {
            head,
            obs_dim,
            shared: spec.shared,
            grads: nets.iter().map(FastMlp::zero_grads).collect(),
            nets,
            log_std_grad: vec![0.0; log_std.len()],
            log_std,
            act_ws,
            train_ws,
            act_batch,
            train_batch,
            head_out: vec![0.0; rows * head.out_dim()],
            value_out: vec![0.0; rows],
            d_head: vec![0.0; rows * head.out_dim()],
            d_value: vec![0.0; rows],
            d_trunk: [vec![0.0; rows * trunk_width], vec![0.0; rows * trunk_width]],
            probs: vec![0.0; head.out_dim()],
            bc: BcScratch::default(),
        })
    }

    /// Allocates the workspaces of [`accumulate_bc_grads`](Self::accumulate_bc_grads) for
    /// demonstration minibatches of up to `batch` rows.
    pub fn enable_bc(&mut self, batch: usize) -> Result<()> {
        let nn = |e| HarnessError::algorithm("building the imitation-loss workspaces", e);
        let batch = batch.max(1);
        let policy_nets = if self.shared { &self.nets[..2] } else { &self.nets[..1] };
        let ws = policy_nets.iter().map(|n| n.workspace(batch).map_err(nn)).collect::<Result<Vec<_>>>()?;
        let trunk_width = if self.shared { self.nets[0].output_dim() } else { 0 };
        let k = self.head.out_dim();
        self.bc = BcScratch {
            ws,
            batch,
            head_out: vec![0.0; batch * k],
            d_head: vec![0.0; batch * k],
            d_trunk: vec![0.0; batch * trunk_width],
            d_log_std: vec![0.0; self.log_std.len()],
        };
        Ok(())
    }

    /// Sets every gradient buffer (networks and log-std) to zero.
    pub fn zero_grads(&mut self) {
        for g in self.grads.iter_mut().chain(std::iter::once(&mut self.log_std_grad)) {
            g.fill(0.0);
        }
    }

    /// Adds the gradient of the imitation term `coef · (−mean log π(a|s))` on the demonstration
    /// pairs `obs [B × obs_dim]`, `actions [B × act_dim]` to the gradient buffers (on top of
    /// whatever [`loss_and_grads`](Self::loss_and_grads) left there); returns the mean negative
    /// log-likelihood. Needs [`enable_bc`](Self::enable_bc) with a capacity of at least B.
    pub fn accumulate_bc_grads(&mut self, obs: &[f32], actions: &[f32], coef: f32) -> Result<f64> {
        let nn = |e| HarnessError::algorithm("imitation-loss pass through the policy", e);
        let (d, a, k) = (self.obs_dim, self.head.act_dim(), self.head.out_dim());
        let n = actions.len() / a;
        if n == 0 || n > self.bc.batch || actions.len() != n * a || obs.len() != n * d {
            return Err(HarnessError::InvalidArgument(format!(
                "imitation minibatch of {} observation and {} action values for capacity {} (obs_dim {d}, act_dim {a}); \
                 call enable_bc first",
                obs.len(),
                actions.len(),
                self.bc.batch
            )));
        }
        let bc = &mut self.bc;
        let (head_out, d_head) = (&mut bc.head_out[..n * k], &mut bc.d_head[..n * k]);
        if self.shared {
            let (trunk_ws, pi_ws) = bc.ws.split_at_mut(1);
            let h = self.nets[0].forward_ws(obs, n, &mut trunk_ws[0]).map_err(nn)?;
            self.nets[1].forward(h, n, &mut pi_ws[0], head_out).map_err(nn)?;
        } else {
            self.nets[0].forward(obs, n, &mut bc.ws[0], head_out).map_err(nn)?;
        }
        let nll = bc_gradients(self.head, head_out, &self.log_std, actions, coef, d_head, &mut bc.d_log_std)?;
        if self.shared {
            let w = self.nets[0].output_dim();
            let d_trunk = &mut bc.d_trunk[..n * w];
            // backward_accumulate adds into the input gradient too: start it from zero.
            d_trunk.fill(0.0);
            let (trunk_ws, pi_ws) = bc.ws.split_at_mut(1);
            let (trunk_g, rest) = self.grads.split_at_mut(1);
            self.nets[1].backward_accumulate(&mut pi_ws[0], d_head, &mut rest[0], Some(d_trunk)).map_err(nn)?;
            self.nets[0].backward_accumulate(&mut trunk_ws[0], d_trunk, &mut trunk_g[0], None).map_err(nn)?;
        } else {
            self.nets[0].backward_accumulate(&mut bc.ws[0], d_head, &mut self.grads[0], None).map_err(nn)?;
        }
        for (g, extra) in self.log_std_grad.iter_mut().zip(&bc.d_log_std) {
            *g += extra;
        }
        Ok(nll)
    }

    /// The policy head.
    pub fn head(&self) -> PolicyHead {
        self.head
    }

    /// The log-std of a Gaussian policy (empty for a categorical one).
    pub fn log_std(&self) -> &[f32] {
        &self.log_std
    }

    /// The networks: `[policy, value]`, or `[trunk, policy head, value head]` when shared.
    pub fn nets(&self) -> &[FastMlp] {
        &self.nets
    }

    /// Total number of scalar parameters.
    pub fn num_params(&self) -> usize {
        self.nets.iter().map(FastMlp::num_params).sum::<usize>() + self.log_std.len()
    }

    fn prefixes(&self) -> &'static [&'static str] {
        if self.shared { &["trunk", "pi_head", "vf_head"] } else { &["pi", "vf"] }
    }

    /// Forward pass of `n ≤ batch capacity` rows into `head_out` / `value_out`.
    fn forward(&mut self, obs: &[f32], n: usize, train: bool) -> Result<()> {
        let nn = |e| HarnessError::algorithm("actor-critic forward pass", e);
        let k = self.head.out_dim();
        let ws = if train { &mut self.train_ws } else { &mut self.act_ws };
        let (head_out, value_out) = (&mut self.head_out[..n * k], &mut self.value_out[..n]);
        if self.shared {
            let (trunk_ws, rest) = ws.split_at_mut(1);
            let (pi_ws, vf_ws) = rest.split_at_mut(1);
            let h = self.nets[0].forward_ws(obs, n, &mut trunk_ws[0]).map_err(nn)?;
            self.nets[1].forward(h, n, &mut pi_ws[0], head_out).map_err(nn)?;
            self.nets[2].forward(h, n, &mut vf_ws[0], value_out).map_err(nn)?;
        } else {
            let (pi_ws, vf_ws) = ws.split_at_mut(1);
            self.nets[0].forward(obs, n, &mut pi_ws[0], head_out).map_err(nn)?;
            self.nets[1].forward(obs, n, &mut vf_ws[0], value_out).map_err(nn)?;
        }
        Ok(())
    }

    /// Backward pass of the last training forward pass from `d_head` / `d_value` into `grads`.
    fn backward(&mut self, n: usize) -> Result<()> {
        let nn = |e| HarnessError::algorithm("actor-critic backward pass", e);
        let k = self.head.out_dim();
        let (d_head, d_value) = (&self.d_head[..n * k], &self.d_value[..n]);
        let ws = &mut self.train_ws;
        if self.shared {
            let w = self.nets[0].output_dim();
            let [d1, d2] = &mut self.d_trunk;
            let (trunk_g, rest) = self.grads.split_at_mut(1);
            let (pi_g, vf_g) = rest.split_at_mut(1);
            let (trunk_ws, rest_ws) = ws.split_at_mut(1);
            let (pi_ws, vf_ws) = rest_ws.split_at_mut(1);
            self.nets[1].backward(&mut pi_ws[0], d_head, &mut pi_g[0], Some(&mut d1[..n * w])).map_err(nn)?;
            self.nets[2].backward(&mut vf_ws[0], d_value, &mut vf_g[0], Some(&mut d2[..n * w])).map_err(nn)?;
            for (a, b) in d1[..n * w].iter_mut().zip(&d2[..n * w]) {
                *a += b;
            }
            self.nets[0].backward(&mut trunk_ws[0], &d1[..n * w], &mut trunk_g[0], None).map_err(nn)?;
        } else {
            let (pi_g, vf_g) = self.grads.split_at_mut(1);
            let (pi_ws, vf_ws) = ws.split_at_mut(1);
            self.nets[0].backward(&mut pi_ws[0], d_head, &mut pi_g[0], None).map_err(nn)?;
            self.nets[1].backward(&mut vf_ws[0], d_value, &mut vf_g[0], None).map_err(nn)?;
        }
        Ok(())
    }

    /// Forward, loss gradients and backward on one minibatch (`obs [B × obs_dim]`, B at most
    /// the training capacity): afterwards the gradients are ready for [`clip_grad_norm`] and
    /// an optimiser step.
    ///
    /// [`clip_grad_norm`]: Self::clip_grad_norm
    pub fn loss_and_grads(
        &mut self,
        obs: &[f32],
        batch: &MinibatchView<'_>,
        objective: PolicyObjective,
        coefs: &LossCoefs,
    ) -> Result<LossStats> {
        let n = batch.old_log_probs.len();
        if n == 0 || n > self.train_batch || obs.len() != n * self.obs_dim {
            return Err(HarnessError::InvalidArgument(format!(
                "actor-critic minibatch of {n} rows ({} observation values) for capacity {} and obs_dim {}",
                obs.len(),
                self.train_batch,
                self.obs_dim
            )));
        }
        self.forward(obs, n, true)?;
        let k = self.head.out_dim();
        let stats = actor_critic_gradients(
            self.head,
            NetOutputs { head: &self.head_out[..n * k], log_std: &self.log_std, values: &self.value_out[..n] },
            batch,
            objective,
            coefs,
            LossGrads {
                head: &mut self.d_head[..n * k],
                log_std: &mut self.log_std_grad,
                values: &mut self.d_value[..n],
            },
        )?;
        self.backward(n)?;
        Ok(stats)
    }

    /// Scales all gradients (networks and log-std together) to a global L2 norm of at most
    /// `max_norm`; returns the norm before clipping.
    pub fn clip_grad_norm(&mut self, max_norm: f64) -> f64 {
        let (norm, scale) = self.clip_scale(max_norm);
        if scale != 1.0 {
            for g in self.grads.iter_mut().chain(std::iter::once(&mut self.log_std_grad)) {
                g.iter_mut().for_each(|x| *x *= scale);
            }
        }
        norm
    }

    /// The global L2 norm of all gradients (networks and log-std) and the factor that clips it
    /// to at most `max_norm` (1 when it is already within, or not finite), without applying it:
    /// for an optimiser that scales as it reads ([`FastAdam::step_scaled`]).
    pub fn clip_scale(&self, max_norm: f64) -> (f64, f32) {
        let sq: f64 = self
            .grads
            .iter()
            .chain(std::iter::once(&self.log_std_grad))
            .map(|g| deeprl_nn::fast::adam::sum_of_squares(g))
            .sum();
        let norm = sq.sqrt();
        let scale = if norm.is_finite() && norm > max_norm { (max_norm / norm) as f32 } else { 1.0 };
        (norm, scale)
    }

    /// Calls `f(k, params, grads)` for each parameter buffer `k` (networks in order, then the
    /// log-std if any): what an optimiser steps.
    pub fn for_each_param(&mut self, mut f: impl FnMut(usize, &mut [f32], &[f32]) -> Result<()>) -> Result<()> {
        for (k, (net, g)) in self.nets.iter_mut().zip(&self.grads).enumerate() {
            f(k, net.params_mut(), g)?;
        }
        if !self.log_std.is_empty() {
            f(self.nets.len(), &mut self.log_std, &self.log_std_grad)?;
        }
        Ok(())
    }

    /// Sizes of the parameter buffers in [`for_each_param`](Self::for_each_param) order.
    pub fn param_sizes(&self) -> Vec<usize> {
        let mut sizes: Vec<usize> = self.nets.iter().map(FastMlp::num_params).collect();
        if !self.log_std.is_empty() {
            sizes.push(self.log_std.len());
        }
        sizes
    }

    /// Log-probabilities of `actions` for `obs` (n rows, any n), in training-sized chunks.
    pub fn log_probs(&mut self, obs: &[f32], actions: &[f32], out: &mut [f32]) -> Result<()> {
        let (d, a, k) = (self.obs_dim, self.head.act_dim(), self.head.out_dim());
        let n = out.len();
        let mut start = 0;
        while start < n {
            let m = (n - start).min(self.train_batch);
            self.forward(&obs[start * d..(start + m) * d], m, true)?;
            for i in 0..m {
                let row = &self.head_out[i * k..(i + 1) * k];
                let act = &actions[(start + i) * a..(start + i + 1) * a];
                out[start + i] = log_prob_of(self.head, &self.log_std, row, act);
            }
            start += m;
        }
        Ok(())
    }

    /// The action for one (normalised) observation: the mode if `deterministic`, else a sample.
    pub fn act_one(&mut self, obs: &[f32], deterministic: bool, rng: &mut DeepRng, action: &mut [f32]) -> Result<()> {
        if obs.len() != self.obs_dim || action.len() != self.head.act_dim() {
            return Err(HarnessError::InvalidArgument(format!(
                "observation of {} values (expected {}), action buffer of {} (expected {})",
                obs.len(),
                self.obs_dim,
                action.len(),
                self.head.act_dim()
            )));
        }
        self.forward(obs, 1, false)?;
        self.pick_actions(1, deterministic, rng, action, None);
        Ok(())
    }

    /// Actions (and optionally their log-probabilities) for the `n` rows of the last forward pass.
    fn pick_actions(
        &mut self,
        n: usize,
        deterministic: bool,
        rng: &mut DeepRng,
        actions: &mut [f32],
        mut log_probs: Option<&mut [f32]>,
    ) {
        let k = self.head.out_dim();
        for i in 0..n {
            let row = &self.head_out[i * k..(i + 1) * k];
            match self.head {
                PolicyHead::Categorical { .. } => {
                    let max = row.iter().copied().fold(f32::NEG_INFINITY, f32::max);
                    let mut total = 0.0f32;
                    for (p, z) in self.probs.iter_mut().zip(row) {
                        *p = (z - max).exp();
                        total += *p;
                    }
                    let chosen = if deterministic {
                        row.iter().enumerate().fold(0, |best, (j, z)| if *z > row[best] { j } else { best })
                    } else {
                        let u = rng.random::<f32>() * total;
                        let mut acc = 0.0;
                        let mut chosen = k - 1;
                        for (j, p) in self.probs.iter().enumerate() {
                            acc += p;
                            if u < acc {
                                chosen = j;
                                break;
                            }
                        }
                        chosen
                    };
                    actions[i] = chosen as f32;
                    if let Some(lp) = log_probs.as_deref_mut() {
                        lp[i] = row[chosen] - max - total.ln();
                    }
                }
                PolicyHead::Gaussian { dim } => {
                    let out = &mut actions[i * dim..(i + 1) * dim];
                    let mut log_prob = 0.0;
                    for d in 0..dim {
                        let eps = if deterministic { 0.0 } else { standard_normal(rng) };
                        out[d] = row[d] + self.log_std[d].exp() * eps;
                        log_prob += -0.5 * eps * eps - self.log_std[d] - 0.5 * LN_2PI;
                    }
                    if let Some(lp) = log_probs.as_deref_mut() {
                        lp[i] = log_prob;
                    }
                }
            }
        }
    }

    /// All weights as a parameter store (`pi.*`/`vf.*` or `trunk.*`/`pi_head.*`/`vf_head.*`, and
    /// `log_std`), for checkpoints.
    pub fn to_param_store(&self) -> Result<ParamStore> {
        let nn = |e| HarnessError::algorithm("saving the actor-critic weights", e);
        let mut store = ParamStore::cpu();
        for (net, prefix) in self.nets.iter().zip(self.prefixes()) {
            store.extend(&net.to_param_store(prefix).map_err(nn)?).map_err(nn)?;
        }
        if !self.log_std.is_empty() {
            let values = self.log_std.iter().map(|&v| f64::from(v)).collect();
            store.insert_f64("log_std", &[self.log_std.len()], values).map_err(nn)?;
        }
        Ok(store)
    }

    /// Loads the weights from a store laid out as by [`to_param_store`](Self::to_param_store).
    pub fn load_param_store(&mut self, store: &ParamStore) -> Result<()> {
        let nn = |e| HarnessError::algorithm("loading the actor-critic weights", e);
        for (net, prefix) in self.nets.iter_mut().zip(["trunk", "pi_head", "vf_head"].iter().zip(["pi", "vf", ""])) {
            let prefix = if self.shared { *prefix.0 } else { prefix.1 };
            net.load_from_store(store, prefix).map_err(nn)?;
        }
        if !self.log_std.is_empty() {
            let values: Vec<f32> =
                store.require("log_std").and_then(|v| Ok(v.as_tensor().to_vec1::<f32>()?)).map_err(nn)?;
            if values.len() != self.log_std.len() {
                return Err(HarnessError::InvalidArgument(format!(
                    "checkpoint log_std has {} values, the policy {}",
                    values.len(),
                    self.log_std.len()
                )));
            }
            self.log_std.copy_from_slice(&values);
        }
        Ok(())
    }
}

impl RolloutPolicy for ActorCritic {
    fn act_and_value(
        &mut self,
        obs: &[f32],
        n: usize,
        rng: &mut DeepRng,
        actions: &mut [f32],
        log_probs: &mut [f32],
        values: &mut [f32],
    ) -> Result<()> {
        if n > self.act_batch {
            return Err(HarnessError::InvalidArgument(format!(
                "acting on {n} observations, the networks were built for {}",
                self.act_batch
            )));
        }
        self.forward(obs, n, false)?;
        values.copy_from_slice(&self.value_out[..n]);
        self.pick_actions(n, false, rng, actions, Some(log_probs));
        Ok(())
    }

    fn values(&mut self, obs: &[f32], n: usize, values: &mut [f32]) -> Result<()> {
        let mut start = 0;
        while start < n {
            let m = (n - start).min(self.act_batch);
            self.forward(&obs[start * self.obs_dim..(start + m) * self.obs_dim], m, false)?;
            values[start..start + m].copy_from_slice(&self.value_out[..m]);
            start += m;
        }
        Ok(())
    }
}

/// Fails with an error naming `what` and the step if `value` is not finite.
pub(crate) fn check_finite(what: &str, value: f64, step: u64) -> Result<()> {
    if value.is_finite() {
        Ok(())
    } else {
        Err(HarnessError::algorithm(
            format!("update at step {step}"),
            std::io::Error::other(format!("{what} is {value}")),
        ))
    }
}

/// Fisher–Yates shuffle with our generator.
pub(crate) fn shuffle(indices: &mut [usize], rng: &mut DeepRng) {
    for i in (1..indices.len()).rev() {
        let j = rng.random_range(0..=i);
        indices.swap(i, j);
    }
}

/// The saved state of a [`DeepRng`] (seed, stream, word position), so a resumed run continues
/// the same random stream.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RngState {
    /// The 32-byte ChaCha key.
    pub seed: Vec<u8>,
    /// The stream id.
    pub stream: u64,
    /// The word position, as a decimal string (a u128 does not fit JSON numbers).
    pub word_pos: String,
}

impl RngState {
    /// Captures `rng`.
    pub fn capture(rng: &DeepRng) -> Self {
        Self { seed: rng.get_seed().to_vec(), stream: rng.get_stream(), word_pos: rng.get_word_pos().to_string() }
    }

    /// Rebuilds the generator.
    pub fn restore(&self) -> Result<DeepRng> {
        let seed: [u8; 32] = self.seed.as_slice().try_into().map_err(|_| {
            HarnessError::InvalidArgument(format!("RNG state has a {}-byte seed, not 32", self.seed.len()))
        })?;
        let pos: u128 = self.word_pos.parse().map_err(|_| {
            HarnessError::InvalidArgument(format!("RNG word position {:?} is not a number", self.word_pos))
        })?;
        let mut rng = DeepRng::from_seed(seed);
        rng.set_stream(self.stream);
        rng.set_word_pos(pos);
        Ok(rng)
    }
}

/// Explained variance 1 − Var(R − V)/Var(R) of value predictions (NaN if the targets are constant).
pub(crate) fn explained_variance(values: &[f32], returns: &[f32]) -> f64 {
    let n = returns.len().max(1) as f64;
    let mean = |x: &mut dyn Iterator<Item = f64>| x.sum::<f64>() / n;
    let r_mean = mean(&mut returns.iter().map(|&r| f64::from(r)));
    let r_var = mean(&mut returns.iter().map(|&r| (f64::from(r) - r_mean).powi(2)));
    let d_mean = mean(&mut returns.iter().zip(values).map(|(&r, &v)| f64::from(r - v)));
    let d_var = mean(&mut returns.iter().zip(values).map(|(&r, &v)| (f64::from(r - v) - d_mean).powi(2)));
    if r_var == 0.0 { f64::NAN } else { 1.0 - d_var / r_var }
}

/// Builds `n` copies of `env` (with [`Env::boxed_clone`]) in a synchronous vector env.
pub(crate) fn replicate_env(env: Box<dyn Env>, n: usize) -> Result<Box<dyn VecEnv>> {
    let mut envs = Vec::with_capacity(n);
    for _ in 1..n {
        let copy = env.boxed_clone().ok_or_else(|| {
            HarnessError::InvalidArgument(format!(
                "{} cannot be copied into {n} vectorised environments (boxed_clone is unsupported); \
                 build the vector env yourself and use with_vec_env",
                env.spec().id
            ))
        })?;
        envs.push(copy);
    }
    envs.insert(0, env);
    Ok(Box::new(SyncVecEnv::new(envs)?))
}

// =============================================================================================
// PPO
// =============================================================================================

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
    pub learning_rate_schedule: String,
    /// Learning rate at the end of training (for a varying schedule).
    pub learning_rate_end: f64,
    /// Adam ε.
    pub adam_eps: f64,
    /// Surrogate clip range ε at the start of training.
    pub clip_range: f64,
    /// How the clip range changes: `"constant"`, `"linear"` or `"cosine"` (to `clip_range_end`).
    pub clip_range_schedule: String,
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
    /// Stop an update's epochs once the approximate KL exceeds 1.5 × this; 0 disables.
    pub target_kl: f64,
    /// `"clip"` (eq. 58) or `"kl_penalty"` (§8.4.1, dual gradient descent on the penalty).
    pub objective: String,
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
            learning_rate_schedule: "constant".into(),
            learning_rate_end: 0.0,
            adam_eps: 1e-5,
            clip_range: 0.2,
            clip_range_schedule: "constant".into(),
            clip_range_end: 0.0,
            clip_range_vf: 0.0,
            normalize_advantage: true,
            ent_coef: 0.0,
            vf_coef: 0.5,
            max_grad_norm: 0.5,
            target_kl: 0.0,
            objective: "clip".into(),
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
        }
    }
}

/// The schedule named `kind` from `start` to `end` over training progress.
pub fn schedule_of(kind: &str, start: f64, end: f64) -> std::result::Result<Schedule, String> {
    match kind {
        "constant" => Ok(Schedule::constant(start)),
        "linear" => Ok(Schedule::linear(start, end)),
        "cosine" => Ok(Schedule::cosine(start, end)),
        other => Err(format!("unknown schedule {other:?} (expected \"constant\", \"linear\" or \"cosine\")")),
    }
}

/// Checks a scheduled hyperparameter: known kind, finite non-negative ends, positive start.
pub(crate) fn check_schedule(name: &str, kind: &str, start: f64, end: f64) -> std::result::Result<(), String> {
    schedule_of(kind, start, end).map_err(|e| format!("{name}_schedule: {e}"))?;
    if !(start.is_finite() && start > 0.0 && end.is_finite() && end >= 0.0) {
        return Err(format!(
            "{name} must be finite and positive and {name}_end finite and >= 0, got {start} and {end}"
        ));
    }
    Ok(())
}

impl PpoConfig {
    /// The learning-rate schedule.
    pub fn lr_schedule(&self) -> Schedule {
        schedule_of(&self.learning_rate_schedule, self.learning_rate, self.learning_rate_end)
            .unwrap_or(Schedule::constant(self.learning_rate))
    }

    /// The clip-range schedule.
    pub fn clip_schedule(&self) -> Schedule {
        schedule_of(&self.clip_range_schedule, self.clip_range, self.clip_range_end)
            .unwrap_or(Schedule::constant(self.clip_range))
    }

    /// Whether demonstrations are used (pre-training or the imitation loss).
    pub fn uses_demos(&self) -> bool {
        self.bc_pretrain_epochs > 0 || self.bc_coef > 0.0
    }

    /// The demonstration minibatch size.
    pub fn demo_batch_size(&self) -> usize {
        if self.bc_batch_size == 0 { self.batch_size } else { self.bc_batch_size }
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
        check_schedule("learning_rate", &self.learning_rate_schedule, self.learning_rate, self.learning_rate_end)?;
        check_schedule("clip_range", &self.clip_range_schedule, self.clip_range, self.clip_range_end)?;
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
        if !matches!(self.objective.as_str(), "clip" | "kl_penalty") {
            return Err(format!("objective must be \"clip\" or \"kl_penalty\", got {:?}", self.objective));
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
        Ok(())
    }
}

/// What the PPO checkpoint keeps besides the weights.
#[derive(Clone, Debug, Serialize, Deserialize)]
struct PpoExtra {
    seed: u64,
    adam_steps: u64,
    kl_coef: f64,
    action_rng: RngState,
    minibatch_rng: RngState,
    /// Whether behaviour-cloning pre-training has run (absent in older checkpoints).
    #[serde(default)]
    bc_pretrained: bool,
    /// PPO updates done, for the imitation weight's decay.
    #[serde(default)]
    updates: u64,
    /// The demonstration minibatch generator.
    #[serde(default)]
    demo_rng: Option<RngState>,
}

/// A PPO agent.
pub struct Ppo {
    config: PpoConfig,
    seed: u64,
    env_id: String,
    net: ActorCritic,
    optimizers: Vec<FastAdam>,
    collector: RolloutCollector,
    collector_started: bool,
    buffer: RolloutBuffer,
    episodes: Vec<EpisodeEnd>,
    action_rng: DeepRng,
    minibatch_rng: DeepRng,
    eval_rng: DeepRng,
    step: u64,
    kl_coef: f64,
    indices: Vec<usize>,
    mb_obs: Vec<f32>,
    mb_actions: Vec<f32>,
    mb_old_log_probs: Vec<f32>,
    mb_advantages: Vec<f32>,
    mb_old_values: Vec<f32>,
    mb_returns: Vec<f32>,
    obs_scratch: Vec<f32>,
    action_scratch: Vec<f32>,
    log_prob_scratch: Vec<f32>,
    /// Demonstrations (with `demo_path`), loaded when the agent is built or, for a loaded
    /// checkpoint, when training resumes.
    demos: Option<Demonstrations>,
    demo_rng: DeepRng,
    bc_pretrained: bool,
    updates: u64,
    demo_obs: Vec<f32>,
    demo_actions: Vec<f32>,
}

/// Scalars of one PPO update, averaged over its minibatches.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PpoUpdateStats {
    /// Mean loss terms.
    pub loss: LossStats,
    /// Mean global gradient norm before clipping.
    pub grad_norm: f64,
    /// Learning rate used.
    pub learning_rate: f64,
    /// Clip range used.
    pub clip_range: f64,
    /// Minibatch steps taken.
    pub gradient_steps: usize,
    /// Whether the target KL stopped the epochs early.
    pub early_stopped: bool,
    /// Mean −log π(a_demo|s_demo) on the demonstration minibatches (NaN without the imitation loss).
    pub bc_loss: f64,
    /// Imitation weight λ_k used.
    pub bc_coef: f64,
}

impl Ppo {
    /// A PPO agent on `config.n_envs` copies of `env` (made with [`Env::boxed_clone`]).
    pub fn new(config: PpoConfig, env: Box<dyn Env>, seed: u64) -> Result<Self> {
        config.validate().map_err(HarnessError::InvalidConfig)?;
        let venv = replicate_env(env, config.n_envs)?;
        Self::with_vec_env(config, venv, seed)
    }

    /// An agent on `config.n_envs` environments made by `env_fn` (what the registry uses).
    pub fn from_factory(config: PpoConfig, env_fn: &EnvFn, seed: u64) -> Result<Self> {
        config.validate().map_err(HarnessError::InvalidConfig)?;
        let venv = SyncVecEnv::from_fn(config.n_envs, |_| env_fn())?;
        Self::with_vec_env(config, Box::new(venv), seed)
    }

    /// A PPO agent on a vector env (its size overrides `config.n_envs`).
    pub fn with_vec_env(mut config: PpoConfig, venv: Box<dyn VecEnv>, seed: u64) -> Result<Self> {
        config.n_envs = venv.num_envs();
        config.validate().map_err(HarnessError::InvalidConfig)?;
        let seeds = SeedSequence::new(seed);
        let head = PolicyHead::for_space(venv.action_space())?;
        let (n, d) = (venv.num_envs(), venv.obs_dim());
        let spec = NetSpec {
            hidden: config.hidden_sizes.clone(),
            activation: config.activation,
            ortho_init: config.ortho_init,
            log_std_init: config.log_std_init,
            shared: config.shared_trunk,
        };
        let net = ActorCritic::new(d, head, &spec, &mut seeds.rng("policy-init"), n, config.batch_size)?;
        let adam = AdamConfig { lr: config.learning_rate, eps: config.adam_eps, ..AdamConfig::default() };
        let optimizers = net
            .param_sizes()
            .into_iter()
            .map(|s| FastAdam::new(s, adam).map_err(|e| HarnessError::algorithm("building Adam", e)))
            .collect::<Result<Vec<_>>>()?;
        let obs_norm = config.normalize_obs.then(|| ObsNormalizer::new(d, config.clip_obs as f32));
        let reward_norm =
            config.normalize_reward.then(|| RewardNormalizer::new(n, config.gamma, config.clip_reward as f32));
        let env_id = venv.spec().id.clone();
        let collector = RolloutCollector::new(venv, obs_norm, reward_norm)?;
        let buffer = RolloutBuffer::new(config.n_steps, n, d, head.act_dim());
        let b = config.batch_size;
        let mut agent = Self {
            seed,
            env_id,
            net,
            optimizers,
            collector,
            collector_started: false,
            indices: (0..buffer.len()).collect(),
            log_prob_scratch: vec![0.0; buffer.len()],
            buffer,
            episodes: Vec::new(),
            action_rng: seeds.rng("action"),
            minibatch_rng: seeds.rng("minibatch"),
            eval_rng: seeds.rng("eval-action"),
            step: 0,
            kl_coef: config.kl_coef_init,
            mb_obs: vec![0.0; b * d],
            mb_actions: vec![0.0; b * head.act_dim()],
            mb_old_log_probs: vec![0.0; b],
            mb_advantages: vec![0.0; b],
            mb_old_values: vec![0.0; b],
            mb_returns: vec![0.0; b],
            obs_scratch: vec![0.0; d],
            action_scratch: vec![0.0; head.act_dim()],
            demos: None,
            demo_rng: seeds.rng("demo-minibatch"),
            bc_pretrained: false,
            updates: 0,
            demo_obs: Vec::new(),
            demo_actions: Vec::new(),
            config,
        };
        if agent.config.uses_demos() {
            agent.load_demos()?;
        }
        Ok(agent)
    }

    /// Loads and checks `config.demo_path` against the environment (shapes, spaces, id) and
    /// prepares the imitation-loss buffers.
    fn load_demos(&mut self) -> Result<()> {
        let venv = self.collector.vec_env();
        let path = Path::new(&self.config.demo_path);
        let data =
            Demonstrations::load_for_spaces(path, &venv.spec().id, venv.observation_space(), venv.action_space())?;
        let b = self.config.demo_batch_size();
        self.net.enable_bc(b)?;
        self.demo_obs = vec![0.0; b * self.buffer.obs_dim];
        self.demo_actions = vec![0.0; b * self.buffer.act_dim];
        self.demos = Some(data);
        Ok(())
    }

    /// The demonstrations in use, if any.
    pub fn demos(&self) -> Option<&Demonstrations> {
        self.demos.as_ref()
    }

    /// Copies demonstration rows `rows` into the demonstration minibatch (observations
    /// normalised like the policy's) and returns its size.
    fn fill_demo_batch(&mut self, rows: &[usize]) -> Result<usize> {
        let Some(data) = &self.demos else {
            return Err(HarnessError::InvalidArgument("PPO: no demonstrations loaded (set demo_path)".into()));
        };
        let m = copy_demo_rows(data, rows.iter().copied(), &mut self.demo_obs, &mut self.demo_actions);
        self.collector.normalize_obs(&mut self.demo_obs[..m * self.buffer.obs_dim]);
        Ok(m)
    }

    /// Behaviour-cloning pre-training of the actor (notes §17.4): `bc_pretrain_epochs` shuffled
    /// passes of minibatch maximum likelihood over the demonstrations, with a fresh Adam at
    /// `learning_rate` and the same gradient-norm clip; the value network is untouched. Runs
    /// once (the first [`Agent::learn`] calls it); returns the mean loss of the last pass, or
    /// `None` if there is nothing to do.
    pub fn pretrain_bc(&mut self) -> Result<Option<f64>> {
        if self.bc_pretrained || self.config.bc_pretrain_epochs == 0 {
            self.bc_pretrained = true;
            return Ok(None);
        }
        let n = match &self.demos {
            Some(d) => d.len(),
            None => {
                self.load_demos()?;
                self.demos.as_ref().map_or(0, Demonstrations::len)
            }
        };
        let adam = AdamConfig { lr: self.config.learning_rate, eps: self.config.adam_eps, ..AdamConfig::default() };
        let mut optimizers = self
            .net
            .param_sizes()
            .into_iter()
            .map(|s| FastAdam::new(s, adam).map_err(|e| HarnessError::algorithm("building the pre-training Adam", e)))
            .collect::<Result<Vec<_>>>()?;
        let b = self.config.demo_batch_size();
        let mut order: Vec<usize> = (0..n).collect();
        let mut last_epoch = 0.0;
        for epoch in 0..self.config.bc_pretrain_epochs {
            shuffle(&mut order, &mut self.demo_rng);
            let (mut total, mut batches) = (0.0, 0usize);
            for rows in order.chunks(b) {
                let m = self.fill_demo_batch(rows)?;
                let (d, a) = (self.buffer.obs_dim, self.buffer.act_dim);
                self.net.zero_grads();
                let nll = self.net.accumulate_bc_grads(&self.demo_obs[..m * d], &self.demo_actions[..m * a], 1.0)?;
                check_finite(&format!("the pre-training BC loss (epoch {epoch})"), nll, 0)?;
                self.net.clip_grad_norm(self.config.max_grad_norm);
                self.net.for_each_param(|k, params, grads| {
                    optimizers[k].step(params, grads).map_err(|e| HarnessError::algorithm("pre-training Adam step", e))
                })?;
                total += nll;
                batches += 1;
            }
            last_epoch = total / batches.max(1) as f64;
        }
        self.bc_pretrained = true;
        Ok(Some(last_epoch))
    }

    /// The config.
    pub fn config(&self) -> &PpoConfig {
        &self.config
    }

    /// Environment steps trained.
    pub fn step(&self) -> u64 {
        self.step
    }

    /// The networks.
    pub fn actor_critic(&self) -> &ActorCritic {
        &self.net
    }

    /// The observation normalisation, if on.
    pub fn obs_normalizer(&self) -> Option<&ObsNormalizer> {
        self.collector.obs_normalizer()
    }

    /// The current KL-penalty weight λ (for `objective = "kl_penalty"`).
    pub fn kl_coef(&self) -> f64 {
        self.kl_coef
    }

    /// One update on the collected rollout (epochs × shuffled minibatches).
    fn update(&mut self, fraction_done: f64) -> Result<PpoUpdateStats> {
        let c = &self.config;
        let lr = c.lr_schedule().value(fraction_done);
        let clip = c.clip_schedule().value(fraction_done) as f32;
        for opt in &mut self.optimizers {
            opt.set_learning_rate(lr);
        }
        let objective = if c.objective == "kl_penalty" {
            PolicyObjective::KlPenalty { beta: self.kl_coef as f32 }
        } else {
            PolicyObjective::Clipped { clip }
        };
        let coefs = LossCoefs {
            vf_coef: c.vf_coef as f32,
            ent_coef: c.ent_coef as f32,
            clip_range_vf: (c.clip_range_vf > 0.0).then_some(c.clip_range_vf as f32),
        };
        let (d, a) = (self.buffer.obs_dim, self.buffer.act_dim);
        let total = self.buffer.len();
        let mut out = PpoUpdateStats { learning_rate: lr, clip_range: f64::from(clip), ..Default::default() };
        let bc_coef = c.bc_coef_at(self.updates);
        let demo_batch = c.demo_batch_size();
        let (mut bc_total, mut bc_batches) = (0.0, 0usize);
        'epochs: for _ in 0..c.n_epochs {
            shuffle(&mut self.indices, &mut self.minibatch_rng);
            for start in (0..total).step_by(c.batch_size) {
                let idx = &self.indices[start..(start + c.batch_size).min(total)];
                let m = idx.len();
                for (j, &i) in idx.iter().enumerate() {
                    self.mb_obs[j * d..(j + 1) * d].copy_from_slice(&self.buffer.obs[i * d..(i + 1) * d]);
                    self.mb_actions[j * a..(j + 1) * a].copy_from_slice(&self.buffer.actions[i * a..(i + 1) * a]);
                    self.mb_old_log_probs[j] = self.buffer.log_probs[i];
                    self.mb_advantages[j] = self.buffer.advantages[i];
                    self.mb_old_values[j] = self.buffer.values[i];
                    self.mb_returns[j] = self.buffer.returns[i];
                }
                if c.normalize_advantage && m > 1 {
                    normalize_advantages(&mut self.mb_advantages[..m], 1e-8)?;
                }
                let view = MinibatchView {
                    actions: &self.mb_actions[..m * a],
                    old_log_probs: &self.mb_old_log_probs[..m],
                    advantages: &self.mb_advantages[..m],
                    old_values: &self.mb_old_values[..m],
                    returns: &self.mb_returns[..m],
                };
                let stats = self.net.loss_and_grads(&self.mb_obs[..m * d], &view, objective, &coefs)?;
                check_finite("the policy loss", stats.policy_loss, self.step)?;
                check_finite("the value loss", stats.value_loss, self.step)?;
                if c.target_kl > 0.0 && stats.approx_kl > 1.5 * c.target_kl {
                    // SB3's early stop: this minibatch's step is not taken.
                    out.early_stopped = true;
                    break 'epochs;
                }
                if let Some(data) = self.demos.as_ref().filter(|_| bc_coef > 0.0) {
                    // Notes §17.4: the imitation term λ_k · (−mean log π(a_demo|s_demo)) on a
                    // uniform demonstration minibatch, added to this step's gradient.
                    let rows = (0..demo_batch).map(|_| self.demo_rng.random_range(0..data.len()));
                    copy_demo_rows(data, rows, &mut self.demo_obs, &mut self.demo_actions);
                    self.collector.normalize_obs(&mut self.demo_obs);
                    let nll = self.net.accumulate_bc_grads(&self.demo_obs, &self.demo_actions, bc_coef as f32)?;
                    check_finite("the imitation loss", nll, self.step)?;
                    bc_total += nll;
                    bc_batches += 1;
                }
                // Global-norm clipping, applied by Adam as it reads each gradient.
                let (norm, scale) = self.net.clip_scale(c.max_grad_norm);
                check_finite("the gradient norm", norm, self.step)?;
                let optimizers = &mut self.optimizers;
                self.net.for_each_param(|k, params, grads| {
                    optimizers[k].step_scaled(params, grads, scale).map_err(|e| HarnessError::algorithm("Adam step", e))
                })?;
                let s = &mut out.loss;
                s.policy_loss += stats.policy_loss;
                s.value_loss += stats.value_loss;
                s.entropy += stats.entropy;
                s.approx_kl += stats.approx_kl;
                s.clip_fraction += stats.clip_fraction;
                s.total += stats.total;
                out.grad_norm += norm;
                out.gradient_steps += 1;
            }
        }
        if out.gradient_steps > 0 {
            let n = out.gradient_steps as f64;
            let s = &mut out.loss;
            for v in [&mut s.policy_loss, &mut s.value_loss, &mut s.entropy, &mut s.approx_kl, &mut s.clip_fraction] {
                *v /= n;
            }
            s.total /= n;
            out.grad_norm /= n;
        }
        out.bc_coef = bc_coef;
        out.bc_loss = if bc_batches > 0 { bc_total / bc_batches as f64 } else { f64::NAN };
        self.updates += 1;
        if self.config.objective == "kl_penalty" {
            // Notes §8.4.1, dual step: λ ← max(0, λ + α (KL(π_old ‖ π) − ε)), with the KL
            // measured on the whole rollout after the update.
            self.net.log_probs(&self.buffer.obs, &self.buffer.actions, &mut self.log_prob_scratch)?;
            let kl = self
                .log_prob_scratch
                .iter()
                .zip(&self.buffer.log_probs)
                .map(|(&new, &old)| {
                    let log_ratio = f64::from(new - old);
                    log_ratio.exp() - 1.0 - log_ratio
                })
                .sum::<f64>()
                / total as f64;
            check_finite("the measured KL", kl, self.step)?;
            self.kl_coef = (self.kl_coef + self.config.kl_coef_lr * (kl - self.config.kl_target)).max(0.0);
        }
        Ok(out)
    }

    fn reset_seed(&self) -> u64 {
        if self.step == 0 { self.seed } else { mix64(self.seed ^ mix64(self.step)) }
    }

    /// Loads an agent saved by [`Agent::save`] from `dir`, on copies of `env`.
    pub fn load(dir: &Path, env: Box<dyn Env>) -> Result<Self> {
        Self::load_with(dir, |config, seed| Self::new(config, env, seed))
    }

    /// Loads an agent saved by [`Agent::save`] from `dir`, on environments made by `env_fn`.
    pub fn load_from_factory(dir: &Path, env_fn: &EnvFn) -> Result<Self> {
        Self::load_with(dir, |config, seed| Self::from_factory(config, env_fn, seed))
    }

    fn load_with(dir: &Path, build: impl FnOnce(PpoConfig, u64) -> Result<Self>) -> Result<Self> {
        let (config, extra, norm, step): (PpoConfig, PpoExtra, NormalizationState, u64) =
            read_actor_critic_checkpoint(dir, "ppo", "PPO")?;
        // Demonstrations are reloaded when training resumes, not to act: the file may be gone.
        let build_config = PpoConfig { bc_pretrain_epochs: 0, bc_coef: 0.0, ..config.clone() };
        let mut agent = build(build_config, extra.seed)?;
        agent.config = PpoConfig { n_envs: agent.config.n_envs, ..config };
        let store = agent.checkpoint_store()?;
        load_checkpoint(dir, &store).map_err(|e| HarnessError::algorithm("loading the PPO weights", e))?;
        agent.restore_from_store(&store, extra.adam_steps)?;
        norm.restore(&mut agent.collector)?;
        agent.collector_started = false;
        agent.step = step;
        agent.kl_coef = extra.kl_coef;
        agent.action_rng = extra.action_rng.restore()?;
        agent.minibatch_rng = extra.minibatch_rng.restore()?;
        // Checkpoints from before demonstrations existed had no pre-training to do.
        agent.bc_pretrained = extra.bc_pretrained || agent.step > 0;
        agent.updates = extra.updates;
        if let Some(rng) = &extra.demo_rng {
            agent.demo_rng = rng.restore()?;
        }
        Ok(agent)
    }

    /// Weights and Adam moments in one store (the layout the checkpoint holds).
    fn checkpoint_store(&self) -> Result<ParamStore> {
        let nn = |e| HarnessError::algorithm("building the PPO checkpoint", e);
        let mut store = self.net.to_param_store()?;
        for (k, opt) in self.optimizers.iter().enumerate() {
            let (m, v) = opt.moments();
            store
                .insert_f64(&format!("adam.{k}.m"), &[m.len()], m.iter().map(|&x| f64::from(x)).collect())
                .map_err(nn)?;
            store
                .insert_f64(&format!("adam.{k}.v"), &[v.len()], v.iter().map(|&x| f64::from(x)).collect())
                .map_err(nn)?;
        }
        Ok(store)
    }

    fn restore_from_store(&mut self, store: &ParamStore, adam_steps: u64) -> Result<()> {
        let nn = |e| HarnessError::algorithm("restoring the PPO checkpoint", e);
        self.net.load_param_store(store)?;
        for (k, opt) in self.optimizers.iter_mut().enumerate() {
            let read = |name: String| -> Result<Vec<f32>> {
                store.require(&name).and_then(|v| Ok(v.as_tensor().to_vec1::<f32>()?)).map_err(nn)
            };
            let (m, v) = (read(format!("adam.{k}.m"))?, read(format!("adam.{k}.v"))?);
            opt.restore(&m, &v, adam_steps).map_err(nn)?;
        }
        Ok(())
    }
}

/// Copies the demonstration rows `rows` into the leading rows of `obs` and `actions` (as many
/// as fit); returns how many were copied.
fn copy_demo_rows(
    data: &Demonstrations,
    rows: impl Iterator<Item = usize>,
    obs: &mut [f32],
    actions: &mut [f32],
) -> usize {
    let (d, a) = (data.obs_dim(), data.act_dim());
    let mut copied = 0;
    for ((row, o), act) in rows.zip(obs.chunks_exact_mut(d)).zip(actions.chunks_exact_mut(a)) {
        o.copy_from_slice(&data.obs()[row * d..(row + 1) * d]);
        act.copy_from_slice(&data.actions()[row * a..(row + 1) * a]);
        copied += 1;
    }
    copied
}

/// Converts a flat action of `space` (clipping continuous ones to the bounds).
pub(crate) fn flat_to_action(space: &Space, flat: &mut [f32]) -> Result<Action> {
    match space {
        Space::Discrete(_) => Ok(Action::Discrete(flat[0] as usize)),
        Space::Box(b) => {
            b.clip(flat);
            Ok(Action::Continuous(flat.to_vec()))
        }
        other => Err(HarnessError::InvalidArgument(format!("unsupported action space {other}"))),
    }
}

/// Reads the metadata of an actor-critic checkpoint in `dir` saved by algorithm `algo`
/// (`label` names it in errors): its config, its algorithm state, its normalisation
/// statistics and its step. Shared by PPO and TRPO, whose checkpoints have the same layout.
pub(crate) fn read_actor_critic_checkpoint<C, E>(
    dir: &Path,
    algo: &str,
    label: &str,
) -> Result<(C, E, NormalizationState, u64)>
where
    C: AlgoConfig,
    E: serde::de::DeserializeOwned,
{
    let meta =
        read_checkpoint_meta(dir).map_err(|e| HarnessError::algorithm(format!("reading the {label} checkpoint"), e))?;
    if meta.algorithm != algo {
        return Err(HarnessError::InvalidArgument(format!(
            "{} holds a checkpoint of {}, not of {label}",
            dir.display(),
            meta.algorithm
        )));
    }
    let meta_path = dir.join("meta.json");
    let config: C = ConfigBuilder::new()?.toml_str(&meta.config, &meta_path.display().to_string())?.build()?;
    let extra: E = serde_json::from_value(meta.extra.clone())
        .map_err(|e| HarnessError::parse(&meta_path, format!("{label} state: {e}")))?;
    let norm: NormalizationState = serde_json::from_value(meta.normalization.clone())
        .map_err(|e| HarnessError::parse(&meta_path, format!("normalisation statistics: {e}")))?;
    Ok((config, extra, norm, meta.step))
}

impl Agent for Ppo {
    fn algo_name(&self) -> &'static str {
        "ppo"
    }

    fn act(&mut self, obs: &[f32], deterministic: bool) -> Result<Action> {
        if obs.len() != self.obs_scratch.len() {
            return Err(HarnessError::InvalidArgument(format!(
                "PPO act: observation of {} values, the policy takes {}",
                obs.len(),
                self.obs_scratch.len()
            )));
        }
        self.obs_scratch.copy_from_slice(obs);
        self.collector.normalize_obs(&mut self.obs_scratch);
        self.net.act_one(&self.obs_scratch, deterministic, &mut self.eval_rng, &mut self.action_scratch)?;
        flat_to_action(self.collector.action_space(), &mut self.action_scratch)
    }

    fn learn(&mut self, total_steps: u64, ctx: &mut TrainContext) -> Result<()> {
        let per_rollout = self.buffer.len() as u64;
        let n_envs = self.buffer.num_envs as u64;
        if self.step == 0
            && !self.bc_pretrained
            && let Some(loss) = self.pretrain_bc()?
        {
            ctx.log(0, "train/bc_pretrain_loss", loss)?;
        }
        if self.config.bc_coef > 0.0 && self.demos.is_none() {
            self.load_demos()?;
        }
        while self.step < total_steps && !ctx.should_stop() {
            if !self.collector_started {
                self.collector.reset(self.reset_seed())?;
                self.collector_started = true;
            }
            self.episodes.clear();
            self.collector.collect(&mut self.net, &mut self.action_rng, &mut self.buffer, &mut self.episodes)?;
            let start = self.step;
            self.step += per_rollout;
            for e in &self.episodes {
                ctx.record_episode(start + (e.row as u64 + 1) * n_envs, e.episode_return, e.length)?;
            }
            self.buffer.compute_gae(self.config.gamma as f32, self.config.gae_lambda as f32)?;
            let fraction_done = self.step as f64 / total_steps.max(1) as f64;
            let stats = self.update(fraction_done)?;
            let step = self.step;
            let ev = explained_variance(&self.buffer.values, &self.buffer.returns);
            for (key, value) in [
                ("train/policy_loss", stats.loss.policy_loss),
                ("train/value_loss", stats.loss.value_loss),
                ("train/entropy", stats.loss.entropy),
                ("train/approx_kl", stats.loss.approx_kl),
                ("train/clip_fraction", stats.loss.clip_fraction),
                ("train/loss", stats.loss.total),
                ("train/grad_norm", stats.grad_norm),
                ("train/learning_rate", stats.learning_rate),
                ("train/clip_range", stats.clip_range),
                ("train/kl_coef", self.kl_coef),
                ("train/explained_variance", ev),
                ("train/bc_loss", stats.bc_loss),
                ("train/bc_coef", if self.demos.is_some() { stats.bc_coef } else { f64::NAN }),
            ] {
                if value.is_finite() {
                    ctx.log(step, key, value)?;
                }
            }
            if ctx.on_step(self, step)?.is_break() {
                break;
            }
        }
        Ok(())
    }

    fn save(&self, dir: &Path) -> Result<()> {
        let store = self.checkpoint_store()?;
        let mut meta = CheckpointMeta::new("ppo", &self.env_id, self.step, &config_to_toml(&self.config)?);
        let norm = NormalizationState::capture(&self.collector);
        let json = |e: serde_json::Error| HarnessError::InvalidArgument(format!("serialising PPO state: {e}"));
        meta.normalization = serde_json::to_value(&norm).map_err(json)?;
        let extra = PpoExtra {
            seed: self.seed,
            adam_steps: self.optimizers.first().map(FastAdam::steps).unwrap_or(0),
            kl_coef: self.kl_coef,
            action_rng: RngState::capture(&self.action_rng),
            minibatch_rng: RngState::capture(&self.minibatch_rng),
            bc_pretrained: self.bc_pretrained,
            updates: self.updates,
            demo_rng: Some(RngState::capture(&self.demo_rng)),
        };
        meta.extra = serde_json::to_value(&extra).map_err(json)?;
        save_checkpoint(dir, &store, &meta).map_err(|e| HarnessError::algorithm("saving the PPO checkpoint", e))
    }
}
