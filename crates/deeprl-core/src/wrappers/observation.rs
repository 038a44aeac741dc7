//! Observation-reshaping wrappers: [`FrameStack`], [`FlattenObservation`], [`OneHot`].

use crate::env::{Action, Env, StepOutcome};
use crate::error::{CoreError, Result};
use crate::snapshot::{SnapshotReader, SnapshotWriter};
use crate::space::{BoxSpace, Space};
use crate::wrappers::forward_env;

/// Errors unless the caller's observation slice has the wrapper's dimension.
fn check_obs_len(id: &str, obs: &[f32], dim: usize) -> Result<()> {
    if obs.len() == dim {
        Ok(())
    } else {
        Err(CoreError::Shape(format!(
            "{id}: observation buffer has {} values, the observation space needs {dim}",
            obs.len()
        )))
    }
}

/// Writes the one-hot encoding of a `Discrete`/`MultiDiscrete` observation `src` (flat
/// indices) into `dst`; errors if an index is not a valid element of the space.
fn write_one_hot(id: &str, space: &Space, src: &[f32], dst: &mut [f32]) -> Result<()> {
    let sizes: &[usize] = match space {
        Space::Discrete(n) => std::slice::from_ref(n),
        Space::MultiDiscrete(nvec) => nvec,
        other => return Err(CoreError::InvalidArgument(format!("{id}: cannot one-hot encode a {other} observation"))),
    };
    dst.fill(0.0);
    let mut offset = 0;
    for (i, (&x, &n)) in src.iter().zip(sizes).enumerate() {
        if !(x >= 0.0 && x.fract() == 0.0 && (x as usize) < n) {
            return Err(CoreError::InvalidState {
                env: id.to_string(),
                reason: format!("observation value {x} at index {i} is not an element of 0..{n}"),
            });
        }
        dst[offset + x as usize] = 1.0;
        offset += n;
    }
    Ok(())
}

/// How [`FrameStack`] fills the history right after a reset.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum FramePadding {
    /// Repeat the reset observation (Gymnasium's `padding_type="reset"`).
    #[default]
    Reset,
    /// Fill with zeros.
    Zero,
}

/// Stacks the last `k` observations into one flat observation, oldest first, as
/// Gymnasium's `FrameStackObservation`. After a reset the missing frames are the reset
/// observation repeated (or zeros, see [`FramePadding`]).
///
/// The inner observation space must be a Box; the stacked space repeats its bounds `k`
/// times with shape `[k, ...inner shape]`. Use [`OneHot`] or [`FlattenObservation`]
/// first for discrete observations.
#[derive(Clone, Debug)]
pub struct FrameStack<E> {
    inner: E,
    observation_space: Space,
    stack: usize,
    frame_dim: usize,
    padding: FramePadding,
    /// Ring of `stack` frames; `next` is the slot the next frame overwrites (the oldest).
    frames: Vec<f32>,
    next: usize,
}

impl<E: Env> FrameStack<E> {
    /// Stacks `stack` (at least 1) frames with reset padding.
    pub fn new(env: E, stack: usize) -> Result<Self> {
        let id = &env.spec().id;
        if stack == 0 {
            return Err(CoreError::InvalidArgument(format!("{id}: FrameStack needs at least one frame")));
        }
        let inner = env.observation_space().as_box().ok_or_else(|| {
            CoreError::InvalidArgument(format!(
                "{id}: FrameStack needs a Box observation space, got {} (apply OneHot or FlattenObservation first)",
                env.observation_space()
            ))
        })?;
        let frame_dim = inner.dim();
        let mut shape = vec![stack];
        shape.extend_from_slice(&inner.shape);
        let space = BoxSpace { low: inner.low.repeat(stack), high: inner.high.repeat(stack), shape };
        Ok(Self {
            inner: env,
            observation_space: Space::Box(space),
            stack,
            frame_dim,
            padding: FramePadding::Reset,
            frames: vec![0.0; stack * frame_dim],
            next: 0,
        })
    }

    /// Chooses how the history is padded after a reset.
    pub fn with_padding(mut self, padding: FramePadding) -> Self {
        self.padding = padding;
        self
    }

    /// Number of stacked frames.
    pub fn stack_size(&self) -> usize {
        self.stack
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

    /// Fills the history after a reset (or `set_state`) whose frame sits in slot 0.
    fn pad_from_first(&mut self) {
        let d = self.frame_dim;
        let (first, rest) = self.frames.split_at_mut(d);
        for frame in rest.chunks_exact_mut(d.max(1)) {
            match self.padding {
                FramePadding::Reset => frame.copy_from_slice(first),
                FramePadding::Zero => frame.fill(0.0),
            }
        }
        // Slot 0 is the newest frame, so slot 1 is the oldest.
        self.next = 1 % self.stack;
    }

    /// Copies the ring into `obs`, oldest frame first.
    fn write_stack(&self, obs: &mut [f32]) {
        let d = self.frame_dim;
        if d == 0 {
            return;
        }
        for (j, out) in obs.chunks_exact_mut(d).enumerate() {
            let slot = (self.next + j) % self.stack;
            out.copy_from_slice(&self.frames[slot * d..(slot + 1) * d]);
        }
    }

    /// Starts a new history from the frame in slot 0 and writes the stack into `obs`.
    fn restart(&mut self, obs: &mut [f32]) {
        self.pad_from_first();
        self.write_stack(obs);
    }
}

impl<E: Env> Env for FrameStack<E> {
    forward_env!(spec, action_space, render, state, elapsed_steps, last_episode, mdp, tabular_state, parameters);

    fn observation_space(&self) -> &Space {
        &self.observation_space
    }

    fn reset_into(&mut self, seed: Option<u64>, obs: &mut [f32]) -> Result<()> {
        check_obs_len(&self.inner.spec().id, obs, self.stack * self.frame_dim)?;
        let d = self.frame_dim;
        self.inner.reset_into(seed, &mut self.frames[..d])?;
        self.restart(obs);
        Ok(())
    }

    fn step_into(&mut self, action: &Action, obs: &mut [f32]) -> Result<StepOutcome> {
        check_obs_len(&self.inner.spec().id, obs, self.stack * self.frame_dim)?;
        let d = self.frame_dim;
        let slot = self.next;
        let outcome = self.inner.step_into(action, &mut self.frames[slot * d..(slot + 1) * d])?;
        self.next = (slot + 1) % self.stack;
        self.write_stack(obs);
        Ok(outcome)
    }

    fn save_snapshot(&self, out: &mut SnapshotWriter) -> Result<()> {
        self.inner.save_snapshot(out)?;
        out.section("FrameStack");
        out.f32s(&self.frames);
        out.usize(self.next);
        Ok(())
    }

    fn load_snapshot(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        self.inner.load_snapshot(input)?;
        input.section("FrameStack")?;
        input.f32s_into(&mut self.frames, "FrameStack frames")?;
        let next = input.usize()?;
        input.check_len(next.min(self.stack), next, "FrameStack slot")?;
        self.next = next % self.stack;
        Ok(())
    }

    /// Sets the inner state and restarts the history from its observation, as a reset.
    fn set_state(&mut self, state: &[f64], obs: &mut [f32]) -> Result<()> {
        check_obs_len(&self.inner.spec().id, obs, self.stack * self.frame_dim)?;
        let d = self.frame_dim;
        self.inner.set_state(state, &mut self.frames[..d])?;
        self.restart(obs);
        Ok(())
    }

    fn boxed_clone(&self) -> Option<Box<dyn Env>> {
        let inner = self.inner.boxed_clone()?;
        Some(Box::new(FrameStack {
            inner,
            observation_space: self.observation_space.clone(),
            stack: self.stack,
            frame_dim: self.frame_dim,
            padding: self.padding,
            frames: self.frames.clone(),
            next: self.next,
        }))
    }
}

/// Gymnasium's `flatten_space`: Box → flat Box; Discrete/MultiDiscrete → one-hot Box in
/// `[0, 1]`; MultiBinary → Box in `[0, 1]`.
fn flatten_space(space: &Space) -> Space {
    match space {
        Space::Box(b) => Space::Box(BoxSpace::new(b.low.clone(), b.high.clone())),
        Space::Discrete(_) | Space::MultiDiscrete(_) | Space::MultiBinary(_) => {
            Space::Box(BoxSpace::uniform(0.0, 1.0, &[space.one_hot_dim()]))
        }
    }
}

/// Makes the observation space a flat Box, as Gymnasium's `FlattenObservation`: Box
/// observations keep their values with shape `[dim]`, Discrete and MultiDiscrete ones
/// become one-hot vectors, MultiBinary ones become 0/1 vectors.
#[derive(Clone, Debug)]
pub struct FlattenObservation<E> {
    inner: E,
    observation_space: Space,
    /// Inner observation, used when the encoding changes the dimension.
    scratch: Vec<f32>,
}

impl<E: Env> FlattenObservation<E> {
    /// Wraps `env`.
    pub fn new(env: E) -> Self {
        let observation_space = flatten_space(env.observation_space());
        let scratch = vec![0.0; env.observation_space().flat_dim()];
        Self { inner: env, observation_space, scratch }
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

    fn encodes(&self) -> bool {
        matches!(self.inner.observation_space(), Space::Discrete(_) | Space::MultiDiscrete(_))
    }

    fn encode(&self, obs: &mut [f32]) -> Result<()> {
        write_one_hot(&self.inner.spec().id, self.inner.observation_space(), &self.scratch, obs)
    }
}

impl<E: Env> Env for FlattenObservation<E> {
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
        check_obs_len(&self.inner.spec().id, obs, self.observation_space.flat_dim())?;
        if !self.encodes() {
            return self.inner.reset_into(seed, obs);
        }
        self.inner.reset_into(seed, &mut self.scratch)?;
        self.encode(obs)
    }

    fn step_into(&mut self, action: &Action, obs: &mut [f32]) -> Result<StepOutcome> {
        check_obs_len(&self.inner.spec().id, obs, self.observation_space.flat_dim())?;
        if !self.encodes() {
            return self.inner.step_into(action, obs);
        }
        let outcome = self.inner.step_into(action, &mut self.scratch)?;
        self.encode(obs)?;
        Ok(outcome)
    }

    fn set_state(&mut self, state: &[f64], obs: &mut [f32]) -> Result<()> {
        check_obs_len(&self.inner.spec().id, obs, self.observation_space.flat_dim())?;
        if !self.encodes() {
            return self.inner.set_state(state, obs);
        }
        self.inner.set_state(state, &mut self.scratch)?;
        self.encode(obs)
    }

    fn boxed_clone(&self) -> Option<Box<dyn Env>> {
        let inner = self.inner.boxed_clone()?;
        Some(Box::new(FlattenObservation {
            inner,
            observation_space: self.observation_space.clone(),
            scratch: self.scratch.clone(),
        }))
    }
}

/// Encodes Discrete observations as one-hot vectors (MultiDiscrete ones as concatenated
/// one-hot vectors); the observation space becomes `Box(0, 1, [n])`.
#[derive(Clone, Debug)]
pub struct OneHot<E> {
    inner: E,
    observation_space: Space,
    scratch: Vec<f32>,
}

impl<E: Env> OneHot<E> {
    /// Wraps `env`; errors unless its observation space is Discrete or MultiDiscrete.
    pub fn new(env: E) -> Result<Self> {
        if !matches!(env.observation_space(), Space::Discrete(_) | Space::MultiDiscrete(_)) {
            return Err(CoreError::InvalidArgument(format!(
                "{}: OneHot needs a Discrete or MultiDiscrete observation space, got {}",
                env.spec().id,
                env.observation_space()
            )));
        }
        let observation_space = flatten_space(env.observation_space());
        let scratch = vec![0.0; env.observation_space().flat_dim()];
        Ok(Self { inner: env, observation_space, scratch })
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

    fn encode(&self, obs: &mut [f32]) -> Result<()> {
        write_one_hot(&self.inner.spec().id, self.inner.observation_space(), &self.scratch, obs)
    }
}

impl<E: Env> Env for OneHot<E> {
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
        check_obs_len(&self.inner.spec().id, obs, self.observation_space.flat_dim())?;
        self.inner.reset_into(seed, &mut self.scratch)?;
        self.encode(obs)
    }

    fn step_into(&mut self, action: &Action, obs: &mut [f32]) -> Result<StepOutcome> {
        check_obs_len(&self.inner.spec().id, obs, self.observation_space.flat_dim())?;
        let outcome = self.inner.step_into(action, &mut self.scratch)?;
        self.encode(obs)?;
        Ok(outcome)
    }

    fn set_state(&mut self, state: &[f64], obs: &mut [f32]) -> Result<()> {
        check_obs_len(&self.inner.spec().id, obs, self.observation_space.flat_dim())?;
        self.inner.set_state(state, &mut self.scratch)?;
        self.encode(obs)
    }

    fn boxed_clone(&self) -> Option<Box<dyn Env>> {
        let inner = self.inner.boxed_clone()?;
        Some(Box::new(OneHot {
            inner,
            observation_space: self.observation_space.clone(),
            scratch: self.scratch.clone(),
        }))
    }
}
