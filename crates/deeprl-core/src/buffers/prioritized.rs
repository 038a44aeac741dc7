//! Proportional prioritized experience replay (Schaul et al., 2016, "Prioritized
//! Experience Replay"), optionally over n-step transitions (as in Rainbow).

use crate::snapshot::{SnapshotReader, SnapshotWriter};
use rand::{Rng, RngExt};

use super::nstep::{NStepAccumulator, NStepConfig};
use super::{Batch, MinTree, ReplayBuffer, SumTree, Transition, TransitionBatch};
use crate::error::{CoreError, Result};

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

fn check_beta(beta: f64) -> Result<()> {
    if (0.0..=1.0).contains(&beta) {
        Ok(())
    } else {
        Err(CoreError::InvalidArgument(format!("prioritized replay beta must lie in [0, 1], got {beta}")))
    }
}

/// A replay buffer sampling transition `i` with probability `P(i) = p_i^α / Σ_k p_k^α`,
/// where `p_i = |δ_i| + ε` is its last TD error (new transitions get the largest priority
/// seen so far, so each is replayed at least once soon).
///
/// Each sampled row carries the importance weight `w_i = (N · P(i))^{-β} / max_k w_k`
/// (`N` = stored transitions, the maximum taken over all stored transitions), so weights
/// lie in `(0, 1]`. Sampling is stratified: the total priority mass is cut into
/// `batch_size` equal segments and one row is drawn from each, which keeps every row's
/// marginal probability `P(i)` while lowering the variance of the batch.
#[derive(Clone, Debug)]
pub struct PrioritizedReplayBuffer {
    storage: ReplayBuffer,
    n_step: Option<NStepAccumulator>,
    sums: SumTree,
    mins: MinTree,
    alpha: f64,
    beta: f64,
    epsilon: f64,
    /// Largest `|δ| + ε` seen (before the exponent α).
    max_priority: f64,
}

impl PrioritizedReplayBuffer {
    /// An empty buffer of `capacity` one-step transitions.
    pub fn new(capacity: usize, obs_dim: usize, action_dim: usize, config: PrioritizedConfig) -> Result<Self> {
        Self::build(ReplayBuffer::new(capacity, obs_dim, action_dim)?, None, config)
    }

    /// An empty buffer of `capacity` n-step transitions, accumulated as in
    /// [`super::NStepReplayBuffer`] (`Batch::discounts` is filled).
    pub fn with_n_step(
        capacity: usize,
        obs_dim: usize,
        action_dim: usize,
        config: PrioritizedConfig,
        n_step: NStepConfig,
    ) -> Result<Self> {
        let storage = ReplayBuffer::allocate(capacity, obs_dim, action_dim, true)?;
        let accumulator = NStepAccumulator::new(n_step, obs_dim, action_dim)?;
        Self::build(storage, Some(accumulator), config)
    }

    /// An empty buffer of `capacity` transitions that arrive already accumulated over several
    /// steps, each with its own discount and initial priority ([`Self::add_with_priority`]):
    /// the central replay of Ape-X, fed by actors that compute both (`Batch::discounts` is
    /// filled).
    pub fn with_discounts(
        capacity: usize,
        obs_dim: usize,
        action_dim: usize,
        config: PrioritizedConfig,
    ) -> Result<Self> {
        Self::build(ReplayBuffer::allocate(capacity, obs_dim, action_dim, true)?, None, config)
    }

    fn build(storage: ReplayBuffer, n_step: Option<NStepAccumulator>, config: PrioritizedConfig) -> Result<Self> {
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
        let capacity = storage.capacity();
        Ok(Self {
            storage,
            n_step,
            sums: SumTree::new(capacity)?,
            mins: MinTree::new(capacity)?,
            alpha: config.alpha,
            beta: config.beta,
            epsilon: config.epsilon,
            max_priority: 1.0,
        })
    }

    /// Writes the transitions, their priorities, β, the running maximum priority and any
    /// pending n-step steps into a snapshot.
    pub fn save_snapshot(&self, out: &mut SnapshotWriter) {
        self.storage.save_snapshot(out);
        out.section("Priorities");
        let priorities: Vec<f64> = (0..self.storage.len()).map(|i| self.sums.get(i).unwrap_or(0.0)).collect();
        out.f64s(&priorities);
        out.f64(self.beta);
        out.f64(self.max_priority);
        out.bool(self.n_step.is_some());
        if let Some(acc) = &self.n_step {
            acc.save_snapshot(out);
        }
    }

    /// Reads what [`save_snapshot`](Self::save_snapshot) wrote into a buffer of the same
    /// shape; the trees are rebuilt from the priorities (the same sums, bit for bit).
    pub fn load_snapshot(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        self.storage.load_snapshot(input)?;
        input.section("Priorities")?;
        let priorities = input.f64s()?;
        input.check_len(priorities.len(), self.storage.len(), "priorities")?;
        let capacity = self.storage.capacity();
        self.sums = SumTree::new(capacity)?;
        self.mins = MinTree::new(capacity)?;
        for (i, &p) in priorities.iter().enumerate() {
            self.sums.set(i, p)?;
            self.mins.set(i, p)?;
        }
        self.beta = input.f64()?;
        check_beta(self.beta)?;
        self.max_priority = input.f64()?;
        let has_n_step = input.bool()?;
        match (&mut self.n_step, has_n_step) {
            (Some(acc), true) => acc.load_snapshot(input)?,
            (None, false) => {}
            _ => {
                return Err(CoreError::Snapshot(
                    "n-step prioritized replay saved into a one-step buffer or the reverse".into(),
                ));
            }
        }
        Ok(())
    }

    /// The underlying transition storage.
    pub fn storage(&self) -> &ReplayBuffer {
        &self.storage
    }

    /// Transitions held.
    pub fn len(&self) -> usize {
        self.storage.len()
    }

    /// Whether no transition is held.
    pub fn is_empty(&self) -> bool {
        self.storage.is_empty()
    }

    /// Maximum number of transitions held.
    pub fn capacity(&self) -> usize {
        self.storage.capacity()
    }

    /// The current importance-sampling exponent β.
    pub fn beta(&self) -> f64 {
        self.beta
    }

    /// Sets β ∈ [0, 1]; the caller anneals it (typically linearly to 1 over training).
    pub fn set_beta(&mut self, beta: f64) -> Result<()> {
        check_beta(beta)?;
        self.beta = beta;
        Ok(())
    }

    /// The priority exponent α.
    pub fn alpha(&self) -> f64 {
        self.alpha
    }

    /// Sampling mass `p_i^α` of slot `index`, if filled.
    pub fn priority(&self, index: usize) -> Option<f64> {
        if index < self.len() { self.sums.get(index) } else { None }
    }

    /// Sum of `p_i^α` over stored transitions.
    pub fn total_priority(&self) -> f64 {
        self.sums.total()
    }

    /// Largest `|δ| + ε` seen so far (the priority new transitions get, before α).
    pub fn max_priority(&self) -> f64 {
        self.max_priority
    }

    fn set_slot_priority(sums: &mut SumTree, mins: &mut MinTree, slot: usize, mass: f64) {
        // `mass` is finite and positive (|δ| ≤ f32::MAX, α ≤ 1), and `slot` is a storage slot,
        // so neither tree can refuse it.
        if sums.set(slot, mass).is_ok() {
            let _ = mins.set(slot, mass);
        }
    }

    /// Records one step. For one-step buffers `env` is not used (each transition stands
    /// alone); with n-step accumulation it says which environment the step came from.
    pub fn add(&mut self, env: usize, t: &Transition<'_>) -> Result<()> {
        self.storage.check_transition(t)?;
        let mass = self.max_priority.powf(self.alpha);
        let (sums, mins) = (&mut self.sums, &mut self.mins);
        match &mut self.n_step {
            Some(accumulator) => {
                accumulator.check_env(env)?;
                accumulator
                    .push(env, t, &mut self.storage, &mut |slot| Self::set_slot_priority(sums, mins, slot, mass));
            }
            None => {
                let slot = self.storage.push(t, 1.0);
                Self::set_slot_priority(sums, mins, slot, mass);
            }
        }
        Ok(())
    }

    /// Stores one transition whose reward is already a discounted sum over `discount`'s steps
    /// (`discount = γ^k` for `k` steps; a buffer made by [`Self::with_discounts`]) with the
    /// priority `|td_error| + ε` its sender computed, instead of the running maximum. Nothing
    /// is stored if the shapes are wrong, the discount is outside `[0, 1]` or the error is not
    /// finite.
    pub fn add_with_priority(&mut self, t: &Transition<'_>, discount: f32, td_error: f32) -> Result<usize> {
        if self.n_step.is_some() || !self.storage.has_discounts() {
            return Err(CoreError::InvalidArgument(
                "add_with_priority needs a buffer made by PrioritizedReplayBuffer::with_discounts".into(),
            ));
        }
        self.storage.check_transition(t)?;
        if !(0.0..=1.0).contains(&discount) {
            return Err(CoreError::InvalidArgument(format!("transition discount {discount} must lie in [0, 1]")));
        }
        if !td_error.is_finite() {
            return Err(CoreError::InvalidArgument(format!("initial TD error {td_error} is not finite")));
        }
        let priority = f64::from(td_error.abs()) + self.epsilon;
        self.max_priority = self.max_priority.max(priority);
        let slot = self.storage.push(t, discount);
        Self::set_slot_priority(&mut self.sums, &mut self.mins, slot, priority.powf(self.alpha));
        Ok(slot)
    }

    /// Records one vector-environment step (row `e` is environment `e`; with n-step
    /// accumulation there must be exactly one row per environment).
    pub fn add_batch(&mut self, b: &TransitionBatch<'_>) -> Result<()> {
        if let Some(accumulator) = &self.n_step {
            let num_envs = accumulator.config().num_envs;
            if b.rows() != num_envs {
                return Err(CoreError::Shape(format!(
                    "prioritized n-step batch: expected one row per environment ({num_envs}), got {}",
                    b.rows()
                )));
            }
        }
        self.storage.check_batch(b)?;
        let (obs_dim, action_dim) = (self.storage.obs_dim(), self.storage.action_dim());
        for row in 0..b.rows() {
            self.add(row, &b.row(row, obs_dim, action_dim))?;
        }
        Ok(())
    }

    /// Samples `batch_size` transitions proportionally to `p^α` (stratified, with
    /// replacement) into `batch`, with importance weights in `batch.weights` and slots in
    /// `batch.indices`.
    pub fn sample_into<R: Rng + ?Sized>(&self, batch_size: usize, rng: &mut R, batch: &mut Batch) -> Result<()> {
        let len = self.len();
        let total = self.sums.total();
        if len == 0 || total <= 0.0 {
            return Err(CoreError::InvalidArgument("cannot sample from an empty prioritized replay buffer".into()));
        }
        batch.reset(self.storage.obs_dim(), self.storage.action_dim(), batch_size);
        let segment = total / batch_size as f64;
        let stored = len as f64;
        // The largest weight belongs to the smallest priority: w_max = (N · p_min / total)^{-β}.
        let max_weight = (stored * self.mins.min() / total).powf(-self.beta);
        for k in 0..batch_size {
            let mass = (k as f64 + rng.random::<f64>()) * segment;
            let index = self.sums.find_prefix(mass).min(len - 1);
            self.storage.append_row(index, batch);
            let probability = self.sums.get(index).unwrap_or(0.0) / total;
            let weight = (stored * probability).powf(-self.beta) / max_weight;
            batch.weights.push(weight as f32);
        }
        Ok(())
    }

    /// Allocating form of [`PrioritizedReplayBuffer::sample_into`].
    pub fn sample<R: Rng + ?Sized>(&self, batch_size: usize, rng: &mut R) -> Result<Batch> {
        let mut batch = Batch::new();
        self.sample_into(batch_size, rng, &mut batch)?;
        Ok(batch)
    }

    /// Sets the priorities of slots `indices` to `|td_errors| + ε` (raised to α for
    /// sampling). Nothing changes if any index is out of range or any error is not finite.
    pub fn update_priorities(&mut self, indices: &[usize], td_errors: &[f32]) -> Result<()> {
        if indices.len() != td_errors.len() {
            return Err(CoreError::Shape(format!(
                "update_priorities: {} indices but {} TD errors",
                indices.len(),
                td_errors.len()
            )));
        }
        let len = self.len();
        if let Some(pos) = indices.iter().position(|&i| i >= len) {
            return Err(CoreError::Shape(format!(
                "update_priorities: index {} at position {pos} is out of range for {len} stored transitions",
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
            let priority = f64::from(td.abs()) + self.epsilon;
            self.max_priority = self.max_priority.max(priority);
            Self::set_slot_priority(&mut self.sums, &mut self.mins, slot, priority.powf(self.alpha));
        }
        Ok(())
    }
}
