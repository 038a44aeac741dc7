//! Vectorized environments: `n` copies of an environment stepped as one batch, with
//! auto-reset.
//!
//! [`VecEnv::step`] takes one action per environment and fills a [`VecBatch`]:
//! observations in one contiguous `num_envs × obs_dim` f32 array, rewards as f64 (exactly
//! what the environments returned; cast when copying into f32 training buffers),
//! `terminated`/`truncated` flags per environment.
//!
//! Auto-reset happens in the same step, as Gymnasium's `SAME_STEP` mode and SB3: when
//! environment `i` ends, row `i` of the observations is already the first observation of
//! its next episode, and the real last observation is kept in
//! [`VecBatch::final_obs`]`(i)`, so a truncated episode can be bootstrapped from it.
//! Finished episodes (return, length) are listed in [`VecBatch::episodes`] so training
//! loops can log them without a wrapper.
//!
//! [`SyncVecEnv`] steps in the calling thread without allocating; [`ThreadedVecEnv`] spreads
//! the environments over worker threads. Both give bit-identical results for the same seed.

mod sync;
mod threaded;

pub use sync::SyncVecEnv;
pub use threaded::ThreadedVecEnv;

use crate::env::{Action, EnvSpec};
use crate::error::{CoreError, Result};
use crate::snapshot::{SnapshotReader, SnapshotWriter};
use crate::space::Space;

/// One episode that ended during the last step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FinishedEpisode {
    /// Index of the environment in the vector.
    pub env_index: usize,
    /// Undiscounted sum of the rewards the vector env returned in the episode.
    pub episode_return: f64,
    /// Number of steps in the episode.
    pub length: usize,
    /// Whether it ended by termination (`false`: truncation).
    pub terminated: bool,
    /// What a `RecordEpisodeStatistics` inside the environment reported
    /// ([`Env::last_episode`](crate::env::Env::last_episode)) right after the episode
    /// ended: the raw return when rewards are normalised outside it.
    pub recorded: Option<(f64, usize)>,
}

/// The result of the last `reset` or `step` of a vector env, in contiguous arrays.
#[derive(Clone, Debug, PartialEq)]
pub struct VecBatch {
    num_envs: usize,
    obs_dim: usize,
    obs: Vec<f32>,
    rewards: Vec<f64>,
    terminated: Vec<bool>,
    truncated: Vec<bool>,
    final_obs: Vec<f32>,
    has_final: Vec<bool>,
    episodes: Vec<FinishedEpisode>,
}

impl VecBatch {
    /// An empty batch for `num_envs` environments with `obs_dim` observation values.
    pub(crate) fn new(num_envs: usize, obs_dim: usize) -> Self {
        Self {
            num_envs,
            obs_dim,
            obs: vec![0.0; num_envs * obs_dim],
            rewards: vec![0.0; num_envs],
            terminated: vec![false; num_envs],
            truncated: vec![false; num_envs],
            final_obs: vec![0.0; num_envs * obs_dim],
            has_final: vec![false; num_envs],
            episodes: Vec::with_capacity(num_envs),
        }
    }

    /// Number of environments.
    pub fn num_envs(&self) -> usize {
        self.num_envs
    }

    /// Number of f32 values in one observation.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    /// All observations, row `i` (`obs_dim` values) for environment `i`. A row of an
    /// environment that just ended holds the first observation of its next episode.
    pub fn obs(&self) -> &[f32] {
        &self.obs
    }

    /// The observation of environment `i`, if `i` is in range.
    pub fn obs_row(&self, i: usize) -> Option<&[f32]> {
        (i < self.num_envs).then(|| &self.obs[i * self.obs_dim..(i + 1) * self.obs_dim])
    }

    /// Rewards of the last step, one per environment (f64, as the environments returned them).
    pub fn rewards(&self) -> &[f64] {
        &self.rewards
    }

    /// Whether each environment reached a terminal state in the last step.
    pub fn terminated(&self) -> &[bool] {
        &self.terminated
    }

    /// Whether each environment was truncated in the last step.
    pub fn truncated(&self) -> &[bool] {
        &self.truncated
    }

    /// Whether environment `i` ended (either way) in the last step.
    pub fn done(&self, i: usize) -> bool {
        self.terminated.get(i).copied().unwrap_or(false) || self.truncated.get(i).copied().unwrap_or(false)
    }

    /// The real last observation of environment `i`'s episode, if it ended in the last
    /// step (its row in [`obs`](Self::obs) already belongs to the next episode).
    pub fn final_obs(&self, i: usize) -> Option<&[f32]> {
        (self.has_final.get(i).copied().unwrap_or(false))
            .then(|| &self.final_obs[i * self.obs_dim..(i + 1) * self.obs_dim])
    }

    /// Episodes that ended in the last step, in environment order.
    pub fn episodes(&self) -> &[FinishedEpisode] {
        &self.episodes
    }

    /// Clears the per-step arrays (rewards, flags, final observations, episodes).
    fn clear_step(&mut self) {
        self.rewards.fill(0.0);
        self.terminated.fill(false);
        self.truncated.fill(false);
        self.has_final.fill(false);
        self.episodes.clear();
    }

    /// Copies `part` (the batch of environments `offset..offset + part.num_envs`) in.
    fn copy_part(&mut self, offset: usize, part: &VecBatch) {
        let (d, n) = (self.obs_dim, part.num_envs);
        self.obs[offset * d..(offset + n) * d].copy_from_slice(&part.obs);
        self.final_obs[offset * d..(offset + n) * d].copy_from_slice(&part.final_obs);
        self.rewards[offset..offset + n].copy_from_slice(&part.rewards);
        self.terminated[offset..offset + n].copy_from_slice(&part.terminated);
        self.truncated[offset..offset + n].copy_from_slice(&part.truncated);
        self.has_final[offset..offset + n].copy_from_slice(&part.has_final);
        self.episodes.extend_from_slice(&part.episodes);
    }
}

/// A batch of environments stepped together, with same-step auto-reset.
pub trait VecEnv: Send {
    /// Number of environments.
    fn num_envs(&self) -> usize;

    /// Spec of the first environment.
    fn spec(&self) -> &EnvSpec;

    /// Observation space of one environment.
    fn observation_space(&self) -> &Space;

    /// Action space of one environment.
    fn action_space(&self) -> &Space;

    /// Number of f32 values in one observation.
    fn obs_dim(&self) -> usize {
        self.observation_space().flat_dim()
    }

    /// Resets every environment. `Some(seed)` seeds environment `i` with
    /// [`SeedSequence::new(seed).env_seed(i)`](crate::seeding::SeedSequence::env_seed);
    /// `None` continues each environment's own random stream.
    fn reset(&mut self, seed: Option<u64>) -> Result<&VecBatch>;

    /// Steps every environment with its action (`actions.len() == num_envs()`), resetting
    /// those whose episode ended. Invalid actions are rejected before any environment
    /// steps, with an error naming the environment index.
    fn step(&mut self, actions: &[Action]) -> Result<&VecBatch>;

    /// The result of the last `reset` or `step`.
    fn batch(&self) -> &VecBatch;

    /// Writes every environment's state, the current observations and the running episode
    /// counters, for an exact resume (see [`Env::save_snapshot`](crate::env::Env::save_snapshot)).
    fn save_snapshot(&self, out: &mut SnapshotWriter) -> Result<()>;

    /// Restores what [`save_snapshot`](VecEnv::save_snapshot) wrote; afterwards
    /// [`batch`](VecEnv::batch)'s observations are the saved ones and the vector steps on
    /// from them.
    fn load_snapshot(&mut self, input: &mut SnapshotReader<'_>) -> Result<()>;
}

impl VecEnv for Box<dyn VecEnv> {
    fn num_envs(&self) -> usize {
        (**self).num_envs()
    }
    fn spec(&self) -> &EnvSpec {
        (**self).spec()
    }
    fn observation_space(&self) -> &Space {
        (**self).observation_space()
    }
    fn action_space(&self) -> &Space {
        (**self).action_space()
    }
    fn obs_dim(&self) -> usize {
        (**self).obs_dim()
    }
    fn reset(&mut self, seed: Option<u64>) -> Result<&VecBatch> {
        (**self).reset(seed)
    }
    fn step(&mut self, actions: &[Action]) -> Result<&VecBatch> {
        (**self).step(actions)
    }
    fn batch(&self) -> &VecBatch {
        (**self).batch()
    }
    fn save_snapshot(&self, out: &mut SnapshotWriter) -> Result<()> {
        (**self).save_snapshot(out)
    }
    fn load_snapshot(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        (**self).load_snapshot(input)
    }
}

/// Fills `actions` (one per environment) from a flat `num_envs × space.flat_dim()` array
/// such as a policy's output, reusing the existing allocations.
pub fn actions_from_flat(space: &Space, flat: &[f32], actions: &mut Vec<Action>) -> Result<()> {
    let d = space.flat_dim();
    if d == 0 || !flat.len().is_multiple_of(d) {
        return Err(CoreError::Shape(format!(
            "{} action values do not split into actions of {d} for {space}",
            flat.len()
        )));
    }
    let n = flat.len() / d;
    actions.truncate(n);
    for (i, row) in flat.chunks_exact(d).enumerate() {
        let reused = match (space, actions.get_mut(i)) {
            (Space::Box(_), Some(Action::Continuous(v))) => {
                v.clear();
                v.extend_from_slice(row);
                true
            }
            _ => false,
        };
        if !reused {
            let action =
                space.action_from_flat(row).map_err(|reason| CoreError::Shape(format!("action {i}: {reason}")))?;
            if i < actions.len() {
                actions[i] = action;
            } else {
                actions.push(action);
            }
        }
    }
    Ok(())
}

/// Adds the environment index to an error coming from environment `index`.
pub(crate) fn tag_env_index(err: CoreError, index: usize) -> CoreError {
    let tag = |env: String| format!("{env} [env {index}]");
    match err {
        CoreError::InvalidAction { env, space, action, reason } => {
            CoreError::InvalidAction { env: tag(env), space, action, reason }
        }
        CoreError::InvalidState { env, reason } => CoreError::InvalidState { env: tag(env), reason },
        CoreError::NeedsReset { env, reason } => CoreError::NeedsReset { env: tag(env), reason },
        CoreError::Unsupported { env, what } => CoreError::Unsupported { env: tag(env), what },
        CoreError::Shape(s) => CoreError::Shape(format!("env {index}: {s}")),
        CoreError::InvalidArgument(s) => CoreError::InvalidArgument(format!("env {index}: {s}")),
        other => other,
    }
}

/// The most environments one vector env is built with: far past what a few cores step
/// usefully, and a typo of a few zeros would otherwise build environments until memory runs out.
pub const MAX_ENVS: usize = 65_536;

/// Checks a vector-env size before any environment is built: 1 to [`MAX_ENVS`].
pub fn check_num_envs(n: usize) -> Result<()> {
    if n == 0 || n > MAX_ENVS {
        return Err(CoreError::InvalidArgument(format!("n_envs {n}: a vector env takes 1 to {MAX_ENVS} environments")));
    }
    Ok(())
}
