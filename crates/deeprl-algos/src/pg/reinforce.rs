//! REINFORCE: the Monte-Carlo policy gradient (notes §4), with the variance reductions of §4.3.1.
//!
//! Each update:
//!
//! 1. resets the vector env (seeded from the run seed and the update index, so a resumed run
//!    sees the same episodes as an uninterrupted one) and samples a batch with the current
//!    policy: `steps_per_batch` steps, or `episodes_per_batch` whole episodes;
//! 2. computes the weight of each step's log-likelihood: the whole discounted episode return
//!    (eq. 16) or the discounted reward-to-go (causality, eq. 19, discounted as eq. 46); an
//!    episode cut by a time limit or by the batch end is bootstrapped from the learned value
//!    V(s) when there is one;
//! 3. subtracts a baseline: none, the batch mean (eq. 21), or a learned V(s) fitted by
//!    regression on the rewards-to-go; optionally normalises the advantages;
//! 4. takes a gradient step on the weighted-likelihood pseudo-loss (eq. 27) with Adam, gradient
//!    clipping and an optional entropy bonus. With `policy_epochs > 1`, later epochs reuse the
//!    batch off-policy, each step weighted by its per-decision importance ratio
//!    Π_{t'≤t} π_θ(a_t'|s_t') / π_old(a_t'|s_t') (eq. 26, §4.4), truncated at
//!    `importance_weight_clip`.
//!
//! With `exploration_bonus`, the advantages become `c_E A + c_I A_I`: an intrinsic return-to-go
//! of the bonuses of each step's successor (RND, SimHash counts, EX2 or a density's
//! pseudo-counts), non-episodic and bootstrapped where each environment's part of the batch
//! ends from its own value `V_I` (notes §17.2; [`OnPolicyBonus`], shared with A2C, PPO and
//! TRPO). In batches of whole episodes that part runs on past the environment's episode ends
//! to the state after its last one.
//!
//! Discrete actions use a Categorical policy, continuous ones a diagonal Gaussian
//! ([`PolicyNet`]).

use deeprl_core::snapshot::{SnapshotReader, SnapshotWriter};
use std::path::Path;

use deeprl_core::seeding::{DeepRng, SeedSequence, mix64};
use deeprl_core::vec_env::{SyncVecEnv, VecEnv, actions_from_flat};
use deeprl_core::{Action, Env};
use deeprl_nn::candle_core::Tensor;
use deeprl_nn::checkpoint::{CheckpointMeta, load_checkpoint, read_checkpoint_meta, save_checkpoint};
use deeprl_nn::{MlpInit, ParamStore, flatten_grads, flatten_params};
use rand::SeedableRng;
use serde::{Deserialize, Serialize};

use crate::common::EnvFn;
use crate::harness::config::{AlgoConfig, ConfigBuilder, config_to_toml};
use crate::harness::error::with_context as nn;
use crate::harness::{Agent, HarnessError, Result, TrainContext};
use crate::nets::on_policy_bonus::OnPolicyBonus;
use crate::nets::policy::{PolicyNet, PolicySnapshot, ValueNet};
pub use crate::pg::reinforce_batch::Batch;
use crate::pg::reinforce_batch::EnvTrace;
pub use crate::pg::reinforce_config::{Baseline, ReinforceConfig};
pub use crate::pg::reinforce_optim::OPTIMIZER_DIR;
use crate::pg::reinforce_optim::{FlatOptimizer, ValueFit, load_optimizers, save_optimizers, to_host};

/// Algorithm name (command line, run folders, checkpoints).
pub const NAME: &str = "reinforce";

pub use crate::pg::policy_gradient::{episode_returns, per_decision_weights, pseudo_loss, rewards_to_go};

/// States per minibatch fitting the exploration bonus on batches of whole episodes (their
/// length varies; a batch of steps is fitted whole).
const EPISODE_BATCH_BONUS_MINIBATCH: usize = 1024;

/// What a checkpoint's `meta.json` keeps besides weights and config.
#[derive(Serialize, Deserialize)]
struct TrainingState {
    seed: u64,
    step: u64,
    updates: u64,
    /// Position of the `act` generator (u128 as text: JSON numbers cannot hold it).
    act_rng_word_pos: String,
    policy_adam_steps: u64,
    value_adam_steps: Option<u64>,
    /// Adam steps of the exploration bonus's networks.
    #[serde(default)]
    intrinsic_adam_steps: u64,
}

/// A REINFORCE agent: policy, optional value baseline, optimisers, environments, counters.
pub struct Reinforce {
    config: ReinforceConfig,
    seed: u64,
    seeds: SeedSequence,
    env_id: String,
    envs: SyncVecEnv<Box<dyn Env>>,
    store: ParamStore,
    policy: PolicyNet,
    value: Option<ValueNet>,
    policy_opt: FlatOptimizer,
    value_opt: Option<ValueFit>,
    act_rng: DeepRng,
    act_snapshot: Option<PolicySnapshot>,
    step: u64,
    updates: u64,
    traces: Vec<EnvTrace>,
    batch: Batch,
    /// The exploration bonus's intrinsic return (with `exploration_bonus`).
    bonus: Option<OnPolicyBonus>,
}

impl Reinforce {
    /// A fresh agent: `config.num_envs` environments from `make_env`, networks initialised from
    /// `seed`.
    pub fn new(config: ReinforceConfig, make_env: &EnvFn, seed: u64) -> Result<Self> {
        config.validate().map_err(HarnessError::InvalidConfig)?;
        let envs = SyncVecEnv::from_fn(config.num_envs, |_| make_env())?;
        let env_id = envs.spec().id.clone();
        let obs_space = envs.observation_space().clone();
        let action_space = envs.action_space().clone();
        let obs_dim = obs_space.flat_dim();
        let seeds = SeedSequence::new(seed);
        let mut init_rng = seeds.rng("reinforce-init");
        let mut store = ParamStore::cpu();
        let sqrt2 = std::f64::consts::SQRT_2;
        let policy = PolicyNet::new(
            &mut store,
            "pi",
            obs_dim,
            &action_space,
            &config.hidden_sizes,
            config.activation,
            MlpInit::Orthogonal { hidden_gain: sqrt2, output_gain: 0.01 },
            &mut init_rng,
        )?;
        let value = match config.baseline {
            Baseline::Value => Some(ValueNet::new(
                &mut store,
                "vf",
                obs_dim,
                &config.hidden_sizes,
                config.activation,
                MlpInit::Orthogonal { hidden_gain: sqrt2, output_gain: 1.0 },
                &mut init_rng,
            )?),
            _ => None,
        };
        let mut policy_opt = FlatOptimizer::new(store.subset("pi."), config.learning_rate)?;
        let mut value_opt = match &value {
            Some(v) => Some(ValueFit::new(v, config.value_learning_rate)?),
            None => None,
        };
        // Notes §15.1: fine-tune only the unfrozen layers of a transferred policy.
        let value_names: Vec<String> = policy_opt.freeze(&config.frozen_layers).into_iter().cloned().collect();
        if !value_names.is_empty() {
            let Some(opt) = &mut value_opt else {
                let layers: Vec<String> = policy_opt.params.names();
                return Err(HarnessError::Config(format!(
                    "frozen_layers: no layer `{}` (the policy's parameters: {}; no value network without a baseline)",
                    value_names[0],
                    layers.join(", ")
                )));
            };
            opt.frozen =
                crate::nets::critic::FrozenLayers::new(&value_names, &[("vf", &opt.net)]).map_err(|e| match e {
                    HarnessError::Config(m) => HarnessError::Config(format!(
                        "{m}; or a policy parameter: {}",
                        policy_opt.params.names().join(", ")
                    )),
                    other => other,
                })?;
        }
        let (steps, n) = (config.steps_per_env(), config.num_envs);
        let bonus = if config.episodes_per_batch > 0 {
            let shape = (n, EPISODE_BATCH_BONUS_MINIBATCH);
            OnPolicyBonus::for_whole_episodes(&obs_space, &config.bonus_settings(), shape, &seeds)?
        } else {
            OnPolicyBonus::new(&obs_space, &config.bonus_settings(), (steps, n, steps * n), &seeds)?
        };
        Ok(Self {
            bonus,
            traces: (0..config.num_envs).map(|_| EnvTrace::default()).collect(),
            config,
            seed,
            seeds,
            env_id,
            envs,
            store,
            policy,
            value,
            policy_opt,
            value_opt,
            act_rng: seeds.rng("reinforce-act"),
            act_snapshot: None,
            step: 0,
            updates: 0,
            batch: Batch::default(),
        })
    }

    /// Loads an agent saved by [`Agent::save`] from `dir`, with environments from `make_env`.
    pub fn load(dir: &Path, make_env: &EnvFn) -> Result<Self> {
        let meta = nn("reading the checkpoint", read_checkpoint_meta(dir))?;
        if meta.algorithm != NAME {
            return Err(HarnessError::parse(
                dir.join(deeprl_nn::checkpoint::META_FILE),
                format!("checkpoint of `{}`, not {NAME}", meta.algorithm),
            ));
        }
        let config: ReinforceConfig = ConfigBuilder::new()?
            .toml_str(&meta.config, &format!("{} (config)", dir.join(deeprl_nn::checkpoint::META_FILE).display()))?
            .build()?;
        let state: TrainingState = serde_json::from_value(meta.extra.clone()).map_err(|e| {
            HarnessError::parse(dir.join(deeprl_nn::checkpoint::META_FILE), format!("training state: {e}"))
        })?;
        let mut agent = Self::new(config, make_env, state.seed)?;
        let store = agent.checkpoint_store()?;
        nn("loading the weights", load_checkpoint(dir, &store))?;
        if let Some(bonus) = &mut agent.bonus {
            bonus.restore_from(&store, state.intrinsic_adam_steps)?;
        }
        if let Some(opt) = &mut agent.value_opt {
            nn("loading the value weights", opt.net.load_from_store(&agent.store, "vf"))?;
        }
        let value_steps = state.value_adam_steps.unwrap_or(0);
        load_optimizers(dir, &mut agent.policy_opt, agent.value_opt.as_mut(), state.policy_adam_steps, value_steps)?;
        agent.step = state.step;
        agent.updates = state.updates;
        let pos: u128 = state.act_rng_word_pos.parse().map_err(|_| {
            HarnessError::parse(dir.join(deeprl_nn::checkpoint::META_FILE), "act_rng_word_pos is not an integer")
        })?;
        agent.act_rng.set_word_pos(pos);
        Ok(agent)
    }

    /// The config.
    pub fn config(&self) -> &ReinforceConfig {
        &self.config
    }

    /// Environment steps trained so far.
    pub fn num_steps(&self) -> u64 {
        self.step
    }

    /// Updates done so far.
    pub fn num_updates(&self) -> u64 {
        self.updates
    }

    /// The policy network.
    pub fn policy(&self) -> &PolicyNet {
        &self.policy
    }

    /// All parameters (policy `pi.*`, value `vf.*`).
    pub fn params(&self) -> &ParamStore {
        &self.store
    }

    /// The policy parameters concatenated in name order (to compare two agents bit for bit).
    pub fn flat_policy_params(&self) -> Result<Vec<f32>> {
        to_host("flattening parameters", flatten_params(&self.store.subset("pi.")))
    }

    /// The last sampled batch.
    pub fn last_batch(&self) -> &Batch {
        &self.batch
    }

    /// Samples a batch with the current policy (as an update does, advancing the batch counter
    /// that seeds the environments) and returns the flattened policy gradient of the pseudo-loss
    /// of the first epoch, without changing any parameter. For measuring estimator variance.
    pub fn sample_gradient(&mut self) -> Result<Vec<f32>> {
        self.collect(None)?;
        self.updates += 1;
        self.compute_advantages()?;
        let obs = self.policy.obs_tensor(&self.batch.obs, self.batch.len())?;
        let actions = self.policy.actions_tensor(&self.batch.actions, self.batch.len())?;
        let log_probs = self.policy.log_prob(&obs, &actions)?;
        let loss = pseudo_loss(&log_probs, &self.batch.advantages)?;
        let grads = nn("policy backward pass", loss.backward())?;
        // The gradient of the objective (eq. 27) is minus that of the loss.
        let g: Vec<f32> = to_host("flattening gradients", flatten_grads(&grads, &self.store.subset("pi.")))?;
        Ok(g.into_iter().map(|x| -x).collect())
    }

    /// Fits the value baseline on the last batch (as an update does), leaving the policy alone.
    pub fn fit_value(&mut self) -> Result<Option<f64>> {
        self.update_value()
    }

    /// Samples one batch into `self.batch` (step 1 of the module docs), recording finished
    /// episodes in `ctx` if given.
    fn collect(&mut self, mut ctx: Option<&mut TrainContext>) -> Result<()> {
        let n = self.config.num_envs;
        let obs_dim = self.policy.obs_dim();
        let act_dim = self.policy.action_dim();
        let action_space = self.envs.action_space().clone();
        let batch_key = mix64(self.updates);
        let reset_seed = mix64(self.seeds.component_seed("reinforce-env-reset") ^ batch_key);
        let mut rng = DeepRng::seed_from_u64(mix64(self.seeds.component_seed("reinforce-rollout") ^ batch_key));
        let mut snapshot = self.policy.snapshot(n)?;
        self.traces.iter_mut().for_each(EnvTrace::clear);
        let by_episodes = self.config.episodes_per_batch > 0;
        let steps_per_env = self.config.steps_per_env();
        // Episodes mode: environment i runs `quota[i]` whole episodes.
        let quota: Vec<usize> = (0..n)
            .map(|i| self.config.episodes_per_batch / n + usize::from(i < self.config.episodes_per_batch % n))
            .collect();
        let mut finished = vec![0usize; n];
        let mut active: Vec<bool> = (0..n).map(|i| !by_episodes || quota[i] > 0).collect();
        let mut obs = self.envs.reset(Some(reset_seed))?.obs().to_vec();
        let mut flat_actions = vec![0.0f32; n * act_dim];
        let mut log_probs = vec![0.0f32; n];
        let mut actions: Vec<Action> = Vec::with_capacity(n);
        let bootstrap = self.value.is_some();
        let mut t = 0;
        while active.iter().any(|&a| a) {
            snapshot.act_batch(&obs, n, false, &mut rng, &mut flat_actions, Some(&mut log_probs))?;
            actions_from_flat(&action_space, &flat_actions, &mut actions)?;
            let out = self.envs.step(&actions)?;
            t += 1;
            let last_step = if by_episodes { t >= self.config.max_batch_steps_per_env } else { t >= steps_per_env };
            for i in 0..n {
                if !active[i] {
                    continue;
                }
                let trace = &mut self.traces[i];
                trace.obs.extend_from_slice(&obs[i * obs_dim..(i + 1) * obs_dim]);
                trace.actions.extend_from_slice(&flat_actions[i * act_dim..(i + 1) * act_dim]);
                trace.log_probs.push(log_probs[i]);
                trace.rewards.push(out.rewards()[i] as f32);
                let pos = trace.rewards.len() - 1;
                self.step += 1;
                if out.done(i) {
                    trace.ends.push(true);
                    // A time-limit cut still has a future: bootstrap from the state it reached.
                    if out.truncated()[i]
                        && !out.terminated()[i]
                        && bootstrap
                        && let Some(final_obs) = out.final_obs(i)
                    {
                        trace.bootstrap_at.push((pos, final_obs.to_vec()));
                    }
                    finished[i] += 1;
                    if by_episodes && finished[i] >= quota[i] {
                        active[i] = false;
                    }
                    if by_episodes && (!active[i] || last_step) {
                        trace.successor.extend_from_slice(out.obs_row(i).unwrap_or(&[]));
                    }
                } else if last_step {
                    // The batch ends mid-episode: bootstrap from the next state.
                    trace.ends.push(true);
                    if by_episodes {
                        trace.successor.extend_from_slice(out.obs_row(i).unwrap_or(&[]));
                    }
                    if bootstrap {
                        let next = out.obs_row(i).unwrap_or(&[]).to_vec();
                        trace.bootstrap_at.push((pos, next));
                    }
                } else {
                    trace.ends.push(false);
                }
            }
            if let Some(ctx) = ctx.as_deref_mut() {
                for ep in out.episodes() {
                    ctx.record_episode(self.step, ep.episode_return, ep.length)?;
                }
            }
            obs.copy_from_slice(out.obs());
            if last_step {
                break;
            }
        }
        // Flatten the traces environment by environment.
        self.batch.clear();
        let mut value_snapshot = match &self.value {
            Some(v) => Some(v.snapshot(1)?),
            None => None,
        };
        if !by_episodes {
            self.batch.last_obs.extend_from_slice(&obs);
        }
        for trace in &self.traces {
            let offset = self.batch.rewards.len();
            if by_episodes && !trace.rewards.is_empty() {
                self.batch.segments.push(trace.rewards.len());
                self.batch.last_obs.extend_from_slice(&trace.successor);
            }
            self.batch.obs.extend_from_slice(&trace.obs);
            self.batch.actions.extend_from_slice(&trace.actions);
            self.batch.log_probs.extend_from_slice(&trace.log_probs);
            self.batch.rewards.extend_from_slice(&trace.rewards);
            self.batch.ends.extend_from_slice(&trace.ends);
            self.batch.bootstrap.resize(offset + trace.rewards.len(), 0.0);
            if let Some(vs) = value_snapshot.as_mut() {
                let mut v = [0.0f32];
                for (pos, next_obs) in &trace.bootstrap_at {
                    vs.predict(next_obs, 1, &mut v)?;
                    self.batch.bootstrap[offset + pos] = v[0];
                }
            }
        }
        Ok(())
    }

    /// Step 2–3: rewards-to-go, weights, baseline, normalisation.
    fn compute_advantages(&mut self) -> Result<()> {
        let b = self.batch.len();
        if b == 0 {
            return Err(HarnessError::InvalidArgument("REINFORCE sampled an empty batch".into()));
        }
        let batch = &mut self.batch;
        batch.returns.resize(b, 0.0);
        rewards_to_go(&batch.rewards, &batch.ends, &batch.bootstrap, self.config.gamma as f32, &mut batch.returns);
        batch.weights.resize(b, 0.0);
        if self.config.reward_to_go {
            batch.weights.copy_from_slice(&batch.returns);
        } else {
            episode_returns(&batch.returns, &batch.ends, &mut batch.weights);
        }
        batch.advantages.clear();
        batch.advantages.extend_from_slice(&batch.weights);
        match self.config.baseline {
            Baseline::None => {}
            Baseline::Mean => {
                // eq. 21
                let mean = batch.weights.iter().map(|&w| f64::from(w)).sum::<f64>() / b as f64;
                batch.advantages.iter_mut().for_each(|a| *a -= mean as f32);
            }
            Baseline::Value => {
                if let Some(value) = &self.value {
                    let v = value.predict(&batch.obs, b)?;
                    batch.advantages.iter_mut().zip(&v).for_each(|(a, v)| *a -= v);
                }
            }
        }
        if let Some(bonus) = &mut self.bonus {
            // §17.2: c_E A_E + c_I A_I, the intrinsic return-to-go (λ = 1) bootstrapped from V_I.
            if batch.segments.is_empty() {
                let n = self.config.num_envs;
                bonus.add_advantages_env_major(&batch.obs, &batch.last_obs, n, 1.0, &mut batch.advantages)?;
            } else {
                bonus.add_advantages_segments(
                    &batch.obs,
                    &batch.segments,
                    &batch.last_obs,
                    1.0,
                    &mut batch.advantages,
                )?;
            }
        }
        if self.config.normalize_advantages && b > 1 {
            deeprl_core::returns::normalize_advantages(&mut batch.advantages, 1e-8)?;
        }
        Ok(())
    }

    /// Step 4: policy gradient steps on the pseudo-loss; returns (loss, entropy, grad norm) of the last.
    fn update_policy(&mut self) -> Result<(f64, f64, f64)> {
        let b = self.batch.len();
        let obs = self.policy.obs_tensor(&self.batch.obs, b)?;
        let actions = self.policy.actions_tensor(&self.batch.actions, b)?;
        let mut coefficients = self.batch.advantages.clone();
        let mut last = (0.0, 0.0, 0.0);
        for epoch in 0..self.config.policy_epochs {
            let dist = self.policy.distribution(&obs)?;
            let log_probs = nn("policy log-probability", deeprl_nn::Distribution::log_prob(&dist, &actions))?;
            if epoch > 0 {
                // Per-decision importance weights Π_{t'≤t} π_θ/π_old within each episode (eq. 26).
                let new: Vec<f32> = nn("reading log-probabilities", log_probs.to_vec1())?;
                per_decision_weights(
                    &new,
                    &self.batch.log_probs,
                    &self.batch.ends,
                    self.config.importance_weight_clip,
                    &mut coefficients,
                );
                coefficients.iter_mut().zip(&self.batch.advantages).for_each(|(c, a)| *c *= a);
            }
            let mut loss = pseudo_loss(&log_probs, &coefficients)?;
            let entropy =
                nn("policy entropy", nn("policy entropy", deeprl_nn::Distribution::entropy(&dist))?.mean_all())?;
            if self.config.entropy_coef != 0.0 {
                loss = nn("entropy bonus", (&entropy * self.config.entropy_coef).and_then(|bonus| &loss - bonus))?;
            }
            let loss_value = scalar(&loss, "policy loss", self.step)?;
            let entropy_value = scalar(&entropy, "policy entropy", self.step)?;
            let grads = nn("policy backward pass", loss.backward())?;
            let norm = self.policy_opt.step(&grads, self.config.max_grad_norm)?;
            last = (loss_value, entropy_value, norm);
        }
        self.act_snapshot = None;
        Ok(last)
    }

    /// Regression of V(s) on the rewards-to-go; returns the last loss.
    fn update_value(&mut self) -> Result<Option<f64>> {
        let Some(opt) = &mut self.value_opt else { return Ok(None) };
        let loss = opt.fit(
            &self.batch.obs,
            &self.batch.returns,
            self.config.value_steps,
            self.config.max_grad_norm,
            self.step,
        )?;
        nn("writing the value weights", opt.net.write_to_store(&self.store, "vf"))?;
        Ok(Some(loss))
    }
}

impl Reinforce {
    /// The networks a checkpoint holds: the policy and value (shared with the agent) and the
    /// exploration bonus's.
    fn checkpoint_store(&self) -> Result<ParamStore> {
        let mut store = self.store.clone();
        if let Some(bonus) = &self.bonus {
            bonus.insert_into(&mut store)?;
        }
        Ok(store)
    }
}

/// The value of a scalar tensor, or an error naming the quantity and step if it is not finite.
fn scalar(t: &Tensor, what: &str, step: u64) -> Result<f64> {
    let v: f32 = nn(what, t.to_dtype(deeprl_nn::candle_core::DType::F32).and_then(|t| t.to_scalar()))?;
    crate::harness::check_finite(what, f64::from(v), step)?;
    Ok(f64::from(v))
}

impl Agent for Reinforce {
    fn algo_name(&self) -> &'static str {
        NAME
    }

    fn act(&mut self, obs: &[f32], deterministic: bool) -> Result<Action> {
        if self.act_snapshot.is_none() {
            self.act_snapshot = Some(self.policy.snapshot(1)?);
        }
        match self.act_snapshot.as_mut() {
            Some(s) => s.act(obs, deterministic, &mut self.act_rng),
            None => self.policy.act(obs, deterministic, &mut self.act_rng),
        }
    }

    fn learn(&mut self, total_steps: u64, ctx: &mut TrainContext) -> Result<()> {
        while self.step < total_steps && !ctx.should_stop() {
            self.collect(Some(ctx))?;
            self.updates += 1;
            self.compute_advantages()?;
            let (policy_loss, entropy, grad_norm) = self.update_policy()?;
            let value_loss = self.update_value()?;
            let step = self.step;
            ctx.log(step, "train/policy_loss", policy_loss)?;
            ctx.log(step, "train/entropy", entropy)?;
            ctx.log(step, "train/grad_norm", grad_norm)?;
            if let Some(v) = value_loss {
                ctx.log(step, "train/value_loss", v)?;
            }
            if let Some(bonus) = &mut self.bonus {
                let (n, epochs) = (self.config.num_envs, self.config.intrinsic_epochs);
                if self.batch.segments.is_empty() {
                    bonus.fit_env_major(&self.batch.obs, n, epochs, step)?;
                } else {
                    // The critic's buffers keep the batch's own order.
                    bonus.fit(&self.batch.obs, epochs, step)?;
                }
                for (key, value) in bonus.metrics() {
                    ctx.log(step, key, value)?;
                }
            }
            ctx.log(step, "train/batch_steps", self.batch.len() as f64)?;
            if ctx.on_step(self, step)?.is_break() {
                break;
            }
        }
        Ok(())
    }

    /// Batches are whole episodes from environments reset with seeds drawn from the step, so
    /// the checkpoint alone continues the run exactly; the section marks that it was checked.
    fn save_resume_state(&self, out: &mut SnapshotWriter) -> Result<()> {
        out.section("Reinforce");
        match &self.bonus {
            Some(bonus) => bonus.save_snapshot(out),
            None => Ok(()),
        }
    }

    fn load_resume_state(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        input.section("Reinforce")?;
        match &mut self.bonus {
            Some(bonus) => bonus.load_snapshot(input),
            None => Ok(()),
        }
    }

    fn save(&self, dir: &Path) -> Result<()> {
        let state = TrainingState {
            seed: self.seed,
            step: self.step,
            updates: self.updates,
            act_rng_word_pos: self.act_rng.get_word_pos().to_string(),
            policy_adam_steps: self.policy_opt.adam.steps(),
            value_adam_steps: self.value_opt.as_ref().map(|o| o.adam.steps()),
            intrinsic_adam_steps: self.bonus.as_ref().map_or(0, OnPolicyBonus::adam_steps),
        };
        let mut meta = CheckpointMeta::new(NAME, &self.env_id, self.step, &config_to_toml(&self.config)?);
        meta.extra = serde_json::to_value(&state)
            .map_err(|e| HarnessError::InvalidArgument(format!("serialising the training state: {e}")))?;
        nn("saving the weights", save_checkpoint(dir, &self.checkpoint_store()?, &meta))?;
        save_optimizers(dir, (NAME, &self.env_id, self.step), &self.policy_opt, self.value_opt.as_ref())
    }
}
