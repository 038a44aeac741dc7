//! SAC's policy math on host arrays (notes §13.7–13.8): the tanh-squashed Gaussian sample and
//! its log-probability with the change of variables
//! `log π(a) = log N(u; μ, σ²) − Σ log(1 − tanh² u)`, the gradient of the actor's loss through
//! the sample, gSDE's state-dependent noise (`ε = h·W`) and its gradients, the
//! behaviour-cloning term on demonstrations, and the temperature loss.

/// Lower clamp of the policy's log σ (SB3's `LOG_STD_MIN`).
pub const LOG_STD_MIN: f32 = -20.0;
/// Upper clamp of the policy's log σ (SB3's `LOG_STD_MAX`).
pub const LOG_STD_MAX: f32 = 2.0;
const HALF_LN_2PI: f32 = 0.918_938_5;

/// Samples the squashed Gaussian from the actor's output rows `[mean (A) | log σ (A)]`:
/// u = μ + σ ε, a = tanh u, and log π(a) per row with the tanh correction; also writes σ (of
/// the clamped log σ) for the backward pass. `eps` holds the N(0, 1) draws, `[B × A]`.
pub fn squashed_gaussian_sample(
    actor_out: &[f32],
    eps: &[f32],
    act_dim: usize,
    actions: &mut [f32],
    stds: &mut [f32],
    log_probs: &mut [f32],
) {
    let rows = actor_out.chunks_exact(2 * act_dim).zip(eps.chunks_exact(act_dim));
    let outs = actions.chunks_exact_mut(act_dim).zip(stds.chunks_exact_mut(act_dim)).zip(log_probs.iter_mut());
    for ((row, e), ((a, s), lp)) in rows.zip(outs) {
        let mut sum = 0.0f32;
        for j in 0..act_dim {
            let log_std = row[act_dim + j].clamp(LOG_STD_MIN, LOG_STD_MAX);
            let std = log_std.exp();
            let u = row[j] + std * e[j];
            a[j] = u.tanh();
            s[j] = std;
            // log N(u; μ, σ²) = −ε²/2 − log σ − ½ log 2π; minus log(1 − tanh² u).
            let log_one_minus_tanh2 = 2.0 * (std::f32::consts::LN_2 - u - softplus(-2.0 * u));
            sum += -0.5 * e[j] * e[j] - log_std - HALF_LN_2PI - log_one_minus_tanh2;
        }
        *lp = sum;
    }
}

/// log(1 + eˣ), without overflow.
pub(crate) fn softplus(x: f32) -> f32 {
    if x > 20.0 {
        x
    } else if x < -20.0 {
        x.exp()
    } else {
        x.exp().ln_1p()
    }
}

/// A squashed-Gaussian sample of a minibatch, as [`squashed_gaussian_sample`] produced it.
#[derive(Clone, Copy, Debug)]
pub struct SquashedSample<'a> {
    /// The actor's output rows `[mean (A) | raw log σ (A)]`, `[B × 2A]`.
    pub actor_out: &'a [f32],
    /// The N(0, 1) draws, `[B × A]`.
    pub eps: &'a [f32],
    /// The actions tanh(μ + σε), `[B × A]`.
    pub actions: &'a [f32],
    /// σ of the clamped log σ, `[B × A]`.
    pub stds: &'a [f32],
}

/// The gradient of the actor loss `mean_b(α log π(a_b|s_b) − Q(s_b, a_b))` with respect to the
/// actor's output rows `[mean | raw log σ]`, given `dq_da = ∂Q/∂a` (of the minimum critic,
/// per row): with a = tanh(μ + σε), ∂log π/∂μ = 2a, ∂log π/∂log σ = 2aσε − 1 and
/// ∂a/∂u = 1 − a², so ∂L/∂μ = (2αa − g(1 − a²))/B and ∂L/∂log σ = (σε · B·∂L/∂μ − α)/B, zero
/// where log σ was clamped.
pub fn actor_output_grad(sample: &SquashedSample<'_>, dq_da: &[f32], alpha: f32, act_dim: usize, grad: &mut [f32]) {
    let SquashedSample { actor_out, eps, actions, stds } = *sample;
    let rows = actor_out.len() / (2 * act_dim).max(1);
    let inv_b = 1.0 / rows.max(1) as f32;
    for r in 0..rows {
        for j in 0..act_dim {
            let k = r * act_dim + j;
            let a = actions[k];
            let d_mean = 2.0 * alpha * a - dq_da[k] * (1.0 - a * a);
            let raw = actor_out[r * 2 * act_dim + act_dim + j];
            let d_log_std =
                if (LOG_STD_MIN..=LOG_STD_MAX).contains(&raw) { stds[k] * eps[k] * d_mean - alpha } else { 0.0 };
            grad[r * 2 * act_dim + j] = d_mean * inv_b;
            grad[r * 2 * act_dim + act_dim + j] = d_log_std * inv_b;
        }
    }
}

/// SB3's `clip_mean` of the gSDE actor: the mean is clamped to ±this before the squash.
pub const SDE_CLIP_MEAN: f32 = 2.0;
/// Added to the gSDE variance (SB3's `epsilon`), so a zero feature row still has a density.
pub const SDE_VARIANCE_EPS: f32 = 1e-6;

/// Buffers of a gSDE sample of a minibatch, `[B × A]` each.
#[derive(Clone, Debug, Default)]
pub struct SdeSample {
    /// The squashed actions tanh(clip(μ) + h W).
    pub actions: Vec<f32>,
    /// The noise h W of each row.
    pub noise: Vec<f32>,
    /// The per-row variances σ² = Σ_i h_i² exp(2 L_ij) + ε.
    pub variances: Vec<f32>,
    /// log π of each row, `[B]`.
    pub log_probs: Vec<f32>,
}

impl SdeSample {
    /// Buffers for `batch` rows of `act_dim` actions.
    pub fn new(batch: usize, act_dim: usize) -> Self {
        let n = batch * act_dim;
        Self { actions: vec![0.0; n], noise: vec![0.0; n], variances: vec![0.0; n], log_probs: vec![0.0; batch] }
    }
}

/// Generalized state-dependent exploration (gSDE, Raffin et al., 2022), as SB3's SAC uses it:
/// with the actor's last hidden features h (`latent`, `[B × F]`, treated as constants), an
/// exploration matrix W (`[F × A]`, W = exp(L) ⊙ ε) shared by the rows, the raw mean μ
/// (`[B × A]`) and `std_sq` = exp(2L): u = clip(μ, ±2) + h W, a = tanh u, and
/// log π(a) = Σ_j log N(u_j; μ_j, σ_j²) − log(1 − a_j²) with σ_j² = Σ_i h_i² exp(2 L_ij) + ε.
pub fn sde_sample(mean: &[f32], latent: &[f32], w: &[f32], std_sq: &[f32], act_dim: usize, out: &mut SdeSample) {
    let features = w.len() / act_dim.max(1);
    let rows = mean.chunks_exact(act_dim).zip(latent.chunks_exact(features));
    for (r, (mu, h)) in rows.enumerate() {
        let mut sum = 0.0f32;
        for j in 0..act_dim {
            let (mut noise, mut var) = (0.0f32, SDE_VARIANCE_EPS);
            for (i, &hi) in h.iter().enumerate() {
                noise += hi * w[i * act_dim + j];
                var += hi * hi * std_sq[i * act_dim + j];
            }
            let u = mu[j].clamp(-SDE_CLIP_MEAN, SDE_CLIP_MEAN) + noise;
            let k = r * act_dim + j;
            out.actions[k] = u.tanh();
            out.noise[k] = noise;
            out.variances[k] = var;
            let log_one_minus_tanh2 = 2.0 * (std::f32::consts::LN_2 - u - softplus(-2.0 * u));
            sum += -0.5 * noise * noise / var - 0.5 * var.ln() - HALF_LN_2PI - log_one_minus_tanh2;
        }
        out.log_probs[r] = sum;
    }
}

/// The gradients of the gSDE actor loss mean_b(α log π(a_b|s_b) − Q(s_b, a_b)) (with `dq_da`
/// = ∂Q/∂a per row) with respect to the raw mean (`grad_mean`, `[B × A]`, zero where the mean
/// was clipped) and to the log-std matrix L (`grad_log_std`, `[F × A]`, overwritten). With
/// d_j = 2α a_j − g_j (1 − a_j²) (the same as the plain Gaussian's ∂/∂μ) and n = h W:
/// ∂/∂L_ij = mean_b [h_i W_ij (d_j − α n_j/σ_j²) + α h_i² exp(2 L_ij) (n_j²/σ_j² − 1)/σ_j²].
#[allow(clippy::too_many_arguments)]
pub fn sde_actor_grads(
    mean: &[f32],
    latent: &[f32],
    w: &[f32],
    std_sq: &[f32],
    sample: &SdeSample,
    dq_da: &[f32],
    alpha: f32,
    act_dim: usize,
    grad_mean: &mut [f32],
    grad_log_std: &mut [f32],
) {
    let features = w.len() / act_dim.max(1);
    let rows = mean.len() / act_dim.max(1);
    let inv_b = 1.0 / rows.max(1) as f32;
    grad_log_std.fill(0.0);
    for r in 0..rows {
        let h = &latent[r * features..(r + 1) * features];
        for j in 0..act_dim {
            let k = r * act_dim + j;
            let a = sample.actions[k];
            let d = 2.0 * alpha * a - dq_da[k] * (1.0 - a * a);
            let clipped = !(-SDE_CLIP_MEAN..=SDE_CLIP_MEAN).contains(&mean[k]);
            grad_mean[k] = if clipped { 0.0 } else { d * inv_b };
            let (n, var) = (sample.noise[k], sample.variances[k]);
            let c1 = (d - alpha * n / var) * inv_b;
            let c2 = alpha * (n * n / var - 1.0) / var * inv_b;
            for (i, &hi) in h.iter().enumerate() {
                let m = i * act_dim + j;
                grad_log_std[m] += hi * w[m] * c1 + hi * hi * std_sq[m] * c2;
            }
        }
    }
}

/// Demonstration actions are clipped to ±this before atanh, so a saturated (±1) action has a
/// finite pre-squash value (atanh(0.999) ≈ 3.8).
pub const BC_ACTION_CLIP: f32 = 0.999;

/// The behaviour-cloning loss mean_r(−log π(a_r|s_r)) of the tanh-Gaussian policy over the rows
/// of `actor_out` (`[R × 2A]`, `[mean | raw log σ]`) at the unit-box demonstration actions
/// `actions` (`[R × A]`); adds `coef ·` its gradient to `grad` (same layout as `actor_out`) and
/// returns the unweighted loss. With u = atanh(a), z = (u − μ)/σ:
/// −log π = Σ_j z²/2 + log σ + ½ log 2π + log(1 − a²); ∂/∂μ = −z/σ, ∂/∂log σ = 1 − z²
/// (zero where log σ was clamped).
pub fn bc_loss_and_grad(actor_out: &[f32], actions: &[f32], act_dim: usize, coef: f32, grad: &mut [f32]) -> f64 {
    let rows = actions.len() / act_dim.max(1);
    let scale = coef / rows.max(1) as f32;
    let mut total = 0.0f64;
    for r in 0..rows {
        for j in 0..act_dim {
            let a = actions[r * act_dim + j].clamp(-BC_ACTION_CLIP, BC_ACTION_CLIP);
            let u = a.atanh();
            let (mean, raw) = (actor_out[r * 2 * act_dim + j], actor_out[r * 2 * act_dim + act_dim + j]);
            let log_std = raw.clamp(LOG_STD_MIN, LOG_STD_MAX);
            let std = log_std.exp();
            let z = (u - mean) / std;
            total += f64::from(0.5 * z * z + log_std + HALF_LN_2PI + (1.0 - a * a).ln());
            grad[r * 2 * act_dim + j] += scale * (-z / std);
            if (LOG_STD_MIN..=LOG_STD_MAX).contains(&raw) {
                grad[r * 2 * act_dim + act_dim + j] += scale * (1.0 - z * z);
            }
        }
    }
    total / rows.max(1) as f64
}

/// The temperature loss −log α · mean(log π + H̄) and its gradient with respect to log α,
/// −mean(log π + H̄): negative (α grows) when the policy's entropy −mean log π is below H̄.
pub fn temperature_loss_and_grad(log_alpha: f32, log_probs: &[f32], target_entropy: f32) -> (f64, f32) {
    let n = log_probs.len().max(1) as f64;
    let mean = log_probs.iter().map(|&lp| f64::from(lp + target_entropy)).sum::<f64>() / n;
    (-f64::from(log_alpha) * mean, -mean as f32)
}
