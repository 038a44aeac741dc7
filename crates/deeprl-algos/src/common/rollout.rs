//! The on-policy rollout collector shared by A2C, PPO and TRPO.
//!
//! [`RolloutCollector`] steps a [`VecEnv`] for `n_steps` with a [`RolloutPolicy`] and fills a
//! [`RolloutBuffer`], time-major `[T][num_envs]` like [`deeprl_core::returns`] expects:
//! observations (normalised, as the policy saw them), actions, log-probabilities, values,
//! rewards (normalised if asked), `terminated`/`truncated` flags and, for truncated steps, the
//! value of the real final observation ([`VecBatch::final_obs`]), so GAE bootstraps a time-limit
//! cut from the state it really reached and a terminal state from nothing.
//!
//! Observation and reward normalisation follow SB3's `VecNormalize` (running mean/variance of
//! observations; rewards divided by the running standard deviation of the discounted return;
//! both clipped to ±10 by default). Their statistics are serialisable so checkpoints keep them
//! and evaluation uses the same normalisation as training.

use deeprl_core::returns::{Rollout, gae_into, n_step_targets_into};
use deeprl_core::seeding::DeepRng;
use deeprl_core::snapshot::{SnapshotReader, SnapshotWriter};
use deeprl_core::space::Space;
use deeprl_core::vec_env::{SyncVecEnv, VecBatch, VecEnv, actions_from_flat};
use deeprl_core::wrappers::RunningMeanStd;
use deeprl_core::{Action, CoreError, Env};
use serde::{Deserialize, Serialize};

use crate::harness::{HarnessError, Result};

/// Gymnasium's epsilon in the normalisation denominator √(var + ε).
const DEFAULT_EPSILON: f64 = 1e-8;

/// A policy with a value function, as the collector needs it.
pub trait RolloutPolicy {
    /// For `n` observations `obs [n × obs_dim]` (already normalised): samples one action per row
    /// with noise from `rng` into `actions [n × act_dim]` (a discrete action is its index as f32),
    /// and writes its log-probability into `log_probs [n]` and the state value into `values [n]`.
    fn act_and_value(
        &mut self,
        obs: &[f32],
        n: usize,
        rng: &mut DeepRng,
        actions: &mut [f32],
        log_probs: &mut [f32],
        values: &mut [f32],
    ) -> Result<()>;

    /// The state values of `n` observations `obs [n × obs_dim]` into `values [n]`.
    fn values(&mut self, obs: &[f32], n: usize, values: &mut [f32]) -> Result<()>;

    /// [`act_and_value`](Self::act_and_value) without the values, for callers that do not
    /// use them (the distributed actors: their learner computes values itself); a policy
    /// with a separate value network skips its forward pass.
    fn act(
        &mut self,
        obs: &[f32],
        n: usize,
        rng: &mut DeepRng,
        actions: &mut [f32],
        log_probs: &mut [f32],
    ) -> Result<()> {
        let mut values = vec![0.0; n];
        self.act_and_value(obs, n, rng, actions, log_probs, &mut values)
    }

    /// Told after each step of the distributed actors' collector which environments' episodes
    /// ended (`ended [n]`), so a recurrent policy can reset their state; stateless policies
    /// ignore it.
    fn episodes_ended(&mut self, _ended: &[bool]) {}
}

/// Running observation normalisation `clip((obs − mean) / √(var + 1e-8), ±clip)`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ObsNormalizer {
    /// The running statistics.
    pub rms: RunningMeanStd,
    /// Bound of the normalised values.
    pub clip: f32,
}

impl ObsNormalizer {
    /// Fresh statistics for `dim` coordinates.
    pub fn new(dim: usize, clip: f32) -> Self {
        Self { rms: RunningMeanStd::new(dim), clip }
    }

    /// Normalises `obs` (any number of rows) in place with the current statistics.
    pub fn normalize(&self, obs: &mut [f32]) {
        let dim = self.rms.dim().max(1);
        for row in obs.chunks_exact_mut(dim) {
            self.rms.normalize(row, DEFAULT_EPSILON, Some(self.clip));
        }
    }

    /// Checks the statistics fit observations of `dim` values (after loading a checkpoint).
    pub fn validate(&self, dim: usize) -> Result<()> {
        self.rms.validate(dim)?;
        if !(self.clip.is_finite() && self.clip > 0.0) {
            return Err(HarnessError::InvalidArgument(format!(
                "observation normalisation clip {} must be positive",
                self.clip
            )));
        }
        Ok(())
    }
}

/// Reward scaling by the running standard deviation of the discounted return (SB3's
/// `VecNormalize(norm_reward=True)`): `r / √(var(G) + 1e-8)` clipped to ±clip, where
/// `G ← γG + r` per environment and is reset at episode ends.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RewardNormalizer {
    /// Running statistics of the discounted return (one coordinate).
    pub rms: RunningMeanStd,
    /// The running discounted return of each environment.
    pub returns: Vec<f64>,
    /// Discount of the running return.
    pub gamma: f64,
    /// Bound of the scaled rewards.
    pub clip: f32,
}

impl RewardNormalizer {
    /// Fresh statistics for `num_envs` environments.
    pub fn new(num_envs: usize, gamma: f64, clip: f32) -> Self {
        Self { rms: RunningMeanStd::new(1), returns: vec![0.0; num_envs], gamma, clip }
    }

    /// Scales one step's rewards of all environments (updating the statistics) into `out`.
    fn scale(&mut self, batch: &VecBatch, out: &mut [f32]) {
        let mut returns_f32 = [0.0f32; 1];
        for (i, g) in self.returns.iter_mut().enumerate() {
            *g = *g * self.gamma + batch.rewards()[i];
            returns_f32[0] = *g as f32;
            self.rms.update_batch(&returns_f32);
        }
        let scale = 1.0 / (self.rms.var[0] + DEFAULT_EPSILON).sqrt();
        for (i, o) in out.iter_mut().enumerate() {
            *o = ((batch.rewards()[i] * scale) as f32).clamp(-self.clip, self.clip);
            if batch.done(i) {
                self.returns[i] = 0.0;
            }
        }
    }
}

/// Normalisation statistics as a checkpoint stores them: readable values, plus every f64 as
/// its exact bit pattern (serde_json's default float parser is not exactly round-trip), so a
/// resumed run continues bit for bit.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct NormalizationState {
    /// Observation normalisation, if on.
    pub obs: Option<ObsNormalizer>,
    /// Reward normalisation, if on.
    pub reward: Option<RewardNormalizer>,
    /// `f64::to_bits` of every statistic: observation means, variances, count, then reward
    /// means, variances, running returns, count.
    #[serde(default)]
    pub exact_bits: Vec<u64>,
}

impl NormalizationState {
    /// The collector's current statistics.
    pub fn capture(collector: &RolloutCollector) -> Self {
        let mut state = Self {
            obs: collector.obs_normalizer().cloned(),
            reward: collector.reward_normalizer().cloned(),
            exact_bits: Vec::new(),
        };
        state.exact_bits = state.values_mut().into_iter().map(|v| v.to_bits()).collect();
        state
    }

    /// Every f64 statistic, in a fixed order.
    fn values_mut(&mut self) -> Vec<&mut f64> {
        let mut out: Vec<&mut f64> = Vec::new();
        if let Some(o) = &mut self.obs {
            out.extend(o.rms.mean.iter_mut().chain(o.rms.var.iter_mut()));
            out.push(&mut o.rms.count);
        }
        if let Some(r) = &mut self.reward {
            out.extend(r.rms.mean.iter_mut().chain(r.rms.var.iter_mut()).chain(r.returns.iter_mut()));
            out.push(&mut r.rms.count);
        }
        out
    }

    /// Installs the statistics into `collector` (exact values when the bit patterns fit;
    /// running returns are resized to the collector's number of environments).
    pub fn restore(mut self, collector: &mut RolloutCollector) -> Result<()> {
        let bits = std::mem::take(&mut self.exact_bits);
        let mut values = self.values_mut();
        if bits.len() == values.len() {
            for (v, b) in values.iter_mut().zip(&bits) {
                **v = f64::from_bits(*b);
            }
        }
        drop(values);
        let n = collector.num_envs();
        let reward = self.reward.map(|mut r| {
            r.returns.resize(n, 0.0);
            r
        });
        collector.set_normalizers(self.obs, reward)
    }
}

/// One rollout of `n_steps × num_envs` transitions, time-major.
#[derive(Clone, Debug)]
pub struct RolloutBuffer {
    /// Steps per environment `T`.
    pub n_steps: usize,
    /// Number of environments `N`.
    pub num_envs: usize,
    /// Values per observation.
    pub obs_dim: usize,
    /// Values per (flat) action.
    pub act_dim: usize,
    /// Observations the policy acted on, `[T][N][obs_dim]` (normalised).
    pub obs: Vec<f32>,
    /// Actions taken (before any clipping to the action space), `[T][N][act_dim]`.
    pub actions: Vec<f32>,
    /// Log-probability of each action under the policy that took it, `[T][N]`.
    pub log_probs: Vec<f32>,
    /// Value estimate of each observation, `[T][N]`.
    pub values: Vec<f32>,
    /// Rewards (normalised if reward normalisation is on), `[T][N]`.
    pub rewards: Vec<f32>,
    /// The step reached a terminal state, `[T][N]`.
    pub terminated: Vec<bool>,
    /// The step was truncated (time limit), `[T][N]`.
    pub truncated: Vec<bool>,
    /// For truncated steps, the value of the real final observation; 0 elsewhere. `[T][N]`.
    pub final_values: Vec<f32>,
    /// Value of each environment's observation after the last step, `[N]`.
    pub last_values: Vec<f32>,
    /// Advantage estimates (after [`compute_gae`](Self::compute_gae) or
    /// [`compute_n_step`](Self::compute_n_step)), `[T][N]`.
    pub advantages: Vec<f32>,
    /// Value targets, `[T][N]`.
    pub returns: Vec<f32>,
}

impl RolloutBuffer {
    /// An empty (zeroed) buffer.
    pub fn new(n_steps: usize, num_envs: usize, obs_dim: usize, act_dim: usize) -> Self {
        let len = n_steps * num_envs;
        Self {
            n_steps,
            num_envs,
            obs_dim,
            act_dim,
            obs: vec![0.0; len * obs_dim],
            actions: vec![0.0; len * act_dim],
            log_probs: vec![0.0; len],
            values: vec![0.0; len],
            rewards: vec![0.0; len],
            terminated: vec![false; len],
            truncated: vec![false; len],
            final_values: vec![0.0; len],
            last_values: vec![0.0; num_envs],
            advantages: vec![0.0; len],
            returns: vec![0.0; len],
        }
    }

    /// Number of transitions `T × N`.
    pub fn len(&self) -> usize {
        self.n_steps * self.num_envs
    }

    /// Whether the buffer holds no transition.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The rollout view the return functions take.
    pub fn rollout(&self) -> Rollout<'_> {
        Rollout {
            num_envs: self.num_envs,
            rewards: &self.rewards,
            values: &self.values,
            terminated: &self.terminated,
            truncated: &self.truncated,
            final_values: &self.final_values,
            last_values: &self.last_values,
        }
    }

    /// GAE(λ) advantages and `returns = advantages + values` (notes eq. 51–52).
    pub fn compute_gae(&mut self, gamma: f32, lambda: f32) -> Result<()> {
        let _profile = deeprl_core::profile::scope(deeprl_core::profile::Phase::Buffer);
        let mut advantages = std::mem::take(&mut self.advantages);
        let mut returns = std::mem::take(&mut self.returns);
        let result = gae_into(&self.rollout(), gamma, lambda, &mut advantages, &mut returns);
        self.advantages = advantages;
        self.returns = returns;
        Ok(result?)
    }

    /// n-step targets as returns and `advantages = returns − values` (notes eq. 50).
    pub fn compute_n_step(&mut self, gamma: f32, n: usize) -> Result<()> {
        let mut returns = std::mem::take(&mut self.returns);
        let result = n_step_targets_into(&self.rollout(), gamma, n, &mut returns);
        self.returns = returns;
        result?;
        for ((a, r), v) in self.advantages.iter_mut().zip(&self.returns).zip(&self.values) {
            *a = r - v;
        }
        Ok(())
    }
}

/// An episode that ended during a rollout.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EpisodeEnd {
    /// Row of the rollout in which it ended (0-based): it ended at environment step
    /// `start + (row + 1) × num_envs` of the run.
    pub row: usize,
    /// Undiscounted return with the environment's raw rewards.
    pub episode_return: f64,
    /// Length in steps.
    pub length: usize,
}

/// Steps a vector env with a policy, writing rollouts (see the module docs).
pub struct RolloutCollector {
    venv: Box<dyn VecEnv>,
    action_space: Space,
    obs_dim: usize,
    act_dim: usize,
    /// The (normalised) observation each environment holds now, `[N × obs_dim]`.
    obs: Vec<f32>,
    obs_norm: Option<ObsNormalizer>,
    reward_norm: Option<RewardNormalizer>,
    flat_actions: Vec<f32>,
    env_actions: Vec<Action>,
    final_obs: Vec<f32>,
    final_index: Vec<usize>,
    final_values: Vec<f32>,
    started: bool,
}

impl RolloutCollector {
    /// A collector over `venv`, with optional observation and reward normalisation. Only
    /// `Discrete` and `Box` action spaces are supported.
    pub fn new(
        venv: Box<dyn VecEnv>,
        obs_norm: Option<ObsNormalizer>,
        reward_norm: Option<RewardNormalizer>,
    ) -> Result<Self> {
        let action_space = venv.action_space().clone();
        let act_dim = match &action_space {
            Space::Discrete(_) => 1,
            Space::Box(b) => b.dim(),
            other => {
                return Err(HarnessError::InvalidArgument(format!(
                    "{}: on-policy algorithms support Discrete and Box action spaces, not {other}",
                    venv.spec().id
                )));
            }
        };
        let (n, obs_dim) = (venv.num_envs(), venv.obs_dim());
        if let Some(norm) = &obs_norm {
            norm.validate(obs_dim)?;
        }
        if let Some(norm) = &reward_norm
            && norm.returns.len() != n
        {
            return Err(HarnessError::InvalidArgument(format!(
                "reward normalisation holds {} running returns for {n} environments",
                norm.returns.len()
            )));
        }
        Ok(Self {
            venv,
            action_space,
            obs_dim,
            act_dim,
            obs: vec![0.0; n * obs_dim],
            obs_norm,
            reward_norm,
            flat_actions: vec![0.0; n * act_dim],
            env_actions: Vec::with_capacity(n),
            final_obs: vec![0.0; n * obs_dim],
            final_index: Vec::with_capacity(n),
            final_values: vec![0.0; n],
            started: false,
        })
    }

    /// The (normalised) observation each environment holds now, `[N × obs_dim]`: the successor
    /// of the last collected row.
    pub fn current_obs(&self) -> &[f32] {
        &self.obs
    }

    /// Number of environments.
    pub fn num_envs(&self) -> usize {
        self.venv.num_envs()
    }

    /// Values per observation.
    pub fn obs_dim(&self) -> usize {
        self.obs_dim
    }

    /// Values per flat action (1 for a discrete action).
    pub fn act_dim(&self) -> usize {
        self.act_dim
    }

    /// The action space of one environment.
    pub fn action_space(&self) -> &Space {
        &self.action_space
    }

    /// The vector env.
    pub fn vec_env(&self) -> &dyn VecEnv {
        self.venv.as_ref()
    }

    /// The observation normalisation, if on.
    pub fn obs_normalizer(&self) -> Option<&ObsNormalizer> {
        self.obs_norm.as_ref()
    }

    /// The reward normalisation, if on.
    pub fn reward_normalizer(&self) -> Option<&RewardNormalizer> {
        self.reward_norm.as_ref()
    }

    /// Replaces the normalisers (e.g. with statistics loaded from a checkpoint); they must fit
    /// the observation size and the number of environments.
    pub fn set_normalizers(
        &mut self,
        obs_norm: Option<ObsNormalizer>,
        reward_norm: Option<RewardNormalizer>,
    ) -> Result<()> {
        if let Some(norm) = &obs_norm {
            norm.validate(self.obs_dim)?;
        }
        if let Some(norm) = &reward_norm
            && norm.returns.len() != self.venv.num_envs()
        {
            return Err(HarnessError::InvalidArgument(format!(
                "reward normalisation holds {} running returns for {} environments",
                norm.returns.len(),
                self.venv.num_envs()
            )));
        }
        self.obs_norm = obs_norm;
        self.reward_norm = reward_norm;
        Ok(())
    }

    /// Normalises `obs` (rows of `obs_dim`) in place with the frozen statistics (for acting
    /// outside training); a no-op without observation normalisation.
    pub fn normalize_obs(&self, obs: &mut [f32]) {
        if let Some(norm) = &self.obs_norm {
            norm.normalize(obs);
        }
    }

    /// Writes the environments and the observations they hold now (for an exact resume; the
    /// normalisers' statistics are saved with the checkpoint).
    pub fn save_snapshot(&self, out: &mut SnapshotWriter) -> Result<()> {
        if !self.started {
            return Err(HarnessError::InvalidArgument("the rollout has not started; nothing to save".into()));
        }
        out.section("RolloutCollector");
        self.venv.save_snapshot(out)?;
        out.f32s(&self.obs);
        Ok(())
    }

    /// Restores what [`save_snapshot`](Self::save_snapshot) wrote; the next `collect`
    /// continues from the saved observations without a reset.
    pub fn load_snapshot(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        input.section("RolloutCollector")?;
        self.venv.load_snapshot(input)?;
        input.f32s_into(&mut self.obs, "the collector's observations")?;
        self.started = true;
        Ok(())
    }

    /// Resets every environment (environment `i` seeded from `seed` as
    /// [`VecEnv::reset`] does) and starts a fresh rollout stream.
    pub fn reset(&mut self, seed: u64) -> Result<()> {
        let batch = self.venv.reset(Some(seed))?;
        self.obs.copy_from_slice(batch.obs());
        if let Some(norm) = &mut self.obs_norm {
            norm.rms.update_batch(&self.obs);
            norm.normalize(&mut self.obs);
        }
        if let Some(norm) = &mut self.reward_norm {
            norm.returns.fill(0.0);
        }
        self.started = true;
        Ok(())
    }

    /// Fills `buffer` with the next `buffer.n_steps` steps of every environment, and
    /// `buffer.last_values` with the values of the observations held after them. Episodes that
    /// ended are appended to `episodes`. Advantages are left for the caller to compute.
    pub fn collect(
        &mut self,
        policy: &mut dyn RolloutPolicy,
        rng: &mut DeepRng,
        buffer: &mut RolloutBuffer,
        episodes: &mut Vec<EpisodeEnd>,
    ) -> Result<()> {
        let n = self.venv.num_envs();
        if buffer.num_envs != n || buffer.obs_dim != self.obs_dim || buffer.act_dim != self.act_dim {
            return Err(HarnessError::InvalidArgument(format!(
                "rollout buffer for {} envs × obs {} × action {}, collector has {n} × {} × {}",
                buffer.num_envs, buffer.obs_dim, buffer.act_dim, self.obs_dim, self.act_dim
            )));
        }
        if !self.started {
            return Err(HarnessError::Env(CoreError::NeedsReset {
                env: self.venv.spec().id.clone(),
                reason: "the rollout collector must be reset before collecting".into(),
            }));
        }
        let (d, a) = (self.obs_dim, self.act_dim);
        for t in 0..buffer.n_steps {
            let row = t * n..(t + 1) * n;
            buffer.obs[t * n * d..(t + 1) * n * d].copy_from_slice(&self.obs);
            policy.act_and_value(
                &self.obs,
                n,
                rng,
                &mut buffer.actions[t * n * a..(t + 1) * n * a],
                &mut buffer.log_probs[row.clone()],
                &mut buffer.values[row.clone()],
            )?;
            self.flat_actions.copy_from_slice(&buffer.actions[t * n * a..(t + 1) * n * a]);
            if let Space::Box(b) = &self.action_space {
                // The environment gets the sample clipped to its bounds; the buffer keeps the
                // sample itself, whose log-probability the policy computed (as SB3).
                for chunk in self.flat_actions.chunks_exact_mut(a) {
                    b.clip(chunk);
                }
            }
            actions_from_flat(&self.action_space, &self.flat_actions, &mut self.env_actions)?;
            let batch = self.venv.step(&self.env_actions)?;

            // Observations: update the running statistics with the new batch, then normalise.
            self.obs.copy_from_slice(batch.obs());
            if let Some(norm) = &mut self.obs_norm {
                norm.rms.update_batch(&self.obs);
                norm.normalize(&mut self.obs);
            }
            match &mut self.reward_norm {
                Some(norm) => norm.scale(batch, &mut buffer.rewards[row.clone()]),
                None => {
                    for (out, r) in buffer.rewards[row.clone()].iter_mut().zip(batch.rewards()) {
                        *out = *r as f32;
                    }
                }
            }
            self.final_index.clear();
            for i in 0..n {
                let (term, trunc) = (batch.terminated()[i], batch.truncated()[i]);
                buffer.terminated[t * n + i] = term;
                buffer.truncated[t * n + i] = trunc && !term;
                buffer.final_values[t * n + i] = 0.0;
                if trunc
                    && !term
                    && let Some(last) = batch.final_obs(i)
                {
                    let k = self.final_index.len();
                    self.final_obs[k * d..(k + 1) * d].copy_from_slice(last);
                    self.final_index.push(i);
                }
            }
            for ep in batch.episodes() {
                let (episode_return, length) = ep.recorded.unwrap_or((ep.episode_return, ep.length));
                episodes.push(EpisodeEnd { row: t, episode_return, length });
            }
            // Truncated steps bootstrap from the value of the real final observation.
            let k = self.final_index.len();
            if k > 0 {
                let finals = &mut self.final_obs[..k * d];
                if let Some(norm) = &self.obs_norm {
                    norm.normalize(finals);
                }
                policy.values(finals, k, &mut self.final_values[..k])?;
                for (j, &i) in self.final_index.iter().enumerate() {
                    buffer.final_values[t * n + i] = self.final_values[j];
                }
            }
        }
        policy.values(&self.obs, n, &mut buffer.last_values)?;
        Ok(())
    }
}

/// Explained variance 1 − Var(R − V)/Var(R) of value predictions (NaN if the targets are constant).
pub(crate) fn explained_variance(values: &[f32], returns: &[f32]) -> f64 {
    let n = returns.len().max(1) as f64;
    let mean = |x: &mut dyn Iterator<Item = f64>| x.sum::<f64>() / n;
    let r_mean = mean(&mut returns.iter().map(|&r| f64::from(r)));
    let r_var = mean(&mut returns.iter().map(|&r| (f64::from(r) - r_mean).powi(2)));
    let d_mean = mean(&mut returns.iter().zip(values).map(|(&r, &v)| f64::from(r - v)));
    let d_var = mean(&mut returns.iter().zip(values).map(|(&r, &v)| (f64::from(r - v) - d_mean).powi(2)));
    if r_var == 0.0 { f64::NAN } else { 1.0 - d_var / r_var }
}

/// Builds `n` copies of `env` (with [`Env::boxed_clone`]) in a synchronous vector env.
pub(crate) fn replicate_env(env: Box<dyn Env>, n: usize) -> Result<Box<dyn VecEnv>> {
    deeprl_core::vec_env::check_num_envs(n)?;
    let mut envs = Vec::with_capacity(n);
    for _ in 1..n {
        let copy = env.boxed_clone().ok_or_else(|| {
            HarnessError::InvalidArgument(format!(
                "{} cannot be copied into {n} vectorised environments (boxed_clone is unsupported); \
                 build the vector env yourself and use with_vec_env",
                env.spec().id
            ))
        })?;
        envs.push(copy);
    }
    envs.insert(0, env);
    Ok(Box::new(SyncVecEnv::new(envs)?))
}

/// Converts a flat action of `space` (clipping continuous ones to the bounds).
pub(crate) fn flat_to_action(space: &Space, flat: &mut [f32]) -> Result<Action> {
    match space {
        Space::Discrete(_) => Ok(Action::Discrete(flat[0] as usize)),
        Space::Box(b) => {
            b.clip(flat);
            Ok(Action::Continuous(flat.to_vec()))
        }
        other => Err(HarnessError::InvalidArgument(format!("unsupported action space {other}"))),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use deeprl_core::vec_env::SyncVecEnv;
    use deeprl_core::wrappers::TimeLimit;

    /// Always action 0 with log-probability −0.5; the value of an observation is its first entry.
    struct FirstCoordinate;

    impl RolloutPolicy for FirstCoordinate {
        fn act_and_value(
            &mut self,
            obs: &[f32],
            n: usize,
            _rng: &mut DeepRng,
            actions: &mut [f32],
            log_probs: &mut [f32],
            values: &mut [f32],
        ) -> Result<()> {
            actions.fill(0.0);
            log_probs.fill(-0.5);
            self.values(obs, n, values)
        }

        fn values(&mut self, obs: &[f32], n: usize, values: &mut [f32]) -> Result<()> {
            let d = obs.len() / n;
            for (v, row) in values.iter_mut().zip(obs.chunks_exact(d)) {
                *v = row[0];
            }
            Ok(())
        }
    }

    fn cartpole_collector(num_envs: usize, max_steps: usize) -> RolloutCollector {
        let venv = SyncVecEnv::from_fn(num_envs, |_| {
            let env = deeprl_envs::registry::make_unwrapped("CartPole-v1")?;
            Ok(Box::new(TimeLimit::new(env, max_steps)) as Box<dyn deeprl_core::Env>)
        })
        .map_err(HarnessError::from);
        let venv = match venv {
            Ok(v) => v,
            Err(e) => panic!("building CartPole: {e}"),
        };
        match RolloutCollector::new(Box::new(venv), None, None) {
            Ok(c) => c,
            Err(e) => panic!("collector: {e}"),
        }
    }

    #[test]
    fn truncated_steps_carry_the_value_of_their_final_observation() -> Result<()> {
        // CartPole always pushing left with a time limit of 3 steps: every third step truncates
        // (the pole cannot fall in 3 steps), so GAE must bootstrap from the real final state.
        let mut collector = cartpole_collector(2, 3);
        collector.reset(7)?;
        let mut buffer = RolloutBuffer::new(6, 2, 4, 1);
        let mut episodes = Vec::new();
        let mut rng = deeprl_core::seeding::rng_from_seed(0);
        collector.collect(&mut FirstCoordinate, &mut rng, &mut buffer, &mut episodes)?;
        assert_eq!(episodes.len(), 4, "two truncated episodes per env");
        assert!(episodes.iter().all(|e| e.length == 3 && e.episode_return == 3.0));
        for t in 0..6 {
            for i in 0..2 {
                let idx = t * 2 + i;
                assert!(!buffer.terminated[idx]);
                assert_eq!(buffer.truncated[idx], t % 3 == 2, "step {t} env {i}");
                if buffer.truncated[idx] {
                    // The next row is the reset observation; the final value is not its value.
                    assert_ne!(buffer.final_values[idx], 0.0);
                    if t + 1 < 6 {
                        assert_ne!(buffer.final_values[idx], buffer.values[idx + 2]);
                    }
                }
            }
        }
        // The last observation's value is the policy's value of the current obs.
        assert_eq!(buffer.last_values[0], collector.obs[0]);
        // GAE with γ = 1, λ = 1 on a truncated step: A = r + V(final) − V(s).
        buffer.compute_gae(1.0, 1.0)?;
        let idx = 2 * 2;
        let expected = buffer.rewards[idx] + buffer.final_values[idx] - buffer.values[idx];
        assert!((buffer.advantages[idx] - expected).abs() < 1e-6);
        Ok(())
    }

    #[test]
    fn reward_normalisation_divides_by_the_return_std() -> Result<()> {
        let venv = SyncVecEnv::from_fn(1, |_| deeprl_envs::make("CartPole-v1"))?;
        let mut collector = RolloutCollector::new(Box::new(venv), None, Some(RewardNormalizer::new(1, 0.5, 10.0)))?;
        collector.reset(1)?;
        let mut buffer = RolloutBuffer::new(3, 1, 4, 1);
        let mut rng = deeprl_core::seeding::rng_from_seed(0);
        collector.collect(&mut FirstCoordinate, &mut rng, &mut buffer, &mut Vec::new())?;
        // Returns G = 1, 1.5, 1.75 merged into statistics that start at mean 0, var 1, count 1e-4.
        let mut rms = RunningMeanStd::new(1);
        let mut expected = Vec::new();
        for g in [1.0f32, 1.5, 1.75] {
            rms.update_batch(&[g]);
            // Reward 1 scaled by 1/√(var + ε), clipped to ±10.
            expected.push(((1.0 / (rms.var[0] + DEFAULT_EPSILON).sqrt()) as f32).min(10.0));
        }
        for (got, want) in buffer.rewards.iter().zip(&expected) {
            assert!((got - want).abs() < 1e-5, "{got} vs {want}");
        }
        Ok(())
    }
    #[test]
    fn running_return_of_the_reward_normaliser_restarts_after_a_truncation() -> Result<()> {
        // CartPole with a 2-step limit (the pole cannot fall that fast): rewards are all 1 and
        // every second step truncates. With γ = ½ the running return is G = 1, 1.5 | 1, 1.5 —
        // SB3's VecNormalize zeroes it at every done, truncations included (without the reset
        // the third value would be 1.75).
        let venv = SyncVecEnv::from_fn(1, |_| {
            let env = deeprl_envs::registry::make_unwrapped("CartPole-v1")?;
            Ok(Box::new(TimeLimit::new(env, 2)) as Box<dyn deeprl_core::Env>)
        })?;
        let mut collector = RolloutCollector::new(Box::new(venv), None, Some(RewardNormalizer::new(1, 0.5, 10.0)))?;
        collector.reset(3)?;
        let mut buffer = RolloutBuffer::new(4, 1, 4, 1);
        let mut rng = deeprl_core::seeding::rng_from_seed(0);
        collector.collect(&mut FirstCoordinate, &mut rng, &mut buffer, &mut Vec::new())?;
        assert_eq!(buffer.truncated, [false, true, false, true]);
        let mut rms = RunningMeanStd::new(1);
        for (t, g) in [1.0f32, 1.5, 1.0, 1.5].into_iter().enumerate() {
            rms.update_batch(&[g]);
            // Reward 1 scaled by 1/√(var + ε), clipped to ±10 (the first step, with var ≈ 0, is).
            let want = ((1.0 / (rms.var[0] + DEFAULT_EPSILON).sqrt()) as f32).min(10.0);
            assert!((buffer.rewards[t] - want).abs() < 1e-5, "step {t}: {} vs {want}", buffer.rewards[t]);
        }
        let norm = collector.reward_normalizer().map(|n| (n.returns[0], n.rms.count));
        assert_eq!(norm, Some((0.0, RunningMeanStd::INITIAL_COUNT + 4.0)));
        Ok(())
    }

    #[test]
    fn observation_statistics_skip_the_final_observation_which_is_normalised_for_bootstrapping() -> Result<()> {
        // As SB3's VecNormalize: the running statistics see the reset observation and every
        // observation returned by step (the next episode's first one after a done), never the
        // real final observation; that one is normalised with the statistics of its step to
        // bootstrap the truncated step's value.
        let make = || {
            SyncVecEnv::from_fn(1, |_| {
                let env = deeprl_envs::registry::make_unwrapped("CartPole-v1")?;
                Ok(Box::new(TimeLimit::new(env, 3)) as Box<dyn deeprl_core::Env>)
            })
        };
        let mut collector = RolloutCollector::new(Box::new(make()?), Some(ObsNormalizer::new(4, 10.0)), None)?;
        collector.reset(11)?;
        let mut buffer = RolloutBuffer::new(4, 1, 4, 1);
        let mut rng = deeprl_core::seeding::rng_from_seed(0);
        collector.collect(&mut FirstCoordinate, &mut rng, &mut buffer, &mut Vec::new())?;
        // The same environment stepped by hand with the policy's action (always 0).
        let mut shadow = make()?;
        let mut rms = RunningMeanStd::new(4);
        rms.update_batch(shadow.reset(Some(11))?.obs());
        let mut expected_final_value = None;
        for t in 0..4 {
            let batch = shadow.step(&[Action::Discrete(0)])?;
            rms.update_batch(batch.obs());
            if let Some(last) = batch.final_obs(0) {
                assert_eq!(t, 2, "the 3-step limit truncates the third step");
                let mut z = last.to_vec();
                rms.normalize(&mut z, DEFAULT_EPSILON, Some(10.0));
                expected_final_value = Some(z[0]);
            }
        }
        let stats = collector.obs_normalizer().map(|n| n.rms.clone());
        assert_eq!(stats.as_ref().map(|s| s.count), Some(RunningMeanStd::INITIAL_COUNT + 5.0));
        assert_eq!(stats, Some(rms), "statistics of the reset and stepped observations only");
        assert!(buffer.truncated[2]);
        assert_eq!(Some(buffer.final_values[2]), expected_final_value);
        Ok(())
    }
}
