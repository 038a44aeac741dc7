//! A3C (notes §16; Mnih et al., 2016): asynchronous advantage actor-critic. Each worker
//! holds a copy of the policy, collects `n_steps` on its own environments, computes the
//! gradient of the A2C loss `−mean(log π(a|s)·Â) + c₁·mean((V − R)²) − c₂·mean(H)` with
//! n-step returns `R_t = Σ_{k<n} γ^k r_{t+k} + γ^n V(s_{t+n})` (notes eq. 50) and sends the
//! gradient, not the experience; the learner applies each gradient as it arrives (Adam) and
//! publishes the new parameters, which the worker takes before its next rollout.
//!
//! Over Redis (`deeprl learner a3c`, `deeprl actor`) workers are processes that join and
//! leave, each computing on the newest parameters.
//!
//! In-process (`deeprl train a3c`), the workers are threads and worker `i`'s `k`-th
//! gradient is computed with the parameters of update `k·n + i − policy_lag` exactly (the
//! learner takes the workers' gradients in turn), so a run is reproducible bit for bit while
//! the workers compute at the same time; Hogwild-style races are left out on purpose.

use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

use deeprl_core::Action;
use deeprl_core::Space;
use deeprl_core::seeding::{DeepRng, SeedSequence, mix64};
use deeprl_core::snapshot::SnapshotWriter;
use deeprl_core::vec_env::{SyncVecEnv, VecEnv};
use deeprl_nn::fast::Adam as FastAdam;
use deeprl_nn::{Activation, AdamConfig, CheckpointMeta, ParamStore, load_checkpoint, save_checkpoint};
use serde::{Deserialize, Serialize};

use crate::common::EnvFn;
use crate::common::checkpoint::{adam_steps, put_adam_moments, restore_adam_moments};
use crate::common::rollout::{EpisodeEnd, NormalizationState, RolloutBuffer, RolloutCollector, flat_to_action};
use crate::distributed::broker::{BrokerSettings, connect_learner};
use crate::distributed::message::{Gradients, Params, UnrollEpisode};
use crate::distributed::transport::{ActorTransport, LearnerTransport, refresh_params, with_in_process_actors};
use crate::harness::config::config_to_toml;
use crate::harness::error::check_finite;
use crate::harness::{Agent, AlgoConfig, HarnessError, Result, TrainContext};
use crate::nets::actor_critic::{
    ActorCritic, LossCoefs, MinibatchView, NetSpec, PolicyHead, PolicyObjective, read_actor_critic_checkpoint,
};

/// A3C's hyperparameters (defaults solve CartPole-v1 in-process).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct A3cConfig {
    /// Frame budget when the command line gives none.
    pub total_steps: u64,
    /// Worker threads.
    pub n_workers: usize,
    /// Environments each worker steps.
    pub n_envs: usize,
    /// Steps per environment in one rollout (the n of the n-step returns).
    pub n_steps: usize,
    /// Updates between the parameters a worker's gradient was computed with and the update
    /// that applies it (in-process; at least 1 lets the workers compute at the same time).
    pub policy_lag: usize,
    /// Discount γ.
    pub gamma: f64,
    /// Adam learning rate.
    pub learning_rate: f64,
    /// Entropy coefficient c₂.
    pub ent_coef: f64,
    /// Value-loss coefficient c₁.
    pub vf_coef: f64,
    /// Gradient-norm clip, applied by the worker before sending.
    pub max_grad_norm: f64,
    /// Hidden widths.
    pub hidden_sizes: Vec<usize>,
    /// Hidden activation.
    pub activation: Activation,
}

impl Default for A3cConfig {
    fn default() -> Self {
        Self {
            total_steps: 300_000,
            n_workers: 2,
            n_envs: 4,
            n_steps: 8,
            policy_lag: 1,
            gamma: 0.98,
            learning_rate: 7e-4,
            ent_coef: 0.0,
            vf_coef: 0.5,
            max_grad_norm: 0.5,
            hidden_sizes: vec![64, 64],
            activation: Activation::Tanh,
        }
    }
}

impl AlgoConfig for A3cConfig {
    fn validate(&self) -> std::result::Result<(), String> {
        if self.n_workers == 0 || self.n_workers > 64 || self.n_envs == 0 || self.n_steps == 0 {
            return Err("n_workers (1..=64), n_envs and n_steps must be at least 1".into());
        }
        if !(0.0..=1.0).contains(&self.gamma) {
            return Err(format!("gamma {} must lie in [0, 1]", self.gamma));
        }
        if !(self.learning_rate.is_finite() && self.learning_rate > 0.0) {
            return Err(format!("learning_rate must be positive, got {}", self.learning_rate));
        }
        for (name, v) in [("ent_coef", self.ent_coef), ("vf_coef", self.vf_coef)] {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("{name} must be finite and >= 0, got {v}"));
            }
        }
        if !(self.max_grad_norm.is_finite() && self.max_grad_norm > 0.0) {
            return Err(format!("max_grad_norm must be positive, got {}", self.max_grad_norm));
        }
        if self.hidden_sizes.contains(&0) {
            return Err(format!("hidden_sizes {:?} must be positive", self.hidden_sizes));
        }
        Ok(())
    }
}

impl A3cConfig {
    fn net_spec(&self) -> NetSpec {
        NetSpec {
            hidden: self.hidden_sizes.clone(),
            activation: self.activation,
            ortho_init: true,
            log_std_init: 0.0,
            shared: false,
        }
    }
}

/// One worker's loop: take the parameters, collect, compute and send the gradient, until the
/// learner finishes or `max_gradients` are sent. `lockstep` (in-process) is the learner's
/// first version: worker `i`'s `k`-th gradient then uses exactly version `k·n + i −
/// policy_lag` after it; without it (a remote worker) each gradient uses the newest.
pub fn run_worker(
    config: &A3cConfig,
    env_fn: &EnvFn,
    worker: u64,
    seed: u64,
    lockstep: Option<u64>,
    transport: &mut dyn ActorTransport,
    max_gradients: Option<u64>,
) -> Result<u64> {
    let c = config;
    let seeds = SeedSequence::new(seed).child(&format!("worker-{worker}"));
    let venv = SyncVecEnv::from_fn(c.n_envs, |_| env_fn())?;
    let (d, space) = (venv.obs_dim(), venv.action_space().clone());
    let head = PolicyHead::for_space(&space)?;
    let rollout = c.n_envs * c.n_steps;
    let mut net = ActorCritic::new(d, head, &c.net_spec(), &mut seeds.rng("unused-init"), c.n_envs, rollout)?;
    let n_params: usize = net.param_sizes().iter().sum();
    let mut collector = RolloutCollector::new(Box::new(venv), None, None)?;
    collector.reset(mix64(seeds.component_seed("envs")))?;
    let mut buffer = RolloutBuffer::new(c.n_steps, c.n_envs, d, head.act_dim());
    let (mut rng, mut episodes, mut grads) = (seeds.rng("action"), Vec::<EpisodeEnd>::new(), Vec::new());
    let coefs = LossCoefs { vf_coef: c.vf_coef as f32, ent_coef: c.ent_coef as f32, clip_range_vf: None };
    let n = c.n_workers as u64;
    let mut have: Option<u64> = None;
    for k in 0u64.. {
        if max_gradients.is_some_and(|m| k >= m) {
            return Ok(k);
        }
        // Worker i's k-th gradient is update k·n + i: computed `policy_lag` updates before it.
        let at_least = lockstep.map_or(0, |first| first + (k * n + worker).saturating_sub(c.policy_lag as u64));
        if !refresh_params(transport, &mut have, at_least, lockstep.is_none(), n_params, |p| net.set_flat_params(p))? {
            return Ok(k);
        }
        episodes.clear();
        collector.collect(&mut net, &mut rng, &mut buffer, &mut episodes)?;
        // Notes eq. 50: Â_t = R_t − V(s_t) with n-step returns to the rollout's end.
        buffer.compute_n_step(c.gamma as f32, c.n_steps)?;
        let view = MinibatchView {
            actions: &buffer.actions,
            old_log_probs: &buffer.log_probs,
            advantages: &buffer.advantages,
            old_values: &buffer.values,
            returns: &buffer.returns,
        };
        let stats = net.loss_and_grads(&buffer.obs, &view, PolicyObjective::Vanilla, &coefs)?;
        let norm = net.clip_grad_norm(c.max_grad_norm);
        net.flat_grads(&mut grads);
        let message = Gradients {
            worker,
            sequence: k,
            params_version: have.unwrap_or(0),
            frames: rollout as u64,
            values: grads.clone(),
            losses: vec![stats.policy_loss, stats.value_loss, stats.entropy, norm],
            episodes: episodes
                .iter()
                .map(|e| UnrollEpisode { row: e.row, episode_return: e.episode_return, length: e.length })
                .collect(),
        };
        if !transport.send(message.encode())? {
            return Ok(k + 1);
        }
    }
    Ok(0)
}

/// An A3C learner with in-process workers.
pub struct A3c {
    config: A3cConfig,
    seed: u64,
    env_id: String,
    env_fn: EnvFn,
    action_space: Space,
    obs_dim: usize,
    net: ActorCritic,
    params: Vec<f32>,
    adam: FastAdam,
    step: u64,
    updates: u64,
    eval_rng: DeepRng,
    act_scratch: Vec<f32>,
    dropped: u64,
    remote: Option<Box<dyn LearnerTransport>>,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
struct A3cExtra {
    seed: u64,
    updates: u64,
    adam_steps: u64,
}

impl A3c {
    /// A learner for environments made by `env_fn`; the workers use the same factory.
    pub fn from_factory(config: A3cConfig, env_fn: &EnvFn, seed: u64) -> Result<Self> {
        config.validate().map_err(HarnessError::InvalidConfig)?;
        let probe = env_fn()?;
        let (obs_dim, action_space, env_id) =
            (probe.observation_space().flat_dim(), probe.action_space().clone(), probe.spec().id.clone());
        let head = PolicyHead::for_space(&action_space)?;
        let seeds = SeedSequence::new(seed);
        let net = ActorCritic::new(obs_dim, head, &config.net_spec(), &mut seeds.rng("policy-init"), 1, 1)?;
        let mut params = Vec::new();
        net.flat_params(&mut params);
        let adam = FastAdam::new(params.len(), AdamConfig { lr: config.learning_rate, ..AdamConfig::default() })?;
        Ok(Self {
            act_scratch: vec![0.0; head.act_dim()],
            config,
            seed,
            env_id,
            env_fn: Arc::clone(env_fn),
            action_space,
            obs_dim,
            net,
            params,
            adam,
            step: 0,
            updates: 0,
            eval_rng: seeds.rng("eval-action"),
            dropped: 0,
            remote: None,
        })
    }

    /// Connects to `broker` as the run's learner and learns from the gradients of workers
    /// that join there (`deeprl actor`) instead of in-process ones; `fresh`: a new run.
    /// `env_options` are the options its environments were made with, for the actors.
    pub fn connect_broker(
        mut self,
        broker: &BrokerSettings,
        fresh: bool,
        env_options: &[(String, String)],
    ) -> Result<Self> {
        self.remote = Some(connect_learner(broker, "a3c", &self.env_id, &self.config, env_options, fresh)?);
        Ok(self)
    }

    /// The current parameters as a [`Params`] message.
    pub fn params_message(&self) -> Vec<u8> {
        Params { version: self.updates, values: self.params.clone() }.encode()
    }

    /// Learner updates so far.
    pub fn updates(&self) -> u64 {
        self.updates
    }

    fn learn_from(
        &mut self,
        transport: &mut dyn LearnerTransport,
        total_steps: u64,
        ctx: &mut TrainContext,
    ) -> Result<()> {
        transport.publish(self.updates, self.params_message())?;
        while self.step < total_steps && !ctx.should_stop() {
            for delivery in transport.receive(1, Duration::from_millis(500))? {
                let message = match Gradients::decode(&delivery.bytes, self.params.len()) {
                    Ok(m) => m,
                    Err(e) => {
                        self.dropped += 1;
                        if self.dropped == 1 {
                            ctx.println(&format!("a3c: dropped a message ({e}); later ones are only counted"));
                        }
                        transport.acknowledge(&[delivery.id])?;
                        continue;
                    }
                };
                // The worker's gradient, applied as it arrives (Mnih et al., Algorithm S3).
                self.adam.step(&mut self.params, &message.values)?;
                self.net.set_flat_params(&self.params)?;
                self.updates += 1;
                transport.publish(self.updates, self.params_message())?;
                transport.acknowledge(&[delivery.id])?;
                let start = self.step;
                self.step += message.frames;
                let n_envs = self.config.n_envs as u64;
                for e in &message.episodes {
                    ctx.record_episode(start + (e.row as u64 + 1) * n_envs, e.episode_return, e.length)?;
                }
                if self.updates.is_multiple_of(50) {
                    let step = self.step;
                    let lag = (self.updates - 1).saturating_sub(message.params_version) as f64;
                    for (key, value) in [
                        ("train/policy_loss", message.losses[0]),
                        ("train/value_loss", message.losses[1]),
                        ("train/entropy", message.losses[2]),
                        ("train/grad_norm", message.losses[3]),
                        ("train/policy_lag", lag),
                        ("train/dropped_messages", self.dropped as f64),
                    ] {
                        check_finite(key, value, step)?;
                        ctx.log(step, key, value)?;
                    }
                }
                let step = self.step;
                if ctx.on_step(self, step)?.is_break() {
                    return Ok(());
                }
            }
        }
        Ok(())
    }

    /// Loads a learner saved by [`Agent::save`].
    pub fn load_from_factory(dir: &Path, env_fn: &EnvFn) -> Result<Self> {
        let (config, extra, _norm, step): (A3cConfig, A3cExtra, NormalizationState, u64) =
            read_actor_critic_checkpoint(dir, "a3c", "A3C")?;
        let mut agent = Self::from_factory(config, env_fn, extra.seed)?;
        let mut store = agent.net.to_param_store()?;
        put_adam_moments(&mut store, std::slice::from_ref(&agent.adam), "A3C")?;
        load_checkpoint(dir, &store).map_err(|e| HarnessError::algorithm("loading the A3C weights", e))?;
        agent.net.load_param_store(&store)?;
        restore_adam_moments(&store, std::slice::from_mut(&mut agent.adam), extra.adam_steps, "A3C")?;
        agent.net.flat_params(&mut agent.params);
        agent.step = step;
        agent.updates = extra.updates;
        Ok(agent)
    }
}

impl Agent for A3c {
    fn algo_name(&self) -> &'static str {
        "a3c"
    }

    fn act(&mut self, obs: &[f32], deterministic: bool) -> Result<Action> {
        if obs.len() != self.obs_dim {
            return Err(HarnessError::InvalidArgument(format!(
                "A3C act: observation of {} values, the policy takes {}",
                obs.len(),
                self.obs_dim
            )));
        }
        self.net.act_one(obs, deterministic, &mut self.eval_rng, &mut self.act_scratch)?;
        flat_to_action(&self.action_space, &mut self.act_scratch)
    }

    fn learn(&mut self, total_steps: u64, ctx: &mut TrainContext) -> Result<()> {
        if let Some(mut transport) = self.remote.take() {
            let result = self.learn_from(transport.as_mut(), total_steps, ctx);
            let closed = if result.is_ok() { transport.close() } else { Ok(()) };
            self.remote = Some(transport);
            return result.and(closed);
        }
        let c = self.config.clone();
        let (first, env_fn, seed) = (self.updates, Arc::clone(&self.env_fn), mix64(self.seed ^ mix64(self.updates)));
        with_in_process_actors(
            c.n_workers,
            c.policy_lag + 1,
            "A3C worker",
            |i, end| run_worker(&c, &env_fn, i, seed, Some(first), end, None),
            |learner| self.learn_from(learner, total_steps, ctx),
        )
    }

    fn save_resume_state(&self, _out: &mut SnapshotWriter) -> Result<()> {
        Err(HarnessError::InvalidArgument(
            "A3C's workers hold the environments in their threads; a resume restarts them from the learner's \
             weights, optimiser and frame count"
                .into(),
        ))
    }

    fn save(&self, dir: &Path) -> Result<()> {
        let mut store: ParamStore = self.net.to_param_store()?;
        put_adam_moments(&mut store, std::slice::from_ref(&self.adam), "A3C")?;
        let mut meta = CheckpointMeta::new("a3c", &self.env_id, self.step, &config_to_toml(&self.config)?);
        let json = |e: serde_json::Error| HarnessError::InvalidArgument(format!("serialising A3C state: {e}"));
        let none = NormalizationState { obs: None, reward: None, exact_bits: Vec::new() };
        meta.normalization = serde_json::to_value(none).map_err(json)?;
        let extra = A3cExtra {
            seed: self.seed,
            updates: self.updates,
            adam_steps: adam_steps(std::slice::from_ref(&self.adam)),
        };
        meta.extra = serde_json::to_value(extra).map_err(json)?;
        save_checkpoint(dir, &store, &meta).map_err(|e| HarnessError::algorithm("saving the A3C checkpoint", e))
    }
}
