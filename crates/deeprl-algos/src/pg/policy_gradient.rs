//! The pieces of the REINFORCE estimator (notes §8.1–8.3), as functions over flat batches:
//! discounted rewards-to-go (eq. 19) and whole-episode returns, the per-decision importance
//! weights of off-policy epochs, and the weighted-likelihood pseudo-loss whose gradient is the
//! policy gradient (eq. 27).

use deeprl_nn::candle_core::Tensor;

use crate::harness::error::with_context as nn;
use crate::harness::{HarnessError, Result};

/// Discounted rewards-to-go over steps split into episodes by `ends`: G_t = r_t + γ·G_{t+1}
/// inside an episode and G_t = r_t + γ·bootstrap_t at its last step (eq. 19 with eq. 46).
pub fn rewards_to_go(rewards: &[f32], ends: &[bool], bootstrap: &[f32], gamma: f32, out: &mut [f32]) {
    let mut next = 0.0f32;
    for t in (0..rewards.len()).rev() {
        let tail = if ends[t] { bootstrap[t] } else { next };
        next = rewards[t] + gamma * tail;
        out[t] = next;
    }
}

/// Sets every step's weight to the return of its whole episode, i.e. the reward-to-go of the
/// episode's first step (the plain estimator, eq. 16).
pub fn episode_returns(returns_to_go: &[f32], ends: &[bool], out: &mut [f32]) {
    let mut start = 0;
    for t in 0..returns_to_go.len() {
        if ends[t] || t + 1 == returns_to_go.len() {
            let total = returns_to_go[start];
            out[start..=t].fill(total);
            start = t + 1;
        }
    }
}

/// Per-decision importance weights for off-policy epochs (§4.4, eq. 26): within each episode,
/// w_t = min(Π_{t'≤t} π_θ(a_t'|s_t') / π_old(a_t'|s_t'), `clip`), from the log-probabilities of
/// the current and the behaviour policy; the product restarts after every episode end.
pub fn per_decision_weights(log_new: &[f32], log_old: &[f32], ends: &[bool], clip: f64, out: &mut [f32]) {
    let log_clip = clip.ln();
    let mut log_w = 0.0f64;
    for t in 0..out.len() {
        log_w += f64::from(log_new[t]) - f64::from(log_old[t]);
        out[t] = log_w.min(log_clip).exp() as f32;
        if ends[t] {
            log_w = 0.0;
        }
    }
}

/// The weighted-likelihood pseudo-loss (eq. 27, negated for descent):
/// L = −(1/B) Σ_t c_t log π(a_t|s_t), whose gradient is −(1/B) Σ_t c_t ∇ log π(a_t|s_t).
/// `coefficients` are the advantages (times importance weights in off-policy epochs).
pub fn pseudo_loss(log_probs: &Tensor, coefficients: &[f32]) -> Result<Tensor> {
    let b = coefficients.len();
    if log_probs.dims() != [b] {
        return Err(HarnessError::InvalidArgument(format!(
            "pseudo_loss: log-probabilities of shape {:?} for {b} coefficients",
            log_probs.dims()
        )));
    }
    let c = nn("pseudo-loss", Tensor::from_slice(coefficients, b, log_probs.device()))?;
    let weighted = nn("pseudo-loss", log_probs * &c)?;
    nn("pseudo-loss", weighted.mean_all().and_then(|m| m.neg()))
}
