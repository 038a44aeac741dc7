//! Replay buffers (notes §7.1): a uniform ring buffer, an n-step buffer (§7.4), a
//! prioritized buffer (Schaul et al., 2016) over a sum-tree, and a prioritized buffer of
//! fixed-length sequences (R2D2's replay).
//!
//! Storage is preallocated and columnar: observations, next observations, actions
//! (the flat f32 encoding of [`crate::Action`], a discrete action as its index), rewards
//! and the `terminated`/`truncated` flags each live in one contiguous array. Both `obs`
//! and `next_obs` are stored: with auto-resetting vector environments the next row's
//! observation is a reset observation, not the successor, so `next_obs` cannot be derived.
//!
//! Sampling writes into a reusable [`Batch`]; once its vectors have grown to the batch
//! size, sampling allocates nothing. Every random choice draws from the caller's RNG.

mod nstep;
mod priorities;
mod prioritized;
mod sequence;
mod sum_tree;
mod uniform;

pub use nstep::{NStepConfig, NStepReplayBuffer};
pub use priorities::PrioritizedConfig;
pub use prioritized::PrioritizedReplayBuffer;
pub use sequence::SequenceReplayBuffer;
pub use sum_tree::{MinTree, SumTree};
pub use uniform::ReplayBuffer;

/// One transition, borrowed from the caller.
///
/// `next_obs` must be the real successor of `obs`: when a vector environment auto-resets
/// after `terminated` or `truncated`, pass the episode's final observation, not the reset one.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Transition<'a> {
    /// Observation the action was taken in (`obs_dim` values).
    pub obs: &'a [f32],
    /// Flat action encoding (`action_dim` values).
    pub action: &'a [f32],
    /// Reward of the transition.
    pub reward: f32,
    /// Observation after the action (`obs_dim` values).
    pub next_obs: &'a [f32],
    /// `next_obs` is terminal: do not bootstrap from it.
    pub terminated: bool,
    /// The episode was cut after this step (time limit); `next_obs` is still a valid state.
    pub truncated: bool,
}

/// One transition per environment of a vector-environment step, each field row-major
/// `[num_envs][dim]`; the number of rows is `rewards.len()`. The same rule about
/// `next_obs` as for [`Transition`] applies to each row.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TransitionBatch<'a> {
    /// Observations, `[rows][obs_dim]`.
    pub obs: &'a [f32],
    /// Flat actions, `[rows][action_dim]`.
    pub actions: &'a [f32],
    /// Rewards, `[rows]`.
    pub rewards: &'a [f32],
    /// Real successor observations, `[rows][obs_dim]`.
    pub next_obs: &'a [f32],
    /// Terminated flags, `[rows]`.
    pub terminated: &'a [bool],
    /// Truncated flags, `[rows]`.
    pub truncated: &'a [bool],
}

impl<'a> TransitionBatch<'a> {
    /// Number of rows (transitions).
    pub fn rows(&self) -> usize {
        self.rewards.len()
    }

    /// Row `row` as a [`Transition`] (the caller checked the shapes).
    pub(crate) fn row(&self, row: usize, obs_dim: usize, action_dim: usize) -> Transition<'a> {
        Transition {
            obs: &self.obs[row * obs_dim..(row + 1) * obs_dim],
            action: &self.actions[row * action_dim..(row + 1) * action_dim],
            reward: self.rewards[row],
            next_obs: &self.next_obs[row * obs_dim..(row + 1) * obs_dim],
            terminated: self.terminated[row],
            truncated: self.truncated[row],
        }
    }
}

/// A sampled mini-batch in contiguous arrays, reusable across calls.
///
/// Flags are stored as `0.0`/`1.0` so that targets such as
/// `r + discount · (1 − terminated) · V(next_obs)` are plain array arithmetic.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Batch {
    /// Values per observation row.
    pub obs_dim: usize,
    /// Values per action row.
    pub action_dim: usize,
    /// Observations, `[batch][obs_dim]`.
    pub obs: Vec<f32>,
    /// Flat actions, `[batch][action_dim]`.
    pub actions: Vec<f32>,
    /// Rewards, `[batch]` (the discounted n-step sum for n-step buffers).
    pub rewards: Vec<f32>,
    /// Successor observations, `[batch][obs_dim]` (`n` steps later for n-step buffers).
    pub next_obs: Vec<f32>,
    /// `1.0` where `next_obs` is terminal, `[batch]`.
    pub terminated: Vec<f32>,
    /// `1.0` where the episode was truncated at `next_obs`, `[batch]`.
    pub truncated: Vec<f32>,
    /// Discount `γ^k` to apply to the value of `next_obs`, where `k` is the number of steps
    /// actually summed, `[batch]`. Filled by n-step buffers (including prioritized ones with
    /// n-step accumulation); empty for one-step buffers, where the caller applies its own γ.
    pub discounts: Vec<f32>,
    /// Importance-sampling weights, `[batch]`: all `1.0` for uniform sampling.
    pub weights: Vec<f32>,
    /// Storage slots the rows came from (for [`PrioritizedReplayBuffer::update_priorities`]).
    pub indices: Vec<usize>,
}

impl Batch {
    /// An empty batch; its vectors grow on first use and are then reused.
    pub fn new() -> Self {
        Self::default()
    }

    /// Number of transitions in the batch.
    pub fn len(&self) -> usize {
        self.rewards.len()
    }

    /// Whether the batch holds no transitions.
    pub fn is_empty(&self) -> bool {
        self.rewards.is_empty()
    }

    /// Appends the rows of `other` (same widths) after these: a minibatch drawn from two sources.
    pub fn extend_from(&mut self, other: &Batch) {
        self.obs.extend_from_slice(&other.obs);
        self.actions.extend_from_slice(&other.actions);
        self.rewards.extend_from_slice(&other.rewards);
        self.next_obs.extend_from_slice(&other.next_obs);
        self.terminated.extend_from_slice(&other.terminated);
        self.truncated.extend_from_slice(&other.truncated);
        self.discounts.extend_from_slice(&other.discounts);
        self.weights.extend_from_slice(&other.weights);
        self.indices.extend_from_slice(&other.indices);
    }

    /// Clears every column and reserves room for `batch_size` rows.
    pub(crate) fn reset(&mut self, obs_dim: usize, action_dim: usize, batch_size: usize) {
        self.obs_dim = obs_dim;
        self.action_dim = action_dim;
        for column in [&mut self.obs, &mut self.next_obs] {
            column.clear();
            column.reserve(batch_size * obs_dim);
        }
        self.actions.clear();
        self.actions.reserve(batch_size * action_dim);
        for column in
            [&mut self.rewards, &mut self.terminated, &mut self.truncated, &mut self.discounts, &mut self.weights]
        {
            column.clear();
            column.reserve(batch_size);
        }
        self.indices.clear();
        self.indices.reserve(batch_size);
    }
}
