//! Action wrappers: [`ClipAction`] and [`RescaleAction`].

use crate::env::{Action, Env, StepOutcome, check_action};
use crate::error::{CoreError, Result};
use crate::space::{BoxSpace, Space};
use crate::wrappers::forward_env;

/// The inner environment's Box action space, or an error naming the wrapper.
fn inner_box<'a>(env: &'a impl Env, wrapper: &str) -> Result<&'a BoxSpace> {
    env.action_space().as_box().ok_or_else(|| {
        CoreError::InvalidArgument(format!(
            "{}: {wrapper} needs a Box action space, got {}",
            env.spec().id,
            env.action_space()
        ))
    })
}

/// Writes the values of a continuous `action` into the reusable continuous `scratch`.
fn copy_continuous(action: &Action, scratch: &mut Action) {
    if let (Action::Continuous(src), Action::Continuous(dst)) = (action, scratch) {
        dst.clear();
        dst.extend_from_slice(src);
    }
}

/// Clips continuous actions into the inner environment's bounds before stepping, as
/// Gymnasium's `ClipAction`. Its own action space is the unbounded box of the same
/// shape; non-finite values are still rejected with [`CoreError::InvalidAction`].
#[derive(Clone, Debug)]
pub struct ClipAction<E> {
    inner: E,
    action_space: Space,
    bounds: BoxSpace,
    scratch: Action,
}

impl<E: Env> ClipAction<E> {
    /// Wraps `env`; errors unless its action space is a Box.
    pub fn new(env: E) -> Result<Self> {
        let bounds = inner_box(&env, "ClipAction")?.clone();
        let unbounded = BoxSpace::uniform(f32::NEG_INFINITY, f32::INFINITY, &bounds.shape);
        let scratch = Action::Continuous(vec![0.0; bounds.dim()]);
        Ok(Self { inner: env, action_space: Space::Box(unbounded), bounds, scratch })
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

impl<E: Env> Env for ClipAction<E> {
    forward_env!(
        spec,
        observation_space,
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

    fn action_space(&self) -> &Space {
        &self.action_space
    }

    fn reset_into(&mut self, seed: Option<u64>, obs: &mut [f32]) -> Result<()> {
        self.inner.reset_into(seed, obs)
    }

    fn step_into(&mut self, action: &Action, obs: &mut [f32]) -> Result<StepOutcome> {
        check_action(&self.inner.spec().id, &self.action_space, action)?;
        copy_continuous(action, &mut self.scratch);
        if let Action::Continuous(values) = &mut self.scratch {
            self.bounds.clip(values);
        }
        self.inner.step_into(&self.scratch, obs)
    }

    fn boxed_clone(&self) -> Option<Box<dyn Env>> {
        let inner = self.inner.boxed_clone()?;
        Some(Box::new(ClipAction {
            inner,
            action_space: self.action_space.clone(),
            bounds: self.bounds.clone(),
            scratch: self.scratch.clone(),
        }))
    }
}

/// Affinely maps actions from `[min_action, max_action]` onto the inner environment's
/// Box bounds, coordinate by coordinate, as Gymnasium's `RescaleAction`:
/// `a_inner = low + (high - low) * (a - min_action) / (max_action - min_action)`.
///
/// Its own action space is `Box(min_action, max_action)`. Actions outside it are mapped
/// by the same affine formula (not clipped); stack a [`ClipAction`] outside to clip.
#[derive(Clone, Debug)]
pub struct RescaleAction<E> {
    inner: E,
    action_space: Space,
    gradient: Vec<f64>,
    intercept: Vec<f64>,
    scratch: Action,
}

impl<E: Env> RescaleAction<E> {
    /// Maps `[min_action, max_action]` (the same in every coordinate) onto the inner
    /// bounds, e.g. `(-1, 1)` for a tanh-squashed policy.
    pub fn new(env: E, min_action: f32, max_action: f32) -> Result<Self> {
        let dim = inner_box(&env, "RescaleAction")?.dim();
        Self::with_bounds(env, vec![min_action; dim], vec![max_action; dim])
    }

    /// Maps the per-coordinate box `[min_action, max_action]` onto the inner bounds.
    /// Errors unless the inner action space is a bounded Box of the same dimension and
    /// `min_action < max_action` (both finite) in every coordinate.
    pub fn with_bounds(env: E, min_action: Vec<f32>, max_action: Vec<f32>) -> Result<Self> {
        let id = env.spec().id.clone();
        let bounds = inner_box(&env, "RescaleAction")?;
        if !bounds.is_bounded() {
            return Err(CoreError::InvalidArgument(format!(
                "{id}: RescaleAction needs finite action bounds, got {}",
                env.action_space()
            )));
        }
        if min_action.len() != bounds.dim() || max_action.len() != bounds.dim() {
            return Err(CoreError::Shape(format!(
                "{id}: RescaleAction bounds have {} and {} values, the action space has {}",
                min_action.len(),
                max_action.len(),
                bounds.dim()
            )));
        }
        if let Some(i) = (0..bounds.dim())
            .find(|&i| !(min_action[i].is_finite() && max_action[i].is_finite() && min_action[i] < max_action[i]))
        {
            return Err(CoreError::InvalidArgument(format!(
                "{id}: RescaleAction needs finite min_action < max_action, coordinate {i} has [{}, {}]",
                min_action[i], max_action[i]
            )));
        }
        let mut gradient = Vec::with_capacity(bounds.dim());
        let mut intercept = Vec::with_capacity(bounds.dim());
        for i in 0..bounds.dim() {
            let (lo, hi) = (f64::from(bounds.low[i]), f64::from(bounds.high[i]));
            let (a, b) = (f64::from(min_action[i]), f64::from(max_action[i]));
            let g = (hi - lo) / (b - a);
            gradient.push(g);
            intercept.push(lo - g * a);
        }
        let mut space = BoxSpace::new(min_action, max_action);
        space.shape.clone_from(&bounds.shape);
        let scratch = Action::Continuous(vec![0.0; bounds.dim()]);
        Ok(Self { inner: env, action_space: Space::Box(space), gradient, intercept, scratch })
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

impl<E: Env> Env for RescaleAction<E> {
    forward_env!(
        spec,
        observation_space,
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

    fn action_space(&self) -> &Space {
        &self.action_space
    }

    fn reset_into(&mut self, seed: Option<u64>, obs: &mut [f32]) -> Result<()> {
        self.inner.reset_into(seed, obs)
    }

    fn step_into(&mut self, action: &Action, obs: &mut [f32]) -> Result<StepOutcome> {
        check_action(&self.inner.spec().id, &self.action_space, action)?;
        copy_continuous(action, &mut self.scratch);
        if let Action::Continuous(values) = &mut self.scratch {
            for ((v, g), c) in values.iter_mut().zip(&self.gradient).zip(&self.intercept) {
                // In f64 so the bounds map onto the inner bounds to within f32 rounding.
                *v = g.mul_add(f64::from(*v), *c) as f32;
            }
        }
        self.inner.step_into(&self.scratch, obs)
    }

    fn boxed_clone(&self) -> Option<Box<dyn Env>> {
        let inner = self.inner.boxed_clone()?;
        Some(Box::new(RescaleAction {
            inner,
            action_space: self.action_space.clone(),
            gradient: self.gradient.clone(),
            intercept: self.intercept.clone(),
            scratch: self.scratch.clone(),
        }))
    }
}
