//! n-step transitions (notes §7.4): per-environment accumulation of the last `n` steps,
//! emitted into ring-buffer storage with the discount actually applied.

use crate::snapshot::{SnapshotReader, SnapshotWriter};
use rand::Rng;

use super::{Batch, ReplayBuffer, Transition, TransitionBatch};
use crate::error::{CoreError, Result};

/// How n-step transitions are formed.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NStepConfig {
    /// Steps summed per transition (`n >= 1`; 1 gives one-step transitions with discount γ).
    pub n: usize,
    /// Discount γ ∈ [0, 1].
    pub gamma: f32,
    /// Number of environments feeding the buffer (each accumulates separately).
    pub num_envs: usize,
}

impl NStepConfig {
    fn validate(&self) -> Result<()> {
        if self.n == 0 {
            return Err(CoreError::InvalidArgument("n-step buffer needs n >= 1".into()));
        }
        if self.num_envs == 0 {
            return Err(CoreError::InvalidArgument("n-step buffer needs num_envs >= 1".into()));
        }
        if !(0.0..=1.0).contains(&self.gamma) {
            return Err(CoreError::InvalidArgument(format!("n-step gamma must lie in [0, 1], got {}", self.gamma)));
        }
        Ok(())
    }
}

/// The last `n` steps of each environment that have not yet formed an n-step transition.
#[derive(Clone, Debug)]
pub(crate) struct NStepAccumulator {
    config: NStepConfig,
    obs_dim: usize,
    action_dim: usize,
    /// `[num_envs][n][obs_dim]`.
    obs: Vec<f32>,
    /// `[num_envs][n][action_dim]`.
    actions: Vec<f32>,
    /// `[num_envs][n]`.
    rewards: Vec<f32>,
    /// Ring position of each environment's oldest pending step.
    head: Vec<usize>,
    /// Pending steps per environment.
    count: Vec<usize>,
}

impl NStepAccumulator {
    pub(crate) fn save_snapshot(&self, out: &mut SnapshotWriter) {
        out.section("NStepAccumulator");
        out.usizes(&[self.config.n, self.config.num_envs, self.obs_dim, self.action_dim]);
        out.f32s(&self.obs);
        out.f32s(&self.actions);
        out.f32s(&self.rewards);
        out.usizes(&self.head);
        out.usizes(&self.count);
    }

    pub(crate) fn load_snapshot(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        input.section("NStepAccumulator")?;
        let shape = input.usizes()?;
        let ours = [self.config.n, self.config.num_envs, self.obs_dim, self.action_dim];
        if shape != ours {
            return Err(CoreError::Snapshot(format!(
                "an n-step queue of n/envs/obs_dim/action_dim {shape:?}, this run has {ours:?}"
            )));
        }
        input.f32s_into(&mut self.obs, "n-step observations")?;
        input.f32s_into(&mut self.actions, "n-step actions")?;
        input.f32s_into(&mut self.rewards, "n-step rewards")?;
        let (head, count) = (input.usizes()?, input.usizes()?);
        input.check_len(head.len(), self.head.len(), "n-step ring positions")?;
        input.check_len(count.len(), self.count.len(), "n-step pending counts")?;
        if head.iter().chain(&count).any(|&v| v > self.config.n) {
            return Err(CoreError::Snapshot("n-step ring positions out of range".into()));
        }
        self.head = head;
        self.count = count;
        Ok(())
    }

    pub(crate) fn new(config: NStepConfig, obs_dim: usize, action_dim: usize) -> Result<Self> {
        config.validate()?;
        let slots = config.num_envs * config.n;
        Ok(Self {
            config,
            obs_dim,
            action_dim,
            obs: vec![0.0; slots * obs_dim],
            actions: vec![0.0; slots * action_dim],
            rewards: vec![0.0; slots],
            head: vec![0; config.num_envs],
            count: vec![0; config.num_envs],
        })
    }

    pub(crate) fn config(&self) -> &NStepConfig {
        &self.config
    }

    pub(crate) fn pending(&self, env: usize) -> usize {
        self.count.get(env).copied().unwrap_or(0)
    }

    pub(crate) fn clear(&mut self) {
        self.head.fill(0);
        self.count.fill(0);
    }

    pub(crate) fn check_env(&self, env: usize) -> Result<()> {
        if env < self.config.num_envs {
            Ok(())
        } else {
            Err(CoreError::Shape(format!("env index {env} is out of range for {} environments", self.config.num_envs)))
        }
    }

    /// Emits the n-step transition starting at the `offset`-th pending step of `env`,
    /// summing its pending rewards up to the newest one.
    fn emit(&self, env: usize, offset: usize, end: &Transition<'_>, storage: &mut ReplayBuffer) -> usize {
        let n = self.config.n;
        let (head, count) = (self.head[env], self.count[env]);
        let slot = |k: usize| env * n + (head + k) % n;
        let mut reward = 0.0;
        let mut discount = 1.0;
        for k in offset..count {
            reward += discount * self.rewards[slot(k)];
            discount *= self.config.gamma;
        }
        let first = slot(offset);
        let t = Transition {
            obs: &self.obs[first * self.obs_dim..(first + 1) * self.obs_dim],
            action: &self.actions[first * self.action_dim..(first + 1) * self.action_dim],
            reward,
            next_obs: end.next_obs,
            terminated: end.terminated,
            truncated: end.truncated,
        };
        storage.push(&t, discount)
    }

    /// Records one checked step of `env` (checked index) and writes every n-step
    /// transition it completes into `storage`, reporting each slot written to `on_write`.
    pub(crate) fn push(
        &mut self,
        env: usize,
        t: &Transition<'_>,
        storage: &mut ReplayBuffer,
        on_write: &mut impl FnMut(usize),
    ) {
        let n = self.config.n;
        let slot = env * n + (self.head[env] + self.count[env]) % n;
        self.obs[slot * self.obs_dim..(slot + 1) * self.obs_dim].copy_from_slice(t.obs);
        self.actions[slot * self.action_dim..(slot + 1) * self.action_dim].copy_from_slice(t.action);
        self.rewards[slot] = t.reward;
        self.count[env] += 1;
        if t.terminated || t.truncated {
            // The episode ended: every pending step gets a shorter sum ending here.
            for offset in 0..self.count[env] {
                on_write(self.emit(env, offset, t, storage));
            }
            self.head[env] = 0;
            self.count[env] = 0;
        } else if self.count[env] == n {
            on_write(self.emit(env, 0, t, storage));
            self.head[env] = (self.head[env] + 1) % n;
            self.count[env] -= 1;
        }
    }
}

/// A replay buffer of n-step transitions (notes §7.4): each stored transition holds
/// `obs_t`, `a_t`, the discounted sum `Σ_{k<m} γ^k r_{t+k}`, the observation `m` steps
/// later and the discount `γ^m`, where `m = n` unless the episode ended first (then the
/// flags of that last step are kept: terminated ⇒ no bootstrap, truncated ⇒ bootstrap
/// from the real final observation with `γ^m`).
///
/// Steps are accumulated per environment; a step only becomes sampleable once its n-step
/// window is complete or its episode ended.
#[derive(Clone, Debug)]
pub struct NStepReplayBuffer {
    storage: ReplayBuffer,
    accumulator: NStepAccumulator,
}

impl NStepReplayBuffer {
    /// An empty buffer of `capacity` n-step transitions.
    pub fn new(capacity: usize, obs_dim: usize, action_dim: usize, config: NStepConfig) -> Result<Self> {
        let storage = ReplayBuffer::allocate(capacity, obs_dim, action_dim, true)?;
        let accumulator = NStepAccumulator::new(config, obs_dim, action_dim)?;
        Ok(Self { storage, accumulator })
    }

    /// The n-step settings.
    pub fn config(&self) -> &NStepConfig {
        self.accumulator.config()
    }

    /// The underlying storage of completed n-step transitions.
    pub fn storage(&self) -> &ReplayBuffer {
        &self.storage
    }

    /// Completed transitions held.
    pub fn len(&self) -> usize {
        self.storage.len()
    }

    /// Whether no completed transition is held.
    pub fn is_empty(&self) -> bool {
        self.storage.is_empty()
    }

    /// Maximum number of completed transitions held.
    pub fn capacity(&self) -> usize {
        self.storage.capacity()
    }

    /// Steps of environment `env` waiting for their n-step window.
    pub fn pending(&self, env: usize) -> usize {
        self.accumulator.pending(env)
    }

    /// Writes the stored transitions and the pending steps into a snapshot.
    pub fn save_snapshot(&self, out: &mut SnapshotWriter) {
        self.storage.save_snapshot(out);
        self.accumulator.save_snapshot(out);
    }

    /// Reads what [`save_snapshot`](Self::save_snapshot) wrote.
    pub fn load_snapshot(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        self.storage.load_snapshot(input)?;
        self.accumulator.load_snapshot(input)
    }

    /// Discards all pending steps (e.g. after resetting the environments by hand).
    pub fn clear_pending(&mut self) {
        self.accumulator.clear();
    }

    /// Records one step of environment `env`.
    pub fn add(&mut self, env: usize, t: &Transition<'_>) -> Result<()> {
        let _profile = crate::profile::scope(crate::profile::Phase::Buffer);
        self.accumulator.check_env(env)?;
        self.storage.check_transition(t)?;
        self.accumulator.push(env, t, &mut self.storage, &mut |_| {});
        Ok(())
    }

    /// Records one vector-environment step: row `e` of `b` is environment `e`'s step.
    pub fn add_batch(&mut self, b: &TransitionBatch<'_>) -> Result<()> {
        let num_envs = self.accumulator.config().num_envs;
        if b.rows() != num_envs {
            return Err(CoreError::Shape(format!(
                "n-step buffer batch: expected one row per environment ({num_envs}), got {}",
                b.rows()
            )));
        }
        self.storage.check_batch(b)?;
        let (obs_dim, action_dim) = (self.storage.obs_dim(), self.storage.action_dim());
        for env in 0..num_envs {
            self.accumulator.push(env, &b.row(env, obs_dim, action_dim), &mut self.storage, &mut |_| {});
        }
        Ok(())
    }

    /// Samples `batch_size` completed transitions uniformly with replacement into `batch`
    /// (`batch.discounts` holds each `γ^m`).
    pub fn sample_into<R: Rng + ?Sized>(&self, batch_size: usize, rng: &mut R, batch: &mut Batch) -> Result<()> {
        let _profile = crate::profile::scope(crate::profile::Phase::Buffer);
        self.storage.sample_into(batch_size, rng, batch)
    }

    /// Allocating form of [`NStepReplayBuffer::sample_into`].
    pub fn sample<R: Rng + ?Sized>(&self, batch_size: usize, rng: &mut R) -> Result<Batch> {
        self.storage.sample(batch_size, rng)
    }
}
