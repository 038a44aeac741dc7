//! The [`Env`] trait: Gymnasium's `reset`/`step` semantics in Rust.
//!
//! `terminated` means the MDP reached a terminal state (do not bootstrap from it);
//! `truncated` means something outside the MDP, usually a time limit, cut the episode
//! (bootstrap from the real final observation).
//!
//! The hot path is allocation-free: [`Env::reset_into`] and [`Env::step_into`] write the
//! observation into a caller's slice. [`Env::reset`] and [`Env::step`] are conveniences
//! that allocate.

use std::fmt;

use serde::{Deserialize, Serialize};

pub use crate::action::Action;
use crate::error::{CoreError, Result};
use crate::render::RgbFrame;
use crate::snapshot::{SnapshotReader, SnapshotWriter};
use crate::space::Space;
use crate::tabular::TabularMdp;

impl fmt::Display for Action {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Action::Discrete(a) => write!(f, "{a}"),
            Action::Continuous(v) => write!(f, "{v:?}"),
            Action::MultiDiscrete(v) => write!(f, "{v:?}"),
            Action::MultiBinary(v) => write!(f, "{v:?}"),
        }
    }
}

/// What `step` returns besides the observation.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct StepOutcome {
    /// Reward for the transition.
    pub reward: f64,
    /// The MDP reached a terminal state.
    pub terminated: bool,
    /// The episode was cut short (time limit); the observation is still a valid state.
    pub truncated: bool,
}

impl StepOutcome {
    /// Whether the episode ended, for either reason.
    pub fn done(&self) -> bool {
        self.terminated || self.truncated
    }
}

/// One step's result with an owned observation (see [`Env::step`]).
#[derive(Clone, Debug, PartialEq)]
pub struct Step {
    /// Observation after the step.
    pub obs: Vec<f32>,
    /// Reward for the transition.
    pub reward: f64,
    /// The MDP reached a terminal state.
    pub terminated: bool,
    /// The episode was cut short (time limit).
    pub truncated: bool,
}

/// Static facts about an environment, as Gymnasium's `EnvSpec`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EnvSpec {
    /// Registered id, e.g. `CartPole-v1`.
    pub id: String,
    /// Time limit applied by the registry (`TimeLimit` wrapper), if any.
    pub max_episode_steps: Option<usize>,
    /// Return at which the task counts as solved, if defined.
    pub reward_threshold: Option<f64>,
}

impl EnvSpec {
    /// A spec with the given id and no time limit or threshold.
    pub fn new(id: impl Into<String>) -> Self {
        Self { id: id.into(), max_episode_steps: None, reward_threshold: None }
    }
}

/// A reinforcement-learning environment with Gymnasium semantics.
///
/// Implementors write [`reset_into`](Env::reset_into) and [`step_into`](Env::step_into);
/// everything else has defaults. The trait is object-safe: `Box<dyn Env>` works, so an
/// environment implemented outside Rust can stand behind it.
///
/// A `step` with an action the action space cannot hold (wrong kind or length, an index
/// out of range, a NaN or infinite value) returns [`CoreError::InvalidAction`]; use
/// [`check_action`] to produce it.
pub trait Env: Send {
    /// Static facts: id, time limit, reward threshold.
    fn spec(&self) -> &EnvSpec;

    /// The space observations live in.
    fn observation_space(&self) -> &Space;

    /// The space actions live in.
    fn action_space(&self) -> &Space;

    /// Starts a new episode and writes the first observation into `obs`
    /// (`observation_space().flat_dim()` values). `Some(seed)` reseeds the environment's
    /// random generator first, as Gymnasium's `reset(seed=...)`.
    fn reset_into(&mut self, seed: Option<u64>, obs: &mut [f32]) -> Result<()>;

    /// Applies `action` and writes the next observation into `obs`.
    fn step_into(&mut self, action: &Action, obs: &mut [f32]) -> Result<StepOutcome>;

    /// Applies a continuous action given in f64, as recordings from Python hold them.
    ///
    /// The default rounds to f32 and calls [`step_into`](Env::step_into). Environments whose
    /// dynamics amplify that rounding (Pendulum near upright) override it so a golden replay
    /// can apply the recorded values exactly; wrappers that count steps forward it.
    fn step_f64_into(&mut self, action: &[f64], obs: &mut [f32]) -> Result<StepOutcome> {
        let action = Action::Continuous(action.iter().map(|v| *v as f32).collect());
        self.step_into(&action, obs)
    }

    /// Starts a new episode and returns the first observation.
    fn reset(&mut self, seed: Option<u64>) -> Result<Vec<f32>> {
        let mut obs = vec![0.0; self.observation_space().flat_dim()];
        self.reset_into(seed, &mut obs)?;
        Ok(obs)
    }

    /// Applies `action` and returns the observation, reward and episode flags.
    fn step(&mut self, action: &Action) -> Result<Step> {
        let mut obs = vec![0.0; self.observation_space().flat_dim()];
        let o = self.step_into(action, &mut obs)?;
        Ok(Step { obs, reward: o.reward, terminated: o.terminated, truncated: o.truncated })
    }

    /// An RGB picture of the current state, if the environment can draw itself.
    fn render(&self) -> Option<RgbFrame> {
        None
    }

    /// The physical state (e.g. CartPole's `[x, ẋ, θ, θ̇]`), where that makes sense.
    fn state(&self) -> Option<Vec<f64>> {
        None
    }

    /// Puts the environment into a physical state (as returned by [`state`](Env::state))
    /// and writes the corresponding observation into `obs`.
    fn set_state(&mut self, _state: &[f64], _obs: &mut [f32]) -> Result<()> {
        Err(CoreError::Unsupported { env: self.spec().id.clone(), what: "setting the state".into() })
    }

    /// Writes everything that decides this environment's future (physical state, episode
    /// counters, random generator, running statistics) so that
    /// [`load_snapshot`](Env::load_snapshot) continues it bit for bit; used for exact resume.
    /// Wrappers write the inner environment's state, then their own.
    fn save_snapshot(&self, _out: &mut SnapshotWriter) -> Result<()> {
        Err(CoreError::Unsupported { env: self.spec().id.clone(), what: "saving its state for an exact resume".into() })
    }

    /// Restores what [`save_snapshot`](Env::save_snapshot) wrote.
    fn load_snapshot(&mut self, _input: &mut SnapshotReader<'_>) -> Result<()> {
        Err(CoreError::Unsupported {
            env: self.spec().id.clone(),
            what: "restoring its state for an exact resume".into(),
        })
    }

    /// The physical parameters domain randomisation may vary (notes §15.1c), with their current
    /// values: CartPole's `length` and `masspole`, Pendulum's `m`, ... Empty where there are none.
    fn parameters(&self) -> Vec<(&'static str, f64)> {
        Vec::new()
    }

    /// Sets the physical parameter `name` (one of [`parameters`](Env::parameters)); it takes
    /// effect from the next step. Errors name the valid parameters and the valid values.
    fn set_parameter(&mut self, name: &str, _value: f64) -> Result<()> {
        Err(CoreError::Unsupported { env: self.spec().id.clone(), what: format!("the physical parameter `{name}`") })
    }

    /// A boxed copy of the environment (simulator state included), if it can be copied.
    /// Built-in environments all can; planners use this to look ahead.
    fn boxed_clone(&self) -> Option<Box<dyn Env>> {
        None
    }

    /// Number of elapsed steps in the current episode, where a wrapper tracks it.
    fn elapsed_steps(&self) -> Option<usize> {
        None
    }

    /// Statistics of the last finished episode, where `RecordEpisodeStatistics` wraps
    /// the environment: `(return, length)`.
    fn last_episode(&self) -> Option<(f64, usize)> {
        None
    }

    /// The explicit MDP (transition table), for tabular environments.
    fn mdp(&self) -> Option<&TabularMdp> {
        None
    }

    /// The current discrete state index, for tabular environments.
    fn tabular_state(&self) -> Option<usize> {
        None
    }
}

impl Env for Box<dyn Env> {
    fn spec(&self) -> &EnvSpec {
        (**self).spec()
    }
    fn observation_space(&self) -> &Space {
        (**self).observation_space()
    }
    fn action_space(&self) -> &Space {
        (**self).action_space()
    }
    fn reset_into(&mut self, seed: Option<u64>, obs: &mut [f32]) -> Result<()> {
        (**self).reset_into(seed, obs)
    }
    fn step_into(&mut self, action: &Action, obs: &mut [f32]) -> Result<StepOutcome> {
        (**self).step_into(action, obs)
    }
    fn step_f64_into(&mut self, action: &[f64], obs: &mut [f32]) -> Result<StepOutcome> {
        (**self).step_f64_into(action, obs)
    }
    fn render(&self) -> Option<RgbFrame> {
        (**self).render()
    }
    fn state(&self) -> Option<Vec<f64>> {
        (**self).state()
    }
    fn set_state(&mut self, state: &[f64], obs: &mut [f32]) -> Result<()> {
        (**self).set_state(state, obs)
    }
    fn save_snapshot(&self, out: &mut SnapshotWriter) -> Result<()> {
        (**self).save_snapshot(out)
    }
    fn load_snapshot(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        (**self).load_snapshot(input)
    }
    fn parameters(&self) -> Vec<(&'static str, f64)> {
        (**self).parameters()
    }
    fn set_parameter(&mut self, name: &str, value: f64) -> Result<()> {
        (**self).set_parameter(name, value)
    }
    fn boxed_clone(&self) -> Option<Box<dyn Env>> {
        (**self).boxed_clone()
    }
    fn elapsed_steps(&self) -> Option<usize> {
        (**self).elapsed_steps()
    }
    fn last_episode(&self) -> Option<(f64, usize)> {
        (**self).last_episode()
    }
    fn mdp(&self) -> Option<&TabularMdp> {
        (**self).mdp()
    }
    fn tabular_state(&self) -> Option<usize> {
        (**self).tabular_state()
    }
}

/// Checks `action` against `space`, producing the error `step` must return for an
/// action the space cannot hold.
pub fn check_action(env_id: &str, space: &Space, action: &Action) -> Result<()> {
    space.check(action).map_err(|reason| CoreError::InvalidAction {
        env: env_id.to_string(),
        space: space.to_string(),
        action: action.to_string(),
        reason,
    })
}

/// Checks that a state slice has the expected length and finite values.
pub fn check_state(env_id: &str, state: &[f64], expected_len: usize) -> Result<()> {
    if state.len() != expected_len {
        return Err(CoreError::InvalidState {
            env: env_id.to_string(),
            reason: format!("expected {expected_len} values, got {}", state.len()),
        });
    }
    if let Some(i) = state.iter().position(|v| !v.is_finite()) {
        return Err(CoreError::InvalidState {
            env: env_id.to_string(),
            reason: format!("value {} at index {i} is not finite", state[i]),
        });
    }
    Ok(())
}

/// Checks a [`Env::set_parameter`] request against the environment's `parameters` (their names)
/// and the rule that physical constants are finite and positive.
pub fn check_parameter(env_id: &str, parameters: &[(&'static str, f64)], name: &str, value: f64) -> Result<()> {
    if !parameters.iter().any(|(n, _)| *n == name) {
        let names: Vec<&str> = parameters.iter().map(|(n, _)| *n).collect();
        return Err(CoreError::InvalidArgument(format!(
            "{env_id} has no physical parameter `{name}` (it has: {})",
            names.join(", ")
        )));
    }
    if !(value.is_finite() && value > 0.0) {
        return Err(CoreError::InvalidArgument(format!(
            "{env_id}: parameter `{name}` = {value}: physical constants must be finite and positive"
        )));
    }
    Ok(())
}
