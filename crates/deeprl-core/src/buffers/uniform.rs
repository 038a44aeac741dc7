//! The uniform ring buffer, also the storage under the n-step and prioritized buffers.

use std::mem::size_of;

use rand::{Rng, RngExt};

use super::{Batch, Transition, TransitionBatch};
use crate::error::{CoreError, Result};

/// A preallocated ring buffer of transitions with uniform sampling (notes §7.1).
///
/// Once full, each new transition overwrites the oldest. Indices (as in
/// [`Batch::indices`] and [`ReplayBuffer::get`]) are storage slots in `0..len()`, not ages.
#[derive(Clone, Debug)]
pub struct ReplayBuffer {
    capacity: usize,
    obs_dim: usize,
    action_dim: usize,
    obs: Vec<f32>,
    next_obs: Vec<f32>,
    actions: Vec<f32>,
    rewards: Vec<f32>,
    terminated: Vec<bool>,
    truncated: Vec<bool>,
    /// Per-transition bootstrap discount; empty unless the buffer stores n-step transitions.
    discounts: Vec<f32>,
    /// Slot the next transition goes to.
    next_slot: usize,
    len: usize,
}

impl ReplayBuffer {
    /// An empty buffer for `capacity` transitions with `obs_dim`-value observations and
    /// `action_dim`-value flat actions (1 for a discrete action). All memory is allocated here.
    pub fn new(capacity: usize, obs_dim: usize, action_dim: usize) -> Result<Self> {
        Self::allocate(capacity, obs_dim, action_dim, false)
    }

    /// As [`ReplayBuffer::new`], optionally with a per-transition discount column.
    pub(crate) fn allocate(capacity: usize, obs_dim: usize, action_dim: usize, with_discounts: bool) -> Result<Self> {
        for (what, value) in [("capacity", capacity), ("obs_dim", obs_dim), ("action_dim", action_dim)] {
            if value == 0 {
                return Err(CoreError::InvalidArgument(format!("replay buffer {what} must be at least 1")));
            }
        }
        let obs_len = capacity
            .checked_mul(obs_dim)
            .ok_or_else(|| CoreError::InvalidArgument(format!("replay buffer of {capacity} x {obs_dim} is too big")))?;
        let action_len = capacity.checked_mul(action_dim).ok_or_else(|| {
            CoreError::InvalidArgument(format!("replay buffer of {capacity} x {action_dim} actions is too big"))
        })?;
        Ok(Self {
            capacity,
            obs_dim,
            action_dim,
            obs: vec![0.0; obs_len],
            next_obs: vec![0.0; obs_len],
            actions: vec![0.0; action_len],
            rewards: vec![0.0; capacity],
            terminated: vec![false; capacity],
            truncated: vec![false; capacity],
            discounts: if with_discounts { vec![0.0; capacity] } else { Vec::new() },
            next_slot: 0,
            len: 0,
        })
    }

    /// Maximum number of transitions held.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Number of transitions held.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether the buffer holds no transitions.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Values per observation.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    /// Values per flat action.
    pub fn action_dim(&self) -> usize {
        self.action_dim
    }

    /// Whether transitions carry their own bootstrap discount (n-step storage).
    pub fn has_discounts(&self) -> bool {
        !self.discounts.is_empty()
    }

    /// The slot the next added transition will occupy.
    pub fn next_slot(&self) -> usize {
        self.next_slot
    }

    /// Bytes of transition storage allocated (all columns at full capacity).
    pub fn memory_bytes(&self) -> usize {
        (self.obs.capacity() + self.next_obs.capacity() + self.actions.capacity() + self.rewards.capacity())
            * size_of::<f32>()
            + (self.terminated.capacity() + self.truncated.capacity()) * size_of::<bool>()
            + self.discounts.capacity() * size_of::<f32>()
    }

    /// The raw size of `capacity` transitions: obs, next obs, action and reward as f32 plus
    /// one byte per flag (the lower bound any layout must pay).
    pub fn raw_bytes(capacity: usize, obs_dim: usize, action_dim: usize) -> usize {
        capacity * ((2 * obs_dim + action_dim + 1) * size_of::<f32>() + 2)
    }

    /// Drops every transition (the memory stays allocated).
    pub fn clear(&mut self) {
        self.len = 0;
        self.next_slot = 0;
    }

    /// The transition in storage slot `index`, if that slot is filled.
    pub fn get(&self, index: usize) -> Option<Transition<'_>> {
        if index >= self.len {
            return None;
        }
        let (o, a) = (index * self.obs_dim, index * self.action_dim);
        Some(Transition {
            obs: &self.obs[o..o + self.obs_dim],
            action: &self.actions[a..a + self.action_dim],
            reward: self.rewards[index],
            next_obs: &self.next_obs[o..o + self.obs_dim],
            terminated: self.terminated[index],
            truncated: self.truncated[index],
        })
    }

    /// The bootstrap discount stored with slot `index` (n-step storage only).
    pub fn discount(&self, index: usize) -> Option<f32> {
        if index < self.len { self.discounts.get(index).copied() } else { None }
    }

    /// Checks that a transition fits this buffer.
    pub(crate) fn check_transition(&self, t: &Transition<'_>) -> Result<()> {
        let checks = [("obs", t.obs.len(), self.obs_dim), ("next_obs", t.next_obs.len(), self.obs_dim)];
        for (what, got, expected) in checks.into_iter().chain([("action", t.action.len(), self.action_dim)]) {
            if got != expected {
                return Err(CoreError::Shape(format!(
                    "replay buffer transition {what}: expected {expected} values, got {got}"
                )));
            }
        }
        Ok(())
    }

    /// Checks that a batch of transitions fits this buffer.
    pub(crate) fn check_batch(&self, b: &TransitionBatch<'_>) -> Result<()> {
        let rows = b.rows();
        let checks = [
            ("obs", b.obs.len(), rows * self.obs_dim),
            ("next_obs", b.next_obs.len(), rows * self.obs_dim),
            ("actions", b.actions.len(), rows * self.action_dim),
            ("terminated", b.terminated.len(), rows),
            ("truncated", b.truncated.len(), rows),
        ];
        for (what, got, expected) in checks {
            if got != expected {
                return Err(CoreError::Shape(format!(
                    "replay buffer batch {what}: expected {expected} values for {rows} rows, got {got}"
                )));
            }
        }
        Ok(())
    }

    /// Writes a checked transition into the next slot and returns that slot.
    pub(crate) fn push(&mut self, t: &Transition<'_>, discount: f32) -> usize {
        let slot = self.next_slot;
        let (o, a) = (slot * self.obs_dim, slot * self.action_dim);
        self.obs[o..o + self.obs_dim].copy_from_slice(t.obs);
        self.next_obs[o..o + self.obs_dim].copy_from_slice(t.next_obs);
        self.actions[a..a + self.action_dim].copy_from_slice(t.action);
        self.rewards[slot] = t.reward;
        self.terminated[slot] = t.terminated;
        self.truncated[slot] = t.truncated;
        if let Some(d) = self.discounts.get_mut(slot) {
            *d = discount;
        }
        self.next_slot = (slot + 1) % self.capacity;
        self.len = (self.len + 1).min(self.capacity);
        slot
    }

    /// Adds one transition, overwriting the oldest when full, and returns its slot.
    pub fn add(&mut self, t: &Transition<'_>) -> Result<usize> {
        self.check_transition(t)?;
        Ok(self.push(t, 1.0))
    }

    /// Adds one transition per row of `b` (e.g. one vector-environment step), in row order.
    /// Nothing is added if any shape is wrong.
    pub fn add_batch(&mut self, b: &TransitionBatch<'_>) -> Result<()> {
        self.check_batch(b)?;
        for row in 0..b.rows() {
            self.push(&b.row(row, self.obs_dim, self.action_dim), 1.0);
        }
        Ok(())
    }

    /// Samples `batch_size` transitions uniformly with replacement into `batch`.
    pub fn sample_into<R: Rng + ?Sized>(&self, batch_size: usize, rng: &mut R, batch: &mut Batch) -> Result<()> {
        if self.len == 0 {
            return Err(CoreError::InvalidArgument("cannot sample from an empty replay buffer".into()));
        }
        batch.reset(self.obs_dim, self.action_dim, batch_size);
        for _ in 0..batch_size {
            let index = rng.random_range(0..self.len);
            self.append_row(index, batch);
        }
        batch.weights.resize(batch_size, 1.0);
        Ok(())
    }

    /// Allocating form of [`ReplayBuffer::sample_into`].
    pub fn sample<R: Rng + ?Sized>(&self, batch_size: usize, rng: &mut R) -> Result<Batch> {
        let mut batch = Batch::new();
        self.sample_into(batch_size, rng, &mut batch)?;
        Ok(batch)
    }

    /// Copies the transitions in the given slots into `batch` (weights all 1).
    pub fn gather_into(&self, indices: &[usize], batch: &mut Batch) -> Result<()> {
        if let Some(pos) = indices.iter().position(|&i| i >= self.len) {
            return Err(CoreError::Shape(format!(
                "replay buffer index {} at position {pos} is out of range for {} stored transitions",
                indices[pos], self.len
            )));
        }
        batch.reset(self.obs_dim, self.action_dim, indices.len());
        for &index in indices {
            self.append_row(index, batch);
        }
        batch.weights.resize(indices.len(), 1.0);
        Ok(())
    }

    /// Appends slot `index` (checked by the caller) to `batch`, weight excluded.
    pub(crate) fn append_row(&self, index: usize, batch: &mut Batch) {
        let (o, a) = (index * self.obs_dim, index * self.action_dim);
        batch.obs.extend_from_slice(&self.obs[o..o + self.obs_dim]);
        batch.next_obs.extend_from_slice(&self.next_obs[o..o + self.obs_dim]);
        batch.actions.extend_from_slice(&self.actions[a..a + self.action_dim]);
        batch.rewards.push(self.rewards[index]);
        batch.terminated.push(f32::from(u8::from(self.terminated[index])));
        batch.truncated.push(f32::from(u8::from(self.truncated[index])));
        if let Some(&d) = self.discounts.get(index) {
            batch.discounts.push(d);
        }
        batch.indices.push(index);
    }
}
