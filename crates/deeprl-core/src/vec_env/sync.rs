//! [`SyncVecEnv`]: environments stepped one after another in the calling thread.

use crate::env::{Action, Env, EnvSpec, check_action};
use crate::error::{CoreError, Result};
use crate::seeding::SeedSequence;
use crate::snapshot::{SnapshotReader, SnapshotWriter};
use crate::space::Space;
use crate::vec_env::{FinishedEpisode, VecBatch, VecEnv, tag_env_index};

/// Steps its environments in the calling thread; `step` allocates nothing.
///
/// Generic over the environment type so a vector of one concrete type is statically
/// dispatched; the default `Box<dyn Env>` holds anything.
pub struct SyncVecEnv<E = Box<dyn Env>> {
    envs: Vec<E>,
    /// Index of `envs[0]` in the whole vector (non-zero inside a threaded worker).
    offset: usize,
    spec: EnvSpec,
    observation_space: Space,
    action_space: Space,
    batch: VecBatch,
    episode_returns: Vec<f64>,
    episode_lengths: Vec<usize>,
    needs_reset: bool,
}

impl<E: Env> SyncVecEnv<E> {
    /// A vector of `envs`; errors if it is empty or the environments' spaces differ.
    pub fn new(envs: Vec<E>) -> Result<Self> {
        Self::with_offset(envs, 0)
    }

    /// A vector of `num_envs` environments built by `make(i)`.
    pub fn from_fn(num_envs: usize, make: impl FnMut(usize) -> Result<E>) -> Result<Self> {
        super::check_num_envs(num_envs)?;
        Self::new((0..num_envs).map(make).collect::<Result<_>>()?)
    }

    pub(crate) fn with_offset(envs: Vec<E>, offset: usize) -> Result<Self> {
        let first =
            envs.first().ok_or_else(|| CoreError::InvalidArgument("a vector env needs at least one env".into()))?;
        let (observation_space, action_space) = (first.observation_space().clone(), first.action_space().clone());
        for (i, env) in envs.iter().enumerate().skip(1) {
            if env.observation_space() != &observation_space || env.action_space() != &action_space {
                return Err(CoreError::InvalidArgument(format!(
                    "env {} has spaces {} / {}, env {offset} has {observation_space} / {action_space}",
                    offset + i,
                    env.observation_space(),
                    env.action_space()
                )));
            }
        }
        let spec = first.spec().clone();
        let n = envs.len();
        Ok(Self {
            batch: VecBatch::new(n, observation_space.flat_dim()),
            envs,
            offset,
            spec,
            observation_space,
            action_space,
            episode_returns: vec![0.0; n],
            episode_lengths: vec![0; n],
            needs_reset: true,
        })
    }

    /// The environments.
    pub fn envs(&self) -> &[E] {
        &self.envs
    }

    /// The environments, mutably (stepping one directly desynchronises the batch; call
    /// `reset` afterwards).
    pub fn envs_mut(&mut self) -> &mut [E] {
        self.needs_reset = true;
        &mut self.envs
    }

    /// Unwraps, returning the environments.
    pub fn into_envs(self) -> Vec<E> {
        self.envs
    }

    fn reset_all(&mut self, seed: Option<u64>) -> Result<()> {
        self.needs_reset = true;
        let d = self.batch.obs_dim;
        self.batch.clear_step();
        for (i, env) in self.envs.iter_mut().enumerate() {
            let index = self.offset + i;
            let env_seed = seed.map(|s| SeedSequence::new(s).env_seed(index));
            let row = &mut self.batch.obs[i * d..(i + 1) * d];
            env.reset_into(env_seed, row).map_err(|e| tag_env_index(e, index))?;
        }
        self.episode_returns.fill(0.0);
        self.episode_lengths.fill(0);
        self.needs_reset = false;
        Ok(())
    }

    /// Checks the action count and every action before anything steps.
    pub(crate) fn check_actions(&self, actions: &[Action]) -> Result<()> {
        if self.needs_reset {
            return Err(CoreError::NeedsReset {
                env: self.spec.id.clone(),
                reason: "the vector env must be reset before stepping (after creation or a failed step)".into(),
            });
        }
        if actions.len() != self.envs.len() {
            return Err(CoreError::Shape(format!(
                "{} actions for a vector of {} environments",
                actions.len(),
                self.envs.len()
            )));
        }
        for (i, action) in actions.iter().enumerate() {
            check_action(&self.spec.id, &self.action_space, action).map_err(|e| tag_env_index(e, self.offset + i))?;
        }
        Ok(())
    }

    fn step_all(&mut self, actions: &[Action]) -> Result<()> {
        self.check_actions(actions)?;
        // Until the loop finishes, a failure leaves some envs stepped and others not.
        self.needs_reset = true;
        let d = self.batch.obs_dim;
        let batch = &mut self.batch;
        batch.episodes.clear();
        for (i, env) in self.envs.iter_mut().enumerate() {
            let index = self.offset + i;
            let row = &mut batch.obs[i * d..(i + 1) * d];
            let outcome = env.step_into(&actions[i], row).map_err(|e| tag_env_index(e, index))?;
            batch.rewards[i] = outcome.reward;
            batch.terminated[i] = outcome.terminated;
            batch.truncated[i] = outcome.truncated;
            self.episode_returns[i] += outcome.reward;
            self.episode_lengths[i] += 1;
            batch.has_final[i] = outcome.done();
            if outcome.done() {
                batch.final_obs[i * d..(i + 1) * d].copy_from_slice(row);
                batch.episodes.push(FinishedEpisode {
                    env_index: index,
                    episode_return: self.episode_returns[i],
                    length: self.episode_lengths[i],
                    terminated: outcome.terminated,
                    recorded: env.last_episode(),
                });
                self.episode_returns[i] = 0.0;
                self.episode_lengths[i] = 0;
                env.reset_into(None, row).map_err(|e| tag_env_index(e, index))?;
            }
        }
        self.needs_reset = false;
        Ok(())
    }
}

impl<E: Env> VecEnv for SyncVecEnv<E> {
    fn num_envs(&self) -> usize {
        self.envs.len()
    }

    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn observation_space(&self) -> &Space {
        &self.observation_space
    }

    fn action_space(&self) -> &Space {
        &self.action_space
    }

    fn reset(&mut self, seed: Option<u64>) -> Result<&VecBatch> {
        let _profile = crate::profile::scope(crate::profile::Phase::Env);
        self.reset_all(seed)?;
        Ok(&self.batch)
    }

    fn step(&mut self, actions: &[Action]) -> Result<&VecBatch> {
        let _profile = crate::profile::scope(crate::profile::Phase::Env);
        self.step_all(actions)?;
        Ok(&self.batch)
    }

    fn batch(&self) -> &VecBatch {
        &self.batch
    }

    fn save_snapshot(&self, out: &mut SnapshotWriter) -> Result<()> {
        if self.needs_reset {
            return Err(CoreError::NeedsReset {
                env: self.spec.id.clone(),
                reason: "a vector env that needs a reset has no state to save".into(),
            });
        }
        out.section("SyncVecEnv");
        out.usize(self.envs.len());
        for (i, env) in self.envs.iter().enumerate() {
            env.save_snapshot(out).map_err(|e| tag_env_index(e, self.offset + i))?;
        }
        out.f32s(&self.batch.obs);
        out.f64s(&self.episode_returns);
        out.usizes(&self.episode_lengths);
        Ok(())
    }

    fn load_snapshot(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        self.needs_reset = true;
        input.section("SyncVecEnv")?;
        let n = input.usize()?;
        input.check_len(n, self.envs.len(), "environments in the vector")?;
        for (i, env) in self.envs.iter_mut().enumerate() {
            env.load_snapshot(input).map_err(|e| tag_env_index(e, self.offset + i))?;
        }
        self.batch.clear_step();
        input.f32s_into(&mut self.batch.obs, "current observations")?;
        let returns = input.f64s()?;
        let lengths = input.usizes()?;
        input.check_len(returns.len(), self.envs.len(), "running episode returns")?;
        input.check_len(lengths.len(), self.envs.len(), "running episode lengths")?;
        self.episode_returns = returns;
        self.episode_lengths = lengths;
        self.needs_reset = false;
        Ok(())
    }
}
