//! Return math: discounted returns, reward-to-go, GAE(λ), n-step targets and V-trace.
//!
//! All batch data is `f32` (what networks consume). Rollouts from a vectorized
//! environment are laid out time-major and contiguous, `[T][num_envs]`: the value for
//! step `t` of environment `e` lives at index `t * num_envs + e`.
//!
//! Episode boundaries follow Gymnasium's semantics (see [`crate::env`]):
//!
//! - a **terminated** step reached a terminal state, so its successor has value 0;
//! - a **truncated** step was cut short (time limit): its successor is a real state whose
//!   value is passed in `final_values`, because the next row of the rollout already holds
//!   the next episode's reset observation;
//! - recursions (GAE, n-step sums, V-trace traces) never cross an episode boundary;
//! - after the last row, the rollout bootstraps from `last_values` (the value of the
//!   observation each environment holds after the rollout).
//!
//! Every function checks the lengths of its inputs and returns [`CoreError::Shape`] on a
//! mismatch, and [`CoreError::InvalidArgument`] for a discount or λ outside `[0, 1]`.
//! The `*_into` functions write into caller-provided slices (no allocation); the others
//! are allocating conveniences.

use crate::error::{CoreError, Result};

fn check_len(what: &str, got: usize, expected: usize) -> Result<()> {
    if got == expected {
        Ok(())
    } else {
        Err(CoreError::Shape(format!("{what}: expected {expected} values, got {got}")))
    }
}

fn check_unit_interval(what: &str, value: f32) -> Result<()> {
    if (0.0..=1.0).contains(&value) {
        Ok(())
    } else {
        Err(CoreError::InvalidArgument(format!("{what} must lie in [0, 1], got {value}")))
    }
}

/// The discounted return `Σ_t γ^t r_t` of a reward sequence (notes eq. 46 at its first step).
pub fn discounted_return(rewards: &[f32], gamma: f32) -> Result<f32> {
    check_unit_interval("gamma", gamma)?;
    Ok(rewards.iter().rev().fold(0.0, |acc, &r| r + gamma * acc))
}

/// Discounted reward-to-go of one environment's reward stream, written into `out`:
/// `out[t] = Σ_{t' ≥ t} γ^{t'-t} r_{t'}`, summed only up to the end of `t`'s episode
/// (causality, notes eq. 19, with the discount of eq. 46).
///
/// `episode_ends[t]` marks `t` as the last step of its episode. A stream that stops
/// mid-episode is summed to its end without bootstrapping (Monte-Carlo returns).
pub fn reward_to_go_into(rewards: &[f32], episode_ends: &[bool], gamma: f32, out: &mut [f32]) -> Result<()> {
    check_unit_interval("gamma", gamma)?;
    check_len("reward_to_go episode_ends", episode_ends.len(), rewards.len())?;
    check_len("reward_to_go output", out.len(), rewards.len())?;
    let mut acc = 0.0;
    for t in (0..rewards.len()).rev() {
        if episode_ends[t] {
            acc = 0.0;
        }
        acc = rewards[t] + gamma * acc;
        out[t] = acc;
    }
    Ok(())
}

/// Allocating form of [`reward_to_go_into`].
pub fn reward_to_go(rewards: &[f32], episode_ends: &[bool], gamma: f32) -> Result<Vec<f32>> {
    let mut out = vec![0.0; rewards.len()];
    reward_to_go_into(rewards, episode_ends, gamma, &mut out)?;
    Ok(out)
}

/// A read-only view of a rollout of `T` steps from `num_envs` environments, each slice
/// laid out time-major `[T][num_envs]` (except `last_values`, which is `[num_envs]`).
#[derive(Clone, Copy, Debug)]
pub struct Rollout<'a> {
    /// Number of environments (columns).
    pub num_envs: usize,
    /// Reward of each step.
    pub rewards: &'a [f32],
    /// Value estimate `V(s_t)` of the observation each step acted on.
    pub values: &'a [f32],
    /// The step reached a terminal state (its successor is worth 0).
    pub terminated: &'a [bool],
    /// The step was truncated: its successor is a real state worth `final_values`.
    /// A step both terminated and truncated counts as terminated.
    pub truncated: &'a [bool],
    /// Value of the real final observation of each truncated step; other entries are
    /// ignored. May be empty when no step is truncated.
    pub final_values: &'a [f32],
    /// Value of the observation each environment holds after the last row.
    pub last_values: &'a [f32],
}

impl Rollout<'_> {
    /// Number of time steps `T`, after checking that every slice fits `[T][num_envs]`.
    pub fn validate(&self) -> Result<usize> {
        let n = self.num_envs;
        if n == 0 {
            return Err(CoreError::Shape("rollout: num_envs must be at least 1".into()));
        }
        if !self.rewards.len().is_multiple_of(n) {
            return Err(CoreError::Shape(format!(
                "rollout rewards: {} values is not a multiple of num_envs = {n}",
                self.rewards.len()
            )));
        }
        let len = self.rewards.len();
        check_len("rollout values", self.values.len(), len)?;
        check_len("rollout terminated", self.terminated.len(), len)?;
        check_len("rollout truncated", self.truncated.len(), len)?;
        check_len("rollout last_values", self.last_values.len(), n)?;
        if self.final_values.is_empty() {
            let first_truncated = self.truncated.iter().zip(self.terminated).position(|(&trunc, &term)| trunc && !term);
            if let Some(i) = first_truncated {
                return Err(CoreError::Shape(format!(
                    "rollout final_values is empty but step {} of env {} is truncated and needs the value of its \
                     final observation",
                    i / n,
                    i % n
                )));
            }
        } else {
            check_len("rollout final_values", self.final_values.len(), len)?;
        }
        Ok(len / n)
    }

    /// The value the step at flat index `i` (row `t` of `rows`) bootstraps from, and
    /// whether the next row continues the same episode.
    #[inline]
    fn successor(&self, i: usize, t: usize, rows: usize) -> (f32, bool) {
        if self.terminated[i] {
            (0.0, false)
        } else if self.truncated[i] {
            (self.final_values[i], false)
        } else if t + 1 == rows {
            (self.last_values[i % self.num_envs], false)
        } else {
            (self.values[i + self.num_envs], true)
        }
    }
}

/// GAE(λ) advantages and returns (`returns = advantages + values`) of a rollout,
/// written into `advantages` and `returns` (each `[T][num_envs]`).
pub fn gae_into(
    rollout: &Rollout<'_>,
    gamma: f32,
    lambda: f32,
    advantages: &mut [f32],
    returns: &mut [f32],
) -> Result<()> {
    check_unit_interval("gamma", gamma)?;
    check_unit_interval("lambda", lambda)?;
    let rows = rollout.validate()?;
    let len = rollout.rewards.len();
    check_len("gae advantages output", advantages.len(), len)?;
    check_len("gae returns output", returns.len(), len)?;
    let n = rollout.num_envs;
    for t in (0..rows).rev() {
        for i in t * n..(t + 1) * n {
            let (next_value, continues) = rollout.successor(i, t, rows);
            // Notes eq. 52: δ_t = r_t + γ V(s_{t+1}) − V(s_t).
            let delta = rollout.rewards[i] + gamma * next_value - rollout.values[i];
            // Notes eq. 51 as a backward recursion: A_t = δ_t + γλ A_{t+1} within an episode.
            let carried = if continues { gamma * lambda * advantages[i + n] } else { 0.0 };
            advantages[i] = delta + carried;
        }
    }
    for ((ret, adv), value) in returns.iter_mut().zip(advantages.iter()).zip(rollout.values) {
        *ret = adv + value;
    }
    Ok(())
}

/// Advantages and returns from [`gae`].
#[derive(Clone, Debug, PartialEq)]
pub struct AdvantageEstimate {
    /// GAE(λ) advantages, `[T][num_envs]`.
    pub advantages: Vec<f32>,
    /// Value targets `advantages + values`, `[T][num_envs]`.
    pub returns: Vec<f32>,
}

/// Allocating form of [`gae_into`].
pub fn gae(rollout: &Rollout<'_>, gamma: f32, lambda: f32) -> Result<AdvantageEstimate> {
    let len = rollout.rewards.len();
    let mut estimate = AdvantageEstimate { advantages: vec![0.0; len], returns: vec![0.0; len] };
    gae_into(rollout, gamma, lambda, &mut estimate.advantages, &mut estimate.returns)?;
    Ok(estimate)
}

/// n-step targets (notes §7.4) of a rollout, written into `targets` (`[T][num_envs]`):
/// `y_t = Σ_{k<m} γ^k r_{t+k} + γ^m V(s_{t+m})`, where `m ≤ n` stops early at the end of
/// the episode (a terminated end adds nothing, a truncated end adds `γ^m` times its final
/// value) or at the end of the rollout (adding `γ^m` times `last_values`).
///
/// `rollout.values` are the bootstrap values of each step's observation (`V(s)` or
/// `max_a Q(s, a)` from a target network).
pub fn n_step_targets_into(rollout: &Rollout<'_>, gamma: f32, n: usize, targets: &mut [f32]) -> Result<()> {
    check_unit_interval("gamma", gamma)?;
    if n == 0 {
        return Err(CoreError::InvalidArgument("n-step targets need n >= 1".into()));
    }
    let rows = rollout.validate()?;
    check_len("n-step targets output", targets.len(), rollout.rewards.len())?;
    let num_envs = rollout.num_envs;
    for t in 0..rows {
        for e in 0..num_envs {
            let mut sum = 0.0;
            let mut discount = 1.0;
            for k in t..(t + n).min(rows) {
                let j = k * num_envs + e;
                sum += discount * rollout.rewards[j];
                discount *= gamma;
                let (next_value, continues) = rollout.successor(j, k, rows);
                if !continues || k + 1 == t + n {
                    sum += discount * next_value;
                    break;
                }
            }
            targets[t * num_envs + e] = sum;
        }
    }
    Ok(())
}

/// Allocating form of [`n_step_targets_into`].
pub fn n_step_targets(rollout: &Rollout<'_>, gamma: f32, n: usize) -> Result<Vec<f32>> {
    let mut targets = vec![0.0; rollout.rewards.len()];
    n_step_targets_into(rollout, gamma, n, &mut targets)?;
    Ok(targets)
}

/// Parameters of V-trace (Espeholt et al., 2018, "IMPALA").
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VTraceConfig {
    /// Discount γ.
    pub gamma: f32,
    /// Truncation ρ̄ of the importance weights in the TD terms (and the policy gradient).
    pub rho_bar: f32,
    /// Truncation c̄ of the trace coefficients.
    pub c_bar: f32,
}

impl Default for VTraceConfig {
    /// γ = 0.99 and ρ̄ = c̄ = 1, IMPALA's defaults.
    fn default() -> Self {
        Self { gamma: 0.99, rho_bar: 1.0, c_bar: 1.0 }
    }
}

/// V-trace value targets `vs` and policy-gradient advantages of an off-policy rollout,
/// written into `vs` and `pg_advantages` (each `[T][num_envs]`).
///
/// `log_rhos[i] = log π(a|s) − log μ(a|s)` (target minus behaviour log-probability).
/// With `ρ_t = min(ρ̄, e^{log_rho})`, `c_t = min(c̄, e^{log_rho})` and
/// `δ_t = ρ_t (r_t + γ V(s_{t+1}) − V(s_t))`:
/// `vs_t − V(s_t) = δ_t + γ c_t (vs_{t+1} − V(s_{t+1}))` within an episode, and
/// `pg_advantage_t = ρ_t (r_t + γ vs_{t+1} − V(s_t))`, where past an episode end or the
/// rollout end `vs_{t+1}` is the bootstrap value (0, the final value, or `last_values`).
pub fn vtrace_into(
    rollout: &Rollout<'_>,
    log_rhos: &[f32],
    config: &VTraceConfig,
    vs: &mut [f32],
    pg_advantages: &mut [f32],
) -> Result<()> {
    check_unit_interval("gamma", config.gamma)?;
    for (what, value) in [("rho_bar", config.rho_bar), ("c_bar", config.c_bar)] {
        if !(value.is_finite() && value > 0.0) {
            return Err(CoreError::InvalidArgument(format!("V-trace {what} must be positive and finite, got {value}")));
        }
    }
    let rows = rollout.validate()?;
    let len = rollout.rewards.len();
    check_len("V-trace log_rhos", log_rhos.len(), len)?;
    check_len("V-trace vs output", vs.len(), len)?;
    check_len("V-trace pg_advantages output", pg_advantages.len(), len)?;
    if let Some(i) = log_rhos.iter().position(|x| x.is_nan()) {
        return Err(CoreError::InvalidArgument(format!(
            "V-trace log_rhos: NaN at step {} of env {}",
            i / rollout.num_envs,
            i % rollout.num_envs
        )));
    }
    let n = rollout.num_envs;
    let gamma = config.gamma;
    for t in (0..rows).rev() {
        for i in t * n..(t + 1) * n {
            let ratio = log_rhos[i].exp();
            let rho = ratio.min(config.rho_bar);
            let c = ratio.min(config.c_bar);
            let (next_value, continues) = rollout.successor(i, t, rows);
            let value = rollout.values[i];
            let reward = rollout.rewards[i];
            let delta = rho * (reward + gamma * next_value - value);
            let (correction, vs_next) = if continues {
                let vs_next = vs[i + n];
                (gamma * c * (vs_next - rollout.values[i + n]), vs_next)
            } else {
                (0.0, next_value)
            };
            vs[i] = value + delta + correction;
            pg_advantages[i] = rho * (reward + gamma * vs_next - value);
        }
    }
    Ok(())
}

/// V-trace targets and advantages from [`vtrace`].
#[derive(Clone, Debug, PartialEq)]
pub struct VTrace {
    /// Value targets `vs`, `[T][num_envs]`.
    pub vs: Vec<f32>,
    /// Policy-gradient advantages, `[T][num_envs]`.
    pub pg_advantages: Vec<f32>,
}

/// Allocating form of [`vtrace_into`].
pub fn vtrace(rollout: &Rollout<'_>, log_rhos: &[f32], config: &VTraceConfig) -> Result<VTrace> {
    let len = rollout.rewards.len();
    let mut out = VTrace { vs: vec![0.0; len], pg_advantages: vec![0.0; len] };
    vtrace_into(rollout, log_rhos, config, &mut out.vs, &mut out.pg_advantages)?;
    Ok(out)
}

/// Normalises advantages in place to mean 0 and standard deviation 1:
/// `x ← (x − mean) / (std + eps)`, with the unbiased (n − 1) standard deviation as
/// PyTorch-based PPO implementations use. A single value becomes 0.
pub fn normalize_advantages(advantages: &mut [f32], eps: f32) -> Result<()> {
    if advantages.is_empty() {
        return Err(CoreError::Shape("normalize_advantages: no advantages given".into()));
    }
    if !(eps.is_finite() && eps >= 0.0) {
        return Err(CoreError::InvalidArgument(format!("normalize_advantages: eps must be >= 0, got {eps}")));
    }
    // f64 accumulation: rollouts hold up to millions of values.
    let count = advantages.len() as f64;
    let mean = advantages.iter().map(|&x| f64::from(x)).sum::<f64>() / count;
    let std = if advantages.len() > 1 {
        let sum_sq = advantages.iter().map(|&x| (f64::from(x) - mean).powi(2)).sum::<f64>();
        (sum_sq / (count - 1.0)).sqrt()
    } else {
        0.0
    };
    let scale = if std > 0.0 || eps > 0.0 { 1.0 / (std + f64::from(eps)) } else { 0.0 };
    for x in advantages.iter_mut() {
        *x = ((f64::from(*x) - mean) * scale) as f32;
    }
    Ok(())
}
