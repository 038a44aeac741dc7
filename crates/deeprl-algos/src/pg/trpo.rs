//! Trust Region Policy Optimization and the natural policy gradient (notes §8.4.2, §8.5).
//!
//! Each iteration collects `n_steps` steps from `n_envs` synchronous environments
//! ([`RolloutCollector`]) and computes GAE(λ) advantages (eq. 51–52). The policy then takes one
//! step on the surrogate `L(θ') = mean(π_θ'(a|s)/π_θ(a|s) · Â)` (eq. 56) under the constraint
//! `mean KL(π_θ ‖ π_θ') ≤ ε`:
//!
//! 1. the gradient `g = ∇L(θ)` at the collecting policy;
//! 2. the search direction `s ≈ F⁻¹g` by conjugate gradient ([`conjugate_gradient`]) on the
//!    damped Fisher `F + λI`, whose products come from the distribution's analytic Fisher
//!    (`F = E[Jᵀ M J]`, [`NaturalGradient::fisher_vector_product`]): `J v` by a forward-mode pass
//!    of the MLP, `Jᵀ u` by its backward pass;
//! 3. the largest step along `s` whose quadratic KL model equals ε, `β = √(2ε / sᵀFs)`;
//! 4. `"trpo"`: a backtracking line search on `β s` that accepts the first candidate whose
//!    measured mean KL is ≤ ε and whose surrogate improves, and otherwise keeps the old policy;
//!    `"npg"`: the natural-gradient step `θ + β s` (or `θ + α s` with a fixed `npg_learning_rate`)
//!    without a line search.
//!
//! The critic is fitted separately with Adam: `n_critic_updates` epochs of shuffled minibatches
//! of mean((V − R)²) on the GAE returns. With `exploration_bonus` the intrinsic advantages of
//! [`OnPolicyBonus`] (§17.2) join the extrinsic ones before the step, as in PPO and A2C. The networks are PPO's [`ActorCritic`] (separate policy
//! and value MLPs on [`deeprl_nn::fast`], a state-independent log-std for Gaussian policies).

use deeprl_core::snapshot::{SnapshotReader, SnapshotWriter};
use std::path::Path;

use deeprl_core::Env;
use deeprl_core::returns::normalize_advantages;
use deeprl_core::seeding::{DeepRng, SeedSequence, mix64};
use deeprl_core::vec_env::{SyncVecEnv, VecEnv};
use deeprl_nn::fast::{Adam as FastAdam, Workspace};
use deeprl_nn::{AdamConfig, CheckpointMeta, ParamStore};
use deeprl_nn::{load_checkpoint, save_checkpoint};
use serde::{Deserialize, Serialize};

use crate::common::EnvFn;
use crate::common::checkpoint::RngState;
use crate::common::checkpoint::load_permutation;
use crate::common::rollout::{
    EpisodeEnd, NormalizationState, ObsNormalizer, RewardNormalizer, RolloutBuffer, RolloutCollector,
};
use crate::common::rollout::{explained_variance, flat_to_action, replicate_env};
use crate::harness::config::config_to_toml;
use crate::harness::error::check_finite;
use crate::harness::{Agent, AlgoConfig, HarnessError, Result, TrainContext};
use crate::nets::actor_critic::{ActorCritic, NetSpec, PolicyHead, read_actor_critic_checkpoint, shuffle};
use crate::nets::on_policy_bonus::OnPolicyBonus;

pub use crate::pg::trpo_config::TrpoConfig;

pub use crate::nets::natural_gradient::{
    CandidateEval, NaturalGradient, PolicyBatch, PolicyStep, StepOptions, StepRule, conjugate_gradient,
};

/// What the TRPO checkpoint keeps besides the weights.
#[derive(Clone, Debug, Serialize, Deserialize)]
struct TrpoExtra {
    seed: u64,
    adam_steps: u64,
    action_rng: RngState,
    minibatch_rng: RngState,
    /// Adam steps of the exploration bonus's networks (absent in checkpoints without one).
    #[serde(default)]
    intrinsic_adam_steps: u64,
}

/// Scalars of one TRPO update.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct TrpoUpdateStats {
    /// The policy step.
    pub policy: PolicyStep,
    /// Mean critic loss mean((V − R)²) over the critic's minibatch steps.
    pub value_loss: f64,
    /// Explained variance of the collection-time values against the returns.
    pub explained_variance: f64,
}

/// A TRPO (or NPG) agent.
pub struct Trpo {
    config: TrpoConfig,
    seed: u64,
    env_id: String,
    net: ActorCritic,
    natural: NaturalGradient,
    value_adam: FastAdam,
    value_ws: Workspace,
    value_grads: Vec<f32>,
    collector: RolloutCollector,
    collector_started: bool,
    buffer: RolloutBuffer,
    episodes: Vec<EpisodeEnd>,
    action_rng: DeepRng,
    minibatch_rng: DeepRng,
    eval_rng: DeepRng,
    step: u64,
    last_update: Option<TrpoUpdateStats>,
    indices: Vec<usize>,
    advantages: Vec<f32>,
    mb_obs: Vec<f32>,
    mb_returns: Vec<f32>,
    mb_values: Vec<f32>,
    d_values: Vec<f32>,
    obs_scratch: Vec<f32>,
    action_scratch: Vec<f32>,
    /// The exploration bonus's intrinsic return (with `exploration_bonus`).
    bonus: Option<OnPolicyBonus>,
}

impl Trpo {
    /// A TRPO agent on `config.n_envs` copies of `env` (made with [`Env::boxed_clone`]).
    pub fn new(config: TrpoConfig, env: Box<dyn Env>, seed: u64) -> Result<Self> {
        config.validate().map_err(HarnessError::InvalidConfig)?;
        let venv = replicate_env(env, config.n_envs)?;
        Self::with_vec_env(config, venv, seed)
    }

    /// An agent on `config.n_envs` environments made by `env_fn` (what the registry uses).
    pub fn from_factory(config: TrpoConfig, env_fn: &EnvFn, seed: u64) -> Result<Self> {
        config.validate().map_err(HarnessError::InvalidConfig)?;
        let venv = SyncVecEnv::from_fn(config.n_envs, |_| env_fn())?;
        Self::with_vec_env(config, Box::new(venv), seed)
    }

    /// An agent on a vector env (its size overrides `config.n_envs`).
    pub fn with_vec_env(mut config: TrpoConfig, venv: Box<dyn VecEnv>, seed: u64) -> Result<Self> {
        config.n_envs = venv.num_envs();
        config.validate().map_err(HarnessError::InvalidConfig)?;
        let nn = |e| HarnessError::algorithm("building the TRPO critic", e);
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
        let mut net = ActorCritic::new(d, head, &spec, &mut seeds.rng("policy-init"), n, 1)?;
        net.freeze(&config.frozen_layers)?;
        let rollout = n * config.n_steps;
        let mut natural = NaturalGradient::new(&net.nets()[0], head, rollout)?;
        natural.freeze(net.frozen_ranges(0))?;
        let value_net = &net.nets()[1];
        let adam = AdamConfig { lr: config.learning_rate, eps: config.adam_eps, ..AdamConfig::default() };
        let value_adam = FastAdam::new(value_net.num_params(), adam).map_err(nn)?;
        let value_ws = value_net.workspace(config.batch_size).map_err(nn)?;
        let value_grads = value_net.zero_grads();
        let obs_norm = config.normalize_obs.then(|| ObsNormalizer::new(d, config.clip_obs as f32));
        let reward_norm =
            config.normalize_reward.then(|| RewardNormalizer::new(n, config.gamma, config.clip_reward as f32));
        let env_id = venv.spec().id.clone();
        let collector = RolloutCollector::new(venv, obs_norm, reward_norm)?;
        let buffer = RolloutBuffer::new(config.n_steps, n, d, head.act_dim());
        let b = config.batch_size;
        let space = collector.vec_env().observation_space();
        let bonus = OnPolicyBonus::new(space, &config.bonus_settings(), (config.n_steps, n, b), &seeds)?;
        Ok(Self {
            bonus,
            seed,
            env_id,
            net,
            natural,
            value_adam,
            value_ws,
            value_grads,
            collector,
            collector_started: false,
            indices: (0..rollout).collect(),
            advantages: vec![0.0; rollout],
            buffer,
            episodes: Vec::new(),
            action_rng: seeds.rng("action"),
            minibatch_rng: seeds.rng("minibatch"),
            eval_rng: seeds.rng("eval-action"),
            step: 0,
            last_update: None,
            mb_obs: vec![0.0; b * d],
            mb_returns: vec![0.0; b],
            mb_values: vec![0.0; b],
            d_values: vec![0.0; b],
            obs_scratch: vec![0.0; d],
            action_scratch: vec![0.0; head.act_dim()],
            config,
        })
    }

    /// The config.
    pub fn config(&self) -> &TrpoConfig {
        &self.config
    }

    /// Environment steps trained.
    pub fn step(&self) -> u64 {
        self.step
    }

    /// The networks (`nets()[0]` the policy, `nets()[1]` the critic).
    pub fn actor_critic(&self) -> &ActorCritic {
        &self.net
    }

    /// The observation normalisation, if on.
    pub fn obs_normalizer(&self) -> Option<&ObsNormalizer> {
        self.collector.obs_normalizer()
    }

    /// The scalars of the last update, if any.
    pub fn last_update(&self) -> Option<&TrpoUpdateStats> {
        self.last_update.as_ref()
    }

    /// One update on the collected rollout: the policy step, then the critic fit.
    fn update(&mut self) -> Result<TrpoUpdateStats> {
        let total = self.buffer.len();
        // Notes eq. 51–52: GAE(λ) advantages, returns = advantages + values.
        self.buffer.compute_gae(self.config.gamma as f32, self.config.gae_lambda as f32)?;
        self.advantages.copy_from_slice(&self.buffer.advantages);
        if let Some(bonus) = &mut self.bonus {
            // Notes §17.2: Â = c_E Â_E + c_I Â_I, the intrinsic part a non-episodic GAE under V_I.
            let (obs, last) = (&self.buffer.obs, self.collector.current_obs());
            bonus.add_advantages(obs, last, self.config.gae_lambda as f32, &mut self.advantages)?;
        }
        if self.config.normalize_advantage && total > 1 {
            normalize_advantages(&mut self.advantages, 1e-8)?;
        }
        let batch = PolicyBatch { obs: &self.buffer.obs, actions: &self.buffer.actions, advantages: &self.advantages };
        self.natural.prepare(&self.net.nets()[0], self.net.log_std(), &batch)?;
        let policy = self.natural.step(&self.config.step_options()).map_err(|e| match e {
            HarnessError::Diverged { what, .. } => HarnessError::Diverged { step: self.step, what },
            other => other,
        })?;
        check_finite("the policy KL", policy.kl, self.step)?;
        check_finite("the surrogate improvement", policy.surrogate_improvement, self.step)?;
        if policy.accepted {
            let theta = self.natural.theta_new();
            let np = self.net.nets()[0].num_params();
            let log_std_slot = self.net.nets().len();
            self.net.for_each_param(|k, params, _| {
                if k == 0 {
                    params.copy_from_slice(&theta[..np]);
                } else if k == log_std_slot {
                    params.copy_from_slice(&theta[np..]);
                }
                Ok(())
            })?;
        }
        let value_loss = self.fit_critic()?;
        if let Some(bonus) = &mut self.bonus {
            bonus.fit(&self.buffer.obs, self.config.intrinsic_epochs, self.step)?;
        }
        let explained_variance = explained_variance(&self.buffer.values, &self.buffer.returns);
        Ok(TrpoUpdateStats { policy, value_loss, explained_variance })
    }

    /// `n_critic_updates` epochs of Adam on mean((V(s) − R)²) over shuffled minibatches.
    fn fit_critic(&mut self) -> Result<f64> {
        let nn = |e| HarnessError::algorithm("fitting the TRPO critic", e);
        let (d, total, b) = (self.buffer.obs_dim, self.buffer.len(), self.config.batch_size);
        let (mut loss_sum, mut steps) = (0.0f64, 0usize);
        for _ in 0..self.config.n_critic_updates {
            shuffle(&mut self.indices, &mut self.minibatch_rng);
            for start in (0..total).step_by(b) {
                let idx = &self.indices[start..(start + b).min(total)];
                let m = idx.len();
                for (j, &i) in idx.iter().enumerate() {
                    self.mb_obs[j * d..(j + 1) * d].copy_from_slice(&self.buffer.obs[i * d..(i + 1) * d]);
                    self.mb_returns[j] = self.buffer.returns[i];
                }
                let value_net = &self.net.nets()[1];
                value_net
                    .forward(&self.mb_obs[..m * d], m, &mut self.value_ws, &mut self.mb_values[..m])
                    .map_err(nn)?;
                let mut loss = 0.0f64;
                let scale = 2.0 / m as f32;
                for ((g, v), r) in self.d_values[..m].iter_mut().zip(&self.mb_values[..m]).zip(&self.mb_returns[..m]) {
                    let err = v - r;
                    loss += f64::from(err * err);
                    *g = scale * err;
                }
                let loss = loss / m as f64;
                check_finite("the value loss", loss, self.step)?;
                value_net.backward(&mut self.value_ws, &self.d_values[..m], &mut self.value_grads, None).map_err(nn)?;
                for &(start, end) in self.net.frozen_ranges(1) {
                    self.value_grads[start..end].fill(0.0);
                }
                let (adam, grads) = (&mut self.value_adam, &self.value_grads);
                self.net.for_each_param(|k, params, _| {
                    if k == 1 {
                        adam.step(params, grads).map_err(|e| HarnessError::algorithm("Adam step", e))
                    } else {
                        Ok(())
                    }
                })?;
                loss_sum += loss;
                steps += 1;
            }
        }
        Ok(if steps > 0 { loss_sum / steps as f64 } else { 0.0 })
    }

    fn reset_seed(&self) -> u64 {
        if self.step == 0 { self.seed } else { mix64(self.seed ^ mix64(self.step)) }
    }

    /// Loads an agent saved by [`Agent::save`] from `dir`, on copies of `env`.
    pub fn load(dir: &Path, env: Box<dyn Env>) -> Result<Self> {
        Self::load_with(dir, |config, seed| Self::new(config, env, seed))
    }

    /// Loads an agent saved by [`Agent::save`] from `dir`, on environments made by `env_fn`.
    pub fn load_from_factory(dir: &Path, env_fn: &EnvFn) -> Result<Self> {
        Self::load_with(dir, |config, seed| Self::from_factory(config, env_fn, seed))
    }

    fn load_with(dir: &Path, build: impl FnOnce(TrpoConfig, u64) -> Result<Self>) -> Result<Self> {
        let (config, extra, norm, step): (TrpoConfig, TrpoExtra, NormalizationState, u64) =
            read_actor_critic_checkpoint(dir, "trpo", "TRPO")?;
        let mut agent = build(config, extra.seed)?;
        let store = agent.checkpoint_store()?;
        load_checkpoint(dir, &store).map_err(|e| HarnessError::algorithm("loading the TRPO weights", e))?;
        agent.restore_from_store(&store, extra.adam_steps)?;
        if let Some(bonus) = &mut agent.bonus {
            bonus.restore_from(&store, extra.intrinsic_adam_steps)?;
        }
        norm.restore(&mut agent.collector)?;
        agent.collector_started = false;
        agent.step = step;
        agent.action_rng = extra.action_rng.restore()?;
        agent.minibatch_rng = extra.minibatch_rng.restore()?;
        Ok(agent)
    }

    /// Weights and the critic's Adam moments in one store (the layout the checkpoint holds).
    fn checkpoint_store(&self) -> Result<ParamStore> {
        let nn = |e| HarnessError::algorithm("building the TRPO checkpoint", e);
        let mut store = self.net.to_param_store()?;
        let (m, v) = self.value_adam.moments();
        store.insert_f64("critic_adam.m", &[m.len()], m.iter().map(|&x| f64::from(x)).collect()).map_err(nn)?;
        store.insert_f64("critic_adam.v", &[v.len()], v.iter().map(|&x| f64::from(x)).collect()).map_err(nn)?;
        if let Some(bonus) = &self.bonus {
            bonus.insert_into(&mut store)?;
        }
        Ok(store)
    }

    fn restore_from_store(&mut self, store: &ParamStore, adam_steps: u64) -> Result<()> {
        let nn = |e| HarnessError::algorithm("restoring the TRPO checkpoint", e);
        self.net.load_param_store(store)?;
        let read = |name: &str| -> Result<Vec<f32>> {
            store.require(name).and_then(|v| Ok(v.as_tensor().to_vec1::<f32>()?)).map_err(nn)
        };
        let (m, v) = (read("critic_adam.m")?, read("critic_adam.v")?);
        self.value_adam.restore(&m, &v, adam_steps).map_err(nn)
    }
}

impl Agent for Trpo {
    fn algo_name(&self) -> &'static str {
        "trpo"
    }

    fn act(&mut self, obs: &[f32], deterministic: bool) -> Result<deeprl_core::Action> {
        if obs.len() != self.obs_scratch.len() {
            return Err(HarnessError::InvalidArgument(format!(
                "TRPO act: observation of {} values, the policy takes {}",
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
        while self.step < total_steps && !ctx.should_stop() {
            if !self.collector_started {
                self.collector.reset(self.reset_seed())?;
                self.collector_started = true;
            }
            self.episodes.clear();
            self.collector.collect(&mut self.net, &mut self.action_rng, &mut self.buffer, &mut self.episodes)?;
            let start = self.step;
            self.step += per_rollout;
            for e in &self.episodes {
                ctx.record_episode(start + (e.row as u64 + 1) * n_envs, e.episode_return, e.length)?;
            }
            let stats = self.update()?;
            self.last_update = Some(stats);
            let step = self.step;
            let p = &stats.policy;
            for (key, value) in [
                ("policy/kl", p.kl),
                ("policy/surrogate_improvement", p.surrogate_improvement),
                ("policy/expected_improvement", p.expected_improvement),
                ("policy/line_search_steps", p.line_search_steps as f64),
                ("policy/accepted", if p.accepted { 1.0 } else { 0.0 }),
                ("policy/step_size", p.step_size),
                ("policy/step_fraction", p.step_fraction),
                ("policy/grad_norm", p.grad_norm),
                ("policy/cg_iterations", p.cg_iterations as f64),
                ("policy/entropy", p.entropy),
                ("value/loss", stats.value_loss),
                ("value/explained_variance", stats.explained_variance),
            ] {
                if value.is_finite() {
                    ctx.log(step, key, value)?;
                }
            }
            for (key, value) in self.bonus.as_ref().map(OnPolicyBonus::metrics).into_iter().flatten() {
                ctx.log(step, key, value)?;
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
        out.usizes(&self.indices);
        if let Some(bonus) = &self.bonus {
            bonus.save_snapshot(out)?;
        }
        Ok(())
    }

    fn load_resume_state(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        self.collector.load_snapshot(input)?;
        self.eval_rng = input.rng()?;
        self.indices = load_permutation(input, self.indices.len(), "minibatch permutation")?;
        if let Some(bonus) = &mut self.bonus {
            bonus.load_snapshot(input)?;
        }
        self.collector_started = true;
        Ok(())
    }

    fn save(&self, dir: &Path) -> Result<()> {
        let store = self.checkpoint_store()?;
        let mut meta = CheckpointMeta::new("trpo", &self.env_id, self.step, &config_to_toml(&self.config)?);
        let norm = NormalizationState::capture(&self.collector);
        let json = |e: serde_json::Error| HarnessError::InvalidArgument(format!("serialising TRPO state: {e}"));
        meta.normalization = serde_json::to_value(&norm).map_err(json)?;
        let extra = TrpoExtra {
            seed: self.seed,
            adam_steps: self.value_adam.steps(),
            action_rng: RngState::capture(&self.action_rng),
            minibatch_rng: RngState::capture(&self.minibatch_rng),
            intrinsic_adam_steps: self.bonus.as_ref().map_or(0, OnPolicyBonus::adam_steps),
        };
        meta.extra = serde_json::to_value(&extra).map_err(json)?;
        save_checkpoint(dir, &store, &meta).map_err(|e| HarnessError::algorithm("saving the TRPO checkpoint", e))
    }
}
