//! R2D2's hyperparameters and its actors (Kapturowski et al., 2019): each acts ε-greedily
//! (Ape-X's ladder of rates) with its copy of the recurrent Q-network, carrying the GRU state
//! from step to step and zeroing it when an episode starts, and cuts every environment's
//! stream into overlapping sequences of `burn_in + train_length` steps stored with the state
//! before their first step and an initial priority ([`super::sequences`]). The learner is
//! [`super::r2d2`].

use deeprl_core::seeding::{DeepRng, SeedSequence, mix64};
use deeprl_core::vec_env::{SyncVecEnv, VecEnv};
use deeprl_nn::Activation;
use serde::{Deserialize, Serialize};

use crate::common::EnvFn;
use crate::common::rollout::RolloutPolicy;
use crate::distributed::apex_actor::{discrete_actions, epsilon_greedy_rows, epsilon_ladder, greedy_values};
use crate::distributed::message::Unroll;
use crate::distributed::sequences::{Sequences, TargetSettings, sequence_priority, sequence_targets};
use crate::distributed::transport::{ActorTransport, refresh_params};
use crate::distributed::unroll::UnrollCollector;
use crate::harness::{AlgoConfig, Result};
use crate::nets::recurrent_q::{RecurrentQNet, RecurrentQSpec};

/// R2D2's hyperparameters (defaults solve CartPoleNoVel-v1, CartPole without velocities).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct R2d2Config {
    /// Frame budget when the command line gives none.
    pub total_steps: u64,
    /// Actor threads of an in-process run (over Redis: the actors expected, which sets the
    /// rounds between parameter publications and the ε ladder).
    pub n_actors: usize,
    /// Environments each actor steps.
    pub n_envs: usize,
    /// Steps per environment between two messages.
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
    /// Leading steps of each sequence that only warm the GRU state up from the stored one.
    pub burn_in: usize,
    /// Steps of each sequence the loss is taken on, after the burn-in.
    pub train_length: usize,
    /// Steps between the starts of consecutive sequences of one stream (overlap when below
    /// `burn_in + train_length`).
    pub sequence_stride: usize,
    /// Capacity of the replay, in sequences.
    pub buffer_size: usize,
    /// Sequences in the replay before the first gradient step.
    pub learning_starts: usize,
    /// Sequences per mini-batch.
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
    /// Priority floor ε added to the sequence priority.
    pub prioritized_eps: f64,
    /// η of the sequence priority `η·max|δ| + (1 − η)·mean|δ|`.
    pub priority_eta: f64,
    /// Rescale values with `h(x) = sign(x)(√(|x|+1) − 1) + εx`.
    pub value_rescaling: bool,
    /// ε of the value rescaling.
    pub rescaling_epsilon: f64,
    /// Width of the GRU state.
    pub hidden_dim: usize,
    /// Hidden widths of the Q head on the GRU state.
    pub head_hidden: Vec<usize>,
    /// Hidden activation of the head.
    pub activation: Activation,
}

impl Default for R2d2Config {
    fn default() -> Self {
        Self {
            total_steps: 150_000,
            n_actors: 2,
            n_envs: 4,
            unroll_length: 16,
            policy_lag: 1,
            epsilon: 0.4,
            epsilon_alpha: 7.0,
            gamma: 0.99,
            n_steps: 3,
            burn_in: 8,
            train_length: 16,
            sequence_stride: 12,
            buffer_size: 20_000,
            learning_starts: 200,
            batch_size: 32,
            updates_per_message: 4,
            learning_rate: 1e-3,
            max_grad_norm: 10.0,
            target_update_interval: 250,
            prioritized_alpha: 0.9,
            prioritized_beta0: 0.6,
            prioritized_eps: 1e-6,
            priority_eta: 0.9,
            value_rescaling: true,
            rescaling_epsilon: 1e-3,
            hidden_dim: 64,
            head_hidden: vec![64],
            activation: Activation::Relu,
        }
    }
}

impl AlgoConfig for R2d2Config {
    fn validate(&self) -> std::result::Result<(), String> {
        if self.n_actors == 0 || self.n_actors > 256 || self.n_envs == 0 || self.unroll_length == 0 {
            return Err("n_actors (1..=256), n_envs and unroll_length must be at least 1".into());
        }
        if self.n_envs * self.unroll_length > 1 << 16 {
            return Err(format!("n_envs × unroll_length = {} exceeds 65536", self.n_envs * self.unroll_length));
        }
        if self.train_length == 0 || self.burn_in + self.train_length > 4096 {
            return Err(format!(
                "train_length {} must be at least 1 and burn_in + train_length at most 4096",
                self.train_length
            ));
        }
        if self.sequence_stride == 0 || self.sequence_stride > self.sequence_length() {
            return Err(format!(
                "sequence_stride {} must lie in 1..=burn_in + train_length ({})",
                self.sequence_stride,
                self.sequence_length()
            ));
        }
        if self.n_steps == 0 || self.batch_size == 0 || self.buffer_size < self.batch_size {
            return Err("n_steps and batch_size must be at least 1 and buffer_size at least batch_size".into());
        }
        for (name, v) in [("epsilon", self.epsilon), ("gamma", self.gamma), ("priority_eta", self.priority_eta)] {
            if !(0.0..=1.0).contains(&v) {
                return Err(format!("{name} {v} must lie in [0, 1]"));
            }
        }
        for (name, v) in [
            ("epsilon_alpha", self.epsilon_alpha),
            ("max_grad_norm", self.max_grad_norm),
            ("rescaling_epsilon", self.rescaling_epsilon),
        ] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("{name} must be finite and >= 0, got {v}"));
            }
        }
        if !(self.learning_rate.is_finite() && self.learning_rate > 0.0) {
            return Err(format!("learning_rate must be positive, got {}", self.learning_rate));
        }
        if self.target_update_interval == 0 {
            return Err("target_update_interval must be at least 1".into());
        }
        if self.hidden_dim == 0 || self.head_hidden.contains(&0) {
            return Err(format!(
                "hidden_dim {} and head_hidden {:?} must be positive",
                self.hidden_dim, self.head_hidden
            ));
        }
        // The replay checks α, β and its ε with its own messages when it is built.
        Ok(())
    }
}

impl R2d2Config {
    /// Steps `L = burn_in + train_length` of a stored sequence.
    pub fn sequence_length(&self) -> usize {
        self.burn_in + self.train_length
    }

    /// Actor `i`'s exploration rate: `ε^(1 + α·i/(N−1))`; `ε` for one actor.
    pub fn actor_epsilon(&self, actor: u64) -> f64 {
        epsilon_ladder(self.epsilon, self.epsilon_alpha, self.n_actors, actor)
    }

    pub(super) fn q_spec(&self, obs_dim: usize, n_actions: usize) -> RecurrentQSpec {
        RecurrentQSpec {
            obs_dim,
            n_actions,
            hidden_dim: self.hidden_dim,
            head_hidden: self.head_hidden.clone(),
            activation: self.activation,
        }
    }

    pub(super) fn target_settings(&self) -> TargetSettings {
        TargetSettings {
            burn_in: self.burn_in,
            n_steps: self.n_steps,
            gamma: self.gamma as f32,
            rescale: self.value_rescaling.then_some(self.rescaling_epsilon as f32),
        }
    }
}

/// ε-greedy acting with the recurrent network: carries each environment's GRU state and
/// records, per step, the state before it and the Q-values it gave.
struct RecurrentEpsilonGreedy<'a> {
    q: &'a RecurrentQNet,
    epsilon: f64,
    /// `[n][H]`, carried across unrolls.
    state: &'a mut Vec<f32>,
    /// `[T][n][H]`: the state before each step.
    states_before: Vec<f32>,
    /// `[T][n][A]`.
    q_values: Vec<f32>,
}

impl RolloutPolicy for RecurrentEpsilonGreedy<'_> {
    fn act_and_value(
        &mut self,
        obs: &[f32],
        n: usize,
        rng: &mut DeepRng,
        actions: &mut [f32],
        log_probs: &mut [f32],
        values: &mut [f32],
    ) -> Result<()> {
        self.states_before.extend_from_slice(self.state);
        let q = self.q.step(obs, n, self.state)?;
        epsilon_greedy_rows(&q, n, self.epsilon, rng, actions, log_probs, values);
        self.q_values.extend_from_slice(&q);
        Ok(())
    }

    fn values(&mut self, obs: &[f32], n: usize, values: &mut [f32]) -> Result<()> {
        let mut state = self.state.clone();
        greedy_values(&self.q.step(obs, n, &mut state)?, n, values);
        Ok(())
    }

    fn episodes_ended(&mut self, ended: &[bool]) {
        let h = self.state.len() / ended.len().max(1);
        for (i, _) in ended.iter().enumerate().filter(|(_, e)| **e) {
            self.state[i * h..(i + 1) * h].fill(0.0);
        }
    }
}

/// One environment's steps not yet cut into sequences; index 0 is the next sequence's start.
#[derive(Debug, Default)]
struct Stream {
    obs: Vec<f32>,
    states: Vec<f32>,
    q: Vec<f32>,
    actions: Vec<usize>,
    rewards: Vec<f32>,
    terminated: Vec<bool>,
    truncated: Vec<bool>,
}

/// Cuts every environment's stream into sequences of `L` steps every `stride` steps.
struct SequenceCutter {
    dims: (usize, usize, usize),
    length: usize,
    stride: usize,
    settings: TargetSettings,
    eta: f32,
    streams: Vec<Stream>,
}

impl SequenceCutter {
    /// Appends an unroll (with the policy's states and Q-values per step) to the streams and
    /// moves every completed sequence into `out`.
    fn push(&mut self, u: &Unroll, states: &[f32], q: &[f32], out: &mut Sequences) {
        let (d, hd, a) = self.dims;
        for t in 0..u.n_steps {
            for (i, s) in self.streams.iter_mut().enumerate() {
                let row = t * u.num_envs + i;
                s.obs.extend_from_slice(&u.obs[row * d..(row + 1) * d]);
                s.states.extend_from_slice(&states[row * hd..(row + 1) * hd]);
                s.q.extend_from_slice(&q[row * a..(row + 1) * a]);
                s.actions.push(u.actions[row] as usize);
                s.rewards.push(u.rewards[row]);
                s.terminated.push(u.terminated[row]);
                s.truncated.push(u.truncated[row]);
            }
            for i in 0..self.streams.len() {
                self.cut(i, out);
            }
        }
    }

    fn cut(&mut self, i: usize, out: &mut Sequences) {
        let ((d, hd, a), l, stride) = (self.dims, self.length, self.stride);
        let s = &mut self.streams[i];
        // A sequence is complete once the step after its last is known.
        if s.actions.len() <= l {
            return;
        }
        out.obs.extend_from_slice(&s.obs[..(l + 1) * d]);
        out.states.extend_from_slice(&s.states[..hd]);
        out.actions.extend_from_slice(&s.actions[..l]);
        out.rewards.extend_from_slice(&s.rewards[..l]);
        out.terminated.extend_from_slice(&s.terminated[..l]);
        out.truncated.extend_from_slice(&s.truncated[..l]);
        // The actor's own network scores the sequence (online = target, notes §7.3).
        let t_len = l - self.settings.burn_in;
        let (mut targets, mut valid) = (vec![0.0; t_len], vec![false; t_len]);
        let q = &s.q;
        let greedy = |p: usize| q[p * a..(p + 1) * a].iter().copied().fold(f32::NEG_INFINITY, f32::max);
        let (rewards, terminated, truncated) = (&s.rewards[..l], &s.terminated[..l], &s.truncated[..l]);
        sequence_targets(rewards, terminated, truncated, self.settings, greedy, &mut targets, &mut valid);
        let errors: Vec<f32> = (0..t_len)
            .map(|u| {
                let j = u + self.settings.burn_in;
                q[j * a + s.actions[j]] - targets[u]
            })
            .collect();
        out.priorities.push(sequence_priority(&errors, &valid, self.eta));
        s.obs.drain(..stride * d);
        s.states.drain(..stride * hd);
        s.q.drain(..stride * a);
        s.actions.drain(..stride);
        s.rewards.drain(..stride);
        s.terminated.drain(..stride);
        s.truncated.drain(..stride);
    }
}

/// One actor's loop: take the parameters, act for an unroll, send the sequences it completed;
/// until the learner finishes or `max_messages` are sent. `lockstep` (in-process) is the
/// learner's first version: message `k` then acts with version `first + k − policy_lag`
/// exactly; without it (a remote actor) with the newest.
pub fn run_r2d2_actor(
    config: &R2d2Config,
    env_fn: &EnvFn,
    actor: u64,
    seed: u64,
    lockstep: Option<u64>,
    transport: &mut dyn ActorTransport,
    max_messages: Option<u64>,
) -> Result<u64> {
    let c = config;
    let seeds = SeedSequence::new(seed).child(&format!("r2d2-actor-{actor}"));
    let venv = SyncVecEnv::from_fn(c.n_envs, |_| env_fn())?;
    let n_actions = discrete_actions(venv.action_space(), "the actor's environment")?;
    let obs_dim = venv.obs_dim();
    let mut q = RecurrentQNet::new(&c.q_spec(obs_dim, n_actions), &mut seeds.rng("unused-init"))?;
    let mut collector = UnrollCollector::new(Box::new(venv), mix64(seeds.component_seed("envs")))?;
    let (mut rng, epsilon) = (seeds.rng("action"), c.actor_epsilon(actor));
    let mut cutter = SequenceCutter {
        dims: (obs_dim, c.hidden_dim, n_actions),
        length: c.sequence_length(),
        stride: c.sequence_stride,
        settings: c.target_settings(),
        eta: c.priority_eta as f32,
        streams: (0..c.n_envs).map(|_| Stream::default()).collect(),
    };
    let mut state = vec![0.0f32; c.n_envs * c.hidden_dim];
    let mut have: Option<u64> = None;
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
        let mut policy = RecurrentEpsilonGreedy {
            q: &q,
            epsilon,
            state: &mut state,
            states_before: Vec::new(),
            q_values: Vec::new(),
        };
        let unroll = collector.collect(&mut policy, &mut rng, c.unroll_length, actor, have.unwrap_or(0))?;
        let (states_before, q_values) = (policy.states_before, policy.q_values);
        let mut message = Sequences {
            actor,
            sequence: unroll.sequence,
            params_version: unroll.params_version,
            frames: unroll.frames() as u64,
            num_envs: c.n_envs,
            obs_dim,
            hidden_dim: c.hidden_dim,
            length: c.sequence_length(),
            epsilon,
            obs: Vec::new(),
            states: Vec::new(),
            actions: Vec::new(),
            rewards: Vec::new(),
            terminated: Vec::new(),
            truncated: Vec::new(),
            priorities: Vec::new(),
            episodes: unroll.episodes.clone(),
        };
        cutter.push(&unroll, &states_before, &q_values, &mut message);
        if !transport.send(message.encode())? {
            return Ok(k + 1);
        }
    }
    Ok(0)
}
