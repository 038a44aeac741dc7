//! Proportional prioritized experience replay (Schaul et al., 2016, "Prioritized
//! Experience Replay"), optionally over n-step transitions (as in Rainbow).

use crate::snapshot::{SnapshotReader, SnapshotWriter};
use rand::Rng;

use super::nstep::{NStepAccumulator, NStepConfig};
use super::priorities::{Priorities, PrioritizedConfig, check_beta};
use super::{Batch, ReplayBuffer, Transition, TransitionBatch};
use crate::error::{CoreError, Result};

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
    priorities: Priorities,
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
        let priorities = Priorities::new(storage.capacity(), config)?;
        Ok(Self { storage, n_step, priorities })
    }

    /// Writes the transitions, their priorities, β, the running maximum priority and any
    /// pending n-step steps into a snapshot.
    pub fn save_snapshot(&self, out: &mut SnapshotWriter) {
        self.storage.save_snapshot(out);
        self.priorities.save_snapshot(self.storage.len(), out);
        out.bool(self.n_step.is_some());
        if let Some(acc) = &self.n_step {
            acc.save_snapshot(out);
        }
    }

    /// Reads what [`save_snapshot`](Self::save_snapshot) wrote into a buffer of the same
    /// shape; the trees are rebuilt from the priorities (the same sums, bit for bit).
    pub fn load_snapshot(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        self.storage.load_snapshot(input)?;
        self.priorities.load_snapshot(self.storage.len(), input)?;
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
        self.priorities.beta
    }

    /// Sets β ∈ [0, 1]; the caller anneals it (typically linearly to 1 over training).
    pub fn set_beta(&mut self, beta: f64) -> Result<()> {
        check_beta(beta)?;
        self.priorities.beta = beta;
        Ok(())
    }

    /// The priority exponent α.
    pub fn alpha(&self) -> f64 {
        self.priorities.alpha
    }

    /// Sampling mass `p_i^α` of slot `index`, if filled.
    pub fn priority(&self, index: usize) -> Option<f64> {
        if index < self.len() { self.priorities.mass(index) } else { None }
    }

    /// Sum of `p_i^α` over stored transitions.
    pub fn total_priority(&self) -> f64 {
        self.priorities.total()
    }

    /// Largest `|δ| + ε` seen so far (the priority new transitions get, before α).
    pub fn max_priority(&self) -> f64 {
        self.priorities.max_priority
    }

    /// Records one step. For one-step buffers `env` is not used (each transition stands
    /// alone); with n-step accumulation it says which environment the step came from.
    pub fn add(&mut self, env: usize, t: &Transition<'_>) -> Result<()> {
        let _profile = crate::profile::scope(crate::profile::Phase::Buffer);
        self.storage.check_transition(t)?;
        let mass = self.priorities.new_entry_mass();
        let priorities = &mut self.priorities;
        match &mut self.n_step {
            Some(accumulator) => {
                accumulator.check_env(env)?;
                accumulator.push(env, t, &mut self.storage, &mut |slot| priorities.set_mass(slot, mass));
            }
            None => {
                let slot = self.storage.push(t, 1.0);
                priorities.set_mass(slot, mass);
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
        let slot = self.storage.push(t, discount);
        self.priorities.set_error(slot, td_error);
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
        let _profile = crate::profile::scope(crate::profile::Phase::Buffer);
        batch.reset(self.storage.obs_dim(), self.storage.action_dim(), batch_size);
        let storage = &self.storage;
        self.priorities.sample(self.len(), batch_size, rng, "prioritized replay buffer", |index, weight| {
            storage.append_row(index, batch);
            batch.weights.push(weight);
        })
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
        self.priorities.update(self.len(), indices, td_errors, "transitions")
    }
}
