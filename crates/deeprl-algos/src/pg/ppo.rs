//! Proximal Policy Optimization (notes §8.6), with the KL-penalty variant (§8.4.1) as an option.
//!
//! Each iteration collects `n_steps` steps from `n_envs` synchronous environments
//! ([`RolloutCollector`]), computes GAE(λ) advantages (eq. 51–52), then runs `n_epochs` passes of
//! shuffled minibatches over the clipped surrogate (eq. 58), the value loss (eq. 59) and the
//! entropy bonus (eq. 60), with global gradient-norm clipping and Adam.
//!
//! The networks are [`ActorCritic`] ([`crate::nets::actor_critic`]): fused MLPs whose loss
//! gradients are derived by hand in [`crate::nets::actor_critic::actor_critic_gradients`]
//! (checked against candle autograd in `tests/it/ppo.rs`). A2C, TRPO, the online actor-critic,
//! GAIL and GCL use the same networks.

use deeprl_core::snapshot::{SnapshotReader, SnapshotWriter};
use std::path::Path;

use deeprl_core::seeding::{DeepRng, SeedSequence, mix64};
use deeprl_core::vec_env::{SyncVecEnv, VecEnv};
use deeprl_core::{Action, Env};
use deeprl_nn::fast::Adam as FastAdam;
use deeprl_nn::{AdamConfig, CheckpointMeta, ParamStore};
use deeprl_nn::{load_checkpoint, save_checkpoint};
use rand::RngExt;
use serde::{Deserialize, Serialize};

use crate::common::EnvFn;
use crate::common::checkpoint::RngState;
use crate::common::demonstrations::Demonstrations;
use crate::common::rollout::{
    EpisodeEnd, NormalizationState, ObsNormalizer, RewardNormalizer, RolloutBuffer, RolloutCollector,
    explained_variance, flat_to_action, replicate_env,
};
use crate::harness::config::config_to_toml;
use crate::harness::error::check_finite;
use crate::harness::{Agent, AlgoConfig, HarnessError, Result, TrainContext};
use crate::nets::actor_critic::{
    ActorCritic, LossCoefs, LossStats, NetSpec, PolicyHead, PolicyObjective, read_actor_critic_checkpoint, shuffle,
};
use crate::nets::on_policy_bonus::OnPolicyBonus;
use crate::nets::ppo_update::{PpoSettings, PpoUpdater};

pub use crate::pg::ppo_config::{PpoConfig, PpoObjective};

/// What the PPO checkpoint keeps besides the weights.
#[derive(Clone, Debug, Serialize, Deserialize)]
struct PpoExtra {
    seed: u64,
    adam_steps: u64,
    kl_coef: f64,
    action_rng: RngState,
    minibatch_rng: RngState,
    /// Whether behaviour-cloning pre-training has run (absent in older checkpoints).
    #[serde(default)]
    bc_pretrained: bool,
    /// PPO updates done, for the imitation weight's decay.
    #[serde(default)]
    updates: u64,
    /// The demonstration minibatch generator.
    #[serde(default)]
    demo_rng: Option<RngState>,
    /// Adam steps of the exploration bonus's networks.
    #[serde(default)]
    intrinsic_adam_steps: u64,
}

/// A PPO agent.
pub struct Ppo {
    config: PpoConfig,
    seed: u64,
    env_id: String,
    net: ActorCritic,
    updater: PpoUpdater,
    collector: RolloutCollector,
    collector_started: bool,
    buffer: RolloutBuffer,
    episodes: Vec<EpisodeEnd>,
    action_rng: DeepRng,
    eval_rng: DeepRng,
    step: u64,
    kl_coef: f64,
    obs_scratch: Vec<f32>,
    action_scratch: Vec<f32>,
    log_prob_scratch: Vec<f32>,
    /// Demonstrations (with `demo_path`), loaded when the agent is built or, for a loaded
    /// checkpoint, when training resumes.
    demos: Option<Demonstrations>,
    demo_rng: DeepRng,
    bc_pretrained: bool,
    updates: u64,
    demo_obs: Vec<f32>,
    demo_actions: Vec<f32>,
    /// The exploration bonus's intrinsic return (with `exploration_bonus`).
    bonus: Option<OnPolicyBonus>,
}

/// Scalars of one PPO update, averaged over its minibatches.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PpoUpdateStats {
    /// Mean loss terms.
    pub loss: LossStats,
    /// Mean global gradient norm before clipping.
    pub grad_norm: f64,
    /// Learning rate used.
    pub learning_rate: f64,
    /// Clip range used.
    pub clip_range: f64,
    /// Minibatch steps taken.
    pub gradient_steps: usize,
    /// Whether the target KL stopped the epochs early.
    pub early_stopped: bool,
    /// Mean −log π(a_demo|s_demo) on the demonstration minibatches (NaN without the imitation loss).
    pub bc_loss: f64,
    /// Imitation weight λ_k used.
    pub bc_coef: f64,
}

impl Ppo {
    /// A PPO agent on `config.n_envs` copies of `env` (made with [`Env::boxed_clone`]).
    pub fn new(config: PpoConfig, env: Box<dyn Env>, seed: u64) -> Result<Self> {
        config.validate().map_err(HarnessError::InvalidConfig)?;
        let venv = replicate_env(env, config.n_envs)?;
        Self::with_vec_env(config, venv, seed)
    }

    /// An agent on `config.n_envs` environments made by `env_fn` (what the registry uses).
    pub fn from_factory(config: PpoConfig, env_fn: &EnvFn, seed: u64) -> Result<Self> {
        config.validate().map_err(HarnessError::InvalidConfig)?;
        let venv = SyncVecEnv::from_fn(config.n_envs, |_| env_fn())?;
        Self::with_vec_env(config, Box::new(venv), seed)
    }

    /// A PPO agent on a vector env (its size overrides `config.n_envs`).
    pub fn with_vec_env(mut config: PpoConfig, venv: Box<dyn VecEnv>, seed: u64) -> Result<Self> {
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
        let mut net = ActorCritic::new(d, head, &spec, &mut seeds.rng("policy-init"), n, config.batch_size)?;
        net.freeze(&config.frozen_layers)?;
        let adam = AdamConfig { lr: config.learning_rate, eps: config.adam_eps, ..AdamConfig::default() };
        let rollout_len = config.n_steps * n;
        let updater = PpoUpdater::new(&net, d, adam, config.batch_size, rollout_len, seeds.rng("minibatch"))?;
        let obs_norm = config.normalize_obs.then(|| ObsNormalizer::new(d, config.clip_obs as f32));
        let reward_norm =
            config.normalize_reward.then(|| RewardNormalizer::new(n, config.gamma, config.clip_reward as f32));
        let env_id = venv.spec().id.clone();
        let collector = RolloutCollector::new(venv, obs_norm, reward_norm)?;
        let buffer = RolloutBuffer::new(config.n_steps, n, d, head.act_dim());
        let b = config.batch_size;
        let space = collector.vec_env().observation_space();
        let bonus = OnPolicyBonus::new(space, &config.bonus_settings(), (config.n_steps, n, b), &seeds)?;
        let mut agent = Self {
            bonus,
            seed,
            env_id,
            net,
            updater,
            collector,
            collector_started: false,
            log_prob_scratch: vec![0.0; buffer.len()],
            buffer,
            episodes: Vec::new(),
            action_rng: seeds.rng("action"),
            eval_rng: seeds.rng("eval-action"),
            step: 0,
            kl_coef: config.kl_coef_init,
            obs_scratch: vec![0.0; d],
            action_scratch: vec![0.0; head.act_dim()],
            demos: None,
            demo_rng: seeds.rng("demo-minibatch"),
            bc_pretrained: false,
            updates: 0,
            demo_obs: Vec::new(),
            demo_actions: Vec::new(),
            config,
        };
        if agent.config.uses_demos() {
            agent.load_demos()?;
        }
        Ok(agent)
    }

    /// Loads and checks `config.demo_path` against the environment (shapes, spaces, id) and
    /// prepares the imitation-loss buffers.
    fn load_demos(&mut self) -> Result<()> {
        let venv = self.collector.vec_env();
        let path = Path::new(&self.config.demo_path);
        let data =
            Demonstrations::load_for_spaces(path, &venv.spec().id, venv.observation_space(), venv.action_space())?;
        let b = self.config.demo_batch_size();
        self.net.enable_bc(b)?;
        self.demo_obs = vec![0.0; b * self.buffer.obs_dim];
        self.demo_actions = vec![0.0; b * self.buffer.act_dim];
        self.demos = Some(data);
        Ok(())
    }

    /// The demonstrations in use, if any.
    pub fn demos(&self) -> Option<&Demonstrations> {
        self.demos.as_ref()
    }

    /// Copies demonstration rows `rows` into the demonstration minibatch (observations
    /// normalised like the policy's) and returns its size.
    fn fill_demo_batch(&mut self, rows: &[usize]) -> Result<usize> {
        let Some(data) = &self.demos else {
            return Err(HarnessError::InvalidArgument("PPO: no demonstrations loaded (set demo_path)".into()));
        };
        let m = copy_demo_rows(data, rows.iter().copied(), &mut self.demo_obs, &mut self.demo_actions);
        self.collector.normalize_obs(&mut self.demo_obs[..m * self.buffer.obs_dim]);
        Ok(m)
    }

    /// Behaviour-cloning pre-training of the actor (notes §17.4): `bc_pretrain_epochs` shuffled
    /// passes of minibatch maximum likelihood over the demonstrations, with a fresh Adam at
    /// `learning_rate` and the same gradient-norm clip; the value network is untouched. Runs
    /// once (the first [`Agent::learn`] calls it); returns the mean loss of the last pass, or
    /// `None` if there is nothing to do.
    pub fn pretrain_bc(&mut self) -> Result<Option<f64>> {
        if self.bc_pretrained || self.config.bc_pretrain_epochs == 0 {
            self.bc_pretrained = true;
            return Ok(None);
        }
        let n = match &self.demos {
            Some(d) => d.len(),
            None => {
                self.load_demos()?;
                self.demos.as_ref().map_or(0, Demonstrations::len)
            }
        };
        let adam = AdamConfig { lr: self.config.learning_rate, eps: self.config.adam_eps, ..AdamConfig::default() };
        let mut optimizers = self
            .net
            .param_sizes()
            .into_iter()
            .map(|s| FastAdam::new(s, adam).map_err(|e| HarnessError::algorithm("building the pre-training Adam", e)))
            .collect::<Result<Vec<_>>>()?;
        let b = self.config.demo_batch_size();
        let mut order: Vec<usize> = (0..n).collect();
        let mut last_epoch = 0.0;
        for epoch in 0..self.config.bc_pretrain_epochs {
            shuffle(&mut order, &mut self.demo_rng);
            let (mut total, mut batches) = (0.0, 0usize);
            for rows in order.chunks(b) {
                let m = self.fill_demo_batch(rows)?;
                let (d, a) = (self.buffer.obs_dim, self.buffer.act_dim);
                self.net.zero_grads();
                let nll = self.net.accumulate_bc_grads(&self.demo_obs[..m * d], &self.demo_actions[..m * a], 1.0)?;
                check_finite(&format!("the pre-training BC loss (epoch {epoch})"), nll, 0)?;
                self.net.clip_grad_norm(self.config.max_grad_norm);
                self.net.for_each_param(|k, params, grads| {
                    optimizers[k].step(params, grads).map_err(|e| HarnessError::algorithm("pre-training Adam step", e))
                })?;
                total += nll;
                batches += 1;
            }
            last_epoch = total / batches.max(1) as f64;
        }
        self.bc_pretrained = true;
        Ok(Some(last_epoch))
    }

    /// The config.
    pub fn config(&self) -> &PpoConfig {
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

    /// The observation normalisation, if on.
    pub fn obs_normalizer(&self) -> Option<&ObsNormalizer> {
        self.collector.obs_normalizer()
    }

    /// The current KL-penalty weight λ (for `objective = "kl_penalty"`).
    pub fn kl_coef(&self) -> f64 {
        self.kl_coef
    }

    /// One update on the collected rollout (epochs × shuffled minibatches).
    fn update(&mut self, fraction_done: f64) -> Result<PpoUpdateStats> {
        let c = &self.config;
        let lr = c.lr_schedule().value(fraction_done);
        let clip = c.clip_schedule().value(fraction_done) as f32;
        let objective = if c.objective == PpoObjective::KlPenalty {
            PolicyObjective::KlPenalty { beta: self.kl_coef as f32 }
        } else {
            PolicyObjective::Clipped { clip }
        };
        let settings = PpoSettings {
            n_epochs: c.n_epochs,
            batch_size: c.batch_size,
            objective,
            coefs: LossCoefs {
                vf_coef: c.vf_coef as f32,
                ent_coef: c.ent_coef as f32,
                clip_range_vf: (c.clip_range_vf > 0.0).then_some(c.clip_range_vf as f32),
            },
            max_grad_norm: c.max_grad_norm,
            learning_rate: lr,
            normalize_advantage: c.normalize_advantage,
            target_kl: c.target_kl,
        };
        let total = self.buffer.len();
        let bc_coef = c.bc_coef_at(self.updates);
        let demo_batch = c.demo_batch_size();
        let (mut bc_total, mut bc_batches) = (0.0, 0usize);
        let (demos, demo_rng, collector, step) = (&self.demos, &mut self.demo_rng, &self.collector, self.step);
        let (demo_obs, demo_actions) = (&mut self.demo_obs, &mut self.demo_actions);
        let update = self.updater.update(&mut self.net, &self.buffer, &settings, step, |net| {
            if let Some(data) = demos.as_ref().filter(|_| bc_coef > 0.0) {
                // Notes §17.4: the imitation term λ_k · (−mean log π(a_demo|s_demo)) on a
                // uniform demonstration minibatch, added to this step's gradient.
                let rows = (0..demo_batch).map(|_| demo_rng.random_range(0..data.len()));
                copy_demo_rows(data, rows, demo_obs, demo_actions);
                collector.normalize_obs(demo_obs);
                let nll = net.accumulate_bc_grads(demo_obs, demo_actions, bc_coef as f32)?;
                check_finite("the imitation loss", nll, step)?;
                bc_total += nll;
                bc_batches += 1;
            }
            Ok(())
        })?;
        let mut out = PpoUpdateStats {
            loss: update.loss,
            grad_norm: update.grad_norm,
            learning_rate: lr,
            clip_range: f64::from(clip),
            gradient_steps: update.gradient_steps,
            early_stopped: update.early_stopped,
            ..Default::default()
        };
        out.bc_coef = bc_coef;
        out.bc_loss = if bc_batches > 0 { bc_total / bc_batches as f64 } else { f64::NAN };
        self.updates += 1;
        if self.config.objective == PpoObjective::KlPenalty {
            // Notes §8.4.1, dual step: λ ← max(0, λ + α (KL(π_old ‖ π) − ε)), with the KL
            // measured on the whole rollout after the update.
            self.net.log_probs(&self.buffer.obs, &self.buffer.actions, &mut self.log_prob_scratch)?;
            let kl = self
                .log_prob_scratch
                .iter()
                .zip(&self.buffer.log_probs)
                .map(|(&new, &old)| {
                    let log_ratio = f64::from(new - old);
                    log_ratio.exp() - 1.0 - log_ratio
                })
                .sum::<f64>()
                / total as f64;
            check_finite("the measured KL", kl, self.step)?;
            self.kl_coef = (self.kl_coef + self.config.kl_coef_lr * (kl - self.config.kl_target)).max(0.0);
        }
        Ok(out)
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

    fn load_with(dir: &Path, build: impl FnOnce(PpoConfig, u64) -> Result<Self>) -> Result<Self> {
        let (config, extra, norm, step): (PpoConfig, PpoExtra, NormalizationState, u64) =
            read_actor_critic_checkpoint(dir, "ppo", "PPO")?;
        // Demonstrations are reloaded when training resumes, not to act: the file may be gone.
        let build_config = PpoConfig { bc_pretrain_epochs: 0, bc_coef: 0.0, ..config.clone() };
        let mut agent = build(build_config, extra.seed)?;
        agent.config = PpoConfig { n_envs: agent.config.n_envs, ..config };
        let store = agent.checkpoint_store()?;
        load_checkpoint(dir, &store).map_err(|e| HarnessError::algorithm("loading the PPO weights", e))?;
        agent.restore_from_store(&store, extra.adam_steps, extra.intrinsic_adam_steps)?;
        norm.restore(&mut agent.collector)?;
        agent.collector_started = false;
        agent.step = step;
        agent.kl_coef = extra.kl_coef;
        agent.action_rng = extra.action_rng.restore()?;
        agent.updater.set_minibatch_rng(extra.minibatch_rng.restore()?);
        // Checkpoints from before demonstrations existed had no pre-training to do.
        agent.bc_pretrained = extra.bc_pretrained || agent.step > 0;
        agent.updates = extra.updates;
        if let Some(rng) = &extra.demo_rng {
            agent.demo_rng = rng.restore()?;
        }
        Ok(agent)
    }

    /// Weights and Adam moments in one store (the layout the checkpoint holds).
    fn checkpoint_store(&self) -> Result<ParamStore> {
        let mut store = self.net.to_param_store()?;
        self.updater.write_moments(&mut store, "PPO")?;
        if let Some(bonus) = &self.bonus {
            bonus.insert_into(&mut store)?;
        }
        Ok(store)
    }

    fn restore_from_store(&mut self, store: &ParamStore, adam_steps: u64, intrinsic_steps: u64) -> Result<()> {
        if let Some(bonus) = &mut self.bonus {
            bonus.restore_from(store, intrinsic_steps)?;
        }
        self.net.load_param_store(store)?;
        self.updater.restore_moments(store, adam_steps, "PPO")
    }
}

/// Copies the demonstration rows `rows` into the leading rows of `obs` and `actions` (as many
/// as fit); returns how many were copied.
fn copy_demo_rows(
    data: &Demonstrations,
    rows: impl Iterator<Item = usize>,
    obs: &mut [f32],
    actions: &mut [f32],
) -> usize {
    let (d, a) = (data.obs_dim(), data.act_dim());
    let mut copied = 0;
    for ((row, o), act) in rows.zip(obs.chunks_exact_mut(d)).zip(actions.chunks_exact_mut(a)) {
        o.copy_from_slice(&data.obs()[row * d..(row + 1) * d]);
        act.copy_from_slice(&data.actions()[row * a..(row + 1) * a]);
        copied += 1;
    }
    copied
}

impl Agent for Ppo {
    fn algo_name(&self) -> &'static str {
        "ppo"
    }

    fn act(&mut self, obs: &[f32], deterministic: bool) -> Result<Action> {
        if obs.len() != self.obs_scratch.len() {
            return Err(HarnessError::InvalidArgument(format!(
                "PPO act: observation of {} values, the policy takes {}",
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
        if self.step == 0
            && !self.bc_pretrained
            && let Some(loss) = self.pretrain_bc()?
        {
            ctx.log(0, "train/bc_pretrain_loss", loss)?;
        }
        if self.config.bc_coef > 0.0 && self.demos.is_none() {
            self.load_demos()?;
        }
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
            self.buffer.compute_gae(self.config.gamma as f32, self.config.gae_lambda as f32)?;
            if let Some(bonus) = &mut self.bonus {
                // Notes §17.2: Â = c_E Â_E + c_I Â_I, the intrinsic part a non-episodic GAE under V_I.
                let (obs, last) = (&self.buffer.obs, self.collector.current_obs());
                bonus.add_advantages(obs, last, self.config.gae_lambda as f32, &mut self.buffer.advantages)?;
            }
            let fraction_done = self.step as f64 / total_steps.max(1) as f64;
            let stats = self.update(fraction_done)?;
            if let Some(bonus) = &mut self.bonus {
                bonus.fit(&self.buffer.obs, self.config.n_epochs, self.step)?;
                for (key, value) in bonus.metrics() {
                    ctx.log(self.step, key, value)?;
                }
            }
            let step = self.step;
            let ev = explained_variance(&self.buffer.values, &self.buffer.returns);
            for (key, value) in [
                ("train/policy_loss", stats.loss.policy_loss),
                ("train/value_loss", stats.loss.value_loss),
                ("train/entropy", stats.loss.entropy),
                ("train/approx_kl", stats.loss.approx_kl),
                ("train/clip_fraction", stats.loss.clip_fraction),
                ("train/loss", stats.loss.total),
                ("train/grad_norm", stats.grad_norm),
                ("train/learning_rate", stats.learning_rate),
                ("train/clip_range", stats.clip_range),
                ("train/kl_coef", self.kl_coef),
                ("train/explained_variance", ev),
                ("train/bc_loss", stats.bc_loss),
                ("train/bc_coef", if self.demos.is_some() { stats.bc_coef } else { f64::NAN }),
            ] {
                if value.is_finite() {
                    ctx.log(step, key, value)?;
                }
            }
            if ctx.on_step(self, step)?.is_break() {
                break;
            }
        }
        Ok(())
    }

    fn save(&self, dir: &Path) -> Result<()> {
        let store = self.checkpoint_store()?;
        let mut meta = CheckpointMeta::new("ppo", &self.env_id, self.step, &config_to_toml(&self.config)?);
        let norm = NormalizationState::capture(&self.collector);
        let json = |e: serde_json::Error| HarnessError::InvalidArgument(format!("serialising PPO state: {e}"));
        meta.normalization = serde_json::to_value(&norm).map_err(json)?;
        let extra = PpoExtra {
            seed: self.seed,
            adam_steps: self.updater.adam_steps(),
            kl_coef: self.kl_coef,
            action_rng: RngState::capture(&self.action_rng),
            minibatch_rng: RngState::capture(self.updater.minibatch_rng()),
            bc_pretrained: self.bc_pretrained,
            updates: self.updates,
            demo_rng: Some(RngState::capture(&self.demo_rng)),
            intrinsic_adam_steps: self.bonus.as_ref().map_or(0, OnPolicyBonus::adam_steps),
        };
        meta.extra = serde_json::to_value(&extra).map_err(json)?;
        save_checkpoint(dir, &store, &meta).map_err(|e| HarnessError::algorithm("saving the PPO checkpoint", e))
    }

    fn save_resume_state(&self, out: &mut SnapshotWriter) -> Result<()> {
        self.collector.save_snapshot(out)?;
        out.rng(&self.eval_rng);
        self.updater.save_snapshot(out);
        if let Some(bonus) = &self.bonus {
            bonus.save_snapshot(out)?;
        }
        Ok(())
    }

    fn load_resume_state(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        self.collector.load_snapshot(input)?;
        self.eval_rng = input.rng()?;
        self.updater.load_snapshot(input)?;
        if let Some(bonus) = &mut self.bonus {
            bonus.load_snapshot(input)?;
        }
        self.collector_started = true;
        Ok(())
    }
}
