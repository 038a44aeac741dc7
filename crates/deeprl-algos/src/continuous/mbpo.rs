//! MBPO, model-based policy optimisation (Janner et al., 2019): the Dyna recipe of notes
//! §11.4 with SAC (§13.7) as the model-free learner. The update, after `learning_starts`
//! uniform steps, at every real step:
//!
//! 1. act with SAC's policy in the real environment; the transition enters `D_env`;
//! 2. every `model_train_freq` steps, fit the probabilistic ensemble to `D_env` (§10.3,
//!    [`ProbabilisticEnsemble`]) and branch `rollouts_per_step × model_train_freq` rollouts of
//!    `k` steps from states drawn from `D_env` (§11.4: "pick s from D, simulate the policy a
//!    few steps in the model"): `a ~ π(·|s)`, a uniformly drawn member's Gaussian gives
//!    `(s' − s, r)`, its termination head ends the branch; every model transition enters
//!    `D_model`, which keeps the last `model_retain_rounds` rounds;
//! 3. take `gradient_steps` SAC updates on minibatches drawn `real_ratio` from `D_env` and the
//!    rest from `D_model`.
//!
//! Short branches started from real states keep §10.1's compounding model error small (the
//! error of a k-step rollout grows with k, not with the episode length); `k` grows linearly
//! from `rollout_length_start` to `rollout_length_end` between real steps
//! `rollout_schedule_start` and `rollout_schedule_end`, as the model improves. The ensemble's
//! disagreement (the standard deviation of the members' mean predictions on the branch
//! starts) is logged as `train/model_disagreement` at every refit.

use std::path::Path;

use deeprl_core::buffers::{Batch, ReplayBuffer, TransitionBatch};
use deeprl_core::seeding::{DeepRng, SeedSequence};
use deeprl_core::snapshot::{SnapshotReader, SnapshotWriter};
use deeprl_core::{Action, Env};
use deeprl_nn::Activation;
use deeprl_nn::fast::Workspace;
use rand::RngExt;

use crate::common::EnvFn;
use crate::common::checkpoint::{RngState, WeightSet};
use crate::continuous::mbpo_config::MbpoConfig;
use crate::continuous::sac::{Sac, squashed_gaussian_sample};
use crate::harness::config::config_to_toml;
use crate::harness::{Agent, HarnessError, Result, TrainContext};
use crate::nets::critic;
use crate::nets::ensemble::{EnsembleSettings, ModelData, ProbabilisticEnsemble};
use crate::off_policy::collect::LossMeans;
use crate::off_policy::{self, OffPolicyAgent, OffPolicyCore};

/// Rows per model and policy pass of a rollout (bounds the workspaces' memory).
const CHUNK: usize = 2048;

/// An MBPO agent: SAC, its learned model and the model's replay buffer.
pub struct Mbpo {
    config: MbpoConfig,
    config_toml: String,
    sac: Sac,
    ensemble: ProbabilisticEnsemble,
    /// `D_env` as the model fits it (refilled from the real buffer at every fit).
    data: ModelData,
    /// `D_model`: the branched rollouts.
    model_buffer: ReplayBuffer,
    /// Branch starts, member choices and the model's and policy's noise.
    model_rng: DeepRng,
    /// The real step of the last refit (0: never fitted).
    fitted_at: u64,
    rollout: RolloutScratch,
    /// The real rows of a mixed minibatch.
    real_batch: Batch,
}

/// Buffers of one rollout chunk.
#[derive(Default)]
struct RolloutScratch {
    starts: Batch,
    obs: Vec<f32>,
    actions: Vec<f32>,
    eps: Vec<f32>,
    stds: Vec<f32>,
    log_probs: Vec<f32>,
    inputs: Vec<f32>,
    member_inputs: Vec<f32>,
    mean: Vec<f32>,
    std: Vec<f32>,
    p_done: Vec<f32>,
    noise: Vec<f32>,
    rewards: Vec<f32>,
    next_obs: Vec<f32>,
    terminated: Vec<bool>,
    truncated: Vec<bool>,
    members: Vec<usize>,
    rows_of_member: Vec<usize>,
    /// The policy's workspace for a chunk of rows.
    actor_ws: Option<Workspace>,
}

impl Mbpo {
    /// An MBPO agent for `env` (`Box` observations, a bounded `Box` action space), seeded by `seed`.
    pub fn new(config: MbpoConfig, env: Box<dyn Env>, seed: u64) -> Result<Self> {
        use crate::harness::config::AlgoConfig;
        config.validate().map_err(HarnessError::InvalidConfig)?;
        let config_toml = config_to_toml(&config)?;
        let sac = Sac::named("mbpo", config.sac_config(), env, seed)?;
        let (obs_dim, act_dim) = (sac.off_policy_core().obs_dim, sac.off_policy_core().act_dim);
        let seeds = SeedSequence::new(seed);
        let settings = EnsembleSettings {
            members: config.ensemble_size,
            hidden_sizes: config.model_hidden.clone(),
            activation: Activation::Relu,
            learning_rate: config.model_learning_rate,
            weight_decay: config.model_weight_decay,
            batch_size: config.model_batch_size,
            max_logvar: config.max_logvar,
            min_logvar: config.min_logvar,
        };
        let ensemble = ProbabilisticEnsemble::new(settings, obs_dim, act_dim, &mut seeds.rng("model-init"))?;
        let model_buffer = ReplayBuffer::new(config.model_buffer_capacity(), obs_dim, act_dim)?;
        Ok(Self {
            data: ModelData::new(obs_dim, act_dim),
            model_rng: seeds.rng("model"),
            fitted_at: 0,
            rollout: RolloutScratch::default(),
            real_batch: Batch::new(),
            model_buffer,
            ensemble,
            sac,
            config_toml,
            config,
        })
    }

    /// [`Mbpo::new`] with the env from a factory (the registry's signature).
    pub fn from_factory(config: MbpoConfig, env_fn: &EnvFn, seed: u64) -> Result<Self> {
        Self::new(config, env_fn()?, seed)
    }

    /// [`Mbpo::load`] with the env from a factory (the registry's signature).
    pub fn load_from_factory(dir: &Path, env_fn: &EnvFn) -> Result<Self> {
        Self::load(dir, env_fn()?)
    }

    /// The config.
    pub fn config(&self) -> &MbpoConfig {
        &self.config
    }

    /// Real environment steps taken so far.
    pub fn steps(&self) -> u64 {
        self.sac.steps()
    }

    /// SAC updates so far.
    pub fn updates(&self) -> u64 {
        self.sac.updates()
    }

    /// The policy network's parameters.
    pub fn actor_params(&self) -> &[f32] {
        self.sac.actor().params()
    }

    /// The learned model.
    pub fn ensemble(&self) -> &ProbabilisticEnsemble {
        &self.ensemble
    }

    /// Model transitions held in `D_model`.
    pub fn model_transitions(&self) -> usize {
        self.model_buffer.len()
    }

    /// The branch length `k` at real step `step` (the linear schedule of the module docs).
    pub fn rollout_length(&self, step: u64) -> usize {
        let c = &self.config;
        let (start, end) = (c.rollout_schedule_start, c.rollout_schedule_end);
        let frac = match end.checked_sub(start) {
            Some(span) if span > 0 => (step.saturating_sub(start) as f64 / span as f64).min(1.0),
            _ => f64::from(u8::from(step > start)),
        };
        let (k0, k1) = (c.rollout_length_start as f64, c.rollout_length_end as f64);
        (k0 + frac * (k1 - k0)).round().max(1.0) as usize
    }

    /// Loads an agent saved by [`Agent::save`] from checkpoint folder `dir`, for `env`.
    pub fn load(dir: &Path, env: Box<dyn Env>) -> Result<Self> {
        let (config, seed) = off_policy::checkpoint_config::<MbpoConfig>(dir, "mbpo")?;
        let mut agent = Self::new(config, env, seed)?;
        let weights = agent.weight_set()?;
        let meta = crate::common::checkpoint::load_weights(dir, &weights, "mbpo")?;
        agent.sac.restore_weights(&weights, &meta, dir)?;
        let extra = &meta.extra;
        agent.ensemble.load_from(&weights, crate::common::checkpoint::extra_field(extra, "model_adam_steps")?)?;
        agent.ensemble.set_terminations_seen(crate::common::checkpoint::extra_field(extra, "terminations_seen")?);
        agent.fitted_at = crate::common::checkpoint::extra_field(extra, "fitted_at")?;
        agent.model_rng = crate::common::checkpoint::extra_field::<RngState>(extra, "model_rng")?.restore()?;
        Ok(agent)
    }

    fn weight_set(&self) -> Result<WeightSet> {
        self.ensemble.save_into(self.sac.weight_set()?)
    }

    /// Refits the model and branches new rollouts into `D_model` when a round is due (or when
    /// `D_model` is empty, as after loading a checkpoint without its resume state).
    fn refresh_model(&mut self) -> Result<()> {
        let step = self.sac.off_policy_core().step;
        let due = self.fitted_at == 0 || step - self.fitted_at >= self.config.model_train_freq;
        if !due && !self.model_buffer.is_empty() {
            return Ok(());
        }
        self.data.fill_from_replay(&self.sac.off_policy_core().buffer)?;
        let report = self.ensemble.fit(&self.data, self.config.model_epochs, &mut self.model_rng, step)?;
        self.fitted_at = step;
        let k = self.rollout_length(step);
        let starts = self.config.rollouts_per_step * self.config.model_train_freq as usize;
        let disagreement = self.branch_rollouts(starts, k)?;
        let losses = &mut OffPolicyAgent::core(&mut self.sac).losses;
        losses.add("train/model_nll", report.nll);
        losses.add("train/model_mse", report.mse);
        losses.add("train/model_disagreement", disagreement);
        losses.add("train/rollout_length", k as f64);
        Ok(())
    }

    /// Branches `starts` rollouts of `k` steps from real states into `D_model` (module docs,
    /// step 2); returns the ensemble's disagreement on the first chunk of starts.
    fn branch_rollouts(&mut self, starts: usize, k: usize) -> Result<f64> {
        let mut disagreement = None;
        let mut left = starts;
        while left > 0 {
            let rows = left.min(CHUNK);
            left -= rows;
            let Self { sac, model_rng, rollout: r, .. } = self;
            sac.off_policy_core().buffer.sample_into(rows, model_rng, &mut r.starts)?;
            r.obs.clone_from(&r.starts.obs);
            for _ in 0..k {
                if self.rollout.obs.is_empty() {
                    break;
                }
                self.model_step()?;
                if disagreement.is_none() {
                    disagreement = Some(self.disagreement()?);
                }
                // The branch continues from the next states that did not terminate.
                let r = &mut self.rollout;
                let d = self.ensemble.obs_dim();
                let mut kept = 0;
                for i in 0..r.terminated.len() {
                    if !r.terminated[i] {
                        let (src, dst) = (i * d, kept * d);
                        r.next_obs.copy_within(src..src + d, dst);
                        kept += 1;
                    }
                }
                r.obs.clear();
                r.obs.extend_from_slice(&r.next_obs[..kept * d]);
            }
        }
        Ok(disagreement.unwrap_or(0.0))
    }

    /// One model step of every row of `rollout.obs`: the policy's sampled actions, a random
    /// member's sampled `(s' − s, r)` and termination; the transitions go into `D_model`.
    fn model_step(&mut self) -> Result<()> {
        let Self { sac, ensemble, model_rng, rollout: r, model_buffer, .. } = self;
        let (d, m) = (ensemble.obs_dim(), ensemble.act_dim());
        let rows = r.obs.len() / d;
        // a ~ π(·|s): the tanh-Gaussian policy's sample, in the unit box the buffers store.
        let actor = sac.actor();
        if r.actor_ws.as_ref().is_none_or(|ws| ws.max_batch() < rows) {
            r.actor_ws = Some(critic::workspace(actor, CHUNK.max(rows), "actor")?);
        }
        let ws =
            r.actor_ws.as_mut().ok_or_else(|| HarnessError::InvalidArgument("mbpo: no rollout workspace".into()))?;
        let out = critic::forward(actor, &r.obs, rows, ws, "actor")?;
        for v in [&mut r.eps, &mut r.actions, &mut r.stds] {
            v.resize(rows * m, 0.0);
        }
        r.log_probs.resize(rows, 0.0);
        critic::fill_standard_normal(model_rng, &mut r.eps);
        squashed_gaussian_sample(out, &r.eps, m, &mut r.actions, &mut r.stds, &mut r.log_probs);
        r.inputs.clear();
        for (s, a) in r.obs.chunks_exact(d).zip(r.actions.chunks_exact(m)) {
            r.inputs.extend_from_slice(s);
            r.inputs.extend_from_slice(a);
        }
        // Each row's member, drawn uniformly (MBPO's random model per transition).
        r.members.clear();
        r.members.extend((0..rows).map(|_| model_rng.random_range(0..ensemble.len())));
        r.next_obs.resize(rows * d, 0.0);
        r.rewards.resize(rows, 0.0);
        r.terminated.resize(rows, false);
        r.truncated.clear();
        r.truncated.resize(rows, false);
        for member in 0..ensemble.len() {
            r.rows_of_member.clear();
            r.rows_of_member.extend((0..rows).filter(|&i| r.members[i] == member));
            let n = r.rows_of_member.len();
            if n == 0 {
                continue;
            }
            r.member_inputs.clear();
            for &i in &r.rows_of_member {
                r.member_inputs.extend_from_slice(&r.inputs[i * (d + m)..(i + 1) * (d + m)]);
            }
            r.mean.resize(n * (d + 1), 0.0);
            r.std.resize(n * (d + 1), 0.0);
            r.p_done.resize(n, 0.0);
            r.noise.resize(n * (d + 1), 0.0);
            ensemble.predict(member, &r.member_inputs, n, &mut r.mean, &mut r.std, &mut r.p_done)?;
            critic::fill_standard_normal(model_rng, &mut r.noise);
            for (j, &i) in r.rows_of_member.iter().enumerate() {
                let span = j * (d + 1)..(j + 1) * (d + 1);
                let (mu, sd, eps) = (&r.mean[span.clone()], &r.std[span.clone()], &r.noise[span]);
                for c in 0..d {
                    r.next_obs[i * d + c] = r.obs[i * d + c] + mu[c] + sd[c] * eps[c];
                }
                r.rewards[i] = mu[d] + sd[d] * eps[d];
                r.terminated[i] = r.p_done[j] > 0.5;
            }
        }
        model_buffer.add_batch(&TransitionBatch {
            obs: &r.obs,
            actions: &r.actions,
            rewards: &r.rewards,
            next_obs: &r.next_obs,
            terminated: &r.terminated,
            truncated: &r.truncated,
        })?;
        Ok(())
    }

    /// Mean over the rows of `rollout.inputs` (at most [`CHUNK`]) and the predicted values of
    /// the standard deviation across members of their mean predictions (raw units).
    fn disagreement(&mut self) -> Result<f64> {
        let Self { ensemble, rollout: r, .. } = self;
        let (d, m) = (ensemble.obs_dim(), ensemble.act_dim());
        let rows = r.inputs.len() / (d + m);
        let members = ensemble.len();
        let width = d + 1;
        let mut sum = vec![0.0f64; rows * width];
        let mut sum_sq = vec![0.0f64; rows * width];
        r.mean.resize(rows * width, 0.0);
        r.std.resize(rows * width, 0.0);
        r.p_done.resize(rows, 0.0);
        for member in 0..members {
            ensemble.predict(member, &r.inputs, rows, &mut r.mean, &mut r.std, &mut r.p_done)?;
            for ((s, q), &v) in sum.iter_mut().zip(&mut sum_sq).zip(&r.mean) {
                *s += f64::from(v);
                *q += f64::from(v) * f64::from(v);
            }
        }
        let k = members as f64;
        let total: f64 = sum.iter().zip(&sum_sq).map(|(&s, &q)| (q / k - (s / k).powi(2)).max(0.0).sqrt()).sum();
        Ok(total / (rows * width).max(1) as f64)
    }
}

impl OffPolicyAgent for Mbpo {
    fn core(&mut self) -> &mut OffPolicyCore {
        OffPolicyAgent::core(&mut self.sac)
    }

    fn explore(&mut self) -> Result<()> {
        self.sac.explore()
    }

    fn on_training_round(&mut self) -> Result<()> {
        self.refresh_model()
    }

    /// One SAC update on `real_ratio` real and `1 − real_ratio` model transitions.
    fn gradient_step(&mut self, losses: &mut LossMeans) -> Result<()> {
        let b = self.config.batch_size;
        let n_real = ((b as f64 * self.config.real_ratio).round() as usize).min(b);
        let Self { sac, model_buffer, real_batch, .. } = self;
        let core = OffPolicyAgent::core(sac);
        if n_real < b {
            model_buffer.sample_into(b - n_real, &mut core.update_rng, &mut core.batch)?;
            if n_real > 0 {
                core.buffer.sample_into(n_real, &mut core.update_rng, real_batch)?;
                core.batch.extend_from(real_batch);
            }
        } else {
            core.buffer.sample_into(b, &mut core.update_rng, &mut core.batch)?;
        }
        sac.update_on_batch(0, losses)
    }
}

impl Agent for Mbpo {
    fn algo_name(&self) -> &'static str {
        "mbpo"
    }

    fn act(&mut self, obs: &[f32], deterministic: bool) -> Result<Action> {
        self.sac.act(obs, deterministic)
    }

    fn learn(&mut self, total_steps: u64, ctx: &mut TrainContext) -> Result<()> {
        off_policy::learn(self, total_steps, ctx)
    }

    fn save(&self, dir: &Path) -> Result<()> {
        let mut own = self.sac.checkpoint_own();
        own.insert("model_adam_steps".into(), self.ensemble.adam_steps().into());
        own.insert("terminations_seen".into(), self.ensemble.terminations_seen().into());
        own.insert("fitted_at".into(), self.fitted_at.into());
        own.insert("model_rng".into(), serde_json::json!(RngState::capture(&self.model_rng)));
        self.sac.off_policy_core().save(dir, &self.weight_set()?, &self.config_toml, own)
    }

    fn save_resume_state(&self, out: &mut SnapshotWriter) -> Result<()> {
        self.sac.save_resume_state(out)?;
        self.model_buffer.save_snapshot(out);
        Ok(())
    }

    fn load_resume_state(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        self.sac.load_resume_state(input)?;
        // The model's data need no restoring: every refit refills them from the real buffer.
        Ok(self.model_buffer.load_snapshot(input)?)
    }
}
