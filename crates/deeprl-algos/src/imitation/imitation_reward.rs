//! The imitation reward of notes §2.4, r(s, a) = log π*(a|s), as an environment wrapper: an RL
//! algorithm trained on the wrapped env is rewarded for taking the actions the expert would.

use deeprl_core::{Action, Env, EnvSpec, Space, StepOutcome};

use crate::common::expert::ExpertLogProb;

/// Replaces the reward of `env` by log π*(a|s) of `expert`, where s is the observation the
/// action was taken in (the last one `reset`/`step` wrote). Episode flags and observations pass
/// through unchanged; [`last_env_reward`](Self::last_env_reward) keeps the original reward.
pub struct ImitationReward<E, P> {
    inner: E,
    expert: P,
    /// The observation the next action is taken in.
    current: Vec<f32>,
    last_env_reward: f64,
}

impl<E: Env, P: ExpertLogProb> ImitationReward<E, P> {
    /// Wraps `env`, rewarding with `expert`'s log-probabilities.
    pub fn new(env: E, expert: P) -> Self {
        let dim = env.observation_space().flat_dim();
        Self { inner: env, expert, current: vec![0.0; dim], last_env_reward: 0.0 }
    }

    /// The reward the wrapped environment gave for the last step.
    pub fn last_env_reward(&self) -> f64 {
        self.last_env_reward
    }

    /// The wrapped environment.
    pub fn inner(&self) -> &E {
        &self.inner
    }

    /// The expert.
    pub fn expert_mut(&mut self) -> &mut P {
        &mut self.expert
    }

    /// Unwraps, returning the environment and the expert.
    pub fn into_inner(self) -> (E, P) {
        (self.inner, self.expert)
    }

    fn reward_for(&mut self, action: &Action) -> deeprl_core::Result<f64> {
        // §2.4: r(s, a) = log p(a = π*(s) | s).
        let reward = self.expert.log_prob(&self.current, action).map_err(|e| {
            deeprl_core::CoreError::InvalidArgument(format!(
                "{}: imitation reward: expert log-probability failed: {e}",
                self.inner.spec().id
            ))
        })?;
        if reward.is_nan() {
            return Err(deeprl_core::CoreError::InvalidArgument(format!(
                "{}: imitation reward: expert log-probability of {action} is NaN",
                self.inner.spec().id
            )));
        }
        Ok(reward)
    }
}

impl<E: Env, P: ExpertLogProb + Send> Env for ImitationReward<E, P> {
    fn spec(&self) -> &EnvSpec {
        self.inner.spec()
    }

    fn observation_space(&self) -> &Space {
        self.inner.observation_space()
    }

    fn action_space(&self) -> &Space {
        self.inner.action_space()
    }

    fn reset_into(&mut self, seed: Option<u64>, obs: &mut [f32]) -> deeprl_core::Result<()> {
        self.inner.reset_into(seed, obs)?;
        self.current.copy_from_slice(obs);
        Ok(())
    }

    fn step_into(&mut self, action: &Action, obs: &mut [f32]) -> deeprl_core::Result<StepOutcome> {
        // Validate and score before stepping: the score needs the pre-step observation.
        deeprl_core::env::check_action(&self.inner.spec().id, self.inner.action_space(), action)?;
        let reward = self.reward_for(action)?;
        let outcome = self.inner.step_into(action, obs)?;
        self.current.copy_from_slice(obs);
        self.last_env_reward = outcome.reward;
        Ok(StepOutcome { reward, ..outcome })
    }

    fn render(&self) -> Option<deeprl_core::RgbFrame> {
        self.inner.render()
    }

    fn state(&self) -> Option<Vec<f64>> {
        self.inner.state()
    }

    fn set_state(&mut self, state: &[f64], obs: &mut [f32]) -> deeprl_core::Result<()> {
        self.inner.set_state(state, obs)?;
        self.current.copy_from_slice(obs);
        Ok(())
    }

    fn elapsed_steps(&self) -> Option<usize> {
        self.inner.elapsed_steps()
    }

    fn last_episode(&self) -> Option<(f64, usize)> {
        self.inner.last_episode()
    }
}
