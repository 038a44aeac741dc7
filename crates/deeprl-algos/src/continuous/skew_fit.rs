//! Skew-Fit (Pong et al., 2020; notes §19.2): learning to reach goals without any reward, with
//! goals proposed by a generative model of the states seen so far, skewed towards rare ones.
//!
//! 1. Propose a goal: `z_g ~ p(z)`, `x_g ~ p_θ(x | z_g)` from a VAE over visited states; each
//!    episode pursues the next proposed goal ([`GoalConditioned`]).
//! 2. Attempt to reach it: SAC learns `π(a | x, x_g)` on `r = −‖x' − x_g‖`; half of each
//!    replayed minibatch is relabelled with freshly proposed goals (rewards recomputed), so every
//!    transition teaches the policy about many goals.
//! 3. Update the goal model by *weighted* maximum likelihood (§19.2):
//!
//!    `(θ, φ) ← argmax E[w(x̄) log p_θ(x̄)]`, `w(x̄) = p_θ(x̄)^α`, `α ∈ [−1, 0)`,
//!
//!    done as sampling-importance resampling: `candidates` replayed states are scored with the
//!    current VAE's importance-sampled `log p_θ(x̄)` ([`Vae::log_likelihood`]), and the VAE's
//!    minibatches are drawn from them with probability `∝ w`. With `α < 0` rare states weigh
//!    more, so the goal distribution's entropy `H(p_θ)` rises towards the uniform over what is
//!    reachable; `α = 0` is plain maximum likelihood (RIG), whose goals stay where the data
//!    is dense.
//!
//! Logged: `train/goal_entropy` (the entropy of 1,000 proposed goals' cells on a 16-per-axis grid
//! of the observation box, nats), `train/state_entropy` (the same of the replayed states),
//! `train/vae_elbo`, `train/goal_reward` (the relabelled minibatch's mean reward). On the plain
//! environment (`deeprl eval`) the agent pursues `eval_goal`: on `PointMaze-v0` with its goal on,
//! the maze's own goal cell, so an evaluation return of 1 means the reward-free policy reached it.

use std::path::Path;
use std::sync::{Arc, Mutex};

use deeprl_core::seeding::{DeepRng, SeedSequence};
use deeprl_core::snapshot::{SnapshotReader, SnapshotWriter};
use deeprl_core::wrappers::{GoalConditioned, GoalPool, SharedGoalPool, goal_reward, lock_goal_pool};
use deeprl_core::{Action, Env, Space};
use deeprl_nn::{Vae, VaeConfig};
use rand::RngExt;

use crate::common::EnvFn;
use crate::common::checkpoint::{RngState, WeightSet};
use crate::continuous::sac::Sac;
use crate::continuous::skew_fit_config::SkewFitConfig;
use crate::harness::config::{AlgoConfig, config_to_toml};
use crate::harness::error::with_context as nn;
use crate::harness::{Agent, HarnessError, Result, TrainContext};
use crate::off_policy::collect::LossMeans;
use crate::off_policy::{self, OffPolicyAgent, OffPolicyCore};

/// Goals drawn to estimate the goal distribution's entropy.
const ENTROPY_SAMPLES: usize = 1000;

/// Grid cells per axis of the observation box for [`SkewFit::goal_entropy`].
pub const ENTROPY_BINS: usize = 16;

/// Skew-Fit's weights `w_i ∝ p(x_i)^α = exp(α log p(x_i))`, normalised to sum to 1 (§19.2).
pub fn skew_weights(log_p: &[f64], alpha: f64) -> Vec<f64> {
    let max = log_p.iter().map(|l| alpha * l).fold(f64::NEG_INFINITY, f64::max);
    let w: Vec<f64> = log_p.iter().map(|l| (alpha * l - max).exp()).collect();
    let total: f64 = w.iter().sum();
    w.into_iter().map(|v| v / total).collect()
}

/// A Skew-Fit agent: SAC on goal-conditioned observations and the skewed VAE goal proposer.
pub struct SkewFit {
    config: SkewFitConfig,
    config_toml: String,
    sac: Sac,
    vae: Vae,
    pool: SharedGoalPool,
    /// The state's width (the observation without the goal).
    state_dim: usize,
    /// The observation box, to clip proposed goals into.
    low: Vec<f32>,
    high: Vec<f32>,
    /// The VAE's noise, resampling and relabelling.
    rng: DeepRng,
    /// VAE rounds done (one per `vae_every` environment steps).
    vae_rounds: u64,
    /// The goal pursued on plain observations.
    goal: Vec<f32>,
}

impl std::fmt::Debug for SkewFit {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SkewFit").field("config", &self.config).field("vae_rounds", &self.vae_rounds).finish()
    }
}

impl SkewFit {
    /// A Skew-Fit agent on `env` (`Box` observations and actions), seeded by `seed`.
    pub fn new(config: SkewFitConfig, env: Box<dyn Env>, seed: u64) -> Result<Self> {
        config.validate().map_err(HarnessError::InvalidConfig)?;
        let config_toml = config_to_toml(&config)?;
        let Space::Box(b) = env.observation_space().clone() else {
            return Err(HarnessError::InvalidArgument(format!("skew_fit: {} needs Box observations", env.spec().id)));
        };
        let state_dim = b.dim();
        if config.eval_goal.len() != state_dim {
            return Err(HarnessError::InvalidConfig(format!(
                "eval_goal has {} values, {}'s observations {state_dim}",
                config.eval_goal.len(),
                env.spec().id
            )));
        }
        if b.low.iter().chain(&b.high).any(|v| !v.is_finite()) {
            return Err(HarnessError::InvalidArgument(format!(
                "skew_fit: {} has an unbounded observation box; goals are clipped into it",
                env.spec().id
            )));
        }
        let seeds = SeedSequence::new(seed);
        let pool: SharedGoalPool = Arc::new(Mutex::new(GoalPool::new(state_dim)));
        let wrapped = GoalConditioned::new(env, pool.clone())?;
        let sac = Sac::named("skew_fit", config.sac.clone(), Box::new(wrapped), seed)?;
        let vae_config = VaeConfig {
            learning_rate: config.vae_learning_rate,
            decoder: deeprl_nn::Decoder::GaussianPerDim,
            ..VaeConfig::new(state_dim, config.vae_latent, &config.vae_hidden)
        };
        let vae = nn("building the goal VAE", Vae::new(vae_config, &mut seeds.rng("vae-init")))?;
        Ok(Self {
            goal: config.eval_goal.clone(),
            config,
            config_toml,
            sac,
            vae,
            pool,
            state_dim,
            low: b.low.clone(),
            high: b.high.clone(),
            rng: seeds.rng("skew-fit"),
            vae_rounds: 0,
        })
    }

    /// [`SkewFit::new`] with the env from a factory (the registry's signature).
    pub fn from_factory(config: SkewFitConfig, env_fn: &EnvFn, seed: u64) -> Result<Self> {
        Self::new(config, env_fn()?, seed)
    }

    /// [`SkewFit::load`] with the env from a factory (the registry's signature).
    pub fn load_from_factory(dir: &Path, env_fn: &EnvFn) -> Result<Self> {
        Self::load(dir, env_fn()?)
    }

    /// Loads an agent saved by [`Agent::save`] from checkpoint folder `dir`, for `env`.
    pub fn load(dir: &Path, env: Box<dyn Env>) -> Result<Self> {
        let (config, seed) = off_policy::checkpoint_config::<SkewFitConfig>(dir, "skew_fit")?;
        let mut agent = Self::new(config, env, seed)?;
        let weights = agent.weight_set()?;
        let meta = crate::common::checkpoint::load_weights(dir, &weights, "skew_fit")?;
        agent.sac.restore_weights(&weights, &meta, dir)?;
        let extra = &meta.extra;
        let steps: [u64; 3] = crate::common::checkpoint::extra_field(extra, "vae_adam_steps")?;
        let (encoder, decoder, log_std) = agent.vae.params_mut();
        weights.load_net("vae_encoder", encoder)?;
        weights.load_net("vae_decoder", decoder)?;
        let saved = weights.load_vector("vae_log_std")?;
        if saved.len() != log_std.len() {
            return Err(HarnessError::InvalidArgument(format!(
                "{}: vae_log_std has {} values",
                dir.display(),
                saved.len()
            )));
        }
        *log_std = saved;
        let (a, b, c) = agent.vae.adams_mut();
        weights.load_adam("vae_encoder", a, steps[0])?;
        weights.load_adam("vae_decoder", b, steps[1])?;
        weights.load_adam("vae_log_std", c, steps[2])?;
        agent.rng = crate::common::checkpoint::extra_field::<RngState>(extra, "skew_fit_rng")?.restore()?;
        agent.vae_rounds = crate::common::checkpoint::extra_field(extra, "vae_rounds")?;
        let goals: Vec<f32> = crate::common::checkpoint::extra_field(extra, "goal_pool")?;
        lock_goal_pool(&agent.pool).replace(&goals)?;
        Ok(agent)
    }

    /// The config.
    pub fn config(&self) -> &SkewFitConfig {
        &self.config
    }

    /// Environment steps taken so far.
    pub fn steps(&self) -> u64 {
        self.sac.steps()
    }

    /// Pursues `goal` (the state's width) on plain observations from now on.
    pub fn set_goal(&mut self, goal: &[f32]) -> Result<()> {
        if goal.len() != self.state_dim || goal.iter().any(|v| !v.is_finite()) {
            return Err(HarnessError::InvalidArgument(format!("a goal needs {} finite values", self.state_dim)));
        }
        self.goal = goal.to_vec();
        Ok(())
    }

    /// `n` goals `x_g ~ p_θ(x)` from the VAE (`z ~ N(0, I)`, then the decoder's Gaussian:
    /// on a low-dimensional state its noise is part of the distribution), clipped into the
    /// observation box.
    pub fn propose_goals(&mut self, n: usize) -> Result<Vec<f32>> {
        let d = self.state_dim;
        let mut goals = vec![0.0; n * d];
        nn("sampling goals", self.vae.sample(&[], n, &mut self.rng, &mut goals))?;
        let noise = deeprl_nn::vae::normals(&mut self.rng, n * d);
        let log_std = self.vae.decoder_log_std();
        for (i, (g, e)) in goals.iter_mut().zip(noise).enumerate() {
            let sd = log_std[(i % d) % log_std.len()].exp();
            *g = (*g + sd * e).clamp(self.low[i % d], self.high[i % d]);
        }
        Ok(goals)
    }

    /// The entropy (nats) of the cells `points` fall in, on a grid of [`ENTROPY_BINS`] cells per
    /// axis of the observation box (at most `dim · ln 16`; the U maze's free floor is 72 cells).
    pub fn goal_entropy(&self, points: &[f32]) -> Result<f64> {
        let p: Vec<f64> = points.iter().map(|&v| f64::from(v)).collect();
        let (low, high): (Vec<f64>, Vec<f64>) =
            self.low.iter().zip(&self.high).map(|(&l, &h)| (f64::from(l), f64::from(h))).unzip();
        crate::exploration::information::grid_entropy(&p, self.state_dim, &low, &high, ENTROPY_BINS)
            .map_err(|e| HarnessError::algorithm("the goal entropy", e))
    }

    /// One round of §19.2's step 4: score `candidates` replayed states by `log p_θ`, fit the VAE
    /// on minibatches resampled with weights `p_θ^α`, and refill the goal pool.
    fn fit_goal_model(&mut self, losses: &mut LossMeans) -> Result<()> {
        let c = &self.config;
        let (d, n, rows) = (self.state_dim, c.vae_candidates, c.vae_batch_size);
        let core = OffPolicyAgent::core(&mut self.sac);
        let width = core.obs_dim;
        let mut drawn = deeprl_core::buffers::Batch::new();
        core.buffer.sample_into(n, &mut self.rng, &mut drawn)?;
        let states: Vec<f32> = drawn.next_obs.chunks_exact(width).flat_map(|row| row[..d].iter().copied()).collect();
        let mut log_p = vec![0.0; n];
        nn("scoring states", self.vae.log_likelihood(&states, &[], n, c.iw_samples, &mut self.rng, &mut log_p))?;
        losses.add("train/state_entropy", self.goal_entropy(&states[..ENTROPY_SAMPLES.min(n) * d])?);
        let weights = skew_weights(&log_p, self.config.skew_alpha);
        let cumulative: Vec<f64> = weights
            .iter()
            .scan(0.0, |sum, w| {
                *sum += w;
                Some(*sum)
            })
            .collect();
        let mut batch = vec![0.0; rows * d];
        let mut elbo = 0.0;
        for _ in 0..c.vae_steps {
            for row in batch.chunks_exact_mut(d) {
                let u = self.rng.random::<f64>() * cumulative[n - 1];
                let i = cumulative.partition_point(|&s| s < u).min(n - 1);
                row.copy_from_slice(&states[i * d..(i + 1) * d]);
            }
            elbo += nn("the VAE step", self.vae.train_step(&batch, &[], rows, &mut self.rng))?.elbo;
        }
        let goals = self.propose_goals(self.config.goal_pool.max(ENTROPY_SAMPLES))?;
        losses.add("train/goal_entropy", self.goal_entropy(&goals[..ENTROPY_SAMPLES * d])?);
        losses.add("train/vae_elbo", elbo / self.config.vae_steps.max(1) as f64);
        let pool_goals = &goals[..self.config.goal_pool * d];
        lock_goal_pool(&self.pool).replace(pool_goals)?;
        self.vae_rounds += 1;
        Ok(())
    }

    /// Relabels `relabel_fraction` of the minibatch with goals from the pool and recomputes
    /// every reward as `−‖x' − x_g‖`; returns the mean reward.
    fn relabel(&mut self) -> Result<f64> {
        let d = self.state_dim;
        let fraction = self.config.relabel_fraction;
        // Read in place: the pool changes only in the training round, between gradient steps.
        let Self { pool, sac, rng, .. } = self;
        let guard = lock_goal_pool(pool);
        let pool = guard.goals();
        let batch = &mut OffPolicyAgent::core(sac).batch;
        let (mut total, n) = (0.0, batch.rewards.len());
        for i in 0..n {
            let (obs, next) =
                (&mut batch.obs[i * 2 * d..(i + 1) * 2 * d], &mut batch.next_obs[i * 2 * d..(i + 1) * 2 * d]);
            if !pool.is_empty() && rng.random::<f64>() < fraction {
                let k = rng.random_range(0..pool.len() / d);
                obs[d..].copy_from_slice(&pool[k * d..(k + 1) * d]);
                next[d..].copy_from_slice(&pool[k * d..(k + 1) * d]);
            }
            let reward = goal_reward(&next[..d], &next[d..]); // §19.2: reach x_g
            batch.rewards[i] = reward;
            total += f64::from(reward);
        }
        Ok(total / n.max(1) as f64)
    }

    fn weight_set(&self) -> Result<WeightSet> {
        let (a, b, c) = self.vae.adams();
        self.sac
            .weight_set()?
            .net("vae_encoder", self.vae.encoder())?
            .net("vae_decoder", self.vae.decoder())?
            .vector("vae_log_std", self.vae.decoder_log_std())?
            .adam("vae_encoder", a)?
            .adam("vae_decoder", b)?
            .adam("vae_log_std", c)
    }
}

impl OffPolicyAgent for SkewFit {
    fn core(&mut self) -> &mut OffPolicyCore {
        OffPolicyAgent::core(&mut self.sac)
    }

    fn explore(&mut self) -> Result<()> {
        self.sac.explore()
    }

    /// Refits the goal VAE and refills the pool every `vae_every` environment steps.
    fn on_training_round(&mut self) -> Result<()> {
        let step = OffPolicyAgent::core(&mut self.sac).step;
        if step / self.config.vae_every > self.vae_rounds {
            let mut losses = std::mem::take(&mut OffPolicyAgent::core(&mut self.sac).losses);
            let fitted = self.fit_goal_model(&mut losses);
            OffPolicyAgent::core(&mut self.sac).losses = losses;
            fitted?;
        }
        Ok(())
    }

    /// One SAC update on a replayed minibatch with relabelled goals and goal-reaching rewards.
    fn gradient_step(&mut self, losses: &mut LossMeans) -> Result<()> {
        OffPolicyAgent::core(&mut self.sac).sample(self.config.sac.batch_size)?;
        losses.add("train/goal_reward", self.relabel()?);
        self.sac.update_on_batch(0, losses)
    }
}

impl Agent for SkewFit {
    fn algo_name(&self) -> &'static str {
        "skew_fit"
    }

    /// On a goal-conditioned observation as it is; on a plain one towards the current goal.
    fn act(&mut self, obs: &[f32], deterministic: bool) -> Result<Action> {
        if obs.len() != self.state_dim {
            return self.sac.act(obs, deterministic);
        }
        let conditioned: Vec<f32> = obs.iter().chain(&self.goal).copied().collect();
        self.sac.act(&conditioned, deterministic)
    }

    fn learn(&mut self, total_steps: u64, ctx: &mut TrainContext) -> Result<()> {
        off_policy::learn(self, total_steps, ctx)
    }

    fn save(&self, dir: &Path) -> Result<()> {
        let mut own = self.sac.checkpoint_own();
        let (a, b, c) = self.vae.adams();
        own.insert("vae_adam_steps".into(), serde_json::json!([a.steps(), b.steps(), c.steps()]));
        own.insert("skew_fit_rng".into(), serde_json::json!(RngState::capture(&self.rng)));
        own.insert("vae_rounds".into(), self.vae_rounds.into());
        own.insert("goal_pool".into(), serde_json::json!(lock_goal_pool(&self.pool).goals()));
        self.sac.off_policy_core().save(dir, &self.weight_set()?, &self.config_toml, own)
    }

    fn save_resume_state(&self, out: &mut SnapshotWriter) -> Result<()> {
        self.sac.save_resume_state(out)
    }

    fn load_resume_state(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        self.sac.load_resume_state(input)
    }
}
