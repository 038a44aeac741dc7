//! Closure wrappers: [`TransformObservation`] and [`TransformReward`].

use std::fmt;
use std::sync::Arc;

use crate::env::{Action, Env, StepOutcome};
use crate::error::{CoreError, Result};
use crate::space::Space;
use crate::wrappers::forward_env;

/// A shareable in-place observation transform.
pub type ObservationFn = Arc<dyn Fn(&mut [f32]) + Send + Sync>;

/// A shareable reward transform.
pub type RewardFn = Arc<dyn Fn(f64) -> f64 + Send + Sync>;

/// Applies a closure to every observation in place, as Gymnasium's
/// `TransformObservation`. The closure is shared (`Arc`), so the wrapper clones cheaply.
#[derive(Clone)]
pub struct TransformObservation<E> {
    inner: E,
    observation_space: Space,
    transform: ObservationFn,
}

impl<E: Env> TransformObservation<E> {
    /// Wraps `env`, keeping its observation space.
    pub fn new(env: E, transform: impl Fn(&mut [f32]) + Send + Sync + 'static) -> Self {
        let observation_space = env.observation_space().clone();
        Self { inner: env, observation_space, transform: Arc::new(transform) }
    }

    /// Wraps `env`, declaring the space transformed observations live in; errors unless
    /// it has the inner flat dimension (the transform works in place).
    pub fn with_space(
        env: E,
        observation_space: Space,
        transform: impl Fn(&mut [f32]) + Send + Sync + 'static,
    ) -> Result<Self> {
        let inner_dim = env.observation_space().flat_dim();
        if observation_space.flat_dim() != inner_dim {
            return Err(CoreError::Shape(format!(
                "{}: TransformObservation space {observation_space} has {} values, the inner observations have {inner_dim}",
                env.spec().id,
                observation_space.flat_dim()
            )));
        }
        Ok(Self { inner: env, observation_space, transform: Arc::new(transform) })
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

impl<E: fmt::Debug> fmt::Debug for TransformObservation<E> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("TransformObservation")
            .field("inner", &self.inner)
            .field("observation_space", &self.observation_space)
            .finish_non_exhaustive()
    }
}

impl<E: Env> Env for TransformObservation<E> {
    forward_env!(
        spec,
        action_space,
        render,
        state,
        elapsed_steps,
        last_episode,
        mdp,
        tabular_state,
        snapshot,
        parameters
    );

    fn observation_space(&self) -> &Space {
        &self.observation_space
    }

    fn reset_into(&mut self, seed: Option<u64>, obs: &mut [f32]) -> Result<()> {
        self.inner.reset_into(seed, obs)?;
        (self.transform)(obs);
        Ok(())
    }

    fn step_into(&mut self, action: &Action, obs: &mut [f32]) -> Result<StepOutcome> {
        let outcome = self.inner.step_into(action, obs)?;
        (self.transform)(obs);
        Ok(outcome)
    }

    fn set_state(&mut self, state: &[f64], obs: &mut [f32]) -> Result<()> {
        self.inner.set_state(state, obs)?;
        (self.transform)(obs);
        Ok(())
    }

    fn boxed_clone(&self) -> Option<Box<dyn Env>> {
        let inner = self.inner.boxed_clone()?;
        Some(Box::new(TransformObservation {
            inner,
            observation_space: self.observation_space.clone(),
            transform: Arc::clone(&self.transform),
        }))
    }
}

/// Applies a closure to every reward, as Gymnasium's `TransformReward`.
#[derive(Clone)]
pub struct TransformReward<E> {
    inner: E,
    transform: RewardFn,
}

impl<E: Env> TransformReward<E> {
    /// Wraps `env`.
    pub fn new(env: E, transform: impl Fn(f64) -> f64 + Send + Sync + 'static) -> Self {
        Self { inner: env, transform: Arc::new(transform) }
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

impl<E: fmt::Debug> fmt::Debug for TransformReward<E> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("TransformReward").field("inner", &self.inner).finish_non_exhaustive()
    }
}

impl<E: Env> Env for TransformReward<E> {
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
        snapshot,
        parameters
    );

    fn reset_into(&mut self, seed: Option<u64>, obs: &mut [f32]) -> Result<()> {
        self.inner.reset_into(seed, obs)
    }

    fn step_into(&mut self, action: &Action, obs: &mut [f32]) -> Result<StepOutcome> {
        let mut outcome = self.inner.step_into(action, obs)?;
        outcome.reward = (self.transform)(outcome.reward);
        Ok(outcome)
    }

    fn boxed_clone(&self) -> Option<Box<dyn Env>> {
        let inner = self.inner.boxed_clone()?;
        Some(Box::new(TransformReward { inner, transform: Arc::clone(&self.transform) }))
    }
}
