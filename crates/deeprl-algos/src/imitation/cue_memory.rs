//! A memory task with a non-Markovian expert (notes §2.3.1): the first observation shows a cue,
//! later observations hide it, and the action that pays at the end depends on the cue.
//!
//! - Observation `[cue, query, distractor]` (Box in [−1, 1]³): `cue` is ±1 on the first step
//!   and 0 afterwards, `query` is 1 on the last step, `distractor` is uniform noise.
//! - Action `Discrete(2)`: 0 for "the cue was −1", 1 for "the cue was +1".
//! - Reward 1 on the last step if the action names the cue, else 0; the episode terminates after
//!   `length` steps. The return is the success indicator.
//!
//! The expert ([`CueMemoryExpert`]) remembers the cue and names it at every step. A Markovian
//! policy sees the same last observation for both cues and scores 50% on average; a policy with
//! memory of the episode (a GRU, or frames stacked over the whole episode) can score 100%.

use deeprl_core::seeding::{DeepRng, rng_from_seed};
use deeprl_core::{Action, BoxSpace, CoreError, Env, EnvSpec, Space, StepOutcome};
use rand::RngExt;

use crate::common::expert::ExpertPolicy;
use crate::harness::{HarnessError, Result};

/// Environment id of [`CueMemory`].
pub const CUE_MEMORY_ID: &str = "CueMemory-v0";

/// The cue-memory task (see the module docs).
#[derive(Clone, Debug)]
pub struct CueMemory {
    spec: EnvSpec,
    observation_space: Space,
    action_space: Space,
    length: usize,
    t: usize,
    cue: f32,
    ready: bool,
    rng: DeepRng,
}

impl Default for CueMemory {
    fn default() -> Self {
        Self::new()
    }
}

impl CueMemory {
    /// Episodes of 8 steps.
    pub fn new() -> Self {
        let mut spec = EnvSpec::new(CUE_MEMORY_ID);
        spec.max_episode_steps = Some(8);
        spec.reward_threshold = Some(1.0);
        Self {
            spec,
            observation_space: Space::Box(BoxSpace::uniform(-1.0, 1.0, &[3])),
            action_space: Space::Discrete(2),
            length: 8,
            t: 0,
            cue: 1.0,
            ready: false,
            rng: rng_from_seed(0),
        }
    }

    /// Episodes of `length` steps (at least 2: one showing the cue, one asking for it).
    pub fn with_length(mut self, length: usize) -> Result<Self> {
        if length < 2 {
            return Err(HarnessError::InvalidArgument(format!("CueMemory: length {length} must be at least 2")));
        }
        self.length = length;
        self.spec.max_episode_steps = Some(length);
        Ok(self)
    }

    /// Steps per episode.
    pub fn length(&self) -> usize {
        self.length
    }

    fn write_obs(&mut self, obs: &mut [f32]) {
        obs[0] = if self.t == 0 { self.cue } else { 0.0 };
        obs[1] = if self.t + 1 == self.length { 1.0 } else { 0.0 };
        obs[2] = self.rng.random_range(-1.0f32..=1.0);
    }

    fn check_obs(&self, obs: &[f32]) -> deeprl_core::Result<()> {
        if obs.len() != 3 {
            return Err(CoreError::Shape(format!(
                "{CUE_MEMORY_ID}: observation buffer of {} values, expected 3",
                obs.len()
            )));
        }
        Ok(())
    }
}

impl Env for CueMemory {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn observation_space(&self) -> &Space {
        &self.observation_space
    }

    fn action_space(&self) -> &Space {
        &self.action_space
    }

    fn reset_into(&mut self, seed: Option<u64>, obs: &mut [f32]) -> deeprl_core::Result<()> {
        self.check_obs(obs)?;
        if let Some(seed) = seed {
            self.rng = rng_from_seed(seed);
        }
        self.cue = if self.rng.random::<bool>() { 1.0 } else { -1.0 };
        self.t = 0;
        self.ready = true;
        self.write_obs(obs);
        Ok(())
    }

    fn step_into(&mut self, action: &Action, obs: &mut [f32]) -> deeprl_core::Result<StepOutcome> {
        self.check_obs(obs)?;
        deeprl_core::env::check_action(CUE_MEMORY_ID, &self.action_space, action)?;
        if !self.ready {
            return Err(CoreError::NeedsReset {
                env: CUE_MEMORY_ID.into(),
                reason: "step called before reset or after the episode ended".into(),
            });
        }
        let last = self.t + 1 == self.length;
        let named = if matches!(action, Action::Discrete(1)) { 1.0 } else { -1.0 };
        let reward = if last && named == self.cue { 1.0 } else { 0.0 };
        self.t += 1;
        self.ready = !last;
        if last {
            obs.fill(0.0);
        } else {
            self.write_obs(obs);
        }
        Ok(StepOutcome { reward, terminated: last, truncated: false })
    }

    fn state(&self) -> Option<Vec<f64>> {
        Some(vec![f64::from(self.cue), self.t as f64])
    }

    fn boxed_clone(&self) -> Option<Box<dyn Env>> {
        Some(Box::new(self.clone()))
    }
}

/// The cue-memory expert: remembers the cue of the episode's first observation and names it at
/// every step (a non-Markovian policy: its action depends on an observation it no longer sees).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct CueMemoryExpert {
    cue: f32,
}

impl ExpertPolicy for CueMemoryExpert {
    fn label(&mut self, obs: &[f32]) -> Result<Action> {
        if obs.len() != 3 {
            return Err(HarnessError::InvalidArgument(format!(
                "CueMemoryExpert: expected a 3-value observation, got {}",
                obs.len()
            )));
        }
        if obs[0] != 0.0 {
            self.cue = obs[0];
        }
        Ok(Action::Discrete(usize::from(self.cue > 0.0)))
    }
}
