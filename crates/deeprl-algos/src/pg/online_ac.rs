//! Online one-step actor-critic: the step-by-step form of notes §5.2.
//!
//! After every transition (s, a, r, s') the critic's TD error
//! δ = r + γ V(s')·(1 − terminated) − V(s) (eq. 45 as the target; a time-limit truncation
//! bootstraps from the real final observation) drives two gradient steps at once: the critic
//! on ½δ² with the target held fixed, the actor on −δ·log π(a|s) (the advantage estimate of
//! §5.2 in eq. 48), minus an optional entropy bonus. Optionally the actor's step is scaled by
//! the "I-factor" γ^t of the state's time in its episode, which makes it the gradient of the
//! discounted objective (eq. 46).
//!
//! With `n_envs > 1` it is the synchronous parallel form: every environment takes one step,
//! then one update on the batch of `n_envs` transitions (the mean of their losses); `n_envs = 1`
//! is the pure online algorithm. Separate actor and critic learning rates, Adam or plain SGD.
//!
//! The networks are PPO's [`ActorCritic`] (fused MLPs with hand-derived loss gradients), and
//! the per-step collection is the shared [`RolloutCollector`] with one-step rollouts, so
//! observation/reward normalisation and the truncation bootstrap are the same as A2C's.
//!
//! With `exploration_bonus`, each step's reward becomes `r + c_I · b(s')` before the TD error
//! (notes §17.2.2), the replay learners' bonus ([`ReplayBonus`]) on the step's `n_envs`
//! transitions; a step that ended its episode gets none (its successor is the next episode's
//! start).

use deeprl_core::snapshot::{SnapshotReader, SnapshotWriter};
use std::path::Path;

use deeprl_core::seeding::{DeepRng, SeedSequence, mix64};
use deeprl_core::vec_env::{SyncVecEnv, VecEnv};
use deeprl_core::{Action, Env};
use deeprl_nn::fast::{Adam as FastAdam, Sgd as FastSgd, grad_norm};
use deeprl_nn::{AdamConfig, CheckpointMeta, ParamStore, load_checkpoint};
use serde::{Deserialize, Serialize};

use crate::common::EnvFn;
use crate::common::checkpoint::RngState;
use crate::common::checkpoint::WeightSet;
use crate::common::checkpoint::{adam_steps, put_adam_moments, restore_adam_moments, save_actor_critic_checkpoint};
use crate::common::rollout::{
    EpisodeEnd, NormalizationState, ObsNormalizer, RewardNormalizer, RolloutBuffer, RolloutCollector, RolloutPolicy,
};
use crate::common::rollout::{flat_to_action, replicate_env};
use crate::harness::config::config_to_toml;
use crate::harness::error::check_finite;
use crate::harness::{Agent, AlgoConfig, HarnessError, Result, TrainContext};
use crate::nets::actor_critic::{
    ActorCritic, LossCoefs, MinibatchView, NetSpec, PolicyHead, PolicyObjective, read_actor_critic_checkpoint,
};
use crate::nets::replay_bonus::{ReplayBonus, anneal_weight};
pub use crate::pg::online_ac_config::{OnlineAcConfig, OnlineAcOptimizer};

/// A batch of transitions for [`OnlineAc::update_on`], one row per environment.
#[derive(Clone, Copy, Debug)]
pub struct TransitionBatch<'a> {
    /// States s, `[n × obs_dim]`, as the networks take them (already normalised if on).
    pub obs: &'a [f32],
    /// Actions a, `[n × act_dim]` (a discrete action is its index as f32).
    pub actions: &'a [f32],
    /// Rewards r, `[n]`.
    pub rewards: &'a [f32],
    /// Successor states s' (for a truncated step, the real final observation), `[n × obs_dim]`.
    pub next_obs: &'a [f32],
    /// Whether s' is terminal (then V(s') is not bootstrapped), `[n]`.
    pub terminated: &'a [bool],
}

/// Scalars of one online update.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct OnlineAcStats {
    /// The actor's loss −mean(I·δ·log π(a|s)).
    pub policy_loss: f64,
    /// mean(δ²), the squared TD error before the step.
    pub value_loss: f64,
    /// Mean policy entropy.
    pub entropy: f64,
    /// Mean TD error δ.
    pub td_error: f64,
    /// Global gradient norm before clipping (NaN where [`Agent::learn`] skipped measuring it:
    /// without clipping it is measured once per log row).
    pub grad_norm: f64,
}

/// One optimiser per parameter buffer of the [`ActorCritic`].
enum Optim {
    Adam(Vec<FastAdam>),
    Sgd(Vec<FastSgd>),
}

/// What errors and checkpoint messages call this algorithm.
const LABEL: &str = "online actor-critic";

#[derive(Clone, Debug, Serialize, Deserialize)]
struct OnlineAcExtra {
    seed: u64,
    adam_steps: u64,
    action_rng: RngState,
    /// Adam steps of the exploration bonus's predictor (RND).
    #[serde(default)]
    intrinsic_adam_steps: u64,
}

/// Running sums of the update scalars between two log rows.
#[derive(Clone, Copy, Debug, Default)]
struct LogWindow {
    /// Sums of policy loss, value loss, entropy, TD error.
    sums: [f64; 4],
    /// The last measured gradient norm.
    grad_norm: f64,
    count: u64,
    /// Sums of the exploration bonus's mean reward and model loss, and their steps.
    bonus: ([f64; 2], u64),
}

impl LogWindow {
    fn add(&mut self, s: &OnlineAcStats) {
        for (acc, v) in self.sums.iter_mut().zip([s.policy_loss, s.value_loss, s.entropy, s.td_error]) {
            *acc += v;
        }
        if s.grad_norm.is_finite() {
            self.grad_norm = s.grad_norm;
        }
        self.count += 1;
    }
}

/// An online one-step actor-critic agent.
pub struct OnlineAc {
    config: OnlineAcConfig,
    seed: u64,
    env_id: String,
    net: ActorCritic,
    optim: Optim,
    collector: RolloutCollector,
    collector_started: bool,
    /// One-step rollout: the transition of each environment.
    buffer: RolloutBuffer,
    /// Per-environment I-factor γ^t of the current state.
    discounts: Vec<f32>,
    /// The advantages as the actor sees them (δ, times the I-factor if on).
    actor_advantages: Vec<f32>,
    episodes: Vec<EpisodeEnd>,
    action_rng: DeepRng,
    eval_rng: DeepRng,
    step: u64,
    obs_scratch: Vec<f32>,
    action_scratch: Vec<f32>,
    value_scratch: Vec<f32>,
    /// Update scalars since the last log row (kept across a checkpoint for exact resume).
    window: LogWindow,
    /// The exploration bonus added to each step's rewards (`exploration_bonus`), if any.
    bonus: Option<ReplayBonus>,
    /// The rewards of the step before the bonus.
    reward_scratch: Vec<f32>,
}

impl OnlineAc {
    /// An agent on `config.n_envs` copies of `env` (made with [`Env::boxed_clone`]).
    pub fn new(config: OnlineAcConfig, env: Box<dyn Env>, seed: u64) -> Result<Self> {
        config.validate().map_err(HarnessError::InvalidConfig)?;
        let venv = replicate_env(env, config.n_envs)?;
        Self::with_vec_env(config, venv, seed)
    }

    /// An agent on `config.n_envs` environments made by `env_fn` (what the registry uses).
    pub fn from_factory(config: OnlineAcConfig, env_fn: &EnvFn, seed: u64) -> Result<Self> {
        config.validate().map_err(HarnessError::InvalidConfig)?;
        let venv = SyncVecEnv::from_fn(config.n_envs, |_| env_fn())?;
        Self::with_vec_env(config, Box::new(venv), seed)
    }

    /// An agent on a vector env (its size overrides `config.n_envs`).
    pub fn with_vec_env(mut config: OnlineAcConfig, venv: Box<dyn VecEnv>, seed: u64) -> Result<Self> {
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
            shared: false,
        };
        let mut net = ActorCritic::new(d, head, &spec, &mut seeds.rng("policy-init"), n, n)?;
        net.freeze(&config.frozen_layers)?;
        // Buffers in `for_each_param` order: [policy, value, log-std (Gaussian only)].
        let lrs: Vec<f64> = net
            .param_sizes()
            .iter()
            .enumerate()
            .map(|(k, _)| if k == 1 { config.critic_learning_rate } else { config.actor_learning_rate })
            .collect();
        let sizes = net.param_sizes();
        let nn = |e| HarnessError::algorithm("building the online actor-critic optimiser", e);
        let optim = if config.optimizer == OnlineAcOptimizer::Sgd {
            Optim::Sgd(
                sizes
                    .iter()
                    .zip(&lrs)
                    .map(|(&s, &lr)| FastSgd::new(s, lr, 0.0, false).map_err(nn))
                    .collect::<Result<_>>()?,
            )
        } else {
            Optim::Adam(
                sizes
                    .iter()
                    .zip(&lrs)
                    .map(|(&s, &lr)| {
                        FastAdam::new(s, AdamConfig { lr, eps: config.adam_eps, ..AdamConfig::default() }).map_err(nn)
                    })
                    .collect::<Result<_>>()?,
            )
        };
        let obs_norm = config.normalize_obs.then(|| ObsNormalizer::new(d, config.clip_obs as f32));
        let reward_norm =
            config.normalize_reward.then(|| RewardNormalizer::new(n, config.gamma, config.clip_reward as f32));
        let env_id = venv.spec().id.clone();
        let collector = RolloutCollector::new(venv, obs_norm, reward_norm)?;
        let space = collector.vec_env().observation_space();
        let bonus = ReplayBonus::new(space, &config.bonus_settings(), n, &mut seeds.rng("exploration-bonus"))?;
        Ok(Self {
            bonus,
            reward_scratch: vec![0.0; n],
            seed,
            env_id,
            net,
            optim,
            collector,
            collector_started: false,
            buffer: RolloutBuffer::new(1, n, d, head.act_dim()),
            discounts: vec![1.0; n],
            actor_advantages: vec![0.0; n],
            episodes: Vec::new(),
            action_rng: seeds.rng("action"),
            eval_rng: seeds.rng("eval-action"),
            step: 0,
            obs_scratch: vec![0.0; d],
            action_scratch: vec![0.0; head.act_dim()],
            value_scratch: vec![0.0; n],
            window: LogWindow::default(),
            config,
        })
    }

    /// The config.
    pub fn config(&self) -> &OnlineAcConfig {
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

    /// The critic's V(s) for one observation as the networks take it (already normalised).
    pub fn value(&mut self, obs: &[f32]) -> Result<f32> {
        self.check_obs("value", obs.len(), 1)?;
        self.net.values(obs, 1, &mut self.value_scratch[..1])?;
        Ok(self.value_scratch[0])
    }

    /// log π(a|s) for one observation as the networks take it and one flat action.
    pub fn log_prob(&mut self, obs: &[f32], action: &[f32]) -> Result<f32> {
        self.check_obs("log_prob", obs.len(), 1)?;
        if action.len() != self.action_scratch.len() {
            return Err(HarnessError::InvalidArgument(format!(
                "online actor-critic log_prob: action of {} values, the policy takes {}",
                action.len(),
                self.action_scratch.len()
            )));
        }
        let mut out = [0.0f32];
        self.net.log_probs(obs, action, &mut out)?;
        Ok(out[0])
    }

    fn check_obs(&self, what: &str, len: usize, rows: usize) -> Result<()> {
        let d = self.obs_scratch.len();
        if len != rows * d {
            return Err(HarnessError::InvalidArgument(format!(
                "online actor-critic {what}: {len} observation values for {rows} rows of {d}"
            )));
        }
        Ok(())
    }

    /// One update on `batch` (exactly `n_envs` rows), with V(s) and V(s') from the current
    /// critic and no I-factor: the rule [`Agent::learn`] applies after every step.
    pub fn update_on(&mut self, batch: &TransitionBatch<'_>) -> Result<OnlineAcStats> {
        let n = self.buffer.num_envs;
        let a = self.buffer.act_dim;
        self.check_obs("update_on (obs)", batch.obs.len(), n)?;
        self.check_obs("update_on (next_obs)", batch.next_obs.len(), n)?;
        if batch.actions.len() != n * a || batch.rewards.len() != n || batch.terminated.len() != n {
            return Err(HarnessError::InvalidArgument(format!(
                "online actor-critic update_on: {} actions, {} rewards, {} terminated flags for {n} rows of \
                 {a}-value actions",
                batch.actions.len(),
                batch.rewards.len(),
                batch.terminated.len()
            )));
        }
        let buf = &mut self.buffer;
        buf.obs.copy_from_slice(batch.obs);
        buf.actions.copy_from_slice(batch.actions);
        buf.rewards.copy_from_slice(batch.rewards);
        buf.terminated.copy_from_slice(batch.terminated);
        buf.truncated.fill(false);
        buf.final_values.fill(0.0);
        self.net.values(batch.obs, n, &mut buf.values)?;
        self.net.values(batch.next_obs, n, &mut buf.last_values)?;
        self.update(false, true)
    }

    /// The update on the one-step rollout in `self.buffer` (values filled by the collector).
    fn update(&mut self, discount_actor: bool, want_norm: bool) -> Result<OnlineAcStats> {
        let gamma = self.config.gamma as f32;
        // With one-step rollouts GAE is exactly δ = r + γV(s')(1 − terminated) − V(s) (eq. 52),
        // bootstrapping a truncated step from its final observation; returns = V(s) + δ.
        self.buffer.compute_gae(gamma, 1.0)?;
        for ((out, &delta), &discount) in
            self.actor_advantages.iter_mut().zip(&self.buffer.advantages).zip(&self.discounts)
        {
            *out = if discount_actor { discount * delta } else { delta };
        }
        // vf_coef ½ makes the critic's loss ½δ², whose gradient is −δ∇V (the TD(0) step).
        let coefs = LossCoefs { vf_coef: 0.5, ent_coef: self.config.ent_coef as f32, clip_range_vf: None };
        let view = MinibatchView {
            actions: &self.buffer.actions,
            old_log_probs: &self.buffer.log_probs,
            advantages: &self.actor_advantages,
            old_values: &self.buffer.values,
            returns: &self.buffer.returns,
        };
        // Notes eq. 48 with the one-step advantage: ∇J ≈ mean ∇log π(a|s)·δ.
        let stats = self.net.loss_and_grads(&self.buffer.obs, &view, PolicyObjective::Vanilla, &coefs)?;
        check_finite("the policy loss", stats.policy_loss, self.step)?;
        check_finite("the value loss", stats.value_loss, self.step)?;
        // Without clipping the norm is only a diagnostic, and at batch 1 its pass over every
        // gradient costs as much as a forward pass: take it only when asked.
        let clip = self.config.max_grad_norm;
        let mut grad_sq = 0.0f64;
        let clipped_norm = if clip > 0.0 { Some(self.net.clip_grad_norm(clip)) } else { None };
        let measure = want_norm && clipped_norm.is_none();
        match &mut self.optim {
            Optim::Adam(slots) => self.net.for_each_param(|k, params, grads| {
                if measure {
                    grad_sq += grad_norm(grads).powi(2);
                }
                slots[k].step(params, grads).map_err(|e| HarnessError::algorithm("online actor-critic Adam step", e))
            })?,
            Optim::Sgd(slots) => self.net.for_each_param(|k, params, grads| {
                if measure {
                    grad_sq += grad_norm(grads).powi(2);
                }
                slots[k].step(params, grads).map_err(|e| HarnessError::algorithm("online actor-critic SGD step", e))
            })?,
        }
        let norm = match clipped_norm {
            Some(norm) => norm,
            None if measure => grad_sq.sqrt(),
            None => f64::NAN,
        };
        if clipped_norm.is_some() || measure {
            check_finite("the gradient norm", norm, self.step)?;
        }
        let n = self.buffer.advantages.len() as f64;
        let td_error = self.buffer.advantages.iter().map(|&x| f64::from(x)).sum::<f64>() / n;
        Ok(OnlineAcStats {
            policy_loss: stats.policy_loss,
            value_loss: stats.value_loss,
            entropy: stats.entropy,
            td_error,
            grad_norm: norm,
        })
    }

    /// Notes §17.2.2: `r⁺ = r + c_I · b(s')` on the step just collected, each environment's
    /// arrival recorded first; a step that ended its episode keeps its reward.
    fn add_bonus(&mut self) -> Result<()> {
        let Some(bonus) = &mut self.bonus else { return Ok(()) };
        let next = self.collector.current_obs();
        for row in next.chunks_exact(self.obs_scratch.len()) {
            bonus.observe(row)?;
        }
        self.reward_scratch.copy_from_slice(&self.buffer.rewards);
        bonus.add_to(next, &mut self.buffer.rewards, anneal_weight(self.step, self.config.intrinsic_anneal_steps))?;
        let sums = bonus.take_stats();
        let w = &mut self.window.bonus;
        w.0[0] += sums.reward;
        w.0[1] += sums.rnd_loss.map_or(0.0, |(_, loss)| loss);
        w.1 += sums.batches;
        let buf = &mut self.buffer;
        for (i, r) in buf.rewards.iter_mut().enumerate() {
            if buf.terminated[i] || buf.truncated[i] {
                *r = self.reward_scratch[i];
            }
        }
        Ok(())
    }

    /// Weights and optimiser state in one store.
    fn checkpoint_store(&self) -> Result<ParamStore> {
        let mut store = self.net.to_param_store()?;
        if let Optim::Adam(slots) = &self.optim {
            put_adam_moments(&mut store, slots, LABEL)?;
        }
        if let Some(bonus) = &self.bonus {
            for (name, t) in bonus.weights(WeightSet::new())?.store().tensors() {
                store.insert(&name, &t).map_err(|e| HarnessError::algorithm("saving the bonus weights", e))?;
            }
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

    fn load_with(dir: &Path, build: impl FnOnce(OnlineAcConfig, u64) -> Result<Self>) -> Result<Self> {
        let (config, extra, norm, step): (OnlineAcConfig, OnlineAcExtra, NormalizationState, u64) =
            read_actor_critic_checkpoint(dir, "online_ac", LABEL)?;
        let mut agent = build(config, extra.seed)?;
        let store = agent.checkpoint_store()?;
        load_checkpoint(dir, &store).map_err(|e| HarnessError::algorithm(format!("loading the {LABEL} weights"), e))?;
        agent.net.load_param_store(&store)?;
        if let Optim::Adam(slots) = &mut agent.optim {
            restore_adam_moments(&store, slots, extra.adam_steps, LABEL)?;
        }
        if let Some(bonus) = &mut agent.bonus {
            bonus.load_weights(&WeightSet::from_store(store), extra.intrinsic_adam_steps)?;
        }
        norm.restore(&mut agent.collector)?;
        agent.step = step;
        agent.action_rng = extra.action_rng.restore()?;
        Ok(agent)
    }
}

impl Agent for OnlineAc {
    fn algo_name(&self) -> &'static str {
        "online_ac"
    }

    fn act(&mut self, obs: &[f32], deterministic: bool) -> Result<Action> {
        self.check_obs("act", obs.len(), 1)?;
        self.obs_scratch.copy_from_slice(obs);
        self.collector.normalize_obs(&mut self.obs_scratch);
        self.net.act_one(&self.obs_scratch, deterministic, &mut self.eval_rng, &mut self.action_scratch)?;
        flat_to_action(self.collector.action_space(), &mut self.action_scratch)
    }

    fn learn(&mut self, total_steps: u64, ctx: &mut TrainContext) -> Result<()> {
        let n_envs = self.buffer.num_envs as u64;
        let gamma = self.config.gamma as f32;
        // Log window means every ~1000 steps rather than every update.
        let log_every = (1000 / n_envs).max(1);
        while self.step < total_steps && !ctx.should_stop() {
            if !self.collector_started {
                let seed = if self.step == 0 { self.seed } else { mix64(self.seed ^ mix64(self.step)) };
                self.collector.reset(seed)?;
                self.discounts.fill(1.0);
                self.collector_started = true;
            }
            self.episodes.clear();
            // One step of every environment: s, a, log π(a|s), V(s), r, flags, V(s').
            self.collector.collect(&mut self.net, &mut self.action_rng, &mut self.buffer, &mut self.episodes)?;
            self.add_bonus()?;
            let start = self.step;
            self.step += n_envs;
            for e in &self.episodes {
                ctx.record_episode(start + n_envs, e.episode_return, e.length)?;
            }
            let last_of_window = self.window.count + 1 >= log_every;
            let stats = self.update(self.config.discount_actor, last_of_window)?;
            for (i, discount) in self.discounts.iter_mut().enumerate() {
                let done = self.buffer.terminated[i] || self.buffer.truncated[i];
                *discount = if done { 1.0 } else { *discount * gamma };
            }
            self.window.add(&stats);
            let step = self.step;
            if self.window.count >= log_every {
                let window = std::mem::take(&mut self.window);
                let c = window.count as f64;
                for (key, sum) in ["train/policy_loss", "train/value_loss", "train/entropy", "train/td_error"]
                    .into_iter()
                    .zip(window.sums)
                {
                    ctx.log(step, key, sum / c)?;
                }
                if window.grad_norm.is_finite() {
                    ctx.log(step, "train/grad_norm", window.grad_norm)?;
                }
                let ([reward, loss], batches) = window.bonus;
                if batches > 0 {
                    ctx.log(step, "train/intrinsic_reward", reward / batches as f64)?;
                    if let Some(key) = self.config.exploration_bonus.model_loss_key() {
                        ctx.log(step, key, loss / batches as f64)?;
                    }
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
        // γᵗ of each environment's episode so far (the actor's weight, notes §9.2).
        out.f32s(&self.discounts);
        let w = &self.window;
        out.f64s(&w.sums);
        out.f64(w.grad_norm);
        out.u64(w.count);
        if let Some(bonus) = &self.bonus {
            bonus.save_snapshot(out)?;
            out.f64s(&w.bonus.0);
            out.u64(w.bonus.1);
        }
        Ok(())
    }

    fn load_resume_state(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        self.collector.load_snapshot(input)?;
        self.eval_rng = input.rng()?;
        input.f32s_into(&mut self.discounts, "per-environment discounts")?;
        input.f64s_into(&mut self.window.sums, "online AC log sums")?;
        self.window.grad_norm = input.f64()?;
        self.window.count = input.u64()?;
        if let Some(bonus) = &mut self.bonus {
            bonus.load_snapshot(input)?;
            input.f64s_into(&mut self.window.bonus.0, "online AC bonus sums")?;
            self.window.bonus.1 = input.u64()?;
        }
        self.collector_started = true;
        Ok(())
    }

    fn save(&self, dir: &Path) -> Result<()> {
        let store = self.checkpoint_store()?;
        let meta = CheckpointMeta::new("online_ac", &self.env_id, self.step, &config_to_toml(&self.config)?);
        let adam_steps = match &self.optim {
            Optim::Adam(slots) => adam_steps(slots),
            Optim::Sgd(_) => 0,
        };
        let extra = OnlineAcExtra {
            seed: self.seed,
            adam_steps,
            action_rng: RngState::capture(&self.action_rng),
            intrinsic_adam_steps: self.bonus.as_ref().map_or(0, ReplayBonus::adam_steps),
        };
        save_actor_critic_checkpoint(dir, &store, meta, LABEL, &self.collector, &extra)
    }
}
