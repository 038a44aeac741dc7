//! Ape-X DQN (notes §16 with §7; Horgan et al., 2018): many ε-greedy actors, each with its own
//! exploration rate `ε_i = ε^(1 + α·i/(N−1))`, compute n-step transitions and their initial
//! priorities with their copy of the Q-network and send them to one learner, which keeps them
//! in a central prioritized replay and trains double Q-learning on it:
//!
//! `y = R_t^{(k)} + γ^k (1 − done) Q_φ'(s_{t+k}, argmax_a Q_φ(s_{t+k}, a))` (notes §7.3–7.4),
//! loss `Σ_i w_i·Huber(Q_φ(s_i, a_i) − y_i) / B` with importance weights `w_i` (§7.6), then
//! the sampled rows' priorities become `|δ_i|`.
//!
//! In-process (`deeprl train apex`) the actors are threads; the learner reads their messages
//! in turn and publishes new parameters after every round of one message per actor, and actor
//! `i`'s `k`-th message acts with the parameters of round `k − policy_lag` exactly, so a run
//! is reproducible bit for bit. Over Redis (`deeprl learner apex`, `deeprl actor`) actors
//! join and leave and act with the newest parameters.

use std::path::Path;
use std::sync::Arc;

use deeprl_core::Action;
use deeprl_core::buffers::{Batch, PrioritizedConfig, PrioritizedReplayBuffer, Transition};
use deeprl_core::seeding::{DeepRng, SeedSequence, mix64};
use deeprl_core::snapshot::SnapshotWriter;
use deeprl_nn::candle_core::Tensor;
use deeprl_nn::{AdamConfig, CheckpointMeta, ParamStore, load_checkpoint, save_checkpoint};
use serde::{Deserialize, Serialize};

use crate::common::EnvFn;
use crate::common::checkpoint::read_meta;
use crate::distributed::apex_actor::discrete_actions;
pub use crate::distributed::apex_actor::{ApexConfig, run_apex_actor};
use crate::distributed::broker::{BrokerSettings, connect_learner};
use crate::distributed::message::Params;
use crate::distributed::replay_learner::{LoopSettings, Progress, ReplayLearner, StepStats, Stored, learn_from_replay};
use crate::distributed::transitions::Transitions;
use crate::distributed::transport::{LearnerTransport, with_in_process_actors};
use crate::harness::config::{ConfigBuilder, config_to_toml};
use crate::harness::error::check_finite;
use crate::harness::{Agent, AlgoConfig, HarnessError, Result, TrainContext};
use crate::nets::q_loss::{QLoss, greedy_next_values, q_loss_and_gradient, td_targets};
use crate::nets::qnet::{QNetwork, argmax};

/// Buffers of one gradient step, reused.
#[derive(Debug, Default)]
struct Scratch {
    select: Vec<f32>,
    next_values: Vec<f32>,
    targets: Vec<f32>,
    grad_q: Vec<f32>,
    td: Vec<f32>,
    actions: Vec<usize>,
}

/// The Ape-X learner: central prioritized replay, online and target Q-networks.
pub struct Apex {
    config: ApexConfig,
    seed: u64,
    env_id: String,
    env_fn: EnvFn,
    obs_dim: usize,
    n_actions: usize,
    q: QNetwork,
    q_target: QNetwork,
    replay: PrioritizedReplayBuffer,
    rng: DeepRng,
    batch: Batch,
    scratch: Scratch,
    progress: Progress,
    remote: Option<Box<dyn LearnerTransport>>,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
struct ApexExtra {
    seed: u64,
    updates: u64,
    rounds: u64,
}

impl Apex {
    /// A learner for environments made by `env_fn`; the actors use the same factory.
    pub fn from_factory(config: ApexConfig, env_fn: &EnvFn, seed: u64) -> Result<Self> {
        config.validate().map_err(HarnessError::InvalidConfig)?;
        let probe = env_fn()?;
        let n_actions = discrete_actions(probe.action_space(), &probe.spec().id)?;
        let obs_dim = probe.observation_space().flat_dim();
        let seeds = SeedSequence::new(seed);
        let spec = config.q_spec(obs_dim, n_actions);
        let mut q = QNetwork::new(&spec, config.batch_size, &mut seeds.rng("q-init"))?;
        q.enable_training(AdamConfig { lr: config.learning_rate, ..AdamConfig::default() })?;
        let mut q_target = QNetwork::new(&spec, config.batch_size, &mut seeds.rng("q-init"))?;
        q_target.copy_from(&q)?;
        let per = PrioritizedConfig {
            alpha: config.prioritized_alpha,
            beta: config.prioritized_beta0,
            epsilon: config.prioritized_eps,
        };
        let replay = PrioritizedReplayBuffer::with_discounts(config.buffer_size, obs_dim, 1, per)?;
        Ok(Self {
            env_id: probe.spec().id.clone(),
            env_fn: Arc::clone(env_fn),
            seed,
            obs_dim,
            n_actions,
            q,
            q_target,
            replay,
            rng: seeds.rng("replay"),
            batch: Batch::new(),
            scratch: Default::default(),
            progress: Progress::default(),
            remote: None,
            config,
        })
    }

    /// Connects to `broker` as the run's learner and learns from actors that join there
    /// (`deeprl actor`) instead of in-process ones; `fresh`: a new run.
    /// `env_options` are the options its environments were made with, for the actors.
    pub fn connect_broker(
        mut self,
        broker: &BrokerSettings,
        fresh: bool,
        env_options: &[(String, String)],
    ) -> Result<Self> {
        self.remote = Some(connect_learner(broker, "apex", &self.env_id, &self.config, env_options, fresh)?);
        Ok(self)
    }

    /// The online network's parameters as a [`Params`] message of the current round.
    pub fn params_message(&self) -> Result<Vec<u8>> {
        let mut values = Vec::new();
        self.q.flat_params(&mut values)?;
        Ok(Params { version: self.progress.rounds, values }.encode())
    }

    /// Gradient steps so far.
    pub fn updates(&self) -> u64 {
        self.progress.updates
    }

    /// Transitions in the central replay.
    pub fn replay_len(&self) -> usize {
        self.replay.len()
    }

    /// One gradient step of double Q-learning on a prioritized mini-batch (notes §7.3–7.4, 7.6).
    fn gradient_step(&mut self) -> Result<StepStats> {
        let (c, n) = (&self.config, self.n_actions);
        let b = c.batch_size;
        self.replay.sample_into(b, &mut self.rng, &mut self.batch)?;
        let Scratch { select, next_values, targets, grad_q, td, actions } = &mut self.scratch;
        select.clear();
        select.extend_from_slice(self.q.q_values(&self.batch.next_obs, b)?);
        let eval = self.q_target.q_values(&self.batch.next_obs, b)?;
        next_values.resize(b, 0.0);
        // The online network selects, the target evaluates (double DQN, notes §7.3).
        greedy_next_values(select, eval, n, next_values);
        targets.resize(b, 0.0);
        td_targets(&self.batch, c.gamma as f32, next_values, targets);
        actions.clear();
        actions.extend(self.batch.actions.iter().map(|&a| a as usize));
        grad_q.resize(b * n, 0.0);
        td.resize(b, 0.0);
        let q = self.q.forward_train(&self.batch.obs, b)?;
        let q_taken = actions.iter().enumerate().map(|(i, &a)| f64::from(q[i * n + a])).sum::<f64>() / b as f64;
        let (weights, delta) = (&self.batch.weights, c.huber_delta as f32);
        let loss = q_loss_and_gradient(q, actions, targets, weights, QLoss::Huber, delta, grad_q, td);
        check_finite(&format!("Ape-X's TD loss (update {})", self.progress.updates), loss, self.progress.step)?;
        let clip = (c.max_grad_norm > 0.0).then_some(c.max_grad_norm);
        let grad_norm = self.q.train_step(grad_q, clip)?;
        self.replay.update_priorities(&self.batch.indices, td)?;
        self.progress.updates += 1;
        if self.progress.updates.is_multiple_of(c.target_update_interval) {
            self.q_target.copy_from(&self.q)?;
        }
        Ok(StepStats { loss, grad_norm, q_taken })
    }

    fn named_tensors(&self) -> Result<Vec<(String, Tensor)>> {
        let mut out = self.q.tensors("q", true)?;
        out.extend(self.q_target.tensors("q_target", false)?);
        Ok(out)
    }

    /// Loads a learner saved by [`Agent::save`] (its replay starts empty again).
    pub fn load_from_factory(dir: &Path, env_fn: &EnvFn) -> Result<Self> {
        let meta = read_meta(dir, "apex")?;
        let config: ApexConfig = ConfigBuilder::new()?.toml_str(&meta.config, "checkpoint config")?.build()?;
        let extra: ApexExtra = serde_json::from_value(meta.extra.clone())
            .map_err(|e| HarnessError::parse(dir, format!("Ape-X checkpoint state: {e}")))?;
        let mut agent = Self::from_factory(config, env_fn, extra.seed)?;
        if agent.env_id != meta.env_id {
            return Err(HarnessError::InvalidArgument(format!(
                "the checkpoint was trained on {}, not {}",
                meta.env_id, agent.env_id
            )));
        }
        let mut template = ParamStore::cpu();
        for (name, t) in agent.named_tensors()? {
            template.insert(&name, &t).map_err(|e| HarnessError::algorithm("preparing the Ape-X template", e))?;
        }
        load_checkpoint(dir, &template).map_err(|e| HarnessError::algorithm("loading the Ape-X weights", e))?;
        let map = template.tensors().into_iter().collect();
        agent.q.load_tensors("q", &map)?;
        agent.q_target.load_tensors("q_target", &map)?;
        agent.progress.step = meta.step;
        agent.progress.updates = extra.updates;
        agent.progress.rounds = extra.rounds;
        Ok(agent)
    }
}

impl Agent for Apex {
    fn algo_name(&self) -> &'static str {
        "apex"
    }

    fn act(&mut self, obs: &[f32], _deterministic: bool) -> Result<Action> {
        if obs.len() != self.obs_dim {
            return Err(HarnessError::InvalidArgument(format!(
                "Ape-X act: observation of {} values, the Q-network takes {}",
                obs.len(),
                self.obs_dim
            )));
        }
        // Greedy in Q: the learner's policy (the actors' ε is for exploration only).
        Ok(Action::Discrete(argmax(self.q.q_values(obs, 1)?)))
    }

    fn learn(&mut self, total_steps: u64, ctx: &mut TrainContext) -> Result<()> {
        if let Some(mut transport) = self.remote.take() {
            let result = learn_from_replay(self, transport.as_mut(), total_steps, ctx);
            let closed = if result.is_ok() { transport.close() } else { Ok(()) };
            self.remote = Some(transport);
            return result.and(closed);
        }
        let c = self.config.clone();
        let rounds = self.progress.rounds;
        let (first, env_fn, seed) = (rounds, Arc::clone(&self.env_fn), mix64(self.seed ^ mix64(rounds)));
        with_in_process_actors(
            c.n_actors,
            c.policy_lag + 1,
            "Ape-X actor",
            |i, end| run_apex_actor(&c, &env_fn, i, seed, Some(first), end, None),
            |learner| learn_from_replay(self, learner, total_steps, ctx),
        )
    }

    fn save_resume_state(&self, _out: &mut SnapshotWriter) -> Result<()> {
        Err(HarnessError::InvalidArgument(
            "Ape-X's actors hold the environments in their threads and its replay is refilled by them; a resume \
             restarts from the learner's networks, optimiser and frame count"
                .into(),
        ))
    }

    fn save(&self, dir: &Path) -> Result<()> {
        let mut store = ParamStore::cpu();
        for (name, t) in self.named_tensors()? {
            store.insert(&name, &t).map_err(|e| HarnessError::algorithm("collecting the Ape-X weights", e))?;
        }
        let p = self.progress;
        let mut meta = CheckpointMeta::new("apex", &self.env_id, p.step, &config_to_toml(&self.config)?);
        let extra = ApexExtra { seed: self.seed, updates: p.updates, rounds: p.rounds };
        meta.extra = serde_json::to_value(extra)
            .map_err(|e| HarnessError::InvalidArgument(format!("serialising Ape-X state: {e}")))?;
        save_checkpoint(dir, &store, &meta).map_err(|e| HarnessError::algorithm("saving the Ape-X checkpoint", e))
    }
}

impl ReplayLearner for Apex {
    type Message = Transitions;

    fn name(&self) -> &'static str {
        "apex"
    }

    fn progress(&mut self) -> &mut Progress {
        &mut self.progress
    }

    fn loop_settings(&self) -> LoopSettings {
        let c = &self.config;
        LoopSettings { n_actors: c.n_actors, updates_per_message: c.updates_per_message, beta0: c.prioritized_beta0 }
    }

    fn decode(&self, bytes: &[u8]) -> Result<Transitions> {
        Transitions::decode(bytes, self.obs_dim, self.n_actions)
    }

    /// Stores a message's transitions with the actor's priorities.
    fn store(&mut self, t: Transitions) -> Result<Stored> {
        let d = self.obs_dim;
        for i in 0..t.len() {
            let action = [t.actions[i] as f32];
            let transition = Transition {
                obs: &t.obs[i * d..(i + 1) * d],
                action: &action,
                reward: t.returns[i],
                next_obs: &t.next_obs[i * d..(i + 1) * d],
                terminated: t.terminated[i],
                truncated: false,
            };
            self.replay.add_with_priority(&transition, t.discounts[i], t.priorities[i])?;
        }
        Ok(Stored { frames: t.frames, num_envs: t.num_envs, params_version: t.params_version, episodes: t.episodes })
    }

    fn ready(&self) -> bool {
        self.replay.len() >= self.config.learning_starts
    }

    fn set_beta(&mut self, beta: f64) -> Result<()> {
        Ok(self.replay.set_beta(beta)?)
    }

    fn gradient_step(&mut self) -> Result<StepStats> {
        Apex::gradient_step(self)
    }

    fn params_message(&self) -> Result<Vec<u8>> {
        Apex::params_message(self)
    }

    fn replay_metric(&self) -> (&'static str, f64) {
        ("train/replay", self.replay.len() as f64)
    }
}
