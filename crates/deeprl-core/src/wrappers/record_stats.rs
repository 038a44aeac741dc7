//! [`RecordEpisodeStatistics`]: episode returns and lengths.

use std::collections::VecDeque;

use serde::{Deserialize, Serialize};

use crate::env::{Action, Env, StepOutcome};
use crate::error::Result;
use crate::snapshot::{SnapshotReader, SnapshotWriter};
use crate::wrappers::forward_env;

/// Return and length of one finished episode.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeStats {
    /// Undiscounted sum of the rewards the wrapped environment returned.
    pub episode_return: f64,
    /// Number of steps.
    pub length: usize,
}

/// Records the undiscounted return and the length of each episode, as Gymnasium's
/// `RecordEpisodeStatistics`: [`Env::last_episode`] reports the last finished one and
/// [`recent`](Self::recent) a bounded history (default 100, Gymnasium's `buffer_length`).
///
/// Wrap it *inside* reward-changing wrappers (e.g. `NormalizeReward`) to log raw returns,
/// and *outside* `TimeLimit` so truncations end the recorded episode.
#[derive(Clone, Debug)]
pub struct RecordEpisodeStatistics<E> {
    inner: E,
    episode_return: f64,
    episode_length: usize,
    last: Option<EpisodeStats>,
    history: VecDeque<EpisodeStats>,
    capacity: usize,
    episode_count: usize,
}

impl<E: Env> RecordEpisodeStatistics<E> {
    /// Default length of the history of recent episodes (Gymnasium's `buffer_length`).
    pub const DEFAULT_HISTORY: usize = 100;

    /// Wraps `env`, keeping the last [`DEFAULT_HISTORY`](Self::DEFAULT_HISTORY) episodes.
    pub fn new(env: E) -> Self {
        Self::with_history(env, Self::DEFAULT_HISTORY)
    }

    /// Wraps `env`, keeping the last `capacity` episodes (0 keeps none; `last_episode`
    /// still works).
    pub fn with_history(env: E, capacity: usize) -> Self {
        Self {
            inner: env,
            episode_return: 0.0,
            episode_length: 0,
            last: None,
            history: VecDeque::with_capacity(capacity),
            capacity,
            episode_count: 0,
        }
    }

    /// The most recent finished episodes, oldest first.
    pub fn recent(&self) -> impl ExactSizeIterator<Item = &EpisodeStats> + '_ {
        self.history.iter()
    }

    /// Statistics of the last finished episode.
    pub fn last(&self) -> Option<EpisodeStats> {
        self.last
    }

    /// Number of episodes finished since the wrapper was made.
    pub fn episode_count(&self) -> usize {
        self.episode_count
    }

    /// Return accumulated so far in the running episode.
    pub fn current_return(&self) -> f64 {
        self.episode_return
    }

    /// Steps taken so far in the running episode.
    pub fn current_length(&self) -> usize {
        self.episode_length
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

impl<E: Env> Env for RecordEpisodeStatistics<E> {
    forward_env!(
        spec,
        observation_space,
        action_space,
        render,
        state,
        set_state,
        elapsed_steps,
        mdp,
        tabular_state,
        parameters
    );

    fn reset_into(&mut self, seed: Option<u64>, obs: &mut [f32]) -> Result<()> {
        self.inner.reset_into(seed, obs)?;
        self.episode_return = 0.0;
        self.episode_length = 0;
        Ok(())
    }

    fn step_into(&mut self, action: &Action, obs: &mut [f32]) -> Result<StepOutcome> {
        let outcome = self.inner.step_into(action, obs)?;
        self.episode_return += outcome.reward;
        self.episode_length += 1;
        if outcome.done() {
            let stats = EpisodeStats { episode_return: self.episode_return, length: self.episode_length };
            self.last = Some(stats);
            self.episode_count += 1;
            if self.capacity > 0 {
                if self.history.len() == self.capacity {
                    self.history.pop_front();
                }
                self.history.push_back(stats);
            }
            self.episode_return = 0.0;
            self.episode_length = 0;
        }
        Ok(outcome)
    }

    fn last_episode(&self) -> Option<(f64, usize)> {
        self.last.map(|s| (s.episode_return, s.length))
    }

    fn save_snapshot(&self, out: &mut SnapshotWriter) -> Result<()> {
        self.inner.save_snapshot(out)?;
        out.section("RecordEpisodeStatistics");
        out.f64(self.episode_return);
        out.usize(self.episode_length);
        out.usize(self.episode_count);
        // The last episode first (if any), then the history, oldest first.
        let episodes: Vec<EpisodeStats> = self.last.iter().chain(&self.history).copied().collect();
        out.bool(self.last.is_some());
        out.f64s(&episodes.iter().map(|e| e.episode_return).collect::<Vec<_>>());
        out.usizes(&episodes.iter().map(|e| e.length).collect::<Vec<_>>());
        Ok(())
    }

    fn load_snapshot(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        self.inner.load_snapshot(input)?;
        input.section("RecordEpisodeStatistics")?;
        self.episode_return = input.f64()?;
        self.episode_length = input.usize()?;
        self.episode_count = input.usize()?;
        let has_last = input.bool()?;
        let returns = input.f64s()?;
        let lengths = input.usizes()?;
        input.check_len(lengths.len(), returns.len(), "recorded episode lengths")?;
        let mut episodes =
            returns.into_iter().zip(lengths).map(|(episode_return, length)| EpisodeStats { episode_return, length });
        self.last = if has_last { episodes.next() } else { None };
        self.history = episodes.collect();
        while self.history.len() > self.capacity {
            self.history.pop_front();
        }
        Ok(())
    }

    fn boxed_clone(&self) -> Option<Box<dyn Env>> {
        let inner = self.inner.boxed_clone()?;
        Some(Box::new(RecordEpisodeStatistics {
            inner,
            episode_return: self.episode_return,
            episode_length: self.episode_length,
            last: self.last,
            history: self.history.clone(),
            capacity: self.capacity,
            episode_count: self.episode_count,
        }))
    }
}
