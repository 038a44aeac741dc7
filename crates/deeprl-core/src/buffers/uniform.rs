//! The uniform ring buffer, also the storage under the n-step and prioritized buffers.

use crate::snapshot::{SnapshotReader, SnapshotWriter};
use std::mem::size_of;

use rand::{Rng, RngExt};

use super::{Batch, Transition, TransitionBatch};
use crate::error::{CoreError, Result};

/// A preallocated ring buffer of transitions with uniform sampling (notes §7.1).
///
/// Once full, each new transition overwrites the oldest. Indices (as in
/// [`Batch::indices`] and [`ReplayBuffer::get`]) are storage slots in `0..len()`, not ages.
///
/// Each slot is one contiguous f32 row `[obs | next_obs | action | reward | flags | discount?]`
/// (flags packed into one f32: 1 = terminated, 2 = truncated), so sampling a transition
/// touches a few adjacent cache lines instead of one line per column.
#[derive(Clone, Debug)]
pub struct ReplayBuffer {
    capacity: usize,
    obs_dim: usize,
    action_dim: usize,
    /// f32 values per slot.
    row_len: usize,
    /// Whether rows end with a bootstrap discount (n-step storage).
    with_discounts: bool,
    /// `[capacity][row_len]`.
    rows: Vec<f32>,
    /// Slot the next transition goes to.
    next_slot: usize,
    len: usize,
}

const TERMINATED_BIT: u8 = 1;
const TRUNCATED_BIT: u8 = 2;

impl ReplayBuffer {
    /// An empty buffer for `capacity` transitions with `obs_dim`-value observations and
    /// Writes the held transitions (oldest slots included, nothing past `len`) and the ring
    /// position into a snapshot.
    pub fn save_snapshot(&self, out: &mut SnapshotWriter) {
        out.section("ReplayBuffer");
        out.usizes(&[self.capacity, self.obs_dim, self.action_dim, usize::from(self.with_discounts)]);
        out.usize(self.next_slot);
        out.usize(self.len);
        out.f32s(&self.rows[..self.len * self.row_len]);
    }

    /// Reads what [`save_snapshot`](Self::save_snapshot) wrote into a buffer of the same
    /// shape (capacity, widths).
    pub fn load_snapshot(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        input.section("ReplayBuffer")?;
        let shape = input.usizes()?;
        let ours = [self.capacity, self.obs_dim, self.action_dim, usize::from(self.with_discounts)];
        if shape != ours {
            return Err(CoreError::Snapshot(format!(
                "a replay buffer of capacity/obs_dim/action_dim/discounts {shape:?}, this run has {ours:?}"
            )));
        }
        let next_slot = input.usize()?;
        let len = input.usize()?;
        if len > self.capacity || next_slot >= self.capacity || (len < self.capacity && next_slot != len) {
            return Err(CoreError::Snapshot(format!(
                "replay buffer position {next_slot} and length {len} are inconsistent"
            )));
        }
        input.f32s_into(&mut self.rows[..len * self.row_len], "replay buffer rows")?;
        self.next_slot = next_slot;
        self.len = len;
        Ok(())
    }

    /// `action_dim`-value flat actions (1 for a discrete action). All memory is allocated here.
    pub fn new(capacity: usize, obs_dim: usize, action_dim: usize) -> Result<Self> {
        Self::allocate(capacity, obs_dim, action_dim, false)
    }

    /// As [`ReplayBuffer::new`], optionally with a per-transition discount.
    pub(crate) fn allocate(capacity: usize, obs_dim: usize, action_dim: usize, with_discounts: bool) -> Result<Self> {
        for (what, value) in [("capacity", capacity), ("obs_dim", obs_dim), ("action_dim", action_dim)] {
            if value == 0 {
                return Err(CoreError::InvalidArgument(format!("replay buffer {what} must be at least 1")));
            }
        }
        let too_big = || {
            CoreError::InvalidArgument(format!(
                "replay buffer of {capacity} transitions with obs_dim {obs_dim} and action_dim {action_dim} is too big"
            ))
        };
        let row_len = obs_dim
            .checked_mul(2)
            .and_then(|x| x.checked_add(action_dim))
            .and_then(|x| x.checked_add(2 + usize::from(with_discounts)))
            .ok_or_else(too_big)?;
        let total = capacity.checked_mul(row_len).ok_or_else(too_big)?;
        let bytes = u64::try_from(total).ok().and_then(|t| t.checked_mul(4)).ok_or_else(too_big)?;
        crate::resources::check_fits(
            &format!("a replay buffer of {capacity} transitions (buffer_size) with obs_dim {obs_dim}"),
            bytes,
        )?;
        Ok(Self {
            capacity,
            obs_dim,
            action_dim,
            row_len,
            with_discounts,
            rows: vec![0.0; total],
            next_slot: 0,
            len: 0,
        })
    }

    fn row(&self, slot: usize) -> &[f32] {
        &self.rows[slot * self.row_len..(slot + 1) * self.row_len]
    }

    /// Offsets of next_obs, action, reward, flags and discount within a row.
    fn offsets(&self) -> (usize, usize, usize, usize, usize) {
        let next = self.obs_dim;
        let action = 2 * self.obs_dim;
        let reward = action + self.action_dim;
        (next, action, reward, reward + 1, reward + 2)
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
        self.with_discounts
    }

    /// The slot the next added transition will occupy.
    pub fn next_slot(&self) -> usize {
        self.next_slot
    }

    /// Bytes of transition storage allocated (all slots at full capacity).
    pub fn memory_bytes(&self) -> usize {
        self.rows.capacity() * size_of::<f32>()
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
        let row = self.row(index);
        let (next, action, reward, flags, _) = self.offsets();
        let flags = row[flags] as u8;
        Some(Transition {
            obs: &row[..next],
            action: &row[action..reward],
            reward: row[reward],
            next_obs: &row[next..action],
            terminated: flags & TERMINATED_BIT != 0,
            truncated: flags & TRUNCATED_BIT != 0,
        })
    }

    /// The bootstrap discount stored with slot `index` (n-step storage only).
    pub fn discount(&self, index: usize) -> Option<f32> {
        (self.with_discounts && index < self.len).then(|| self.row(index)[self.offsets().4])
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
        let (next, action, reward, flags, disc) = self.offsets();
        let with_discounts = self.with_discounts;
        let row = &mut self.rows[slot * self.row_len..(slot + 1) * self.row_len];
        row[..next].copy_from_slice(t.obs);
        row[next..action].copy_from_slice(t.next_obs);
        row[action..reward].copy_from_slice(t.action);
        row[reward] = t.reward;
        let bits = if t.terminated { TERMINATED_BIT } else { 0 } | if t.truncated { TRUNCATED_BIT } else { 0 };
        row[flags] = f32::from(bits);
        if with_discounts {
            row[disc] = discount;
        }
        self.next_slot = (slot + 1) % self.capacity;
        self.len = (self.len + 1).min(self.capacity);
        slot
    }

    /// Adds one transition, overwriting the oldest when full, and returns its slot.
    pub fn add(&mut self, t: &Transition<'_>) -> Result<usize> {
        let _profile = crate::profile::scope(crate::profile::Phase::Buffer);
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
        let _profile = crate::profile::scope(crate::profile::Phase::Buffer);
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
        let row = self.row(index);
        let (next, action, reward, flags, disc) = self.offsets();
        batch.obs.extend_from_slice(&row[..next]);
        batch.next_obs.extend_from_slice(&row[next..action]);
        batch.actions.extend_from_slice(&row[action..reward]);
        batch.rewards.push(row[reward]);
        let bits = row[flags] as u8;
        batch.terminated.push(f32::from(bits & TERMINATED_BIT));
        batch.truncated.push(f32::from((bits & TRUNCATED_BIT) >> 1));
        if self.with_discounts {
            batch.discounts.push(row[disc]);
        }
        batch.indices.push(index);
    }
}
