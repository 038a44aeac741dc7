//! Synchronous advantage actor-critic (A2C), the batch actor-critic of notes §5.2.
//!
//! Each iteration steps `n_envs` environments for `n_steps` ([`RolloutCollector`]), bootstraps
//! the critic's targets from V(s_{t+n}) (n-step advantages, eq. 50, or GAE, eq. 51–52), and takes
//! one gradient step on −mean(log π(a|s)·Â) (eq. 48) + c₁·mean((V − y)²) − c₂·mean(H) with
//! RMSprop (SB3's default: α 0.99, ε 1e-5, lr 7e-4) or Adam. Actor and critic are separate
//! networks or share a trunk (notes §5.4). The networks and loss gradients are PPO's
//! [`ActorCritic`] with the plain policy-gradient objective.

use deeprl_core::snapshot::{SnapshotReader, SnapshotWriter};
use std::path::Path;

use deeprl_core::seeding::{DeepRng, SeedSequence, mix64};
use deeprl_core::vec_env::{SyncVecEnv, VecEnv};
use deeprl_core::{Action, Env};
use deeprl_nn::fast::Adam as FastAdam;
use deeprl_nn::{AdamConfig, CheckpointMeta, ParamStore, load_checkpoint};
use serde::{Deserialize, Serialize};

use crate::common::EnvFn;
use crate::common::checkpoint::RngState;
use crate::common::checkpoint::{
    adam_steps, put_adam_moments, put_vector, read_vector, restore_adam_moments, save_actor_critic_checkpoint,
};
use crate::common::rollout::{
    EpisodeEnd, NormalizationState, ObsNormalizer, RewardNormalizer, RolloutBuffer, RolloutCollector,
};
use crate::common::rollout::{explained_variance, flat_to_action, replicate_env};
use crate::harness::config::config_to_toml;
use crate::harness::error::check_finite;
use crate::harness::{Agent, AlgoConfig, HarnessError, Result, TrainContext};
use crate::nets::actor_critic::{
    ActorCritic, LossCoefs, MinibatchView, NetSpec, PolicyHead, PolicyObjective, read_actor_critic_checkpoint,
};
use crate::nets::on_policy_bonus::OnPolicyBonus;

pub use crate::pg::a2c_config::{A2cAdvantage, A2cConfig, A2cOptimizer};

/// RMSprop over a flat buffer, as torch defines it: v ← αv + (1−α)g², θ ← θ − lr·g/(√v + ε).
#[derive(Clone, Debug)]
struct FlatRmsProp {
    square_avg: Vec<f32>,
}

impl FlatRmsProp {
    fn step(&mut self, params: &mut [f32], grads: &[f32], lr: f32, alpha: f32, eps: f32) {
        for ((p, &g), v) in params.iter_mut().zip(grads).zip(self.square_avg.iter_mut()) {
            *v = alpha * *v + (1.0 - alpha) * g * g;
            *p -= lr * g / (v.sqrt() + eps);
        }
    }
}

enum Optim {
    RmsProp(Vec<FlatRmsProp>),
    Adam(Vec<FastAdam>),
}

#[derive(Clone, Debug, Serialize, Deserialize)]
struct A2cExtra {
    seed: u64,
    adam_steps: u64,
    action_rng: RngState,
    /// Adam steps of the exploration bonus's networks.
    #[serde(default)]
    intrinsic_adam_steps: u64,
}

/// An A2C agent.
pub struct A2c {
    config: A2cConfig,
    seed: u64,
    env_id: String,
    net: ActorCritic,
    optim: Optim,
    collector: RolloutCollector,
    collector_started: bool,
    buffer: RolloutBuffer,
    episodes: Vec<EpisodeEnd>,
    action_rng: DeepRng,
    eval_rng: DeepRng,
    step: u64,
    obs_scratch: Vec<f32>,
    action_scratch: Vec<f32>,
    /// The exploration bonus's intrinsic return (with `exploration_bonus`).
    bonus: Option<OnPolicyBonus>,
}

impl A2c {
    /// An A2C agent on `config.n_envs` copies of `env` (made with [`Env::boxed_clone`]).
    pub fn new(config: A2cConfig, env: Box<dyn Env>, seed: u64) -> Result<Self> {
        config.validate().map_err(HarnessError::InvalidConfig)?;
        let venv = replicate_env(env, config.n_envs)?;
        Self::with_vec_env(config, venv, seed)
    }

    /// An agent on `config.n_envs` environments made by `env_fn` (what the registry uses).
    pub fn from_factory(config: A2cConfig, env_fn: &EnvFn, seed: u64) -> Result<Self> {
        config.validate().map_err(HarnessError::InvalidConfig)?;
        let venv = SyncVecEnv::from_fn(config.n_envs, |_| env_fn())?;
        Self::with_vec_env(config, Box::new(venv), seed)
    }

    /// An A2C agent on a vector env (its size overrides `config.n_envs`).
    pub fn with_vec_env(mut config: A2cConfig, venv: Box<dyn VecEnv>, seed: u64) -> Result<Self> {
        config.n_envs = venv.num_envs();
        config.validate().map_err(HarnessError::InvalidConfig)?;
        let seeds = SeedSequence::new(seed);
        let head = PolicyHead::for_space(venv.action_space())?;
        let (n, d) = (venv.num_envs(), venv.obs_dim());
        let spec = NetSpec {
            hidden: config.hidden_sizes.clone(),
            activation: config.activation,
            ortho_init: config.ortho_init,
            log_std_init: config.log_std_init,
            shared: config.shared_trunk,
        };
        let rollout = n * config.n_steps;
        let mut net = ActorCritic::new(d, head, &spec, &mut seeds.rng("policy-init"), n, rollout)?;
        net.freeze(&config.frozen_layers)?;
        let sizes = net.param_sizes();
        let optim = if config.optimizer == A2cOptimizer::Adam {
            let adam = AdamConfig { lr: config.learning_rate, eps: config.optimizer_eps, ..AdamConfig::default() };
            Optim::Adam(
                sizes
                    .into_iter()
                    .map(|s| FastAdam::new(s, adam).map_err(|e| HarnessError::algorithm("building Adam", e)))
                    .collect::<Result<_>>()?,
            )
        } else {
            Optim::RmsProp(sizes.into_iter().map(|s| FlatRmsProp { square_avg: vec![0.0; s] }).collect())
        };
        let obs_norm = config.normalize_obs.then(|| ObsNormalizer::new(d, config.clip_obs as f32));
        let reward_norm =
            config.normalize_reward.then(|| RewardNormalizer::new(n, config.gamma, config.clip_reward as f32));
        let env_id = venv.spec().id.clone();
        let collector = RolloutCollector::new(venv, obs_norm, reward_norm)?;
        let space = collector.vec_env().observation_space();
        let bonus = OnPolicyBonus::new(space, &config.bonus_settings(), (config.n_steps, n, rollout), &seeds)?;
        Ok(Self {
            bonus,
            seed,
            env_id,
            net,
            optim,
            collector,
            collector_started: false,
            buffer: RolloutBuffer::new(config.n_steps, n, d, head.act_dim()),
            episodes: Vec::new(),
            action_rng: seeds.rng("action"),
            eval_rng: seeds.rng("eval-action"),
            step: 0,
            obs_scratch: vec![0.0; d],
            action_scratch: vec![0.0; head.act_dim()],
            config,
        })
    }

    /// The config.
    pub fn config(&self) -> &A2cConfig {
        &self.config
    }

    /// Environment steps trained.
    pub fn step(&self) -> u64 {
        self.step
    }

    /// The networks.
    pub fn actor_critic(&self) -> &ActorCritic {
        &self.net
    }

    /// One gradient step on the whole rollout; returns (policy loss, value loss, entropy, grad norm).
    fn update(&mut self, fraction_done: f64) -> Result<(f64, f64, f64, f64)> {
        let c = &self.config;
        let gamma = c.gamma as f32;
        if c.advantage == A2cAdvantage::NStep {
            // Notes eq. 50: Â = Σ_{k<n} γ^k r_{t+k} + γ^n V(s_{t+n}) − V(s_t).
            self.buffer.compute_n_step(gamma, c.n_step_horizon)?;
        } else {
            self.buffer.compute_gae(gamma, c.gae_lambda as f32)?;
        }
        if let Some(bonus) = &mut self.bonus {
            // Notes §17.2: Â = c_E Â_E + c_I Â_I, the intrinsic part a non-episodic GAE under V_I.
            let (obs, last) = (&self.buffer.obs, self.collector.current_obs());
            bonus.add_advantages(obs, last, c.gae_lambda as f32, &mut self.buffer.advantages)?;
        }
        if c.normalize_advantage && self.buffer.len() > 1 {
            deeprl_core::returns::normalize_advantages(&mut self.buffer.advantages, 1e-8)?;
        }
        let coefs = LossCoefs { vf_coef: c.vf_coef as f32, ent_coef: c.ent_coef as f32, clip_range_vf: None };
        let view = MinibatchView {
            actions: &self.buffer.actions,
            old_log_probs: &self.buffer.log_probs,
            advantages: &self.buffer.advantages,
            old_values: &self.buffer.values,
            returns: &self.buffer.returns,
        };
        let stats = self.net.loss_and_grads(&self.buffer.obs, &view, PolicyObjective::Vanilla, &coefs)?;
        check_finite("the policy loss", stats.policy_loss, self.step)?;
        check_finite("the value loss", stats.value_loss, self.step)?;
        let norm = self.net.clip_grad_norm(c.max_grad_norm);
        check_finite("the gradient norm", norm, self.step)?;
        let lr = c.lr_schedule().value(fraction_done);
        let (alpha, eps) = (c.rms_prop_alpha as f32, c.optimizer_eps as f32);
        match &mut self.optim {
            Optim::RmsProp(slots) => self.net.for_each_param(|k, params, grads| {
                slots[k].step(params, grads, lr as f32, alpha, eps);
                Ok(())
            })?,
            Optim::Adam(slots) => self.net.for_each_param(|k, params, grads| {
                slots[k].set_learning_rate(lr);
                slots[k].step(params, grads).map_err(|e| HarnessError::algorithm("Adam step", e))
            })?,
        }
        if let Some(bonus) = &mut self.bonus {
            bonus.fit(&self.buffer.obs, c.intrinsic_epochs, self.step)?;
        }
        Ok((stats.policy_loss, stats.value_loss, stats.entropy, norm))
    }

    /// Weights and optimiser state in one store.
    fn checkpoint_store(&self) -> Result<ParamStore> {
        let mut store = self.net.to_param_store()?;
        match &self.optim {
            Optim::RmsProp(slots) => {
                for (k, s) in slots.iter().enumerate() {
                    put_vector(&mut store, &format!("rmsprop.{k}.square_avg"), &s.square_avg, "A2C")?;
                }
            }
            Optim::Adam(slots) => put_adam_moments(&mut store, slots, "A2C")?,
        }
        if let Some(bonus) = &self.bonus {
            bonus.insert_into(&mut store)?;
        }
        Ok(store)
    }

    /// Loads an agent saved by [`Agent::save`] from `dir`, on copies of `env`.
    pub fn load(dir: &Path, env: Box<dyn Env>) -> Result<Self> {
        Self::load_with(dir, |config, seed| Self::new(config, env, seed))
    }

    /// Loads an agent saved by [`Agent::save`] from `dir`, on environments made by `env_fn`.
    pub fn load_from_factory(dir: &Path, env_fn: &EnvFn) -> Result<Self> {
        Self::load_with(dir, |config, seed| Self::from_factory(config, env_fn, seed))
    }

    fn load_with(dir: &Path, build: impl FnOnce(A2cConfig, u64) -> Result<Self>) -> Result<Self> {
        let (config, extra, norm, step): (A2cConfig, A2cExtra, NormalizationState, u64) =
            read_actor_critic_checkpoint(dir, "a2c", "A2C")?;
        let mut agent = build(config, extra.seed)?;
        let store = agent.checkpoint_store()?;
        load_checkpoint(dir, &store).map_err(|e| HarnessError::algorithm("loading the A2C weights", e))?;
        agent.net.load_param_store(&store)?;
        match &mut agent.optim {
            Optim::RmsProp(slots) => {
                for (k, s) in slots.iter_mut().enumerate() {
                    s.square_avg = read_vector(&store, &format!("rmsprop.{k}.square_avg"), "A2C")?;
                }
            }
            Optim::Adam(slots) => restore_adam_moments(&store, slots, extra.adam_steps, "A2C")?,
        }
        if let Some(bonus) = &mut agent.bonus {
            bonus.restore_from(&store, extra.intrinsic_adam_steps)?;
        }
        norm.restore(&mut agent.collector)?;
        agent.step = step;
        agent.action_rng = extra.action_rng.restore()?;
        Ok(agent)
    }
}

impl Agent for A2c {
    fn algo_name(&self) -> &'static str {
        "a2c"
    }

    fn act(&mut self, obs: &[f32], deterministic: bool) -> Result<Action> {
        if obs.len() != self.obs_scratch.len() {
            return Err(HarnessError::InvalidArgument(format!(
                "A2C act: observation of {} values, the policy takes {}",
                obs.len(),
                self.obs_scratch.len()
            )));
        }
        self.obs_scratch.copy_from_slice(obs);
        self.collector.normalize_obs(&mut self.obs_scratch);
        self.net.act_one(&self.obs_scratch, deterministic, &mut self.eval_rng, &mut self.action_scratch)?;
        flat_to_action(self.collector.action_space(), &mut self.action_scratch)
    }

    fn learn(&mut self, total_steps: u64, ctx: &mut TrainContext) -> Result<()> {
        let per_rollout = self.buffer.len() as u64;
        let n_envs = self.buffer.num_envs as u64;
        // Log every ~1000 steps rather than every 40-step update.
        let log_every = (1000 / per_rollout).max(1);
        let mut updates = 0u64;
        while self.step < total_steps && !ctx.should_stop() {
            if !self.collector_started {
                let seed = if self.step == 0 { self.seed } else { mix64(self.seed ^ mix64(self.step)) };
                self.collector.reset(seed)?;
                self.collector_started = true;
            }
            self.episodes.clear();
            self.collector.collect(&mut self.net, &mut self.action_rng, &mut self.buffer, &mut self.episodes)?;
            let start = self.step;
            self.step += per_rollout;
            for e in &self.episodes {
                ctx.record_episode(start + (e.row as u64 + 1) * n_envs, e.episode_return, e.length)?;
            }
            let fraction_done = self.step as f64 / total_steps.max(1) as f64;
            let (policy_loss, value_loss, entropy, grad_norm) = self.update(fraction_done)?;
            updates += 1;
            let step = self.step;
            if updates.is_multiple_of(log_every) {
                let ev = explained_variance(&self.buffer.values, &self.buffer.returns);
                for (key, value) in [
                    ("train/policy_loss", policy_loss),
                    ("train/value_loss", value_loss),
                    ("train/entropy", entropy),
                    ("train/grad_norm", grad_norm),
                    ("train/learning_rate", self.config.lr_schedule().value(fraction_done)),
                    ("train/explained_variance", ev),
                ] {
                    if value.is_finite() {
                        ctx.log(step, key, value)?;
                    }
                }
                for (key, value) in self.bonus.as_ref().map(OnPolicyBonus::metrics).into_iter().flatten() {
                    ctx.log(step, key, value)?;
                }
            }
            if ctx.on_step(self, step)?.is_break() {
                break;
            }
        }
        Ok(())
    }

    fn save_resume_state(&self, out: &mut SnapshotWriter) -> Result<()> {
        self.collector.save_snapshot(out)?;
        out.rng(&self.eval_rng);
        if let Some(bonus) = &self.bonus {
            bonus.save_snapshot(out)?;
        }
        Ok(())
    }

    fn load_resume_state(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        self.collector.load_snapshot(input)?;
        self.eval_rng = input.rng()?;
        if let Some(bonus) = &mut self.bonus {
            bonus.load_snapshot(input)?;
        }
        self.collector_started = true;
        Ok(())
    }

    fn save(&self, dir: &Path) -> Result<()> {
        let store = self.checkpoint_store()?;
        let meta = CheckpointMeta::new("a2c", &self.env_id, self.step, &config_to_toml(&self.config)?);
        let adam_steps = match &self.optim {
            Optim::Adam(slots) => adam_steps(slots),
            Optim::RmsProp(_) => 0,
        };
        let extra = A2cExtra {
            seed: self.seed,
            adam_steps,
            action_rng: RngState::capture(&self.action_rng),
            intrinsic_adam_steps: self.bonus.as_ref().map_or(0, OnPolicyBonus::adam_steps),
        };
        save_actor_critic_checkpoint(dir, &store, meta, "A2C", &self.collector, &extra)
    }
}
