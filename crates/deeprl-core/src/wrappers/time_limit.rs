//! [`TimeLimit`]: truncates episodes after a fixed number of steps.

use crate::env::{Action, Env, EnvSpec, StepOutcome};
use crate::error::Result;
use crate::snapshot::{SnapshotReader, SnapshotWriter};
use crate::wrappers::forward_env;

/// Sets `truncated` once an episode has run `max_episode_steps` steps, as Gymnasium's
/// `TimeLimit`: `truncated = truncated || elapsed >= max_episode_steps`.
///
/// The counter restarts on every reset; [`Env::elapsed_steps`] reports it and
/// [`Env::spec`] carries `max_episode_steps`.
#[derive(Clone, Debug)]
pub struct TimeLimit<E> {
    inner: E,
    spec: EnvSpec,
    max_episode_steps: usize,
    elapsed: usize,
}

impl<E: Env> TimeLimit<E> {
    /// Wraps `env` so that episodes are truncated after `max_episode_steps` steps.
    pub fn new(env: E, max_episode_steps: usize) -> Self {
        let mut spec = env.spec().clone();
        spec.max_episode_steps = Some(max_episode_steps);
        Self { inner: env, spec, max_episode_steps, elapsed: 0 }
    }

    /// The step limit.
    pub fn max_episode_steps(&self) -> usize {
        self.max_episode_steps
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

impl<E: Env> Env for TimeLimit<E> {
    forward_env!(
        observation_space,
        action_space,
        render,
        state,
        set_state,
        last_episode,
        mdp,
        tabular_state,
        parameters
    );

    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn reset_into(&mut self, seed: Option<u64>, obs: &mut [f32]) -> Result<()> {
        self.inner.reset_into(seed, obs)?;
        self.elapsed = 0;
        Ok(())
    }

    fn save_snapshot(&self, out: &mut SnapshotWriter) -> Result<()> {
        self.inner.save_snapshot(out)?;
        out.section("TimeLimit");
        out.usize(self.elapsed);
        Ok(())
    }

    fn load_snapshot(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        self.inner.load_snapshot(input)?;
        input.section("TimeLimit")?;
        self.elapsed = input.usize()?;
        Ok(())
    }

    fn step_into(&mut self, action: &Action, obs: &mut [f32]) -> Result<StepOutcome> {
        let mut outcome = self.inner.step_into(action, obs)?;
        self.elapsed += 1;
        outcome.truncated = outcome.truncated || self.elapsed >= self.max_episode_steps;
        Ok(outcome)
    }

    fn step_f64_into(&mut self, action: &[f64], obs: &mut [f32]) -> Result<StepOutcome> {
        let mut outcome = self.inner.step_f64_into(action, obs)?;
        self.elapsed += 1;
        outcome.truncated = outcome.truncated || self.elapsed >= self.max_episode_steps;
        Ok(outcome)
    }

    fn elapsed_steps(&self) -> Option<usize> {
        Some(self.elapsed)
    }

    fn boxed_clone(&self) -> Option<Box<dyn Env>> {
        let inner = self.inner.boxed_clone()?;
        Some(Box::new(TimeLimit {
            inner,
            spec: self.spec.clone(),
            max_episode_steps: self.max_episode_steps,
            elapsed: self.elapsed,
        }))
    }
}
