//! The losses of the on-policy family's actor-critic and their gradients, derived by hand:
//! the policy heads (categorical logits, or Gaussian means with a state-independent log-std),
//! [`actor_critic_gradients`] — the clipped surrogate (notes eq. 58) or the vanilla policy
//! gradient, the value loss (eq. 59) and the entropy bonus (eq. 60) — and the behaviour-cloning
//! gradient, all checked against candle autograd in the tests.

use deeprl_core::space::Space;
use deeprl_nn::Activation;

use crate::harness::{HarnessError, Result};

pub(crate) const LN_2PI: f32 = 1.837_877_1;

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
pub(crate) fn log_prob_of(head: PolicyHead, log_std: &[f32], row: &[f32], act: &[f32]) -> f32 {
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
