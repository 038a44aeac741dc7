//! Running normalisation of observations and rewards: [`RunningMeanStd`],
//! [`NormalizeObservation`], [`NormalizeReward`].

use serde::{Deserialize, Serialize};

use crate::env::{Action, Env, StepOutcome};
use crate::error::{CoreError, Result};
use crate::snapshot::{SnapshotReader, SnapshotWriter};
use crate::space::{BoxSpace, Space};
use crate::wrappers::forward_env;

/// Running per-coordinate mean and (population) variance, merged batch by batch with the
/// parallel update of Chan et al., as Gymnasium's `RunningMeanStd`.
///
/// It starts at mean 0, variance 1 and a pseudo-count of `1e-4` (Gymnasium's default), so
/// the statistics equal those of the seen data pooled with one prior sample of weight
/// `1e-4`. Serialisable, so checkpoints can store it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunningMeanStd {
    /// Mean per coordinate.
    pub mean: Vec<f64>,
    /// Population variance per coordinate.
    pub var: Vec<f64>,
    /// Number of samples merged so far (plus the initial pseudo-count).
    pub count: f64,
}

impl RunningMeanStd {
    /// Gymnasium's initial pseudo-count.
    pub const INITIAL_COUNT: f64 = 1e-4;

    /// Statistics for `dim` coordinates: mean 0, variance 1, count [`INITIAL_COUNT`](Self::INITIAL_COUNT).
    pub fn new(dim: usize) -> Self {
        Self { mean: vec![0.0; dim], var: vec![1.0; dim], count: Self::INITIAL_COUNT }
    }

    /// Number of coordinates.
    pub fn dim(&self) -> usize {
        self.mean.len()
    }

    /// Writes the statistics into a snapshot.
    pub fn save_snapshot(&self, out: &mut SnapshotWriter) {
        out.f64s(&self.mean);
        out.f64s(&self.var);
        out.f64(self.count);
    }

    /// Reads statistics of the same width back.
    pub fn load_snapshot(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        input.f64s_into(&mut self.mean, "running mean")?;
        input.f64s_into(&mut self.var, "running variance")?;
        self.count = input.f64()?;
        Ok(())
    }

    /// Checks that the statistics describe `dim` coordinates with finite mean, finite
    /// non-negative variance and a positive count (e.g. after loading a checkpoint).
    pub fn validate(&self, dim: usize) -> Result<()> {
        if self.mean.len() != dim || self.var.len() != dim {
            return Err(CoreError::Shape(format!(
                "running statistics have {} means and {} variances, expected {dim}",
                self.mean.len(),
                self.var.len()
            )));
        }
        if !(self.count.is_finite() && self.count > 0.0) {
            return Err(CoreError::InvalidArgument(format!("running statistics count {} is not positive", self.count)));
        }
        if let Some(i) = self.mean.iter().position(|m| !m.is_finite()) {
            return Err(CoreError::InvalidArgument(format!(
                "running mean {} at index {i} is not finite",
                self.mean[i]
            )));
        }
        if let Some(i) = self.var.iter().position(|v| !(v.is_finite() && *v >= 0.0)) {
            return Err(CoreError::InvalidArgument(format!(
                "running variance {} at index {i} is not a finite non-negative number",
                self.var[i]
            )));
        }
        Ok(())
    }

    /// Merges one sample `x` (`dim()` values) into the statistics.
    pub fn update(&mut self, x: &[f32]) {
        let tot = self.count + 1.0;
        for ((m, v), &xi) in self.mean.iter_mut().zip(self.var.iter_mut()).zip(x) {
            let delta = f64::from(xi) - *m;
            *m += delta / tot;
            *v = (*v * self.count + delta * delta * self.count / tot) / tot;
        }
        self.count = tot;
    }

    /// Merges a batch of `rows.len() / dim()` samples stored row after row.
    pub fn update_batch(&mut self, rows: &[f32]) {
        let dim = self.dim();
        if dim == 0 || rows.len() < dim {
            return;
        }
        let n = rows.len() / dim;
        let batch_count = n as f64;
        for j in 0..dim {
            let column = rows.chunks_exact(dim).map(|r| f64::from(r[j]));
            let batch_mean = column.clone().sum::<f64>() / batch_count;
            let batch_var = column.map(|x| (x - batch_mean) * (x - batch_mean)).sum::<f64>() / batch_count;
            Self::merge(&mut self.mean[j], &mut self.var[j], self.count, batch_mean, batch_var, batch_count);
        }
        self.count += batch_count;
    }

    /// Merges a scalar sample into one-coordinate statistics (rewards, returns).
    pub fn update_scalar(&mut self, x: f64) {
        if let (Some(m), Some(v)) = (self.mean.first_mut(), self.var.first_mut()) {
            Self::merge(m, v, self.count, x, 0.0, 1.0);
            self.count += 1.0;
        }
    }

    // Parallel variance merge (Chan, Golub & LeVeque), the update Gymnasium uses.
    fn merge(mean: &mut f64, var: &mut f64, count: f64, batch_mean: f64, batch_var: f64, batch_count: f64) {
        let delta = batch_mean - *mean;
        let tot = count + batch_count;
        let m2 = *var * count + batch_var * batch_count + delta * delta * count * batch_count / tot;
        *mean += delta * batch_count / tot;
        *var = m2 / tot;
    }

    /// Normalises `x` in place: `(x - mean) / sqrt(var + epsilon)`, then clips to
    /// `[-clip, clip]` when `clip` is given.
    pub fn normalize(&self, x: &mut [f32], epsilon: f64, clip: Option<f32>) {
        for ((xi, m), v) in x.iter_mut().zip(&self.mean).zip(&self.var) {
            let z = ((f64::from(*xi) - m) / (v + epsilon).sqrt()) as f32;
            *xi = match clip {
                Some(c) => z.clamp(-c, c),
                None => z,
            };
        }
    }
}

/// Gymnasium's default epsilon in the normalisation denominator `sqrt(var + epsilon)`.
pub const DEFAULT_EPSILON: f64 = 1e-8;

fn check_clip(clip: Option<f64>) -> Result<()> {
    match clip {
        Some(c) if !(c.is_finite() && c > 0.0) => {
            Err(CoreError::InvalidArgument(format!("normalisation clip must be positive and finite, got {c}")))
        }
        _ => Ok(()),
    }
}

/// Normalises Box observations to roughly zero mean and unit variance with running
/// statistics, as Gymnasium's `NormalizeObservation`: `(obs - mean) / sqrt(var + 1e-8)`.
///
/// Statistics update on every reset and step while training (the default);
/// [`set_training(false)`](Self::set_training) freezes them for evaluation. Like
/// Gymnasium there is no clipping by default; [`with_clip`](Self::with_clip) adds the
/// `±clip` of SB3's `VecNormalize` (which uses 10).
#[derive(Clone, Debug)]
pub struct NormalizeObservation<E> {
    inner: E,
    observation_space: Space,
    rms: RunningMeanStd,
    epsilon: f64,
    clip: Option<f32>,
    training: bool,
}

impl<E: Env> NormalizeObservation<E> {
    /// Wraps `env`; errors unless its observation space is a Box.
    pub fn new(env: E) -> Result<Self> {
        let shape = match env.observation_space() {
            Space::Box(b) => b.shape.clone(),
            other => {
                return Err(CoreError::InvalidArgument(format!(
                    "{}: NormalizeObservation needs a Box observation space, got {other}",
                    env.spec().id
                )));
            }
        };
        let dim = env.observation_space().flat_dim();
        let observation_space = Space::Box(BoxSpace::uniform(f32::NEG_INFINITY, f32::INFINITY, &shape));
        Ok(Self {
            inner: env,
            observation_space,
            rms: RunningMeanStd::new(dim),
            epsilon: DEFAULT_EPSILON,
            clip: None,
            training: true,
        })
    }

    /// Sets the epsilon of the denominator `sqrt(var + epsilon)` (default `1e-8`).
    pub fn with_epsilon(mut self, epsilon: f64) -> Result<Self> {
        if !(epsilon.is_finite() && epsilon >= 0.0) {
            return Err(CoreError::InvalidArgument(format!("epsilon must be finite and non-negative, got {epsilon}")));
        }
        self.epsilon = epsilon;
        Ok(self)
    }

    /// Clips normalised observations to `[-clip, clip]`; the observation space becomes
    /// that box.
    pub fn with_clip(mut self, clip: f32) -> Result<Self> {
        check_clip(Some(f64::from(clip)))?;
        self.clip = Some(clip);
        let shape = self.observation_space.as_box().map(|b| b.shape.clone()).unwrap_or_default();
        self.observation_space = Space::Box(BoxSpace::uniform(-clip, clip, &shape));
        Ok(self)
    }

    /// Whether statistics are being updated.
    pub fn is_training(&self) -> bool {
        self.training
    }

    /// Turns statistics updates on (training) or off (evaluation).
    pub fn set_training(&mut self, training: bool) {
        self.training = training;
    }

    /// The running observation statistics.
    pub fn obs_rms(&self) -> &RunningMeanStd {
        &self.rms
    }

    /// Replaces the running statistics (e.g. from a checkpoint); errors if they do not
    /// fit the observation dimension or hold invalid values.
    pub fn set_obs_rms(&mut self, rms: RunningMeanStd) -> Result<()> {
        rms.validate(self.observation_space.flat_dim())?;
        self.rms = rms;
        Ok(())
    }

    /// The wrapped environment.
    pub fn inner(&self) -> &E {
        &self.inner
    }

    /// The wrapped environment, mutably.
    pub fn inner_mut(&mut self) -> &mut E {
        &mut self.inner
    }

    /// Unwraps, returning the inner environment.
    pub fn into_inner(self) -> E {
        self.inner
    }

    fn process(&mut self, obs: &mut [f32], update: bool) {
        if update && self.training {
            self.rms.update(obs);
        }
        self.rms.normalize(obs, self.epsilon, self.clip);
    }
}

impl<E: Env> Env for NormalizeObservation<E> {
    forward_env!(spec, action_space, render, state, elapsed_steps, last_episode, mdp, tabular_state, parameters);

    fn observation_space(&self) -> &Space {
        &self.observation_space
    }

    fn reset_into(&mut self, seed: Option<u64>, obs: &mut [f32]) -> Result<()> {
        self.inner.reset_into(seed, obs)?;
        self.process(obs, true);
        Ok(())
    }

    fn step_into(&mut self, action: &Action, obs: &mut [f32]) -> Result<StepOutcome> {
        let outcome = self.inner.step_into(action, obs)?;
        self.process(obs, true);
        Ok(outcome)
    }

    fn save_snapshot(&self, out: &mut SnapshotWriter) -> Result<()> {
        self.inner.save_snapshot(out)?;
        out.section("NormalizeObservation");
        self.rms.save_snapshot(out);
        out.bool(self.training);
        Ok(())
    }

    fn load_snapshot(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        self.inner.load_snapshot(input)?;
        input.section("NormalizeObservation")?;
        self.rms.load_snapshot(input)?;
        self.training = input.bool()?;
        Ok(())
    }

    /// Sets the inner state; the observation is normalised without updating statistics.
    fn set_state(&mut self, state: &[f64], obs: &mut [f32]) -> Result<()> {
        self.inner.set_state(state, obs)?;
        self.process(obs, false);
        Ok(())
    }

    fn boxed_clone(&self) -> Option<Box<dyn Env>> {
        let inner = self.inner.boxed_clone()?;
        Some(Box::new(NormalizeObservation {
            inner,
            observation_space: self.observation_space.clone(),
            rms: self.rms.clone(),
            epsilon: self.epsilon,
            clip: self.clip,
            training: self.training,
        }))
    }
}

/// Scales rewards by the running standard deviation of the discounted return, as
/// Gymnasium's `NormalizeReward`: `G ← γ·G·(1 − terminated) + r`, the statistics of `G`
/// are updated, and the wrapper returns `r / sqrt(var(G) + 1e-8)` (no mean is
/// subtracted). Like Gymnasium, `G` is not reset by `reset` or truncation.
///
/// [`set_training(false)`](Self::set_training) freezes the statistics;
/// [`with_clip`](Self::with_clip) clips the scaled reward to `±clip` (SB3 uses 10).
#[derive(Clone, Debug)]
pub struct NormalizeReward<E> {
    inner: E,
    rms: RunningMeanStd,
    discounted_return: f64,
    gamma: f64,
    epsilon: f64,
    clip: Option<f64>,
    training: bool,
}

impl<E: Env> NormalizeReward<E> {
    /// Wraps `env` with discount `gamma` (Gymnasium's default is 0.99); errors unless
    /// `0 <= gamma <= 1`.
    pub fn new(env: E, gamma: f64) -> Result<Self> {
        if !(0.0..=1.0).contains(&gamma) {
            return Err(CoreError::InvalidArgument(format!("NormalizeReward gamma must be in [0, 1], got {gamma}")));
        }
        Ok(Self {
            inner: env,
            rms: RunningMeanStd::new(1),
            discounted_return: 0.0,
            gamma,
            epsilon: DEFAULT_EPSILON,
            clip: None,
            training: true,
        })
    }

    /// Sets the epsilon of the denominator `sqrt(var + epsilon)` (default `1e-8`).
    pub fn with_epsilon(mut self, epsilon: f64) -> Result<Self> {
        if !(epsilon.is_finite() && epsilon >= 0.0) {
            return Err(CoreError::InvalidArgument(format!("epsilon must be finite and non-negative, got {epsilon}")));
        }
        self.epsilon = epsilon;
        Ok(self)
    }

    /// Clips scaled rewards to `[-clip, clip]`.
    pub fn with_clip(mut self, clip: f64) -> Result<Self> {
        check_clip(Some(clip))?;
        self.clip = Some(clip);
        Ok(self)
    }

    /// The discount factor.
    pub fn gamma(&self) -> f64 {
        self.gamma
    }

    /// The running discounted return `G`.
    pub fn discounted_return(&self) -> f64 {
        self.discounted_return
    }

    /// Whether statistics are being updated.
    pub fn is_training(&self) -> bool {
        self.training
    }

    /// Turns statistics updates on (training) or off (evaluation).
    pub fn set_training(&mut self, training: bool) {
        self.training = training;
    }

    /// The running statistics of the discounted return (one coordinate).
    pub fn return_rms(&self) -> &RunningMeanStd {
        &self.rms
    }

    /// Replaces the return statistics (e.g. from a checkpoint); errors unless they have
    /// one valid coordinate.
    pub fn set_return_rms(&mut self, rms: RunningMeanStd) -> Result<()> {
        rms.validate(1)?;
        self.rms = rms;
        Ok(())
    }

    /// The wrapped environment.
    pub fn inner(&self) -> &E {
        &self.inner
    }

    /// The wrapped environment, mutably.
    pub fn inner_mut(&mut self) -> &mut E {
        &mut self.inner
    }

    /// Unwraps, returning the inner environment.
    pub fn into_inner(self) -> E {
        self.inner
    }
}

impl<E: Env> Env for NormalizeReward<E> {
    forward_env!(
        spec,
        observation_space,
        action_space,
        render,
        state,
        set_state,
        elapsed_steps,
        last_episode,
        mdp,
        tabular_state,
        parameters
    );

    fn reset_into(&mut self, seed: Option<u64>, obs: &mut [f32]) -> Result<()> {
        self.inner.reset_into(seed, obs)
    }

    fn save_snapshot(&self, out: &mut SnapshotWriter) -> Result<()> {
        self.inner.save_snapshot(out)?;
        out.section("NormalizeReward");
        self.rms.save_snapshot(out);
        out.f64(self.discounted_return);
        out.bool(self.training);
        Ok(())
    }

    fn load_snapshot(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        self.inner.load_snapshot(input)?;
        input.section("NormalizeReward")?;
        self.rms.load_snapshot(input)?;
        self.discounted_return = input.f64()?;
        self.training = input.bool()?;
        Ok(())
    }

    fn step_into(&mut self, action: &Action, obs: &mut [f32]) -> Result<StepOutcome> {
        let mut outcome = self.inner.step_into(action, obs)?;
        let keep = if outcome.terminated { 0.0 } else { 1.0 };
        self.discounted_return = self.discounted_return * self.gamma * keep + outcome.reward;
        if self.training {
            self.rms.update_scalar(self.discounted_return);
        }
        let scaled = outcome.reward / (self.rms.var[0] + self.epsilon).sqrt();
        outcome.reward = match self.clip {
            Some(c) => scaled.clamp(-c, c),
            None => scaled,
        };
        Ok(outcome)
    }

    fn boxed_clone(&self) -> Option<Box<dyn Env>> {
        let inner = self.inner.boxed_clone()?;
        Some(Box::new(NormalizeReward {
            inner,
            rms: self.rms.clone(),
            discounted_return: self.discounted_return,
            gamma: self.gamma,
            epsilon: self.epsilon,
            clip: self.clip,
            training: self.training,
        }))
    }
}
