//! Ape-X's hyperparameters and its actors (Horgan et al., 2018): each acts ε-greedily with
//! its rung of the ladder `ε_i = ε^(1 + α·i/(N−1))` on its copy of the Q-network and sends an
//! unroll as n-step transitions with initial priorities ([`super::transitions`]). The learner
//! is [`super::apex`].

use deeprl_core::Space;
use deeprl_core::seeding::{DeepRng, SeedSequence, mix64};
use deeprl_core::vec_env::{SyncVecEnv, VecEnv};
use deeprl_nn::Activation;
use rand::RngExt;
use serde::{Deserialize, Serialize};

use crate::common::EnvFn;
use crate::common::rollout::RolloutPolicy;
use crate::distributed::transitions::{pack_transitions, successor_observations};
use crate::distributed::transport::{ActorTransport, refresh_params};
use crate::distributed::unroll::UnrollCollector;
use crate::harness::{AlgoConfig, HarnessError, Result};
use crate::nets::qnet::{EncoderKind, QNetSpec, QNetwork, argmax};

/// Ape-X's hyperparameters (defaults solve CartPole-v1 in-process).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ApexConfig {
    /// Frame budget when the command line gives none.
    pub total_steps: u64,
    /// Actor threads of an in-process run (over Redis: the actors expected, which sets the
    /// rounds between parameter publications and the ε ladder).
    pub n_actors: usize,
    /// Environments each actor steps.
    pub n_envs: usize,
    /// Steps per environment in one message.
    pub unroll_length: usize,
    /// In-process: actors act with the parameters this many rounds old.
    pub policy_lag: usize,
    /// Base exploration rate ε of the ladder `ε_i = ε^(1 + α·i/(N−1))`.
    pub epsilon: f64,
    /// Exponent α of the ladder.
    pub epsilon_alpha: f64,
    /// Discount γ.
    pub gamma: f64,
    /// Steps n of the n-step returns.
    pub n_steps: usize,
    /// Capacity of the central replay.
    pub buffer_size: usize,
    /// Transitions in the replay before the first gradient step.
    pub learning_starts: usize,
    /// Mini-batch size.
    pub batch_size: usize,
    /// Gradient steps per actor message received.
    pub updates_per_message: usize,
    /// Adam learning rate.
    pub learning_rate: f64,
    /// Gradient-norm clip (0: none).
    pub max_grad_norm: f64,
    /// Gradient steps between copies of the online network into the target network.
    pub target_update_interval: u64,
    /// Priority exponent α of the replay.
    pub prioritized_alpha: f64,
    /// Initial importance exponent β, annealed linearly to 1 over the budget.
    pub prioritized_beta0: f64,
    /// Priority floor ε added to `|δ|`.
    pub prioritized_eps: f64,
    /// Huber threshold.
    pub huber_delta: f64,
    /// Hidden widths of the Q-network.
    pub hidden_sizes: Vec<usize>,
    /// Hidden activation.
    pub activation: Activation,
    /// Dueling head `Q = V + A − mean A`.
    pub dueling: bool,
}

impl Default for ApexConfig {
    fn default() -> Self {
        Self {
            total_steps: 250_000,
            n_actors: 2,
            n_envs: 4,
            unroll_length: 32,
            policy_lag: 1,
            epsilon: 0.4,
            epsilon_alpha: 7.0,
            gamma: 0.99,
            n_steps: 3,
            buffer_size: 100_000,
            learning_starts: 2_000,
            batch_size: 64,
            updates_per_message: 32,
            learning_rate: 5e-4,
            max_grad_norm: 10.0,
            target_update_interval: 500,
            prioritized_alpha: 0.6,
            prioritized_beta0: 0.4,
            prioritized_eps: 1e-6,
            huber_delta: 1.0,
            hidden_sizes: vec![64, 64],
            activation: Activation::Relu,
            dueling: false,
        }
    }
}

impl AlgoConfig for ApexConfig {
    fn validate(&self) -> std::result::Result<(), String> {
        if self.n_actors == 0 || self.n_actors > 256 || self.n_envs == 0 || self.unroll_length == 0 {
            return Err("n_actors (1..=256), n_envs and unroll_length must be at least 1".into());
        }
        if self.n_envs * self.unroll_length > 1 << 16 {
            return Err(format!("n_envs × unroll_length = {} exceeds 65536", self.n_envs * self.unroll_length));
        }
        if self.n_steps == 0 || self.batch_size == 0 || self.buffer_size < self.batch_size {
            return Err("n_steps and batch_size must be at least 1 and buffer_size at least batch_size".into());
        }
        for (name, v) in [("epsilon", self.epsilon), ("gamma", self.gamma)] {
            if !(0.0..=1.0).contains(&v) {
                return Err(format!("{name} {v} must lie in [0, 1]"));
            }
        }
        if !(self.epsilon_alpha.is_finite() && self.epsilon_alpha >= 0.0) {
            return Err(format!("epsilon_alpha must be finite and >= 0, got {}", self.epsilon_alpha));
        }
        if !(self.learning_rate.is_finite() && self.learning_rate > 0.0) {
            return Err(format!("learning_rate must be positive, got {}", self.learning_rate));
        }
        if !(self.max_grad_norm.is_finite() && self.max_grad_norm >= 0.0) {
            return Err(format!("max_grad_norm must be finite and >= 0, got {}", self.max_grad_norm));
        }
        if !(self.huber_delta.is_finite() && self.huber_delta > 0.0) {
            return Err(format!("huber_delta must be positive, got {}", self.huber_delta));
        }
        if self.target_update_interval == 0 {
            return Err("target_update_interval must be at least 1".into());
        }
        if self.hidden_sizes.contains(&0) {
            return Err(format!("hidden_sizes {:?} must be positive", self.hidden_sizes));
        }
        // The replay checks α, β and its ε with its own messages when it is built.
        Ok(())
    }
}

impl ApexConfig {
    /// Actor `i`'s exploration rate: `ε^(1 + α·i/(N−1))` (Horgan et al., §4.1); `ε` for one actor.
    pub fn actor_epsilon(&self, actor: u64) -> f64 {
        epsilon_ladder(self.epsilon, self.epsilon_alpha, self.n_actors, actor)
    }

    pub(super) fn q_spec(&self, obs_dim: usize, n_actions: usize) -> QNetSpec {
        QNetSpec {
            obs_shape: vec![obs_dim],
            n_actions,
            hidden: self.hidden_sizes.clone(),
            activation: self.activation,
            dueling: self.dueling,
            encoder: EncoderKind::Mlp,
        }
    }
}

/// Rung `actor` of the ladder `ε^(1 + α·i/(N−1))` over `n_actors` actors (Horgan et al., §4.1;
/// R2D2's actors use it too); `ε` for one actor, the last rung for any actor beyond `N − 1`.
pub fn epsilon_ladder(epsilon: f64, alpha: f64, n_actors: usize, actor: u64) -> f64 {
    let n = n_actors.max(1) as f64;
    let i = (actor as f64).min(n - 1.0);
    let exponent = if n > 1.0 { 1.0 + alpha * i / (n - 1.0) } else { 1.0 };
    epsilon.powf(exponent)
}

/// The number of actions of `space`, which Ape-X needs discrete (`env` names it in the error).
pub(super) fn discrete_actions(space: &Space, env: &str) -> Result<usize> {
    match space {
        Space::Discrete(n) => Ok(*n),
        other => Err(HarnessError::InvalidArgument(format!(
            "Ape-X needs discrete actions; {env} has {other:?} (use sac or td3 for continuous ones)"
        ))),
    }
}

/// ε-greedy actions from `n` rows of Q-values `q [n][A]` (Ape-X's and R2D2's actors): each
/// row's action, the log-probability of the ε-greedy distribution and the value `max_a Q`.
pub(super) fn epsilon_greedy_rows(
    q: &[f32],
    n: usize,
    epsilon: f64,
    rng: &mut DeepRng,
    actions: &mut [f32],
    log_probs: &mut [f32],
    values: &mut [f32],
) {
    let a = q.len() / n.max(1);
    for (i, row) in q.chunks_exact(a).enumerate() {
        let greedy = argmax(row);
        let action = if rng.random::<f64>() < epsilon { rng.random_range(0..a) } else { greedy };
        let p = epsilon / a as f64 + if action == greedy { 1.0 - epsilon } else { 0.0 };
        actions[i] = action as f32;
        log_probs[i] = p.ln() as f32;
        values[i] = row[greedy];
    }
}

/// `max_a Q` of each of `n` rows of Q-values into `values [n]`.
pub(super) fn greedy_values(q: &[f32], n: usize, values: &mut [f32]) {
    let a = q.len() / n.max(1);
    q.chunks_exact(a).zip(values.iter_mut()).for_each(|(row, v)| *v = row[argmax(row)]);
}

/// ε-greedy acting with an actor's Q-network; the log-probability is that of the ε-greedy
/// distribution, the value `max_a Q`.
struct EpsilonGreedy<'a> {
    q: &'a mut QNetwork,
    epsilon: f64,
}

impl RolloutPolicy for EpsilonGreedy<'_> {
    fn act_and_value(
        &mut self,
        obs: &[f32],
        n: usize,
        rng: &mut DeepRng,
        actions: &mut [f32],
        log_probs: &mut [f32],
        values: &mut [f32],
    ) -> Result<()> {
        let q = self.q.q_values(obs, n)?;
        epsilon_greedy_rows(q, n, self.epsilon, rng, actions, log_probs, values);
        Ok(())
    }

    fn values(&mut self, obs: &[f32], n: usize, values: &mut [f32]) -> Result<()> {
        greedy_values(self.q.q_values(obs, n)?, n, values);
        Ok(())
    }
}

/// One actor's loop: take the parameters, act ε-greedily for an unroll, send it as prioritized
/// n-step transitions; until the learner finishes or `max_messages` are sent. `lockstep`
/// (in-process) is the learner's first version: message `k` then acts with version
/// `first + k − policy_lag` exactly; without it (a remote actor) with the newest.
pub fn run_apex_actor(
    config: &ApexConfig,
    env_fn: &EnvFn,
    actor: u64,
    seed: u64,
    lockstep: Option<u64>,
    transport: &mut dyn ActorTransport,
    max_messages: Option<u64>,
) -> Result<u64> {
    let c = config;
    let seeds = SeedSequence::new(seed).child(&format!("apex-actor-{actor}"));
    let venv = SyncVecEnv::from_fn(c.n_envs, |_| env_fn())?;
    let n_actions = discrete_actions(venv.action_space(), "the actor's environment")?;
    let obs_dim = venv.obs_dim();
    let rows = c.n_envs * c.unroll_length;
    let mut q = QNetwork::new(&c.q_spec(obs_dim, n_actions), rows, &mut seeds.rng("unused-init"))?;
    let mut collector = UnrollCollector::new(Box::new(venv), mix64(seeds.component_seed("envs")))?;
    let (mut rng, epsilon, gamma) = (seeds.rng("action"), c.actor_epsilon(actor), c.gamma as f32);
    let mut have: Option<u64> = None;
    let mut q_obs = Vec::new();
    for k in 0u64.. {
        if max_messages.is_some_and(|m| k >= m) {
            return Ok(k);
        }
        let at_least = lockstep.map_or(0, |first| first + k.saturating_sub(c.policy_lag as u64));
        let n_params = q.num_params();
        if !refresh_params(transport, &mut have, at_least, lockstep.is_none(), n_params, |p| Ok(q.set_flat_params(p)?))?
        {
            return Ok(k);
        }
        let mut policy = EpsilonGreedy { q: &mut q, epsilon };
        let unroll = collector.collect(&mut policy, &mut rng, c.unroll_length, actor, have.unwrap_or(0))?;
        // Initial priorities from the actor's own network (Horgan et al., §3).
        q_obs.clear();
        q_obs.extend_from_slice(q.q_values(&unroll.obs, rows)?);
        let q_succ = q.q_values(&successor_observations(&unroll), rows)?;
        let message = pack_transitions(&unroll, gamma, c.n_steps, epsilon, &q_obs, q_succ, n_actions);
        if !transport.send(message.encode())? {
            return Ok(k + 1);
        }
    }
    Ok(0)
}
