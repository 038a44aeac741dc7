//! In-place optimiser steps, gradient clipping and target-network updates over flat f32 buffers
//! (the layout of [`FastMlp::params`] and of its gradients).

use super::mlp::FastMlp;
use super::multiversion::multiversion;
use crate::error::{NnError, Result};
use crate::optim::AdamConfig;

fn check_lengths(who: &str, params: usize, grads: usize) -> Result<()> {
    if params != grads {
        return Err(NnError::Shape(format!("{who}: {params} parameters but {grads} gradient values")));
    }
    Ok(())
}

/// Parameters from which an Adam step splits its loop between two threads when the network
/// layer may use two ([`super::parallel::two_threads`]): below it the hand-off costs more than
/// half the (memory-bound) loop.
pub const PARALLEL_MIN_PARAMS: usize = 1 << 14;

/// Adam with torch's semantics (bias correction; ε added outside the square root; `weight_decay`
/// as an L2 term added to the gradient): with g ← g + λθ, m ← β₁m + (1−β₁)g, v ← β₂v + (1−β₂)g²,
/// θ ← θ − (lr/(1−β₁ᵗ))·m / (√v/√(1−β₂ᵗ) + ε).
#[derive(Clone, Debug, PartialEq)]
pub struct Adam {
    config: AdamConfig,
    m: Vec<f32>,
    v: Vec<f32>,
    steps: u64,
}

/// The scalars of one Adam step, computed once in f64.
#[derive(Clone, Copy)]
pub(crate) struct AdamScalars {
    beta1: f32,
    one_minus_beta1: f32,
    beta2: f32,
    one_minus_beta2: f32,
    step_size: f32,
    inv_sqrt_bias2: f32,
    eps: f32,
    weight_decay: f32,
    grad_scale: f32,
}

multiversion! {
    fn adam_kernel(params: &mut [f32], grads: &[f32], m: &mut [f32], v: &mut [f32], s: AdamScalars) {
        for (((p, &g), m), v) in params.iter_mut().zip(grads).zip(m.iter_mut()).zip(v.iter_mut()) {
            // g × 1 is g exactly, so an unscaled step is bit-identical to one without the product.
            let g = g * s.grad_scale;
            let g = if s.weight_decay != 0.0 { g + s.weight_decay * *p } else { g };
            *m = s.beta1 * *m + s.one_minus_beta1 * g;
            *v = s.beta2 * *v + s.one_minus_beta2 * (g * g);
            let denom = v.sqrt() * s.inv_sqrt_bias2 + s.eps;
            *p -= s.step_size * (*m / denom);
        }
    }
}

impl Adam {
    /// Adam for `num_params` parameters; errors on a non-finite or negative learning rate, β
    /// outside [0, 1), or negative ε / weight decay.
    pub fn new(num_params: usize, config: AdamConfig) -> Result<Self> {
        let AdamConfig { lr, beta1, beta2, eps, weight_decay } = config;
        let problem = if !(lr.is_finite() && lr >= 0.0) {
            Some(format!("lr {lr} must be finite and >= 0"))
        } else if !(0.0..1.0).contains(&beta1) || !(0.0..1.0).contains(&beta2) {
            Some(format!("betas ({beta1}, {beta2}) must lie in [0, 1)"))
        } else if !(eps.is_finite() && eps >= 0.0) {
            Some(format!("eps {eps} must be finite and >= 0"))
        } else if !(weight_decay.is_finite() && weight_decay >= 0.0) {
            Some(format!("weight_decay {weight_decay} must be finite and >= 0"))
        } else {
            None
        };
        if let Some(problem) = problem {
            return Err(NnError::InvalidArgument(format!("fast::Adam: {problem}")));
        }
        Ok(Self { config, m: vec![0.0; num_params], v: vec![0.0; num_params], steps: 0 })
    }

    /// Adam with torch's defaults and learning rate `lr`.
    pub fn with_lr(num_params: usize, lr: f64) -> Result<Self> {
        Self::new(num_params, AdamConfig { lr, ..AdamConfig::default() })
    }

    /// The hyperparameters.
    pub fn config(&self) -> &AdamConfig {
        &self.config
    }

    /// The learning rate.
    pub fn learning_rate(&self) -> f64 {
        self.config.lr
    }

    /// Sets the learning rate (for a schedule).
    pub fn set_learning_rate(&mut self, lr: f64) {
        self.config.lr = lr;
    }

    /// Steps taken so far (t in the bias corrections).
    pub fn steps(&self) -> u64 {
        self.steps
    }

    /// The moment estimates (m, v), for checkpointing.
    pub fn moments(&self) -> (&[f32], &[f32]) {
        (&self.m, &self.v)
    }

    /// Restores the moments and step count saved by [`Adam::moments`] / [`Adam::steps`].
    pub fn restore(&mut self, m: &[f32], v: &[f32], steps: u64) -> Result<()> {
        if m.len() != self.m.len() || v.len() != self.v.len() {
            return Err(NnError::Shape(format!(
                "fast::Adam::restore: moments of {} and {} values for {} parameters",
                m.len(),
                v.len(),
                self.m.len()
            )));
        }
        self.m.copy_from_slice(m);
        self.v.copy_from_slice(v);
        self.steps = steps;
        Ok(())
    }

    /// One step: updates `params` in place from `grads` (same length as at construction).
    pub fn step(&mut self, params: &mut [f32], grads: &[f32]) -> Result<()> {
        self.step_scaled(params, grads, 1.0)
    }

    /// One step on the gradient `grad_scale · grads`, the product taken in f32 element by element
    /// as the step reads it: bit-identical to scaling `grads` in place (e.g. global-norm clipping)
    /// and then calling [`Adam::step`], without the extra pass over the gradient.
    pub fn step_scaled(&mut self, params: &mut [f32], grads: &[f32], grad_scale: f32) -> Result<()> {
        let _profile = deeprl_core::profile::scope(deeprl_core::profile::Phase::Optimizer);
        check_lengths("fast::Adam::step", params.len(), grads.len())?;
        if !grad_scale.is_finite() {
            return Err(NnError::InvalidArgument(format!(
                "fast::Adam::step: gradient scale {grad_scale} is not finite"
            )));
        }
        check_lengths("fast::Adam::step (optimiser state)", self.m.len(), params.len())?;
        self.steps += 1;
        let c = self.config;
        let t = i32::try_from(self.steps).unwrap_or(i32::MAX);
        let bias1 = 1.0 - c.beta1.powi(t);
        let bias2 = 1.0 - c.beta2.powi(t);
        let scalars = AdamScalars {
            beta1: c.beta1 as f32,
            one_minus_beta1: (1.0 - c.beta1) as f32,
            beta2: c.beta2 as f32,
            one_minus_beta2: (1.0 - c.beta2) as f32,
            step_size: (c.lr / bias1) as f32,
            inv_sqrt_bias2: (1.0 / bias2.sqrt()) as f32,
            eps: c.eps as f32,
            weight_decay: c.weight_decay as f32,
            grad_scale,
        };
        let _flush = super::FlushSubnormals::new();
        if params.len() >= PARALLEL_MIN_PARAMS && super::parallel::two_threads() {
            // Element-wise, so the two halves give the same bits as one pass.
            let mid = super::parallel::halfway(params.len());
            let (p0, p1) = params.split_at_mut(mid);
            let (g0, g1) = grads.split_at(mid);
            let (m0, m1) = self.m.split_at_mut(mid);
            let (v0, v1) = self.v.split_at_mut(mid);
            super::parallel::join(
                || adam_kernel(p0, g0, m0, v0, scalars),
                || {
                    let _flush = super::FlushSubnormals::new();
                    adam_kernel(p1, g1, m1, v1, scalars)
                },
            );
        } else {
            adam_kernel(params, grads, &mut self.m, &mut self.v, scalars);
        }
        Ok(())
    }
}

/// Stochastic gradient descent with optional torch-style momentum: b ← μb + g (b = g on the
/// first step), θ ← θ − lr·b, or with Nesterov θ ← θ − lr·(g + μb).
#[derive(Clone, Debug, PartialEq)]
pub struct Sgd {
    lr: f64,
    momentum: f64,
    nesterov: bool,
    buffer: Vec<f32>,
    started: bool,
}

impl Sgd {
    /// SGD for `num_params` parameters; errors on a negative or non-finite `lr`, `momentum`
    /// outside [0, 1), or Nesterov without momentum.
    pub fn new(num_params: usize, lr: f64, momentum: f64, nesterov: bool) -> Result<Self> {
        if !(lr.is_finite() && lr >= 0.0) {
            return Err(NnError::InvalidArgument(format!("fast::Sgd: lr {lr} must be finite and >= 0")));
        }
        if !(0.0..1.0).contains(&momentum) {
            return Err(NnError::InvalidArgument(format!("fast::Sgd: momentum {momentum} must lie in [0, 1)")));
        }
        if nesterov && momentum == 0.0 {
            return Err(NnError::InvalidArgument("fast::Sgd: Nesterov needs momentum > 0".into()));
        }
        let buffer = if momentum > 0.0 { vec![0.0; num_params] } else { Vec::new() };
        Ok(Self { lr, momentum, nesterov, buffer, started: false })
    }

    /// The learning rate.
    pub fn learning_rate(&self) -> f64 {
        self.lr
    }

    /// Sets the learning rate.
    pub fn set_learning_rate(&mut self, lr: f64) {
        self.lr = lr;
    }

    /// One step, in place.
    pub fn step(&mut self, params: &mut [f32], grads: &[f32]) -> Result<()> {
        check_lengths("fast::Sgd::step", params.len(), grads.len())?;
        let lr = self.lr as f32;
        if self.momentum == 0.0 {
            params.iter_mut().zip(grads).for_each(|(p, g)| *p -= lr * g);
            return Ok(());
        }
        check_lengths("fast::Sgd::step (momentum buffer)", self.buffer.len(), params.len())?;
        let mu = self.momentum as f32;
        if self.started {
            self.buffer.iter_mut().zip(grads).for_each(|(b, g)| *b = mu * *b + g);
        } else {
            self.buffer.copy_from_slice(grads);
            self.started = true;
        }
        if self.nesterov {
            params.iter_mut().zip(grads.iter().zip(&self.buffer)).for_each(|(p, (g, b))| *p -= lr * (g + mu * b));
        } else {
            params.iter_mut().zip(&self.buffer).for_each(|(p, b)| *p -= lr * b);
        }
        Ok(())
    }
}

multiversion! {
    fn sum_of_squares_kernel(grads: &[f32], out: &mut f64) {
        // Eight partial sums keep the loop vectorisable in a fixed order (the same in every build).
        let mut acc = [0.0f64; 8];
        let chunks = grads.chunks_exact(8);
        let tail: f64 = chunks.remainder().iter().map(|&g| f64::from(g) * f64::from(g)).sum();
        for c in chunks {
            for l in 0..8 {
                acc[l] += f64::from(c[l]) * f64::from(c[l]);
            }
        }
        *out = acc.iter().sum::<f64>() + tail;
    }
}

/// Σ g² over a flat gradient, accumulated in f64 (the square of [`grad_norm`], for a global norm
/// over several buffers).
pub fn sum_of_squares(grads: &[f32]) -> f64 {
    let mut out = 0.0;
    sum_of_squares_kernel(grads, &mut out);
    out
}

multiversion! {
    fn add_and_square_kernel(acc: &mut [f32], other: &[f32], out: &mut f64) {
        // 64 f32 partial sums (vectorised on any x86-64), combined in f64: relatively accurate
        // to about 1e-6, plenty for gradient clipping, and several times faster than f64 lanes.
        const LANES: usize = 64;
        let mut lanes = [0.0f32; LANES];
        let mut a = acc.chunks_exact_mut(LANES);
        let mut o = other.chunks_exact(LANES);
        for (ca, co) in (&mut a).zip(&mut o) {
            for ((l, x), &y) in lanes.iter_mut().zip(ca.iter_mut()).zip(co) {
                *x += y;
                *l += *x * *x;
            }
        }
        let mut tail = 0.0f64;
        for (x, &y) in a.into_remainder().iter_mut().zip(o.remainder()) {
            *x += y;
            tail += f64::from(*x * *x);
        }
        *out = lanes.iter().map(|&l| f64::from(l)).sum::<f64>() + tail;
    }
}

/// Adds `other` into `acc` (two partial gradients of one mini-batch, e.g. its two halves
/// computed on two cores) and returns `Σ acc²` of the sum, for a global-norm clip. The two
/// halves of the vector are summed separately and then added, on two threads when
/// [`super::parallel::two_threads`] (and the vector is long), so the result is the same bits
/// whatever the thread count.
pub fn add_and_sum_of_squares(acc: &mut [f32], other: &[f32]) -> Result<f64> {
    check_lengths("fast::add_and_sum_of_squares", acc.len(), other.len())?;
    let (len, mid) = (acc.len(), super::parallel::halfway(acc.len()));
    let (a0, a1) = acc.split_at_mut(mid);
    let (o0, o1) = other.split_at(mid);
    let (mut s0, mut s1) = (0.0, 0.0);
    if len >= PARALLEL_MIN_PARAMS && super::parallel::two_threads() {
        super::parallel::join(|| add_and_square_kernel(a0, o0, &mut s0), || add_and_square_kernel(a1, o1, &mut s1));
    } else {
        add_and_square_kernel(a0, o0, &mut s0);
        add_and_square_kernel(a1, o1, &mut s1);
    }
    Ok(s0 + s1)
}

/// The global L2 norm of a flat gradient, accumulated in f64.
pub fn grad_norm(grads: &[f32]) -> f64 {
    sum_of_squares(grads).sqrt()
}

/// Scales `grads` so its global L2 norm is at most `max_norm` (exactly `max_norm` up to rounding
/// when it was larger; torch divides by norm + 1e-6 instead) and returns the norm before clipping.
pub fn clip_grad_norm(grads: &mut [f32], max_norm: f64) -> Result<f64> {
    if !(max_norm.is_finite() && max_norm > 0.0) {
        return Err(NnError::InvalidArgument(format!(
            "fast::clip_grad_norm: max_norm {max_norm} must be finite and > 0"
        )));
    }
    let norm = grad_norm(grads);
    if norm.is_finite() && norm > max_norm {
        let scale = (max_norm / norm) as f32;
        grads.iter_mut().for_each(|g| *g *= scale);
    }
    Ok(norm)
}

/// Polyak averaging of a target network: θ_target ← (1 − τ)·θ_target + τ·θ_source, τ ∈ [0, 1];
/// in two halves on two threads for a large network when [`super::parallel::two_threads`] (the
/// same bits).
pub fn polyak_update(target: &mut FastMlp, source: &FastMlp, tau: f64) -> Result<()> {
    let _profile = deeprl_core::profile::scope(deeprl_core::profile::Phase::Optimizer);
    if !(0.0..=1.0).contains(&tau) {
        return Err(NnError::InvalidArgument(format!("fast::polyak_update: tau {tau} must lie in [0, 1]")));
    }
    target.check_same_layout(source)?;
    let (keep, take) = ((1.0 - tau) as f32, tau as f32);
    let mix = |t: &mut [f32], s: &[f32]| t.iter_mut().zip(s).for_each(|(t, s)| *t = keep * *t + take * s);
    let len = source.num_params();
    if len >= PARALLEL_MIN_PARAMS && super::parallel::two_threads() {
        // Element-wise, so the two halves give the same bits as one pass.
        let mid = super::parallel::halfway(len);
        let (t0, t1) = target.params_mut().split_at_mut(mid);
        let (s0, s1) = source.params().split_at(mid);
        super::parallel::join(|| mix(t0, s0), || mix(t1, s1));
    } else {
        mix(target.params_mut(), source.params());
    }
    Ok(())
}

/// Copies every parameter of `source` into `target` (a hard target-network update).
pub fn hard_update(target: &mut FastMlp, source: &FastMlp) -> Result<()> {
    target.check_same_layout(source)?;
    target.set_params(source.params())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ramp(n: usize, scale: f32) -> Vec<f32> {
        (0..n).map(|i| ((i * 37 % 101) as f32 - 50.0) * scale).collect()
    }

    #[test]
    fn scaled_step_equals_scaling_then_stepping_bit_for_bit() -> Result<()> {
        let (n, scale) = (1003, 0.37f32);
        let grads = ramp(n, 1e-2);
        let config = AdamConfig { lr: 3e-3, weight_decay: 1e-2, ..AdamConfig::default() };
        let (mut fused, mut plain) = (Adam::new(n, config)?, Adam::new(n, config)?);
        let (mut p_fused, mut p_plain) = (ramp(n, 1e-3), ramp(n, 1e-3));
        let scaled: Vec<f32> = grads.iter().map(|g| g * scale).collect();
        for _ in 0..3 {
            fused.step_scaled(&mut p_fused, &grads, scale)?;
            plain.step(&mut p_plain, &scaled)?;
        }
        assert!(p_fused.iter().zip(&p_plain).all(|(a, b)| a.to_bits() == b.to_bits()));
        assert_ne!(p_fused, ramp(n, 1e-3), "the steps moved the parameters");
        assert!(fused.step_scaled(&mut p_fused, &grads, f32::NAN).is_err());
        Ok(())
    }

    #[test]
    fn sum_of_squares_matches_the_naive_sum() {
        for n in [0, 1, 7, 8, 9, 1003] {
            let g = ramp(n, 0.1);
            let naive: f64 = g.iter().map(|&x| f64::from(x) * f64::from(x)).sum();
            let fast = sum_of_squares(&g);
            assert!((fast - naive).abs() <= 1e-12 * naive.max(1.0), "n {n}: {fast} vs {naive}");
            assert!((grad_norm(&g) - naive.sqrt()).abs() <= 1e-12 * naive.sqrt().max(1.0));
        }
    }
}
