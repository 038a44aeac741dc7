//! IMPALA (notes §16; Espeholt et al., 2018): actors act with a possibly stale copy of the
//! policy and send unrolls; one learner corrects for the lag with V-trace.
//!
//! For each batch of unrolls the learner computes, with its current policy π and the actors'
//! behaviour policy μ, `log ρ_t = log π(a_t|x_t) − log μ(a_t|x_t)` and the V-trace targets
//! `v_s` and advantages `ρ_t (r_t + γ v_{t+1} − V(x_t))` (IMPALA eq. 1 and §4.2,
//! [`deeprl_core::returns::vtrace_into`]), then takes one Adam step on
//! `−mean(log π(a|x)·Â) + c₁·mean((V(x) − v_s)²) − c₂·mean(H(π(·|x)))` with PPO's
//! [`ActorCritic`] networks and hand-derived gradients.
//!
//! In-process (`deeprl train impala`), `n_actors` actor threads each step `n_envs`
//! environments; the learner reads their unrolls in turn and every actor acts with the
//! parameters exactly `policy_lag` updates old, so a run is reproducible bit for bit while
//! actors and learner still work at the same time. Over Redis (`deeprl learner impala`,
//! `deeprl actor`) actors take the newest parameters and join or leave at will.

use std::path::Path;
use std::sync::Arc;
use std::time::{Duration, Instant};

use deeprl_core::Action;
use deeprl_core::Space;
use deeprl_core::returns::{Rollout, VTraceConfig, vtrace_into};
use deeprl_core::seeding::{DeepRng, SeedSequence, mix64};
use deeprl_core::snapshot::SnapshotWriter;
use deeprl_nn::fast::Adam as FastAdam;
use deeprl_nn::{AdamConfig, CheckpointMeta, ParamStore, load_checkpoint, save_checkpoint};
use serde::{Deserialize, Serialize};

use crate::common::EnvFn;
use crate::common::checkpoint::{adam_steps, put_adam_moments, restore_adam_moments};
use crate::common::rollout::{NormalizationState, RolloutPolicy, flat_to_action};
use crate::distributed::broker::{BrokerSettings, connect_learner};
pub use crate::distributed::impala_actor::ImpalaConfig;
use crate::distributed::impala_actor::run_actor;
use crate::distributed::message::{Params, Unroll};
use crate::distributed::transport::{LearnerTransport, with_in_process_actors};
use crate::harness::config::config_to_toml;
use crate::harness::error::check_finite;
use crate::harness::{Agent, AlgoConfig, HarnessError, Result, TrainContext};
use crate::nets::actor_critic::{
    ActorCritic, LossCoefs, MinibatchView, PolicyHead, PolicyObjective, read_actor_critic_checkpoint,
};

/// What a learner's update reports.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct UpdateStats {
    /// −mean(log π(a|x)·Â).
    pub policy_loss: f64,
    /// mean((V(x) − v_s)²).
    pub value_loss: f64,
    /// Mean policy entropy.
    pub entropy: f64,
    /// Gradient norm before clipping.
    pub grad_norm: f64,
    /// Mean truncated importance weight min(ρ̄, π/μ) over the batch (1 on-policy).
    pub mean_rho: f64,
    /// Mean number of learner updates between the parameters the actors used and these.
    pub policy_lag: f64,
}

/// An IMPALA learner (with in-process actors, or fed over a transport).
pub struct Impala {
    config: ImpalaConfig,
    seed: u64,
    env_id: String,
    env_fn: EnvFn,
    action_space: Space,
    obs_dim: usize,
    net: ActorCritic,
    adam: Vec<FastAdam>,
    /// Environment frames the learner has trained on.
    step: u64,
    /// Learner updates so far: the version of the parameters.
    updates: u64,
    remote: Option<Box<dyn LearnerTransport>>,
    last_update: Option<UpdateStats>,
    eval_rng: DeepRng,
    act_scratch: Vec<f32>,
    dropped: u64,
}

impl Impala {
    /// A learner for environments made by `env_fn`; in-process actors use the same factory.
    pub fn from_factory(config: ImpalaConfig, env_fn: &EnvFn, seed: u64) -> Result<Self> {
        config.validate().map_err(HarnessError::InvalidConfig)?;
        let probe = env_fn()?;
        let (obs_dim, action_space, env_id) =
            (probe.observation_space().flat_dim(), probe.action_space().clone(), probe.spec().id.clone());
        let head = PolicyHead::for_space(&action_space)?;
        let seeds = SeedSequence::new(seed);
        let batch = config.n_envs * config.batch_unrolls;
        let net = ActorCritic::new(
            obs_dim,
            head,
            &config.net_spec(),
            &mut seeds.rng("policy-init"),
            batch,
            batch * config.unroll_length,
        )?;
        let adam_config = AdamConfig { lr: config.learning_rate, ..AdamConfig::default() };
        let adam = net.param_sizes().into_iter().map(|s| FastAdam::new(s, adam_config)).collect::<Result<_, _>>()?;
        Ok(Self {
            act_scratch: vec![0.0; head.act_dim()],
            config,
            seed,
            env_id,
            env_fn: Arc::clone(env_fn),
            action_space,
            obs_dim,
            net,
            adam,
            step: 0,
            updates: 0,
            remote: None,
            last_update: None,
            eval_rng: seeds.rng("eval-action"),
            dropped: 0,
        })
    }

    /// Learns from `transport` (actors elsewhere) instead of starting in-process actors.
    pub fn with_transport(mut self, transport: Box<dyn LearnerTransport>) -> Self {
        self.remote = Some(transport);
        self
    }

    /// Connects to `broker` as the run's learner (publishing what actors need to join) and
    /// learns from its actors instead of in-process ones.
    /// `fresh`: a new run (not a resume), which drops experience an earlier run of the same
    /// name left behind.
    /// `env_options` are the options its environments were made with, for the actors.
    pub fn connect_broker(
        self,
        broker: &BrokerSettings,
        fresh: bool,
        env_options: &[(String, String)],
    ) -> Result<Self> {
        let batch = self.config.batch_unrolls;
        if broker.max_len < 2 * batch {
            // Actors would stop while the learner holds one batch and wait for it to be used.
            return Err(HarnessError::InvalidArgument(format!(
                "the stream cap (--max-len {}) must be at least twice batch_unrolls ({batch}): give --max-len {}",
                broker.max_len,
                2 * batch
            )));
        }
        let learner = connect_learner(broker, "impala", &self.env_id, &self.config, env_options, fresh)?;
        Ok(self.with_transport(learner))
    }

    /// The config.
    pub fn config(&self) -> &ImpalaConfig {
        &self.config
    }

    /// What the latest update reported.
    pub fn last_update(&self) -> Option<UpdateStats> {
        self.last_update
    }

    /// Learner updates so far (the parameters' version).
    pub fn updates(&self) -> u64 {
        self.updates
    }

    /// The current parameters as a [`Params`] message.
    pub fn params_message(&self) -> Vec<u8> {
        let mut values = Vec::new();
        self.net.flat_params(&mut values);
        Params { version: self.updates, values }.encode()
    }

    /// One V-trace update on `unrolls` (each `unroll_length × n_envs`), concatenated along
    /// the environment axis.
    fn update(&mut self, unrolls: &[Unroll], fraction_done: f64) -> Result<UpdateStats> {
        let c = &self.config;
        let lr = c.learning_rate_schedule.schedule(c.learning_rate, c.learning_rate_end).value(fraction_done);
        let (t_len, d, a) = (c.unroll_length, self.obs_dim, self.action_space.flat_dim());
        let n: usize = unrolls.iter().map(|u| u.num_envs).sum();
        let len = t_len * n;
        let mut obs = vec![0.0; len * d];
        let mut actions = vec![0.0; len * a];
        let (mut behaviour, mut rewards) = (vec![0.0; len], vec![0.0; len]);
        let (mut terminated, mut truncated) = (vec![false; len], vec![false; len]);
        let (mut next_obs, mut final_obs, mut final_at) = (Vec::with_capacity(n * d), Vec::new(), Vec::new());
        let mut col = 0;
        for u in unrolls {
            let m = u.num_envs;
            for t in 0..t_len {
                let (src, dst) = (t * m, t * n + col);
                obs[dst * d..(dst + m) * d].copy_from_slice(&u.obs[src * d..(src + m) * d]);
                actions[dst * a..(dst + m) * a].copy_from_slice(&u.actions[src * a..(src + m) * a]);
                behaviour[dst..dst + m].copy_from_slice(&u.behaviour_log_probs[src..src + m]);
                rewards[dst..dst + m].copy_from_slice(&u.rewards[src..src + m]);
                terminated[dst..dst + m].copy_from_slice(&u.terminated[src..src + m]);
                truncated[dst..dst + m].copy_from_slice(&u.truncated[src..src + m]);
            }
            next_obs.extend_from_slice(&u.next_obs);
            for (j, &i) in u.final_index.iter().enumerate() {
                final_at.push((i / m) * n + col + i % m);
                final_obs.extend_from_slice(&u.final_obs[j * d..(j + 1) * d]);
            }
            col += m;
        }
        let mut values = vec![0.0; len];
        self.net.values(&obs, len, &mut values)?;
        let mut last_values = vec![0.0; n];
        self.net.values(&next_obs, n, &mut last_values)?;
        let mut finals = vec![0.0; final_at.len()];
        self.net.values(&final_obs, final_at.len(), &mut finals)?;
        let mut final_values = vec![0.0; len];
        for (&i, &v) in final_at.iter().zip(&finals) {
            final_values[i] = v;
        }
        // log ρ_t = log π(a_t|x_t) − log μ(a_t|x_t): the learner's policy against the actor's.
        let mut log_rhos = vec![0.0; len];
        self.net.log_probs(&obs, &actions, &mut log_rhos)?;
        for (lr, b) in log_rhos.iter_mut().zip(&behaviour) {
            *lr -= b;
        }
        let mean_rho = log_rhos.iter().map(|x| f64::from(x.exp()).min(c.rho_bar)).sum::<f64>() / len as f64;
        let rollout = Rollout {
            num_envs: n,
            rewards: &rewards,
            values: &values,
            terminated: &terminated,
            truncated: &truncated,
            final_values: &final_values,
            last_values: &last_values,
        };
        let vtrace = VTraceConfig { gamma: c.gamma as f32, rho_bar: c.rho_bar as f32, c_bar: c.c_bar as f32 };
        let (mut vs, mut advantages) = (vec![0.0; len], vec![0.0; len]);
        // IMPALA eq. 1: v_s and the ρ-weighted policy-gradient advantages.
        vtrace_into(&rollout, &log_rhos, &vtrace, &mut vs, &mut advantages)?;
        let coefs = LossCoefs { vf_coef: c.vf_coef as f32, ent_coef: c.ent_coef as f32, clip_range_vf: None };
        let view = MinibatchView {
            actions: &actions,
            old_log_probs: &behaviour,
            advantages: &advantages,
            old_values: &values,
            returns: &vs,
        };
        let stats = self.net.loss_and_grads(&obs, &view, PolicyObjective::Vanilla, &coefs)?;
        check_finite("the policy loss", stats.policy_loss, self.step)?;
        check_finite("the value loss", stats.value_loss, self.step)?;
        let grad_norm = self.net.clip_grad_norm(c.max_grad_norm);
        check_finite("the gradient norm", grad_norm, self.step)?;
        let adam = &mut self.adam;
        self.net.for_each_param(|k, params, grads| {
            adam[k].set_learning_rate(lr);
            Ok(adam[k].step(params, grads)?)
        })?;
        Ok(UpdateStats {
            policy_loss: stats.policy_loss,
            value_loss: stats.value_loss,
            entropy: stats.entropy,
            grad_norm,
            mean_rho,
            policy_lag: 0.0,
        })
    }

    /// The learner loop over `transport` until `total_steps` frames or a stop.
    fn learn_from(
        &mut self,
        transport: &mut dyn LearnerTransport,
        total_steps: u64,
        ctx: &mut TrainContext,
    ) -> Result<()> {
        let want = self.config.batch_unrolls;
        let mut batch: Vec<Unroll> = Vec::with_capacity(want);
        let mut ids: Vec<String> = Vec::new();
        let mut waiting_since = Instant::now();
        let mut said_waiting = false;
        transport.publish(self.updates, self.params_message())?;
        while self.step < total_steps && !ctx.should_stop() {
            for delivery in transport.receive(want - batch.len(), Duration::from_millis(500))? {
                ids.push(delivery.id);
                match Unroll::decode(&delivery.bytes, self.obs_dim, &self.action_space).and_then(|u| self.fits(u)) {
                    Ok(u) => batch.push(u),
                    Err(e) => {
                        self.dropped += 1;
                        if self.dropped == 1 {
                            ctx.println(&format!("impala: dropped a message ({e}); later ones are only counted"));
                        }
                    }
                }
            }
            if batch.len() < want {
                if !said_waiting && waiting_since.elapsed() > Duration::from_secs(5) {
                    ctx.println(&format!("impala: waiting for actors on {}", transport.describe()));
                    said_waiting = true;
                }
                continue;
            }
            let mut stats = self.update(&batch, self.step as f64 / total_steps.max(1) as f64)?;
            stats.policy_lag = batch.iter().map(|u| self.updates.saturating_sub(u.params_version) as f64).sum::<f64>()
                / batch.len() as f64;
            self.last_update = Some(stats);
            self.updates += 1;
            transport.publish(self.updates, self.params_message())?;
            // Acknowledged only now: the update that used them is done.
            transport.acknowledge(&ids)?;
            let start = self.step;
            // The batch's unrolls ran side by side: row r of each ended at frame (r + 1)·N.
            let row_frames: usize = batch.iter().map(|u| u.num_envs).sum();
            let mut ends: Vec<_> = batch.iter().flat_map(|u| u.episodes.iter()).collect();
            ends.sort_by_key(|e| e.row);
            for e in ends {
                ctx.record_episode(start + ((e.row + 1) * row_frames) as u64, e.episode_return, e.length)?;
            }
            self.step += batch.iter().map(|u| u.frames() as u64).sum::<u64>();
            if self.updates.is_multiple_of(10) {
                let step = self.step;
                for (key, value) in [
                    ("train/policy_loss", stats.policy_loss),
                    ("train/value_loss", stats.value_loss),
                    ("train/entropy", stats.entropy),
                    ("train/grad_norm", stats.grad_norm),
                    ("train/mean_rho", stats.mean_rho),
                    ("train/policy_lag", stats.policy_lag),
                    ("train/dropped_messages", self.dropped as f64),
                ] {
                    ctx.log(step, key, value)?;
                }
            }
            batch.clear();
            ids.clear();
            waiting_since = Instant::now();
            said_waiting = false;
            let step = self.step;
            if ctx.on_step(self, step)?.is_break() {
                break;
            }
        }
        Ok(())
    }

    /// Refuses an unroll whose shape this learner's batch cannot take.
    fn fits(&self, u: Unroll) -> Result<Unroll> {
        if u.n_steps != self.config.unroll_length || u.num_envs != self.config.n_envs {
            return Err(HarnessError::Message(format!(
                "unroll of {} steps × {} envs, this learner takes unroll_length {} × n_envs {}",
                u.n_steps, u.num_envs, self.config.unroll_length, self.config.n_envs
            )));
        }
        Ok(u)
    }

    /// Loads a learner saved by [`Agent::save`].
    pub fn load_from_factory(dir: &Path, env_fn: &EnvFn) -> Result<Self> {
        let (config, extra, _norm, step): (ImpalaConfig, ImpalaExtra, NormalizationState, u64) =
            read_actor_critic_checkpoint(dir, "impala", "IMPALA")?;
        let mut agent = Self::from_factory(config, env_fn, extra.seed)?;
        let mut store = agent.net.to_param_store()?;
        put_adam_moments(&mut store, &agent.adam, "IMPALA")?;
        load_checkpoint(dir, &store).map_err(|e| HarnessError::algorithm("loading the IMPALA weights", e))?;
        agent.net.load_param_store(&store)?;
        restore_adam_moments(&store, &mut agent.adam, extra.adam_steps, "IMPALA")?;
        agent.step = step;
        agent.updates = extra.updates;
        Ok(agent)
    }
}

#[derive(Clone, Debug, Serialize, Deserialize)]
struct ImpalaExtra {
    seed: u64,
    updates: u64,
    adam_steps: u64,
}

impl Agent for Impala {
    fn algo_name(&self) -> &'static str {
        "impala"
    }

    fn act(&mut self, obs: &[f32], deterministic: bool) -> Result<Action> {
        if obs.len() != self.obs_dim {
            return Err(HarnessError::InvalidArgument(format!(
                "IMPALA act: observation of {} values, the policy takes {}",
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
        let per_update = c.batch_unrolls / c.n_actors.max(1);
        let (first, env_fn, seed) = (self.updates, Arc::clone(&self.env_fn), mix64(self.seed ^ mix64(self.updates)));
        with_in_process_actors(
            c.n_actors,
            per_update * (c.policy_lag + 1),
            "in-process actor",
            |i, end| run_actor(&c.actor_setup(Arc::clone(&env_fn), i, seed, Some((first, per_update))), end, None),
            |learner| self.learn_from(learner, total_steps, ctx),
        )
    }

    fn save_resume_state(&self, _out: &mut SnapshotWriter) -> Result<()> {
        Err(HarnessError::InvalidArgument(
            "IMPALA's actors hold the environments (in their own threads or processes); a resume restarts them \
             from the learner's weights, optimiser and frame count"
                .into(),
        ))
    }

    fn save(&self, dir: &Path) -> Result<()> {
        let mut store: ParamStore = self.net.to_param_store()?;
        put_adam_moments(&mut store, &self.adam, "IMPALA")?;
        let mut meta = CheckpointMeta::new("impala", &self.env_id, self.step, &config_to_toml(&self.config)?);
        let json = |e: serde_json::Error| HarnessError::InvalidArgument(format!("serialising IMPALA state: {e}"));
        let none = NormalizationState { obs: None, reward: None, exact_bits: Vec::new() };
        meta.normalization = serde_json::to_value(none).map_err(json)?;
        let extra = ImpalaExtra { seed: self.seed, updates: self.updates, adam_steps: adam_steps(&self.adam) };
        meta.extra = serde_json::to_value(extra).map_err(json)?;
        save_checkpoint(dir, &store, &meta).map_err(|e| HarnessError::algorithm("saving the IMPALA checkpoint", e))
    }
}
