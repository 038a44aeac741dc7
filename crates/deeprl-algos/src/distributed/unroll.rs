//! An actor's side of experience: step a vector env with a behaviour policy and package
//! `n_steps` of it as an [`Unroll`] message, with what a learner needs to correct for the
//! policy's staleness (the behaviour log-probabilities) and to bootstrap (the final
//! observations of truncated episodes and the states after the last step).

use deeprl_core::seeding::DeepRng;
use deeprl_core::vec_env::{VecEnv, actions_from_flat};
use deeprl_core::{Action, Space};

use crate::common::rollout::RolloutPolicy;
use crate::distributed::message::{Unroll, UnrollEpisode};
use crate::harness::Result;

/// Steps a vector env with a policy, one unroll at a time.
pub struct UnrollCollector {
    venv: Box<dyn VecEnv>,
    obs: Vec<f32>,
    flat_actions: Vec<f32>,
    env_actions: Vec<Action>,
    ended: Vec<bool>,
    obs_dim: usize,
    act_dim: usize,
    sequence: u64,
}

impl UnrollCollector {
    /// Resets every environment of `venv` from `seed` and starts counting unrolls at 0.
    pub fn new(mut venv: Box<dyn VecEnv>, seed: u64) -> Result<Self> {
        let (obs_dim, act_dim, n) = (venv.obs_dim(), venv.action_space().flat_dim(), venv.num_envs());
        let obs = venv.reset(Some(seed))?.obs().to_vec();
        Ok(Self {
            venv,
            obs,
            flat_actions: vec![0.0; n * act_dim],
            env_actions: Vec::with_capacity(n),
            ended: Vec::with_capacity(n),
            obs_dim,
            act_dim,
            sequence: 0,
        })
    }

    /// The environments' action space.
    pub fn action_space(&self) -> &Space {
        self.venv.action_space()
    }

    /// The next `n_steps` steps of every environment under `policy`, as actor `actor`'s
    /// unroll collected with parameters `params_version`.
    pub fn collect(
        &mut self,
        policy: &mut dyn RolloutPolicy,
        rng: &mut DeepRng,
        n_steps: usize,
        actor: u64,
        params_version: u64,
    ) -> Result<Unroll> {
        let (n, d, a) = (self.venv.num_envs(), self.obs_dim, self.act_dim);
        let len = n_steps * n;
        let mut u = Unroll {
            actor,
            sequence: self.sequence,
            params_version,
            n_steps,
            num_envs: n,
            obs_dim: d,
            act_dim: a,
            obs: Vec::with_capacity(len * d),
            next_obs: Vec::new(),
            actions: vec![0.0; len * a],
            behaviour_log_probs: vec![0.0; len],
            rewards: Vec::with_capacity(len),
            terminated: Vec::with_capacity(len),
            truncated: Vec::with_capacity(len),
            final_index: Vec::new(),
            final_obs: Vec::new(),
            episodes: Vec::new(),
        };
        for t in 0..n_steps {
            u.obs.extend_from_slice(&self.obs);
            let actions = &mut u.actions[t * n * a..(t + 1) * n * a];
            let log_probs = &mut u.behaviour_log_probs[t * n..(t + 1) * n];
            policy.act(&self.obs, n, rng, actions, log_probs)?;
            self.flat_actions.copy_from_slice(actions);
            if let Space::Box(b) = self.venv.action_space() {
                // The env gets the sample clipped to its bounds; the unroll keeps the sample,
                // whose log-probability the policy computed.
                self.flat_actions.chunks_exact_mut(a).for_each(|c| b.clip(c));
            }
            actions_from_flat(self.venv.action_space(), &self.flat_actions, &mut self.env_actions)?;
            let batch = self.venv.step(&self.env_actions)?;
            self.obs.copy_from_slice(batch.obs());
            self.ended.clear();
            self.ended.extend((0..n).map(|i| batch.terminated()[i] || batch.truncated()[i]));
            policy.episodes_ended(&self.ended);
            for i in 0..n {
                let (term, trunc) = (batch.terminated()[i], batch.truncated()[i]);
                u.rewards.push(batch.rewards()[i] as f32);
                u.terminated.push(term);
                u.truncated.push(trunc && !term);
                if trunc && !term {
                    let last = batch.final_obs(i).unwrap_or(&self.obs[i * d..(i + 1) * d]);
                    u.final_index.push(t * n + i);
                    u.final_obs.extend_from_slice(last);
                }
            }
            for ep in batch.episodes() {
                let (episode_return, length) = ep.recorded.unwrap_or((ep.episode_return, ep.length));
                u.episodes.push(UnrollEpisode { row: t, episode_return, length });
            }
        }
        u.next_obs = self.obs.clone();
        self.sequence += 1;
        Ok(u)
    }
}
