//! Deep Q-learning (notes §7): a replay buffer (§7.1), a target network (§7.2), double
//! Q-learning in both forms of §7.3, n-step returns (§7.4), the Huber loss and gradient
//! clipping (§7.6), ε-greedy or Boltzmann exploration (§6.4), prioritized replay (Schaul et al.,
//! 2016) and the dueling head (Wang et al., 2016).
//!
//! The loop follows Stable-Baselines3's DQN, so RL-Zoo hyperparameters carry over:
//! - until `learning_starts` environment steps, actions are uniform; afterwards ε-greedy with
//!   ε falling linearly from `exploration_initial_eps` to `exploration_final_eps` over the first
//!   `exploration_fraction` of the budget;
//! - every `train_freq` environment steps, `gradient_steps` gradient steps on mini-batches of
//!   `batch_size` (once more than `learning_starts` steps were collected);
//! - every `target_update_interval` *environment* steps, `θ' ← (1 − τ)θ' + τθ` (τ = 1: a copy);
//! - a truncated episode (time limit) still bootstraps from its real final observation; only
//!   termination stops the bootstrap;
//! - optionally the learning rate falls linearly over the budget (`learning_rate_end`).
//!
//! The target network is fixed within a training phase, so (uniform or n-step replay) the
//! phase's mini-batches are drawn ahead in groups and the target evaluates their successors in
//! a few large forward passes: the same draws and targets, at a lower cost per row.

use deeprl_core::snapshot::{SnapshotReader, SnapshotWriter};
use std::collections::BTreeMap;
use std::path::Path;

use deeprl_core::buffers::{Batch, Transition};
use deeprl_core::seeding::{DeepRng, SeedSequence};
use deeprl_core::vec_env::{SyncVecEnv, VecEnv};
use deeprl_core::{Action, Env};
use deeprl_nn::candle_core::{Device, Tensor};
use deeprl_nn::checkpoint::tensors_from_safetensors;
use deeprl_nn::{AdamConfig, CheckpointMeta, ParamStore, load_checkpoint, save_checkpoint};
use rand::RngExt;
use serde::{Deserialize, Serialize};

use crate::common::EnvFn;
use crate::common::checkpoint::{RngState, WeightSet};
pub use crate::common::schedule::linear_schedule;
use crate::harness::config::{AlgoConfig, ConfigBuilder, config_to_toml};
use crate::harness::{Agent, HarnessError, Result, TrainContext};
use crate::nets::q_loss::td_target_rows;
pub use crate::nets::q_loss::{QLoss, greedy_next_values, huber, huber_grad, q_loss_and_gradient, td_targets};
use crate::nets::qnet::{EncoderKind, FlushSubnormals, QNetSpec, QNetwork, argmax};
use crate::nets::replay_bonus::{ReplayBonus, anneal_weight};

pub use crate::value::dqn_config::{DoubleQ, DqnConfig, Exploration};

// ---------------------------------------------------------------------------------------------
// The update rule: the loss helpers live in `nets::q_loss`, shared with Ape-X.

/// The regression step on one mini-batch: `Q(s_i, a_i)` fitted to `y_i` (notes §7.1, 7.6).
struct FitRows<'a> {
    obs: &'a [f32],
    actions: &'a [usize],
    targets: &'a [f32],
    /// Importance weights (empty: all 1).
    weights: &'a [f32],
}

impl FitRows<'_> {
    /// Forward pass, loss and its gradient, backward pass, clipping and one Adam step on
    /// `learner`; `at` = (environment step, update) names the step in a NaN error. Returns
    /// (loss, grad norm, mean Q(s, a)); `td_errors` keeps the TD errors.
    fn step(
        &self,
        learner: &mut QNetwork,
        c: &DqnConfig,
        grad_q: &mut Vec<f32>,
        td_errors: &mut Vec<f32>,
        at: (u64, u64),
    ) -> Result<(f64, f64, f64)> {
        let b = self.actions.len();
        let n = learner.n_actions();
        grad_q.resize(b * n, 0.0);
        td_errors.resize(b, 0.0);
        let q = learner.forward_train(self.obs, b).map_err(nn_err("Q-network forward pass"))?;
        let q_taken_mean =
            self.actions.iter().enumerate().map(|(i, &a)| f64::from(q[i * n + a])).sum::<f64>() / b as f64;
        let loss = q_loss_and_gradient(
            q,
            self.actions,
            self.targets,
            self.weights,
            c.loss,
            c.huber_delta as f32,
            grad_q,
            td_errors,
        );
        crate::harness::check_finite(&format!("DQN's TD loss (update {})", at.1), loss, at.0)?;
        let clip = (c.max_grad_norm > 0.0).then_some(c.max_grad_norm);
        let norm = learner.train_step(grad_q, clip).map_err(nn_err("Q-network update"))?;
        Ok((loss, norm, q_taken_mean))
    }
}

/// Sums of the per-step training figures between two log points.
#[derive(Debug, Default)]
struct TrainStats {
    loss: f64,
    grad_norm: f64,
    q_taken: f64,
    count: u64,
    /// The exploration bonus's sums (mean bonus, RND loss) and their minibatches.
    bonus: (f64, f64, u64),
}

impl TrainStats {
    fn add(&mut self, (loss, norm, q): (f64, f64, f64)) {
        self.loss += loss;
        self.grad_norm += norm;
        self.q_taken += q;
        self.count += 1;
    }
}

use crate::value::dqn_replay::{ObsEncoding, Replay};

mod grouped;
use grouped::TARGET_CHUNK_ROWS;

/// Buffers of one gradient step, allocated once.
#[derive(Debug, Default)]
struct Scratch {
    batch: Batch,
    actions: Vec<usize>,
    q_select: Vec<f32>,
    /// Target-network Q-values of a group's successors, `[rows × actions]`.
    q_next: Vec<f32>,
    next_values: Vec<f32>,
    targets: Vec<f32>,
    grad_q: Vec<f32>,
    td_errors: Vec<f32>,
    abs_td: Vec<f32>,
}

/// What a checkpoint keeps besides the weights.
#[derive(Clone, Debug, Serialize, Deserialize)]
struct DqnState {
    env_id: String,
    seed: u64,
    step: u64,
    n_updates: u64,
    schedule_total: u64,
    rng: RngState,
    /// Adam steps of the exploration bonus's predictor (RND).
    #[serde(default)]
    bonus_adam_steps: u64,
}

/// A DQN agent on one environment (auto-reset through a one-env [`SyncVecEnv`]).
pub struct Dqn {
    config: DqnConfig,
    env: SyncVecEnv,
    env_id: String,
    encoding: ObsEncoding,
    n_actions: usize,
    /// The online network (network A in the two-network form).
    q: QNetwork,
    /// The target network (of network A in the two-network form).
    q_target: Option<QNetwork>,
    /// Network B of the two-network form.
    q_b: Option<QNetwork>,
    /// The target copy of network B.
    q_b_target: Option<QNetwork>,
    replay: Replay,
    rng: DeepRng,
    seed: u64,
    step: u64,
    n_updates: u64,
    /// `n_updates` at the last target update (`None`: none since this agent was built).
    target_synced_at: Option<u64>,
    /// The budget the exploration and β schedules are laid over.
    schedule_total: u64,
    needs_reset: bool,
    obs: Vec<f32>,
    next_obs: Vec<f32>,
    act_obs: Vec<f32>,
    q_sum: Vec<f32>,
    probs: Vec<f64>,
    scratch: Scratch,
    /// Loss sums since they were last logged (kept across a checkpoint for exact resume).
    stats: TrainStats,
    /// The exploration bonus added to sampled rewards (`exploration_bonus`), if any.
    bonus: Option<ReplayBonus>,
}

impl std::fmt::Debug for Dqn {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Dqn").field("env_id", &self.env_id).field("step", &self.step).finish_non_exhaustive()
    }
}

fn nn_err(context: &str) -> impl FnOnce(deeprl_nn::NnError) -> HarnessError + '_ {
    move |e| HarnessError::algorithm(context, e)
}

impl Dqn {
    /// A fresh agent on `env` (discrete actions; Box or Discrete observations), all randomness
    /// derived from `seed`.
    pub fn new(config: DqnConfig, env: Box<dyn Env>, seed: u64) -> Result<Self> {
        config.validate().map_err(HarnessError::InvalidConfig)?;
        let env_id = env.spec().id.clone();
        let n_actions = env.action_space().n().ok_or_else(|| {
            HarnessError::InvalidArgument(format!(
                "DQN needs a discrete action space; {env_id} has {}",
                env.action_space()
            ))
        })?;
        let encoding = ObsEncoding::for_space(env.observation_space(), &env_id)?;
        let spec = QNetSpec {
            obs_shape: encoding.shape(),
            n_actions,
            hidden: config.hidden_sizes.clone(),
            activation: config.activation,
            dueling: config.dueling,
            encoder: config.encoder,
        };
        let seeds = SeedSequence::new(seed);
        let mut init_rng = seeds.rng("q-init");
        let max_batch = config.batch_size;
        let adam = AdamConfig { lr: config.learning_rate, ..AdamConfig::default() };
        let mut q = QNetwork::new(&spec, max_batch, &mut init_rng).map_err(nn_err("building the Q-network"))?;
        q.enable_training(adam).map_err(nn_err("building the Q-network optimiser"))?;
        q.freeze(&config.frozen_layers)?;
        // Target networks evaluate groups of mini-batches in chunks of about TARGET_CHUNK_ROWS rows.
        let target_batch = (TARGET_CHUNK_ROWS / max_batch).max(1) * max_batch;
        let target_of = |net: &QNetwork, rng: &mut DeepRng| -> Result<QNetwork> {
            let mut t = QNetwork::new(&spec, target_batch, rng).map_err(nn_err("building a target network"))?;
            t.copy_from(net).map_err(nn_err("initialising a target network"))?;
            Ok(t)
        };
        let q_target = Some(target_of(&q, &mut init_rng)?);
        let (q_b, q_b_target) = if config.double_q == DoubleQ::TwoNetwork {
            let mut b = QNetwork::new(&spec, max_batch, &mut init_rng).map_err(nn_err("building Q-network B"))?;
            b.enable_training(adam).map_err(nn_err("building the optimiser of Q-network B"))?;
            b.freeze(&config.frozen_layers)?;
            let b_target = target_of(&b, &mut init_rng)?;
            (Some(b), Some(b_target))
        } else {
            (None, None)
        };
        let obs_dim = encoding.dim();
        let replay = Replay::new(&config, obs_dim)?;
        let bonus_space = encoding.encoded_space(env.observation_space());
        let mut bonus_rng = seeds.rng("exploration-bonus");
        let bonus = ReplayBonus::new(&bonus_space, &config.bonus_settings(), config.batch_size, &mut bonus_rng)?;
        let env = SyncVecEnv::new(vec![env])?;
        Ok(Self {
            replay,
            env,
            env_id,
            n_actions,
            q,
            q_target,
            q_b,
            q_b_target,
            rng: seeds.rng("dqn"),
            seed,
            step: 0,
            n_updates: 0,
            target_synced_at: None,
            schedule_total: 0,
            needs_reset: true,
            obs: vec![0.0; obs_dim],
            next_obs: vec![0.0; obs_dim],
            act_obs: vec![0.0; obs_dim],
            q_sum: vec![0.0; n_actions],
            probs: vec![0.0; n_actions],
            scratch: Scratch::default(),
            stats: TrainStats::default(),
            bonus,
            encoding,
            config,
        })
    }

    /// [`Dqn::new`] on an environment made by `env_fn` (the registry's form).
    pub fn from_factory(config: DqnConfig, env_fn: &EnvFn, seed: u64) -> Result<Self> {
        Self::new(config, env_fn()?, seed)
    }

    /// [`Dqn::load`] on an environment made by `env_fn` (the registry's form).
    pub fn load_from_factory(dir: &Path, env_fn: &EnvFn) -> Result<Self> {
        Self::load(dir, env_fn()?)
    }

    /// Loads an agent saved by [`Agent::save`] in `dir`, to act or to resume training on `env`.
    pub fn load(dir: &Path, env: Box<dyn Env>) -> Result<Self> {
        let meta = deeprl_nn::read_checkpoint_meta(dir).map_err(nn_err("reading the DQN checkpoint"))?;
        if meta.algorithm != "dqn" {
            return Err(HarnessError::InvalidArgument(format!(
                "{} holds a {} checkpoint, not a DQN one",
                dir.display(),
                meta.algorithm
            )));
        }
        let config: DqnConfig = ConfigBuilder::new()?.toml_str(&meta.config, "checkpoint config")?.build()?;
        let state: DqnState = serde_json::from_value(meta.extra.clone())
            .map_err(|e| HarnessError::parse(dir, format!("DQN checkpoint state: {e}")))?;
        if env.spec().id != state.env_id {
            return Err(HarnessError::InvalidArgument(format!(
                "the checkpoint was trained on {}, not {}",
                state.env_id,
                env.spec().id
            )));
        }
        let mut agent = Self::new(config, env, state.seed)?;
        let mut template = ParamStore::cpu();
        for (name, t) in agent.named_tensors()? {
            template.insert(&name, &t).map_err(nn_err("preparing the checkpoint template"))?;
        }
        load_checkpoint(dir, &template).map_err(nn_err("loading the DQN weights"))?;
        let map: BTreeMap<String, Tensor> = template.tensors().into_iter().collect();
        agent.q.load_tensors("q", &map).map_err(nn_err("loading the Q-network"))?;
        if let Some(t) = &mut agent.q_target {
            t.load_tensors("q_target", &map).map_err(nn_err("loading the target network"))?;
        }
        if let Some(b) = &mut agent.q_b {
            b.load_tensors("q_b", &map).map_err(nn_err("loading Q-network B"))?;
        }
        if let Some(b) = &mut agent.q_b_target {
            b.load_tensors("q_b_target", &map).map_err(nn_err("loading the target of Q-network B"))?;
        }
        if let Some(bonus) = &mut agent.bonus {
            bonus.load_weights(&WeightSet::from_store(template), state.bonus_adam_steps)?;
        }
        agent.step = state.step;
        agent.n_updates = state.n_updates;
        agent.schedule_total = state.schedule_total;
        agent.rng = state.rng.restore()?;
        Ok(agent)
    }

    fn named_tensors(&self) -> Result<Vec<(String, Tensor)>> {
        let mut out = self.q.tensors("q", true).map_err(nn_err("collecting the Q-network weights"))?;
        if let Some(t) = &self.q_target {
            out.extend(t.tensors("q_target", false).map_err(nn_err("collecting the target weights"))?);
        }
        if let Some(b) = &self.q_b {
            out.extend(b.tensors("q_b", true).map_err(nn_err("collecting the weights of Q-network B"))?);
        }
        if let Some(b) = &self.q_b_target {
            out.extend(b.tensors("q_b_target", false).map_err(nn_err("collecting the target of Q-network B"))?);
        }
        if let Some(bonus) = &self.bonus {
            out.extend(bonus.weights(WeightSet::new())?.store().tensors());
        }
        Ok(out)
    }

    /// The config.
    pub fn config(&self) -> &DqnConfig {
        &self.config
    }

    /// Environment steps taken so far.
    pub fn steps(&self) -> u64 {
        self.step
    }

    /// Gradient steps taken so far.
    pub fn updates(&self) -> u64 {
        self.n_updates
    }

    /// The online Q-network (network A in the two-network form).
    pub fn q_network(&mut self) -> &mut QNetwork {
        &mut self.q
    }

    /// The target network, if the variant keeps one.
    pub fn target_network(&mut self) -> Option<&mut QNetwork> {
        self.q_target.as_mut()
    }

    /// Transitions in the replay buffer.
    pub fn replay_len(&self) -> usize {
        self.replay.len()
    }

    /// The stored transition in replay slot `index` (encoded observations; n-step sums for
    /// n-step buffers), if that slot is filled.
    pub fn replay_transition(&self, index: usize) -> Option<Transition<'_>> {
        self.replay.storage().get(index)
    }

    fn progress(&self) -> f64 {
        if self.schedule_total == 0 { 1.0 } else { (self.step as f64 / self.schedule_total as f64).min(1.0) }
    }

    /// The current ε (SB3's linear schedule over `exploration_fraction` of the budget).
    pub fn exploration_rate(&self) -> f64 {
        let c = &self.config;
        linear_schedule(c.exploration_initial_eps, c.exploration_final_eps, c.exploration_fraction, self.progress())
    }

    /// The learning rate of the next training phase (linear in progress when
    /// `learning_rate_end` is set).
    pub fn learning_rate(&self) -> f64 {
        let c = &self.config;
        match c.learning_rate_end {
            Some(end) => c.learning_rate + (end - c.learning_rate) * self.progress(),
            None => c.learning_rate,
        }
    }

    fn update_learning_rate(&mut self) {
        if self.config.learning_rate_end.is_some() {
            let lr = self.learning_rate();
            self.q.set_learning_rate(lr);
            if let Some(b) = &mut self.q_b {
                b.set_learning_rate(lr);
            }
        }
    }

    /// The current Boltzmann temperature.
    pub fn temperature(&self) -> f64 {
        let c = &self.config;
        linear_schedule(
            c.boltzmann_initial_temperature,
            c.boltzmann_final_temperature,
            c.exploration_fraction,
            self.progress(),
        )
    }

    /// Greedy Q-values of the encoded observation in `self.act_obs` into `self.q_sum`
    /// (`Q_A + Q_B` in the two-network form).
    fn act_q_values(&mut self) -> Result<()> {
        let q = self.q.q_values(&self.act_obs, 1).map_err(nn_err("Q-network forward pass"))?;
        self.q_sum.copy_from_slice(q);
        if let Some(b) = &mut self.q_b {
            let qb = b.q_values(&self.act_obs, 1).map_err(nn_err("Q-network B forward pass"))?;
            self.q_sum.iter_mut().zip(qb).for_each(|(s, v)| *s += v);
        }
        Ok(())
    }

    /// The behaviour policy's action for the encoded observation in `self.act_obs`.
    fn behaviour_action(&mut self, explore: bool) -> Result<usize> {
        if !explore {
            self.act_q_values()?;
            return Ok(argmax(&self.q_sum));
        }
        match self.config.exploration {
            Exploration::EpsilonGreedy => {
                // §6.4: uniform with probability ε (drawn first, so the network runs only when needed).
                if self.rng.random::<f64>() < self.exploration_rate() {
                    Ok(self.rng.random_range(0..self.n_actions))
                } else {
                    self.act_q_values()?;
                    Ok(argmax(&self.q_sum))
                }
            }
            Exploration::Boltzmann => {
                // §6.4: π(a|s) ∝ exp(Q(s, a)/T), max-shifted for stability.
                self.act_q_values()?;
                let t = self.temperature();
                let max = self.q_sum.iter().copied().fold(f32::NEG_INFINITY, f32::max);
                let mut total = 0.0;
                for (p, &q) in self.probs.iter_mut().zip(&self.q_sum) {
                    *p = ((f64::from(q) - f64::from(max)) / t).exp();
                    total += *p;
                }
                let mut u = self.rng.random::<f64>() * total;
                for (a, p) in self.probs.iter().enumerate() {
                    if u < *p {
                        return Ok(a);
                    }
                    u -= p;
                }
                Ok(self.n_actions - 1)
            }
        }
    }

    /// One gradient step on a freshly sampled mini-batch (notes §7.1–7.4, 7.6); returns (loss,
    /// grad norm, mean Q(s, a)).
    fn gradient_step(&mut self) -> Result<(f64, f64, f64)> {
        let progress = self.progress();
        let c = &self.config;
        let b = c.batch_size;
        let n = self.n_actions;
        let s = &mut self.scratch;
        if let Replay::Prioritized(per) = &mut self.replay {
            // β annealed linearly from β₀ to 1 over the budget.
            let beta = c.prioritized_beta0 + (1.0 - c.prioritized_beta0) * progress;
            per.set_beta(beta.clamp(0.0, 1.0))?;
        }
        self.replay.sample_into(b, &mut self.rng, &mut s.batch)?;
        if let Some(bonus) = &mut self.bonus {
            // Notes §17.2.2: r⁺ = r + c_I · b(s') on the sampled successors.
            let weight = anneal_weight(self.step, c.intrinsic_anneal_steps);
            bonus.add_to(&s.batch.next_obs, &mut s.batch.rewards, weight)?;
        }
        s.actions.clear();
        s.actions.extend(s.batch.actions.iter().map(|&a| a as usize));
        s.next_values.resize(b, 0.0);
        s.targets.resize(b, 0.0);
        // Which network learns this step, and which selects / evaluates the bootstrap action.
        let update_b = c.double_q == DoubleQ::TwoNetwork && self.n_updates % 2 == 1;
        match (c.double_q, &mut self.q_target, &mut self.q_b, &mut self.q_b_target) {
            (DoubleQ::TwoNetwork, Some(a_target), Some(q_b), Some(b_target)) => {
                // §7.3, second form: the learner selects, the other network (its target copy) evaluates.
                let (learner, other) = if update_b { (q_b, a_target) } else { (&mut self.q, b_target) };
                let sel = learner.q_values(&s.batch.next_obs, b).map_err(nn_err("double-Q selection"))?;
                s.q_select.clear();
                s.q_select.extend_from_slice(sel);
                let eval = other.q_values(&s.batch.next_obs, b).map_err(nn_err("double-Q evaluation"))?;
                greedy_next_values(&s.q_select, eval, n, &mut s.next_values);
            }
            (DoubleQ::Target, Some(target), _, _) => {
                // §7.3, first form: online argmax, target evaluates.
                let sel = self.q.q_values(&s.batch.next_obs, b).map_err(nn_err("double-Q selection"))?;
                s.q_select.clear();
                s.q_select.extend_from_slice(sel);
                let eval = target.q_values(&s.batch.next_obs, b).map_err(nn_err("target network forward pass"))?;
                greedy_next_values(&s.q_select, eval, n, &mut s.next_values);
            }
            (DoubleQ::None, Some(target), _, _) => {
                // §7.2: y = r + γ max_a' Q_φ'(s', a').
                let eval = target.q_values(&s.batch.next_obs, b).map_err(nn_err("target network forward pass"))?;
                greedy_next_values(eval, eval, n, &mut s.next_values);
            }
            _ => return Err(HarnessError::InvalidArgument("DQN: the networks do not match the variant".into())),
        }
        td_targets(&s.batch, c.gamma as f32, &s.next_values, &mut s.targets);
        let learner = match &mut self.q_b {
            Some(q_b) if update_b => q_b,
            _ => &mut self.q,
        };
        let prioritized = matches!(self.replay, Replay::Prioritized(_));
        let fit = FitRows {
            obs: &s.batch.obs,
            actions: &s.actions,
            targets: &s.targets,
            weights: if prioritized { &s.batch.weights } else { &[] },
        };
        let out = fit.step(learner, c, &mut s.grad_q, &mut s.td_errors, (self.step, self.n_updates))?;
        if let Replay::Prioritized(per) = &mut self.replay {
            s.abs_td.clear();
            s.abs_td.extend(s.td_errors.iter().map(|d| d.abs()));
            per.update_priorities(&s.batch.indices, &s.abs_td)?;
        }
        self.n_updates += 1;
        Ok(out)
    }

    fn reset_env(&mut self) -> Result<()> {
        // A resumed run starts a fresh episode from a seed that depends on where it resumes.
        let seed = SeedSequence::new(self.seed).component_seed("env").wrapping_add(self.step);
        let batch = self.env.reset(Some(seed))?;
        self.encoding.encode(batch.obs(), &mut self.obs)?;
        self.needs_reset = false;
        Ok(())
    }

    /// Steps the environment once with the behaviour policy and stores the transition.
    fn env_step(&mut self, ctx: &mut TrainContext) -> Result<()> {
        let random = self.step < self.config.learning_starts;
        let action = if random {
            self.rng.random_range(0..self.n_actions)
        } else {
            self.act_obs.copy_from_slice(&self.obs);
            self.behaviour_action(true)?
        };
        let batch = self.env.step(&[Action::Discrete(action)])?;
        self.step += 1;
        let raw_dim = self.encoding.raw_dim();
        let terminated = batch.terminated()[0];
        let truncated = batch.truncated()[0];
        // The real successor: the final observation when the episode ended (auto-reset).
        let successor = batch.final_obs(0).unwrap_or(&batch.obs()[..raw_dim]);
        self.encoding.encode(successor, &mut self.next_obs)?;
        if let Some(bonus) = &mut self.bonus {
            bonus.observe(&self.next_obs)?;
        }
        let reward = batch.rewards()[0] as f32;
        let episodes: Vec<(f64, usize)> =
            batch.episodes().iter().map(|e| e.recorded.unwrap_or((e.episode_return, e.length))).collect();
        self.encoding.encode(&batch.obs()[..raw_dim], &mut self.act_obs)?;
        let action_flat = [action as f32];
        self.replay.add(&Transition {
            obs: &self.obs,
            action: &action_flat,
            reward,
            next_obs: &self.next_obs,
            terminated,
            truncated,
        })?;
        std::mem::swap(&mut self.obs, &mut self.act_obs);
        for (ret, len) in episodes {
            ctx.record_episode(self.step, ret, len)?;
        }
        let tau = self.config.tau;
        // A hard copy of networks that took no gradient step since the last copy changes nothing.
        let unchanged = tau == 1.0 && self.target_synced_at == Some(self.n_updates);
        if self.step.is_multiple_of(self.config.target_update_interval) && !unchanged {
            // §7.2: θ' ← (1 − τ)θ' + τθ every target_update_interval environment steps (as SB3).
            self.target_synced_at = Some(self.n_updates);
            if let Some(target) = &mut self.q_target {
                target.polyak_from(&self.q, tau).map_err(nn_err("target network update"))?;
            }
            if let (Some(target), Some(b)) = (&mut self.q_b_target, &self.q_b) {
                target.polyak_from(b, tau).map_err(nn_err("target update of network B"))?;
            }
        }
        Ok(())
    }
}

impl Agent for Dqn {
    fn algo_name(&self) -> &'static str {
        "dqn"
    }

    fn act(&mut self, obs: &[f32], deterministic: bool) -> Result<Action> {
        self.encoding.encode(obs, &mut self.act_obs)?;
        Ok(Action::Discrete(self.behaviour_action(!deterministic)?))
    }

    fn learn(&mut self, total_steps: u64, ctx: &mut TrainContext) -> Result<()> {
        let _flush = FlushSubnormals::new();
        if self.needs_reset {
            self.reset_env()?;
        }
        self.schedule_total = total_steps;
        let log_every = ctx.options().log_every.max(1);
        let mut next_log = (self.step / log_every + 1) * log_every;
        while self.step < total_steps {
            let start = self.step;
            while self.step < total_steps && self.step - start < self.config.train_freq {
                self.env_step(ctx)?;
            }
            if self.step > self.config.learning_starts && self.replay.len() > 0 {
                let steps =
                    if self.config.gradient_steps < 0 { self.step - start } else { self.config.gradient_steps as u64 };
                self.update_learning_rate();
                let mut stats = std::mem::take(&mut self.stats);
                let trained = self.train_phase(steps, &mut stats);
                if let Some(sums) = self.bonus.as_mut().map(ReplayBonus::take_stats) {
                    stats.bonus.0 += sums.reward;
                    stats.bonus.1 += sums.rnd_loss.map_or(0.0, |(_, loss)| loss);
                    stats.bonus.2 += sums.batches;
                }
                self.stats = stats;
                trained?;
            }
            if self.step >= next_log || self.step >= total_steps {
                next_log = (self.step / log_every + 1) * log_every;
                ctx.log(self.step, "rollout/exploration_rate", self.exploration_rate())?;
                if self.stats.count > 0 {
                    let stats = std::mem::take(&mut self.stats);
                    let k = stats.count as f64;
                    ctx.log(self.step, "train/loss", stats.loss / k)?;
                    ctx.log(self.step, "train/grad_norm", stats.grad_norm / k)?;
                    ctx.log(self.step, "train/q_taken_mean", stats.q_taken / k)?;
                    ctx.log(self.step, "train/n_updates", self.n_updates as f64)?;
                    let (reward, rnd_loss, batches) = stats.bonus;
                    if batches > 0 {
                        ctx.log(self.step, "train/intrinsic_reward", reward / batches as f64)?;
                        if let Some(key) = self.config.exploration_bonus.model_loss_key() {
                            ctx.log(self.step, key, rnd_loss / batches as f64)?;
                        }
                    }
                }
            }
            let step = self.step;
            if ctx.on_step(self, step)?.is_break() || ctx.should_stop() {
                break;
            }
        }
        Ok(())
    }

    fn save(&self, dir: &Path) -> Result<()> {
        let state = DqnState {
            env_id: self.env_id.clone(),
            seed: self.seed,
            step: self.step,
            n_updates: self.n_updates,
            schedule_total: self.schedule_total,
            rng: RngState::capture(&self.rng),
            bonus_adam_steps: self.bonus.as_ref().map_or(0, ReplayBonus::adam_steps),
        };
        let mut meta = CheckpointMeta::new("dqn", &self.env_id, self.step, &config_to_toml(&self.config)?);
        meta.extra = serde_json::to_value(&state)
            .map_err(|e| HarnessError::Config(format!("DQN state does not serialise: {e}")))?;
        let mut store = ParamStore::cpu();
        for (name, t) in self.named_tensors()? {
            store.insert(&name, &t).map_err(nn_err("collecting the DQN weights"))?;
        }
        save_checkpoint(dir, &store, &meta).map_err(nn_err("saving the DQN checkpoint"))
    }

    fn save_resume_state(&self, out: &mut SnapshotWriter) -> Result<()> {
        if self.needs_reset {
            return Err(HarnessError::InvalidArgument("DQN has not started its environment".into()));
        }
        self.env.save_snapshot(out)?;
        out.f32s(&self.obs);
        match &self.replay {
            Replay::Uniform(b) => b.save_snapshot(out),
            Replay::NStep(b) => b.save_snapshot(out),
            Replay::Prioritized(b) => b.save_snapshot(out),
        }
        out.opt_u64(self.target_synced_at);
        let s = &self.stats;
        out.f64s(&[s.loss, s.grad_norm, s.q_taken]);
        out.u64(s.count);
        if let Some(bonus) = &self.bonus {
            bonus.save_snapshot(out)?;
            out.f64s(&[s.bonus.0, s.bonus.1]);
            out.u64(s.bonus.2);
        }
        Ok(())
    }

    fn load_resume_state(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        self.env.load_snapshot(input)?;
        input.f32s_into(&mut self.obs, "DQN observations")?;
        match &mut self.replay {
            Replay::Uniform(b) => b.load_snapshot(input)?,
            Replay::NStep(b) => b.load_snapshot(input)?,
            Replay::Prioritized(b) => b.load_snapshot(input)?,
        }
        self.target_synced_at = input.opt_u64()?;
        let mut sums = [0.0; 3];
        input.f64s_into(&mut sums, "DQN loss sums")?;
        let count = input.u64()?;
        let mut bonus_sums = (0.0, 0.0, 0);
        if let Some(bonus) = &mut self.bonus {
            bonus.load_snapshot(input)?;
            let mut s = [0.0; 2];
            input.f64s_into(&mut s, "DQN bonus sums")?;
            bonus_sums = (s[0], s[1], input.u64()?);
        }
        self.stats = TrainStats { loss: sums[0], grad_norm: sums[1], q_taken: sums[2], count, bonus: bonus_sums };
        self.needs_reset = false;
        Ok(())
    }
}

/// The safetensors tensors of a DQN checkpoint in `dir` (for inspection and tests).
pub fn checkpoint_tensors(dir: &Path) -> Result<BTreeMap<String, Tensor>> {
    let path = dir.join(deeprl_nn::checkpoint::WEIGHTS_FILE);
    let bytes = std::fs::read(&path).map_err(|e| HarnessError::io(&path, e))?;
    tensors_from_safetensors(&bytes, &path, &Device::Cpu).map_err(nn_err("reading the DQN weights"))
}

#[cfg(test)]
mod tests;
