//! The priority bookkeeping of proportional prioritized replay (Schaul et al., 2016), shared
//! by the transition buffer ([`super::PrioritizedReplayBuffer`]) and the sequence buffer
//! ([`super::SequenceReplayBuffer`]): a sum tree and a min tree over `p_i^α`, the exponents,
//! the priority floor and the running maximum priority.

use rand::{Rng, RngExt};

use super::{MinTree, SumTree};
use crate::error::{CoreError, Result};
use crate::snapshot::{SnapshotReader, SnapshotWriter};

/// Prioritization settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PrioritizedConfig {
    /// Priority exponent α ∈ [0, 1]: `P(i) = p_i^α / Σ_k p_k^α` (0 is uniform sampling).
    pub alpha: f64,
    /// Initial importance-sampling exponent β ∈ [0, 1] (anneal it with `set_beta`).
    pub beta: f64,
    /// ε > 0 added to `|δ|` so no transition gets priority 0.
    pub epsilon: f64,
}

impl Default for PrioritizedConfig {
    /// α = 0.6, β = 0.4, ε = 1e-6 (the paper's proportional variant).
    fn default() -> Self {
        Self { alpha: 0.6, beta: 0.4, epsilon: 1e-6 }
    }
}

pub(super) fn check_beta(beta: f64) -> Result<()> {
    if (0.0..=1.0).contains(&beta) {
        Ok(())
    } else {
        Err(CoreError::InvalidArgument(format!("prioritized replay beta must lie in [0, 1], got {beta}")))
    }
}

/// Sampling masses `p_i^α` of `capacity` slots, the first `len` of which are filled.
#[derive(Clone, Debug)]
pub(super) struct Priorities {
    sums: SumTree,
    mins: MinTree,
    pub(super) alpha: f64,
    pub(super) beta: f64,
    epsilon: f64,
    /// Largest `|δ| + ε` seen (before the exponent α).
    pub(super) max_priority: f64,
}

impl Priorities {
    pub(super) fn new(capacity: usize, config: PrioritizedConfig) -> Result<Self> {
        if !(0.0..=1.0).contains(&config.alpha) {
            return Err(CoreError::InvalidArgument(format!(
                "prioritized replay alpha must lie in [0, 1], got {}",
                config.alpha
            )));
        }
        check_beta(config.beta)?;
        if !(config.epsilon.is_finite() && config.epsilon > 0.0) {
            return Err(CoreError::InvalidArgument(format!(
                "prioritized replay epsilon must be finite and > 0, got {}",
                config.epsilon
            )));
        }
        Ok(Self {
            sums: SumTree::new(capacity)?,
            mins: MinTree::new(capacity)?,
            alpha: config.alpha,
            beta: config.beta,
            epsilon: config.epsilon,
            max_priority: 1.0,
        })
    }

    /// Sampling mass of `slot`.
    pub(super) fn mass(&self, slot: usize) -> Option<f64> {
        self.sums.get(slot)
    }

    pub(super) fn total(&self) -> f64 {
        self.sums.total()
    }

    /// The mass a new entry gets: the largest priority so far, raised to α.
    pub(super) fn new_entry_mass(&self) -> f64 {
        self.max_priority.powf(self.alpha)
    }

    pub(super) fn set_mass(&mut self, slot: usize, mass: f64) {
        // `mass` is finite and positive (|δ| ≤ f32::MAX, α ≤ 1), and `slot` is a storage slot,
        // so neither tree can refuse it.
        if self.sums.set(slot, mass).is_ok() {
            let _ = self.mins.set(slot, mass);
        }
    }

    /// Gives `slot` the priority `|td_error| + ε` (the caller checked it is finite).
    pub(super) fn set_error(&mut self, slot: usize, td_error: f32) {
        let priority = f64::from(td_error.abs()) + self.epsilon;
        self.max_priority = self.max_priority.max(priority);
        self.set_mass(slot, priority.powf(self.alpha));
    }

    /// Draws `batch_size` slots of the first `len` proportionally to their mass, stratified,
    /// and calls `visit(slot, importance weight)` for each: `w = (N·P(i))^{-β} / max_k w_k`.
    pub(super) fn sample<R: Rng + ?Sized>(
        &self,
        len: usize,
        batch_size: usize,
        rng: &mut R,
        what: &str,
        mut visit: impl FnMut(usize, f32),
    ) -> Result<()> {
        let total = self.sums.total();
        if len == 0 || total <= 0.0 {
            return Err(CoreError::InvalidArgument(format!("cannot sample from an empty {what}")));
        }
        let segment = total / batch_size as f64;
        let stored = len as f64;
        // The largest weight belongs to the smallest priority: w_max = (N · p_min / total)^{-β}.
        let max_weight = (stored * self.mins.min() / total).powf(-self.beta);
        for k in 0..batch_size {
            let mass = (k as f64 + rng.random::<f64>()) * segment;
            let index = self.sums.find_prefix(mass).min(len - 1);
            let probability = self.sums.get(index).unwrap_or(0.0) / total;
            let weight = (stored * probability).powf(-self.beta) / max_weight;
            visit(index, weight as f32);
        }
        Ok(())
    }

    /// Sets slots `indices` (of the first `len`) to `|td_errors| + ε`; nothing changes if an
    /// index is out of range or an error is not finite.
    pub(super) fn update(&mut self, len: usize, indices: &[usize], td_errors: &[f32], what: &str) -> Result<()> {
        if indices.len() != td_errors.len() {
            return Err(CoreError::Shape(format!(
                "update_priorities: {} indices but {} TD errors",
                indices.len(),
                td_errors.len()
            )));
        }
        if let Some(pos) = indices.iter().position(|&i| i >= len) {
            return Err(CoreError::Shape(format!(
                "update_priorities: index {} at position {pos} is out of range for {len} stored {what}",
                indices[pos]
            )));
        }
        if let Some(pos) = td_errors.iter().position(|d| !d.is_finite()) {
            return Err(CoreError::InvalidArgument(format!(
                "update_priorities: TD error {} at position {pos} (slot {}) is not finite",
                td_errors[pos], indices[pos]
            )));
        }
        for (&slot, &td) in indices.iter().zip(td_errors) {
            self.set_error(slot, td);
        }
        Ok(())
    }

    /// Writes the masses of the first `len` slots, β and the running maximum.
    pub(super) fn save_snapshot(&self, len: usize, out: &mut SnapshotWriter) {
        out.section("Priorities");
        let masses: Vec<f64> = (0..len).map(|i| self.sums.get(i).unwrap_or(0.0)).collect();
        out.f64s(&masses);
        out.f64(self.beta);
        out.f64(self.max_priority);
    }

    /// Reads what [`Self::save_snapshot`] wrote for `len` filled slots; the trees are rebuilt
    /// from the masses (the same sums, bit for bit).
    pub(super) fn load_snapshot(&mut self, len: usize, input: &mut SnapshotReader<'_>) -> Result<()> {
        input.section("Priorities")?;
        let masses = input.f64s()?;
        input.check_len(masses.len(), len, "priorities")?;
        let capacity = self.sums.capacity();
        self.sums = SumTree::new(capacity)?;
        self.mins = MinTree::new(capacity)?;
        for (i, &p) in masses.iter().enumerate() {
            self.sums.set(i, p)?;
            self.mins.set(i, p)?;
        }
        self.beta = input.f64()?;
        check_beta(self.beta)?;
        self.max_priority = input.f64()?;
        Ok(())
    }
}
