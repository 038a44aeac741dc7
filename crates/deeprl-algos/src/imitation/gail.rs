//! Generative adversarial imitation learning, GAIL (notes §14.7, "IRL as a GAN").
//!
//! A discriminator D_ψ(s, a) = σ(f_ψ(s, a)) — an MLP on the observation and the action (one-hot
//! for a discrete action, the clipped vector for a continuous one) — is trained by binary
//! cross-entropy to tell expert pairs (label 1) from the policy's (label 0), maximising
//! E_expert[log D] + E_π[log(1 − D)] (§14.7), optionally with a Bernoulli entropy bonus that keeps
//! it from saturating. The policy is trained by PPO (notes §8.6: GAE eq. 51–52, clipped surrogate
//! eq. 58, value loss eq. 59) on the learned reward, alternating each iteration:
//!
//! 1. collect `n_steps × n_envs` steps with the policy ([`RolloutCollector`], synchronous envs, so
//!    the order is deterministic); the environment's reward is only used to report returns;
//! 2. `disc_epochs` passes of discriminator minibatches over the rollout, each policy minibatch
//!    paired with an equal-sized minibatch drawn from the demonstrations;
//! 3. replace the rollout's rewards by r(s, a) from the updated discriminator;
//! 4. GAE and PPO epochs on those rewards.
//!
//! # The reward
//!
//! `reward = "neg_log_one_minus_d"` (the default) is r = −log(1 − D) = softplus(f): always
//! positive, so it also rewards staying alive, which suits tasks that end on failure (CartPole).
//! `reward = "logit"` is r = log D − log(1 − D) = f (the AIRL form): no sign bias, for tasks
//! whose episodes should end (reaching a goal). The notes' policy update ∇θ log π · log D is a
//! third form; both used here have the same fixed point (D = ½ where the policy matches the expert).
//!
//! The pieces shared with guided cost learning ([`super::gcl`]) are in [`super::policy_learner`]
//! ([`encode_action`], the discriminator/reward input; [`PolicyLearner`], the actor-critic with
//! its PPO update on any [`RolloutBuffer`]; [`PpoSettings`]); the discriminator is in
//! [`super::discriminator`].

use deeprl_core::snapshot::{SnapshotReader, SnapshotWriter};
use std::path::Path;

use deeprl_core::Action;
use deeprl_core::seeding::{DeepRng, SeedSequence, mix64};
use deeprl_core::vec_env::{SyncVecEnv, VecEnv};
use deeprl_nn::{Activation, AdamConfig, CheckpointMeta, ParamStore};
use deeprl_nn::{load_checkpoint, read_checkpoint_meta, save_checkpoint};
use rand::RngExt;
use serde::{Deserialize, Serialize};

use crate::common::EnvFn;
use crate::common::checkpoint::RngState;
use crate::common::checkpoint::load_permutation;
use crate::common::demonstrations::Demonstrations;
use crate::common::rollout::{EpisodeEnd, RolloutBuffer, RolloutCollector};
use crate::common::schedule::{ScheduleKind, check_schedule};
use crate::harness::config::{ConfigBuilder, config_to_toml};
use crate::harness::error::check_finite;
use crate::harness::{Agent, AlgoConfig, HarnessError, Result, TrainContext};
use crate::nets::actor_critic::shuffle;
use crate::nets::actor_critic::{ActorCritic, LossCoefs, NetSpec, PolicyHead, PolicyObjective};

use super::discriminator::sigmoid;
pub use super::discriminator::{Discriminator, DiscriminatorStats, GailReward, discriminator_loss_and_grads};
pub use super::policy_learner::{
    PolicyLearner, PolicyUpdateStats, PpoSettings, action_encoding_dim, encode_action, encode_pairs,
};
pub(crate) use super::policy_learner::{flat_to_action, restore_adam, store_adam};

/// GAIL's hyperparameters (PPO part: SB3-like defaults; discriminator: the `imitation` library's).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GailConfig {
    /// Demonstrations file (safetensors, see [`Demonstrations`]); required for training.
    pub demo_path: String,
    /// Environment steps of a run when `deeprl train` is given no `--steps`.
    pub total_steps: u64,
    /// Number of synchronous environments.
    pub n_envs: usize,
    /// Steps per environment per iteration.
    pub n_steps: usize,
    /// PPO minibatch size.
    pub batch_size: usize,
    /// PPO passes over each rollout.
    pub n_epochs: usize,
    /// Discount γ.
    pub gamma: f64,
    /// GAE λ.
    pub gae_lambda: f64,
    /// Policy Adam learning rate at the start of training.
    pub learning_rate: f64,
    /// `"constant"`, `"linear"` or `"cosine"` from `learning_rate` to `learning_rate_end`.
    pub learning_rate_schedule: ScheduleKind,
    /// Policy learning rate at the end of training.
    pub learning_rate_end: f64,
    /// Surrogate clip range ε.
    pub clip_range: f64,
    /// Entropy coefficient c₂.
    pub ent_coef: f64,
    /// Value-loss coefficient c₁.
    pub vf_coef: f64,
    /// Global gradient-norm clip of the policy update.
    pub max_grad_norm: f64,
    /// Hidden widths of the policy and value networks.
    pub hidden_sizes: Vec<usize>,
    /// Hidden activation of the policy and value networks.
    pub activation: Activation,
    /// Initial log-std of a Gaussian policy.
    pub log_std_init: f64,
    /// Hidden widths of the discriminator.
    pub disc_hidden_sizes: Vec<usize>,
    /// Hidden activation of the discriminator.
    pub disc_activation: Activation,
    /// Discriminator Adam learning rate.
    pub disc_learning_rate: f64,
    /// Policy (and expert) pairs per discriminator minibatch.
    pub disc_batch_size: usize,
    /// Discriminator passes over each rollout.
    pub disc_epochs: usize,
    /// Bernoulli entropy bonus of the discriminator loss.
    pub disc_ent_coef: f64,
    /// The reward given to the policy (see the module docs).
    pub reward: GailReward,
}

impl Default for GailConfig {
    fn default() -> Self {
        Self {
            demo_path: String::new(),
            total_steps: 200_000,
            n_envs: 8,
            n_steps: 256,
            batch_size: 256,
            n_epochs: 10,
            gamma: 0.99,
            gae_lambda: 0.95,
            learning_rate: 3e-4,
            learning_rate_schedule: ScheduleKind::Constant,
            learning_rate_end: 0.0,
            clip_range: 0.2,
            ent_coef: 0.0,
            vf_coef: 0.5,
            max_grad_norm: 0.5,
            hidden_sizes: vec![64, 64],
            activation: Activation::Tanh,
            log_std_init: 0.0,
            disc_hidden_sizes: vec![64, 64],
            disc_activation: Activation::Tanh,
            disc_learning_rate: 3e-4,
            disc_batch_size: 256,
            disc_epochs: 1,
            disc_ent_coef: 0.0,
            reward: GailReward::NegLogOneMinusD,
        }
    }
}

impl AlgoConfig for GailConfig {
    fn validate(&self) -> std::result::Result<(), String> {
        let rollout = self.n_envs * self.n_steps;
        if self.n_envs == 0 || self.n_steps == 0 {
            return Err("n_envs and n_steps must be at least 1".into());
        }
        if self.batch_size == 0 || self.batch_size > rollout {
            return Err(format!("batch_size {} must be in 1..={rollout} (n_envs × n_steps)", self.batch_size));
        }
        if self.disc_batch_size == 0 || self.disc_batch_size > rollout {
            return Err(format!(
                "disc_batch_size {} must be in 1..={rollout} (n_envs × n_steps)",
                self.disc_batch_size
            ));
        }
        if self.n_epochs == 0 || self.disc_epochs == 0 {
            return Err("n_epochs and disc_epochs must be at least 1".into());
        }
        if !(0.0..=1.0).contains(&self.gamma) || !(0.0..=1.0).contains(&self.gae_lambda) {
            return Err(format!("gamma {} and gae_lambda {} must lie in [0, 1]", self.gamma, self.gae_lambda));
        }
        check_schedule("learning_rate", self.learning_rate, self.learning_rate_end)?;
        for (name, v) in [
            ("clip_range", self.clip_range),
            ("disc_learning_rate", self.disc_learning_rate),
            ("max_grad_norm", self.max_grad_norm),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(format!("{name} must be finite and > 0, got {v}"));
            }
        }
        for (name, v) in [("ent_coef", self.ent_coef), ("vf_coef", self.vf_coef), ("disc_ent_coef", self.disc_ent_coef)]
        {
            if !(v.is_finite() && v >= 0.0) {
                return Err(format!("{name} must be finite and >= 0, got {v}"));
            }
        }
        if self.hidden_sizes.contains(&0) || self.disc_hidden_sizes.contains(&0) {
            return Err(format!(
                "hidden_sizes {:?} and disc_hidden_sizes {:?} must be positive",
                self.hidden_sizes, self.disc_hidden_sizes
            ));
        }
        Ok(())
    }
}

/// What the GAIL checkpoint keeps besides the weights.
#[derive(Clone, Debug, Serialize, Deserialize)]
struct GailExtra {
    seed: u64,
    adam_steps: u64,
    disc_adam_steps: u64,
    action_rng: RngState,
    minibatch_rng: RngState,
    disc_rng: RngState,
}

/// Scalars of one GAIL iteration's discriminator phase, averaged over its minibatches.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct GailDiscStats {
    /// Mean discriminator stats.
    pub disc: DiscriminatorStats,
    /// Mean reward given to the policy on the rollout.
    pub mean_reward: f64,
}

/// A GAIL agent.
pub struct Gail {
    config: GailConfig,
    seed: u64,
    env_id: String,
    learner: PolicyLearner,
    disc: Discriminator,
    collector: RolloutCollector,
    collector_started: bool,
    buffer: RolloutBuffer,
    episodes: Vec<EpisodeEnd>,
    /// Encoded expert pairs `[N_E × disc_input]`, once demonstrations are set.
    expert_rows: Option<Vec<f32>>,
    action_rng: DeepRng,
    disc_rng: DeepRng,
    eval_rng: DeepRng,
    step: u64,
    policy_rows: Vec<f32>,
    logits: Vec<f32>,
    disc_indices: Vec<usize>,
    mb_expert: Vec<f32>,
    mb_policy: Vec<f32>,
    obs_scratch: Vec<f32>,
    action_scratch: Vec<f32>,
}

impl Gail {
    /// An agent on `config.n_envs` environments made by `env_fn`, trained on the demonstrations
    /// of `config.demo_path` (an error if it is empty, unreadable or does not fit the env).
    pub fn from_factory(config: GailConfig, env_fn: &EnvFn, seed: u64) -> Result<Self> {
        if config.demo_path.is_empty() {
            return Err(HarnessError::InvalidConfig(
                "GAIL needs demonstrations: set `demo_path` to a file written by `deeprl record` \
                 (e.g. `--set demo_path=demos.safetensors`)"
                    .into(),
            ));
        }
        let mut agent = Self::build(config, env_fn, seed)?;
        agent.load_demo_file()?;
        Ok(agent)
    }

    /// An agent trained on `demos` (in memory; `config.demo_path` is ignored).
    pub fn with_demonstrations(config: GailConfig, env_fn: &EnvFn, demos: &Demonstrations, seed: u64) -> Result<Self> {
        let mut agent = Self::build(config, env_fn, seed)?;
        agent.set_demonstrations(demos)?;
        Ok(agent)
    }

    fn build(config: GailConfig, env_fn: &EnvFn, seed: u64) -> Result<Self> {
        config.validate().map_err(HarnessError::InvalidConfig)?;
        let venv = SyncVecEnv::from_fn(config.n_envs, |_| env_fn())?;
        let seeds = SeedSequence::new(seed);
        let space = venv.action_space().clone();
        let head = PolicyHead::for_space(&space)?;
        let (n, d) = (venv.num_envs(), venv.obs_dim());
        let spec = NetSpec {
            hidden: config.hidden_sizes.clone(),
            activation: config.activation,
            ortho_init: true,
            log_std_init: config.log_std_init,
            shared: false,
        };
        let adam = AdamConfig { lr: config.learning_rate, eps: 1e-5, ..AdamConfig::default() };
        let learner = PolicyLearner::new(d, head, &spec, &seeds, n, config.batch_size, adam)?;
        let disc_in = d + action_encoding_dim(&space)?;
        let disc = Discriminator::new(
            disc_in,
            &config.disc_hidden_sizes,
            config.disc_activation,
            config.disc_learning_rate,
            config.disc_batch_size,
            &mut seeds.rng("disc-init"),
        )?;
        let env_id = venv.spec().id.clone();
        let collector = RolloutCollector::new(Box::new(venv), None, None)?;
        let buffer = RolloutBuffer::new(config.n_steps, n, d, head.act_dim());
        let len = buffer.len();
        let b = config.disc_batch_size;
        Ok(Self {
            seed,
            env_id,
            learner,
            disc,
            collector,
            collector_started: false,
            buffer,
            episodes: Vec::new(),
            expert_rows: None,
            action_rng: seeds.rng("action"),
            disc_rng: seeds.rng("disc"),
            eval_rng: seeds.rng("eval-action"),
            step: 0,
            policy_rows: vec![0.0; len * disc_in],
            logits: vec![0.0; len],
            disc_indices: (0..len).collect(),
            mb_expert: vec![0.0; b * disc_in],
            mb_policy: vec![0.0; b * disc_in],
            obs_scratch: vec![0.0; d],
            action_scratch: vec![0.0; head.act_dim()],
            config,
        })
    }

    /// Sets the demonstrations the discriminator learns from (checked against the spaces).
    pub fn set_demonstrations(&mut self, demos: &Demonstrations) -> Result<()> {
        let space = self.collector.action_space();
        let venv = self.collector.vec_env();
        if demos.is_empty() {
            return Err(HarnessError::InvalidArgument("GAIL: the demonstrations hold no step".into()));
        }
        if demos.action_space() != space || demos.obs_dim() != venv.obs_dim() {
            return Err(HarnessError::InvalidArgument(format!(
                "GAIL: demonstrations of {} with {}-value observations and actions in {} do not fit {} ({}-value \
                 observations, actions in {space})",
                demos.env_id(),
                demos.obs_dim(),
                demos.action_space(),
                self.env_id,
                venv.obs_dim()
            )));
        }
        let width = self.disc.input_dim();
        let mut rows = vec![0.0; demos.len() * width];
        encode_pairs(space, demos.obs(), demos.actions(), demos.obs_dim(), &mut rows)?;
        self.expert_rows = Some(rows);
        Ok(())
    }

    fn load_demo_file(&mut self) -> Result<()> {
        let path = Path::new(&self.config.demo_path);
        let demos = Demonstrations::load(path)?;
        if demos.env_id() != self.env_id {
            return Err(HarnessError::parse(
                path,
                format!("holds demonstrations of {}, training is on {}", demos.env_id(), self.env_id),
            ));
        }
        self.set_demonstrations(&demos)
    }

    /// The config.
    pub fn config(&self) -> &GailConfig {
        &self.config
    }

    /// Environment steps trained.
    pub fn step(&self) -> u64 {
        self.step
    }

    /// The policy and value networks.
    pub fn actor_critic(&self) -> &ActorCritic {
        self.learner.net()
    }

    /// The discriminator.
    pub fn discriminator(&mut self) -> &mut Discriminator {
        &mut self.disc
    }

    /// D(s, a) for one observation and action (a probability that the pair is the expert's).
    pub fn expert_probability(&mut self, obs: &[f32], action: &Action) -> Result<f64> {
        let space = self.collector.action_space().clone();
        let mut flat = vec![0.0; space.flat_dim()];
        space.check(action).map_err(|e| HarnessError::InvalidArgument(format!("GAIL expert_probability: {e}")))?;
        action.write_flat(&mut flat);
        let mut row = vec![0.0; self.disc.input_dim()];
        encode_pairs(&space, obs, &flat, obs.len(), &mut row)?;
        let mut logit = [0.0f32];
        self.disc.logits(&row, &mut logit)?;
        Ok(f64::from(sigmoid(logit[0])))
    }

    fn reset_seed(&self) -> u64 {
        if self.step == 0 { self.seed } else { mix64(self.seed ^ mix64(self.step)) }
    }

    /// Discriminator minibatches over the rollout, then the rollout's rewards replaced by the
    /// learned reward.
    fn discriminator_phase(&mut self) -> Result<GailDiscStats> {
        let Some(expert) = self.expert_rows.as_ref() else {
            return Err(HarnessError::InvalidConfig(
                "GAIL needs demonstrations: set `demo_path` in the config (or call set_demonstrations)".into(),
            ));
        };
        let space = self.collector.action_space().clone();
        let w = self.disc.input_dim();
        let n_expert = expert.len() / w;
        encode_pairs(&space, &self.buffer.obs, &self.buffer.actions, self.buffer.obs_dim, &mut self.policy_rows)?;
        let total = self.buffer.len();
        let b = self.config.disc_batch_size;
        let ent = self.config.disc_ent_coef as f32;
        let mut sum = DiscriminatorStats::default();
        let mut count = 0usize;
        for _ in 0..self.config.disc_epochs {
            shuffle(&mut self.disc_indices, &mut self.disc_rng);
            for start in (0..total).step_by(b) {
                let idx = &self.disc_indices[start..(start + b).min(total)];
                let m = idx.len();
                for (j, &i) in idx.iter().enumerate() {
                    self.mb_policy[j * w..(j + 1) * w].copy_from_slice(&self.policy_rows[i * w..(i + 1) * w]);
                    let e = self.disc_rng.random_range(0..n_expert);
                    self.mb_expert[j * w..(j + 1) * w].copy_from_slice(&expert[e * w..(e + 1) * w]);
                }
                let s = self.disc.step(&self.mb_expert[..m * w], &self.mb_policy[..m * w], ent, self.step)?;
                sum.loss += s.loss;
                sum.expert_accuracy += s.expert_accuracy;
                sum.policy_accuracy += s.policy_accuracy;
                sum.entropy += s.entropy;
                count += 1;
            }
        }
        let c = count.max(1) as f64;
        let disc = DiscriminatorStats {
            loss: sum.loss / c,
            expert_accuracy: sum.expert_accuracy / c,
            policy_accuracy: sum.policy_accuracy / c,
            entropy: sum.entropy / c,
        };
        // The policy's reward for each rollout step, from the updated discriminator.
        self.disc.logits(&self.policy_rows, &mut self.logits)?;
        let form = self.config.reward;
        let mut reward_sum = 0.0f64;
        for (r, &f) in self.buffer.rewards.iter_mut().zip(&self.logits) {
            *r = form.of_logit(f);
            reward_sum += f64::from(*r);
        }
        let mean_reward = reward_sum / total as f64;
        check_finite("the GAIL reward", mean_reward, self.step)?;
        Ok(GailDiscStats { disc, mean_reward })
    }

    fn ppo_settings(&self, fraction_done: f64) -> PpoSettings {
        let c = &self.config;
        let lr = c.learning_rate_schedule.schedule(c.learning_rate, c.learning_rate_end).value(fraction_done);
        PpoSettings {
            n_epochs: c.n_epochs,
            batch_size: c.batch_size,
            objective: PolicyObjective::Clipped { clip: c.clip_range as f32 },
            coefs: LossCoefs { vf_coef: c.vf_coef as f32, ent_coef: c.ent_coef as f32, clip_range_vf: None },
            normalize_advantage: true,
            target_kl: 0.0,
            max_grad_norm: c.max_grad_norm,
            learning_rate: lr,
        }
    }

    /// Loads an agent saved by [`Agent::save`] from `dir`, on environments made by `env_fn`. The
    /// demonstrations are not needed to act; [`Agent::learn`] reloads them from `demo_path`.
    pub fn load_from_factory(dir: &Path, env_fn: &EnvFn) -> Result<Self> {
        let meta = read_checkpoint_meta(dir).map_err(|e| HarnessError::algorithm("reading the GAIL checkpoint", e))?;
        if meta.algorithm != "gail" {
            return Err(HarnessError::InvalidArgument(format!(
                "{} holds a {} checkpoint, not a GAIL one",
                dir.display(),
                meta.algorithm
            )));
        }
        let config: GailConfig =
            ConfigBuilder::new()?.toml_str(&meta.config, &dir.join("meta.json").display().to_string())?.build()?;
        let extra: GailExtra = serde_json::from_value(meta.extra.clone())
            .map_err(|e| HarnessError::parse(dir.join("meta.json"), format!("GAIL state: {e}")))?;
        let mut agent = Self::build(config, env_fn, extra.seed)?;
        let store = agent.checkpoint_store()?;
        load_checkpoint(dir, &store).map_err(|e| HarnessError::algorithm("loading the GAIL weights", e))?;
        agent.learner.restore(&store, extra.adam_steps, extra.minibatch_rng.restore()?)?;
        agent.disc.restore(&store, extra.disc_adam_steps)?;
        agent.step = meta.step;
        agent.action_rng = extra.action_rng.restore()?;
        agent.disc_rng = extra.disc_rng.restore()?;
        Ok(agent)
    }

    fn checkpoint_store(&self) -> Result<ParamStore> {
        let mut store = ParamStore::cpu();
        self.learner.write_store(&mut store)?;
        self.disc.write_store(&mut store)?;
        Ok(store)
    }
}

impl Agent for Gail {
    fn algo_name(&self) -> &'static str {
        "gail"
    }

    fn act(&mut self, obs: &[f32], deterministic: bool) -> Result<Action> {
        if obs.len() != self.obs_scratch.len() {
            return Err(HarnessError::InvalidArgument(format!(
                "GAIL act: observation of {} values, the policy takes {}",
                obs.len(),
                self.obs_scratch.len()
            )));
        }
        self.obs_scratch.copy_from_slice(obs);
        let (obs, action) = (&self.obs_scratch, &mut self.action_scratch);
        self.learner.net_mut().act_one(obs, deterministic, &mut self.eval_rng, action)?;
        flat_to_action(self.collector.action_space(), &mut self.action_scratch)
    }

    fn learn(&mut self, total_steps: u64, ctx: &mut TrainContext) -> Result<()> {
        if self.expert_rows.is_none() {
            if self.config.demo_path.is_empty() {
                return Err(HarnessError::InvalidConfig(
                    "GAIL needs demonstrations: set `demo_path` in the config (or call set_demonstrations)".into(),
                ));
            }
            self.load_demo_file()?;
        }
        let per_rollout = self.buffer.len() as u64;
        let n_envs = self.buffer.num_envs as u64;
        while self.step < total_steps && !ctx.should_stop() {
            if !self.collector_started {
                self.collector.reset(self.reset_seed())?;
                self.collector_started = true;
            }
            self.episodes.clear();
            self.collector.collect(
                self.learner.net_mut(),
                &mut self.action_rng,
                &mut self.buffer,
                &mut self.episodes,
            )?;
            let start = self.step;
            self.step += per_rollout;
            for e in &self.episodes {
                ctx.record_episode(start + (e.row as u64 + 1) * n_envs, e.episode_return, e.length)?;
            }
            let disc = self.discriminator_phase()?;
            self.buffer.compute_gae(self.config.gamma as f32, self.config.gae_lambda as f32)?;
            let settings = self.ppo_settings(self.step as f64 / total_steps.max(1) as f64);
            let stats = self.learner.update(&self.buffer, &settings, self.step)?;
            let step = self.step;
            for (key, value) in [
                ("train/policy_loss", stats.loss.policy_loss),
                ("train/value_loss", stats.loss.value_loss),
                ("train/entropy", stats.loss.entropy),
                ("train/approx_kl", stats.loss.approx_kl),
                ("train/clip_fraction", stats.loss.clip_fraction),
                ("train/grad_norm", stats.grad_norm),
                ("train/learning_rate", settings.learning_rate),
                ("train/disc_loss", disc.disc.loss),
                ("train/disc_accuracy", 0.5 * (disc.disc.expert_accuracy + disc.disc.policy_accuracy)),
                ("train/disc_expert_accuracy", disc.disc.expert_accuracy),
                ("train/disc_policy_accuracy", disc.disc.policy_accuracy),
                ("train/disc_entropy", disc.disc.entropy),
                ("train/gail_reward", disc.mean_reward),
            ] {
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
        out.usizes(&self.disc_indices);
        self.learner.save_snapshot(out);
        Ok(())
    }

    fn load_resume_state(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        self.collector.load_snapshot(input)?;
        self.eval_rng = input.rng()?;
        self.disc_indices = load_permutation(input, self.disc_indices.len(), "minibatch permutation")?;
        self.learner.load_snapshot(input)?;
        self.collector_started = true;
        Ok(())
    }

    fn save(&self, dir: &Path) -> Result<()> {
        let store = self.checkpoint_store()?;
        let mut meta = CheckpointMeta::new("gail", &self.env_id, self.step, &config_to_toml(&self.config)?);
        let json = |e: serde_json::Error| HarnessError::InvalidArgument(format!("serialising GAIL state: {e}"));
        let extra = GailExtra {
            seed: self.seed,
            adam_steps: self.learner.adam_steps(),
            disc_adam_steps: self.disc.adam_steps(),
            action_rng: RngState::capture(&self.action_rng),
            minibatch_rng: RngState::capture(self.learner.minibatch_rng()),
            disc_rng: RngState::capture(&self.disc_rng),
        };
        meta.extra = serde_json::to_value(&extra).map_err(json)?;
        save_checkpoint(dir, &store, &meta).map_err(|e| HarnessError::algorithm("saving the GAIL checkpoint", e))
    }
}
