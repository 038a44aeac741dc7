//! The Q-learning update as plain functions over contiguous arrays (unit-tested by hand):
//! the Huber loss (notes §7.6), greedy and double-Q bootstrap values (§7.2–7.3), n-step TD
//! targets (§7.4) and the weighted TD loss with its gradient, shared by DQN, soft Q, fitted
//! Q-iteration and Ape-X.

use deeprl_core::buffers::Batch;
use serde::{Deserialize, Serialize};

/// The regression loss on the TD error `δ = Q(s, a) − y`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum QLoss {
    /// Huber with threshold `huber_delta` (notes §7.6; torch's `smooth_l1_loss` at δ = 1).
    #[default]
    Huber,
    /// `δ² / 2`.
    Mse,
}

/// Huber loss `L(x) = x²/2` for `|x| ≤ δ`, `δ|x| − δ²/2` beyond (notes §7.6).
pub fn huber(x: f32, delta: f32) -> f32 {
    if x.abs() <= delta { 0.5 * x * x } else { delta * (x.abs() - 0.5 * delta) }
}

/// `dL/dx` of [`huber`]: `x` inside, `±δ` outside.
pub fn huber_grad(x: f32, delta: f32) -> f32 {
    x.clamp(-delta, delta)
}

/// The bootstrap values `Q_eval(s'_i, argmax_a Q_select(s'_i, a))` for rows of `n_actions`
/// Q-values (notes §7.3). With `q_select = q_eval` this is `max_a Q(s'_i, a)` (§7.2).
pub fn greedy_next_values(q_select: &[f32], q_eval: &[f32], n_actions: usize, out: &mut [f32]) {
    for ((sel, eval), o) in q_select.chunks_exact(n_actions).zip(q_eval.chunks_exact(n_actions)).zip(out.iter_mut()) {
        *o = eval[argmax(sel)];
    }
}

/// TD targets `y_i = r_i + γ_i (1 − terminated_i) · next_values_i` for a sampled `batch`, where
/// `γ_i` is the n-step discount `γ^m` stored with the transition (§7.4) when the buffer keeps
/// one, else `gamma`. Truncated transitions bootstrap; terminated ones do not.
pub fn td_targets(batch: &Batch, gamma: f32, next_values: &[f32], out: &mut [f32]) {
    let discounts = if batch.discounts.len() == batch.len() { &batch.discounts[..] } else { &[] };
    td_target_rows(&batch.rewards, &batch.terminated, discounts, gamma, next_values, out);
}

/// [`td_targets`] over the rows' columns: `discounts` empty means `gamma` for every row.
pub(crate) fn td_target_rows(
    rewards: &[f32],
    terminated: &[f32],
    discounts: &[f32],
    gamma: f32,
    next_values: &[f32],
    out: &mut [f32],
) {
    let rows = rewards.len().min(out.len()).min(terminated.len()).min(next_values.len());
    for i in 0..rows {
        let discount = discounts.get(i).copied().unwrap_or(gamma);
        out[i] = rewards[i] + discount * (1.0 - terminated[i]) * next_values[i];
    }
}

/// The weighted loss `Σ_i w_i ℓ(Q(s_i, a_i) − y_i) / B` and its gradient with respect to every
/// Q-value (`grad_q [B × n_actions]`, non-zero only at the taken actions); `td_errors` receives
/// `δ_i = Q(s_i, a_i) − y_i`. Returns the loss.
#[allow(clippy::too_many_arguments)]
pub fn q_loss_and_gradient(
    q: &[f32],
    actions: &[usize],
    targets: &[f32],
    weights: &[f32],
    loss: QLoss,
    huber_delta: f32,
    grad_q: &mut [f32],
    td_errors: &mut [f32],
) -> f64 {
    let batch = actions.len();
    let n_actions = q.len() / batch.max(1);
    let scale = 1.0 / batch.max(1) as f32;
    grad_q.fill(0.0);
    let mut total = 0.0f64;
    for i in 0..batch {
        let a = actions[i];
        let delta = q[i * n_actions + a] - targets[i];
        td_errors[i] = delta;
        let w = weights.get(i).copied().unwrap_or(1.0);
        let (value, slope) = match loss {
            QLoss::Huber => (huber(delta, huber_delta), huber_grad(delta, huber_delta)),
            QLoss::Mse => (0.5 * delta * delta, delta),
        };
        total += f64::from(w * value);
        grad_q[i * n_actions + a] = w * slope * scale;
    }
    total / batch.max(1) as f64
}

/// R2D2's invertible value rescaling `h(x) = sign(x)(√(|x| + 1) − 1) + εx` (Kapturowski et al.,
/// 2019, after Pohlen et al., 2018): targets become `h(R + γ^k h⁻¹(Q'))`, so one learning rate
/// fits returns of very different scales.
pub fn value_rescale(x: f32, epsilon: f32) -> f32 {
    let x = f64::from(x);
    (x.signum() * ((x.abs() + 1.0).sqrt() - 1.0) + f64::from(epsilon) * x) as f32
}

/// The inverse of [`value_rescale`]: `h⁻¹(x) = sign(x)·(((√(1 + 4ε(|x| + 1 + ε)) − 1) / 2ε)² − 1)`,
/// and `sign(x)·((|x| + 1)² − 1)` for `ε = 0`.
pub fn value_rescale_inv(x: f32, epsilon: f32) -> f32 {
    let (x, e) = (f64::from(x), f64::from(epsilon));
    let root = if e > 0.0 { ((1.0 + 4.0 * e * (x.abs() + 1.0 + e)).sqrt() - 1.0) / (2.0 * e) } else { x.abs() + 1.0 };
    (x.signum() * (root * root - 1.0)) as f32
}
/// Index of the largest value (the first on ties), 0 for an empty slice.
pub fn argmax(values: &[f32]) -> usize {
    let mut best = 0;
    for (i, &v) in values.iter().enumerate().skip(1) {
        if v > values[best] {
            best = i;
        }
    }
    best
}
