//! A prioritized replay of fixed-length records: R2D2's sequences (Kapturowski et al., 2019),
//! each laid out by its user as `record_len` values (observations, actions, rewards, flags and
//! the recurrent state the sequence starts from), sampled like [`super::PrioritizedReplayBuffer`].

use rand::Rng;

use super::priorities::{Priorities, PrioritizedConfig, check_beta};
use crate::error::{CoreError, Result};

/// A ring of `capacity` records of `record_len` f32 values each, sampled with probability
/// `p_i^α / Σ_k p_k^α` (stratified) and importance weights `(N·P(i))^{-β} / max_k w_k`.
/// Every record enters with the priority its sender computed; the oldest is overwritten when
/// the ring is full.
#[derive(Clone, Debug)]
pub struct SequenceReplayBuffer {
    record_len: usize,
    capacity: usize,
    data: Vec<f32>,
    len: usize,
    next: usize,
    priorities: Priorities,
}

impl SequenceReplayBuffer {
    /// An empty buffer of `capacity` records of `record_len` values.
    pub fn new(capacity: usize, record_len: usize, config: PrioritizedConfig) -> Result<Self> {
        if capacity == 0 || record_len == 0 {
            return Err(CoreError::InvalidArgument(format!(
                "sequence replay: capacity {capacity} and record length {record_len} must be positive"
            )));
        }
        let values = capacity.checked_mul(record_len).filter(|&v| v <= 1 << 34).ok_or_else(|| {
            CoreError::InvalidArgument(format!(
                "sequence replay: {capacity} records of {record_len} values is too large to hold in memory"
            ))
        })?;
        let data = vec![0.0; values];
        Ok(Self { record_len, capacity, data, len: 0, next: 0, priorities: Priorities::new(capacity, config)? })
    }

    /// Records held.
    pub fn len(&self) -> usize {
        self.len
    }

    /// Whether none is held.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// Maximum number of records held.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Values per record.
    pub fn record_len(&self) -> usize {
        self.record_len
    }

    /// Sets the importance exponent β ∈ [0, 1].
    pub fn set_beta(&mut self, beta: f64) -> Result<()> {
        check_beta(beta)?;
        self.priorities.beta = beta;
        Ok(())
    }

    /// Sampling mass `p_i^α` of slot `index`, if filled.
    pub fn priority(&self, index: usize) -> Option<f64> {
        if index < self.len { self.priorities.mass(index) } else { None }
    }

    /// Stores `record` with priority `|priority| + ε` and returns its slot; nothing is stored
    /// if its length is wrong or a value is not finite.
    pub fn add(&mut self, record: &[f32], priority: f32) -> Result<usize> {
        if record.len() != self.record_len {
            return Err(CoreError::Shape(format!(
                "sequence replay: record of {} values, expected {}",
                record.len(),
                self.record_len
            )));
        }
        if let Some(i) = record.iter().position(|x| !x.is_finite()) {
            return Err(CoreError::InvalidArgument(format!("sequence replay: record value {i} is {}", record[i])));
        }
        if !priority.is_finite() {
            return Err(CoreError::InvalidArgument(format!("sequence replay: priority {priority} is not finite")));
        }
        let slot = self.next;
        self.data[slot * self.record_len..(slot + 1) * self.record_len].copy_from_slice(record);
        self.priorities.set_error(slot, priority);
        self.next = (self.next + 1) % self.capacity;
        self.len = (self.len + 1).min(self.capacity);
        Ok(slot)
    }

    /// The record in `slot`.
    pub fn record(&self, slot: usize) -> Option<&[f32]> {
        (slot < self.len).then(|| &self.data[slot * self.record_len..(slot + 1) * self.record_len])
    }

    /// Draws `batch_size` slots into `indices` and their importance weights into `weights`.
    pub fn sample_into<R: Rng + ?Sized>(
        &self,
        batch_size: usize,
        rng: &mut R,
        indices: &mut Vec<usize>,
        weights: &mut Vec<f32>,
    ) -> Result<()> {
        indices.clear();
        weights.clear();
        self.priorities.sample(self.len, batch_size, rng, "sequence replay", |index, weight| {
            indices.push(index);
            weights.push(weight);
        })
    }

    /// Sets slots `indices` to priorities `|errors| + ε`; nothing changes if an index is out
    /// of range or a value is not finite.
    pub fn update_priorities(&mut self, indices: &[usize], errors: &[f32]) -> Result<()> {
        self.priorities.update(self.len, indices, errors, "sequences")
    }
}
