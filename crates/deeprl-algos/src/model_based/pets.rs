//! PETS: model-based RL with a probabilistic ensemble and MPC (notes §10.2–10.3; Chua et al.,
//! 2018, "Deep RL in a handful of trials using probabilistic dynamics models").
//!
//! The notes' "model-based RL version 1.5" with model uncertainty:
//!
//! 1. run a random policy for `initial_random_steps` to collect `D = {(s, a, r, s')}`;
//! 2. fit the dynamics-and-reward model to `D` (§10.1: `min_f Σ ‖f(s, a) − s'‖²`, here its
//!    Gaussian likelihood form, one fit per ensemble member, [`ProbabilisticEnsemble`]);
//! 3. at every step plan an action sequence through the model with the cross-entropy method
//!    (§9.3), scoring each candidate by the mean return of `particles` sampled trajectories,
//!    each under one ensemble member (§10.3, "sample θ, then s_{t+1} ∼ p(s_{t+1}|s_t, a_t, θ)");
//! 4. execute only the first action, append the transition to `D` (§10.2.2, MPC);
//! 5. refit the model every `train_freq` steps (steps 2–4 repeat).
//!
//! The same agent walks §10.1's ladder: `refit = false` with `replan_every = horizon` is
//! version 0.5 (fit once on random data, execute plans open loop), `refit = true` with
//! `replan_every = horizon` version 1.0 (iterate: plan, execute open loop, aggregate, refit),
//! `replan_every = 1` version 1.5 (MPC), and with an ensemble and sampled particles it is PETS.
//! `deeprl bench model-based` runs them side by side.
//!
//! The reward and termination are learned with the dynamics (the model predicts `[s' − s, r]`
//! and the probability that the step ends the episode), so any environment with `Box`
//! observations and bounded `Box` actions can be used, survival bonuses included (a plan that
//! falls over stops earning). Acting needs no separate policy: `act` plans with MPC
//! (deterministic or not: the plan is the CEM mean).

use deeprl_core::snapshot::{SnapshotReader, SnapshotWriter};
use std::path::Path;

use deeprl_core::seeding::{DeepRng, SeedSequence};
use deeprl_core::{Action, Env, Space};
use deeprl_nn::Activation;
use rand::RngExt;
use serde::{Deserialize, Serialize};

use super::particles::ParticleModel;
use crate::common::EnvFn;
use crate::common::checkpoint::{RngState, WeightSet};
use crate::common::checkpoint::{load_single_env, save_single_env};
use crate::harness::config::{AlgoConfig, config_to_toml};
use crate::harness::{Agent, HarnessError, Result, TrainContext};
use crate::nets::ensemble::{EnsembleSettings, ModelData, ProbabilisticEnsemble};
use crate::off_policy::collect::LossMeans;
use crate::planning::{Cem, CemOptions, Mpc};

/// PETS hyperparameters; the defaults learn Pendulum-v1 in ten episodes (2,000 steps: −192 /
/// −161 / −205 on seeds 0–2, 20 evaluation episodes each; BENCHMARKS.md).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PetsConfig {
    /// Step budget when the command line gives none.
    pub total_steps: u64,
    /// Steps of uniform random actions before the first model fit.
    pub initial_random_steps: u64,
    /// Environment steps between model fits.
    pub train_freq: u64,
    /// Passes over the data per fit (in mini-batches drawn with replacement).
    pub model_epochs: usize,
    /// Mini-batch size of the model fit.
    pub batch_size: usize,
    /// Adam learning rate of the model.
    pub learning_rate: f64,
    /// L2 weight penalty of the model.
    pub weight_decay: f64,
    /// Ensemble members.
    pub ensemble_size: usize,
    /// Hidden widths of each member.
    pub hidden_sizes: Vec<usize>,
    /// Hidden activation of each member.
    pub activation: Activation,
    /// Bounds of the predicted log-variance (standardised units).
    pub max_logvar: f32,
    /// See `max_logvar`.
    pub min_logvar: f32,
    /// Sampled trajectories per candidate plan (a multiple of `ensemble_size`).
    pub particles: usize,
    /// Sample each next state from the member's Gaussian (false: propagate its mean).
    pub sample_next_states: bool,
    /// Planning horizon.
    pub horizon: usize,
    /// CEM candidates per iteration.
    pub population: usize,
    /// Fraction of the candidates kept as elites.
    pub elite_fraction: f64,
    /// CEM iterations per step.
    pub cem_iterations: usize,
    /// Weight of the elites' fit in CEM's mean/std update (the rest keeps the old value).
    pub cem_smoothing: f64,
    /// CEM's initial standard deviation, as a fraction of each action's half range.
    pub cem_initial_std: f64,
    /// Steps between re-plans: 1 is MPC (§10.2.2, version 1.5); `horizon` executes each plan
    /// open loop (§10.1's versions 0.5 and 1.0).
    pub replan_every: usize,
    /// Refit the model every `train_freq` steps on all data so far (version 1.0 onwards);
    /// false fits once, on the random data only (version 0.5).
    pub refit: bool,
    /// Model layers the fits leave as they are (`["model0.0"]`, or a whole member `"model1"`),
    /// for fine-tuning a transferred ensemble (`--init-from`, notes §15.1).
    pub frozen_layers: Vec<String>,
}

impl Default for PetsConfig {
    fn default() -> Self {
        Self {
            total_steps: 3_000,
            initial_random_steps: 200,
            train_freq: 200,
            model_epochs: 5,
            batch_size: 64,
            learning_rate: 1e-3,
            weight_decay: 5e-5,
            ensemble_size: 5,
            hidden_sizes: vec![64, 64],
            activation: Activation::Relu,
            max_logvar: 0.5,
            min_logvar: -10.0,
            particles: 5,
            sample_next_states: true,
            horizon: 25,
            population: 100,
            elite_fraction: 0.1,
            cem_iterations: 5,
            cem_smoothing: 0.9,
            cem_initial_std: 0.5,
            replan_every: 1,
            refit: true,
            frozen_layers: Vec::new(),
        }
    }
}

impl AlgoConfig for PetsConfig {
    fn validate(&self) -> std::result::Result<(), String> {
        for (name, v) in [
            ("train_freq", self.train_freq as usize),
            ("model_epochs", self.model_epochs),
            ("batch_size", self.batch_size),
            ("ensemble_size", self.ensemble_size),
            ("particles", self.particles),
            ("horizon", self.horizon),
            ("population", self.population),
            ("cem_iterations", self.cem_iterations),
        ] {
            if v == 0 {
                return Err(format!("{name} must be at least 1"));
            }
        }
        if !self.particles.is_multiple_of(self.ensemble_size) {
            return Err(format!(
                "particles ({}) must be a multiple of ensemble_size ({}): each member carries the same number",
                self.particles, self.ensemble_size
            ));
        }
        if !(self.learning_rate.is_finite() && self.learning_rate > 0.0) {
            return Err(format!("learning_rate must be finite and > 0, got {}", self.learning_rate));
        }
        if !(self.weight_decay.is_finite() && self.weight_decay >= 0.0) {
            return Err(format!("weight_decay must be finite and >= 0, got {}", self.weight_decay));
        }
        if !(self.min_logvar.is_finite() && self.max_logvar.is_finite() && self.min_logvar < self.max_logvar) {
            return Err(format!("need min_logvar < max_logvar, got {} and {}", self.min_logvar, self.max_logvar));
        }
        for (name, v) in [("elite_fraction", self.elite_fraction), ("cem_smoothing", self.cem_smoothing)] {
            if !(v > 0.0 && v <= 1.0) {
                return Err(format!("{name} must lie in (0, 1], got {v}"));
            }
        }
        if !(self.cem_initial_std.is_finite() && self.cem_initial_std > 0.0) {
            return Err(format!("cem_initial_std must be finite and > 0, got {}", self.cem_initial_std));
        }
        if self.hidden_sizes.contains(&0) {
            return Err(format!("hidden_sizes must be positive, got {:?}", self.hidden_sizes));
        }
        if self.replan_every == 0 || self.replan_every > self.horizon {
            return Err(format!("replan_every must lie in 1..=horizon ({}), got {}", self.horizon, self.replan_every));
        }
        Ok(())
    }
}

impl PetsConfig {
    fn ensemble_settings(&self) -> EnsembleSettings {
        EnsembleSettings {
            members: self.ensemble_size,
            hidden_sizes: self.hidden_sizes.clone(),
            activation: self.activation,
            learning_rate: self.learning_rate,
            weight_decay: self.weight_decay,
            batch_size: self.batch_size,
            max_logvar: self.max_logvar,
            min_logvar: self.min_logvar,
        }
    }

    fn planner(&self, action_space: &Space, seed: u64) -> Result<Mpc<Cem>> {
        let options = CemOptions {
            horizon: self.horizon,
            population: self.population,
            elite_fraction: self.elite_fraction,
            iterations: self.cem_iterations,
            smoothing: self.cem_smoothing,
            initial_std: self.cem_initial_std,
            min_std: 0.0,
            seed,
        };
        Mpc::new(Cem::new(action_space, options).map_err(HarnessError::from)?)
            .with_replan_every(self.replan_every)
            .map_err(HarnessError::from)
    }
}

/// A PETS agent on one environment with `Box` observations and bounded `Box` actions.
pub struct Pets {
    config: PetsConfig,
    config_toml: String,
    env: Box<dyn Env>,
    env_id: String,
    action_space: Space,
    obs_dim: usize,
    act_dim: usize,
    ensemble: ProbabilisticEnsemble,
    data: ModelData,
    /// Plans the training episodes.
    train_planner: Mpc<Cem>,
    /// Plans for `act` (evaluation), so evaluating never disturbs training's warm start.
    act_planner: Mpc<Cem>,
    /// Random warm-up actions.
    explore_rng: DeepRng,
    /// Mini-batches of the model fit.
    fit_rng: DeepRng,
    /// Next-state samples while training.
    model_rng: DeepRng,
    /// Next-state samples in `act`.
    act_model_rng: DeepRng,
    seed: u64,
    step: u64,
    fits: u64,
    since_fit: u64,
    needs_reset: bool,
    next_reset_seed: Option<u64>,
    obs: Vec<f32>,
    next_obs: Vec<f32>,
    action: Vec<f32>,
    episode_return: f64,
    episode_length: usize,
    /// The planner's predicted returns since the last fit (logged with it).
    means: LossMeans,
}

impl std::fmt::Debug for Pets {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Pets").field("env_id", &self.env_id).field("step", &self.step).finish_non_exhaustive()
    }
}

impl Pets {
    /// A fresh agent on `env`, all randomness derived from `seed`.
    pub fn new(config: PetsConfig, env: Box<dyn Env>, seed: u64) -> Result<Self> {
        config.validate().map_err(HarnessError::InvalidConfig)?;
        let config_toml = config_to_toml(&config)?;
        let env_id = env.spec().id.clone();
        let action_space = env.action_space().clone();
        match &action_space {
            Space::Box(b) if b.is_bounded() => {}
            other => {
                return Err(HarnessError::InvalidArgument(format!(
                    "pets plans over bounded Box actions; {env_id} has {other}"
                )));
            }
        }
        if env.observation_space().as_box().is_none() {
            return Err(HarnessError::InvalidArgument(format!(
                "pets needs a Box observation space; {env_id} has {}",
                env.observation_space()
            )));
        }
        let obs_dim = env.observation_space().flat_dim();
        let act_dim = action_space.flat_dim();
        let seeds = SeedSequence::new(seed);
        let mut ensemble =
            ProbabilisticEnsemble::new(config.ensemble_settings(), obs_dim, act_dim, &mut seeds.rng("model-init"))?;
        ensemble.freeze(&config.frozen_layers)?;
        Ok(Self {
            train_planner: config.planner(&action_space, seeds.component_seed("train-planner"))?,
            act_planner: config.planner(&action_space, seeds.component_seed("act-planner"))?,
            ensemble,
            data: ModelData::new(obs_dim, act_dim),
            explore_rng: seeds.rng("exploration"),
            fit_rng: seeds.rng("model-fit"),
            model_rng: seeds.rng("model-samples"),
            act_model_rng: seeds.rng("act-model-samples"),
            next_reset_seed: Some(seeds.env_seed(0)),
            env,
            env_id,
            action_space,
            obs_dim,
            act_dim,
            seed,
            step: 0,
            fits: 0,
            since_fit: 0,
            needs_reset: true,
            obs: vec![0.0; obs_dim],
            next_obs: vec![0.0; obs_dim],
            action: vec![0.0; act_dim],
            episode_return: 0.0,
            episode_length: 0,
            means: LossMeans::default(),
            config,
            config_toml,
        })
    }

    /// [`Pets::new`] on an environment made by `env_fn` (the registry's form).
    pub fn from_factory(config: PetsConfig, env_fn: &EnvFn, seed: u64) -> Result<Self> {
        Self::new(config, env_fn()?, seed)
    }

    /// [`Pets::load`] on an environment made by `env_fn` (the registry's form).
    pub fn load_from_factory(dir: &Path, env_fn: &EnvFn) -> Result<Self> {
        Self::load(dir, env_fn()?)
    }

    /// The config.
    pub fn config(&self) -> &PetsConfig {
        &self.config
    }

    /// Environment steps taken so far.
    pub fn steps(&self) -> u64 {
        self.step
    }

    /// Model fits so far.
    pub fn fits(&self) -> u64 {
        self.fits
    }

    /// The transitions collected so far.
    pub fn data(&self) -> &ModelData {
        &self.data
    }

    /// The learned model.
    pub fn ensemble_mut(&mut self) -> &mut ProbabilisticEnsemble {
        &mut self.ensemble
    }

    fn check_obs(&self, obs: &[f32]) -> Result<()> {
        if obs.len() != self.obs_dim {
            return Err(HarnessError::InvalidArgument(format!(
                "pets: observation of {} values, the agent expects {} ({})",
                obs.len(),
                self.obs_dim,
                self.env_id
            )));
        }
        Ok(())
    }

    /// The MPC action for `obs`: the first action of the CEM plan through the model.
    fn plan(
        planner: &mut Mpc<Cem>,
        ensemble: &mut ProbabilisticEnsemble,
        action_space: &Space,
        config: &PetsConfig,
        rng: &mut DeepRng,
        obs: &[f32],
        out: &mut [f32],
    ) -> Result<()> {
        let rng = if config.sample_next_states { Some(rng) } else { None };
        let mut model = ParticleModel::new(ensemble, action_space, config.particles, rng)?;
        let start = model.start_state(obs);
        let first = planner.act(&mut model, &start).map_err(HarnessError::from)?;
        for (o, &v) in out.iter_mut().zip(first) {
            *o = v as f32;
        }
        Ok(())
    }

    /// Loads an agent saved by [`Agent::save`] in `dir`, to act or to resume training on `env`.
    pub fn load(dir: &Path, env: Box<dyn Env>) -> Result<Self> {
        let (meta, config): (_, PetsConfig) =
            crate::common::checkpoint::read_meta_and_config(dir, "pets", env.as_ref())?;
        let seed = crate::common::checkpoint::extra_field(&meta.extra, "seed")?;
        let mut agent = Self::new(config, env, seed)?;
        let data_len: usize = crate::common::checkpoint::extra_field(&meta.extra, "data_len")?;
        let mut weights = agent.ensemble.save_into(WeightSet::new())?;
        if data_len > 0 {
            // The loader fills tensors of the saved shapes: lay out zeros of the saved length.
            weights = agent.data.layout_into(weights, "data", data_len)?;
        }
        let meta = crate::common::checkpoint::load_weights(dir, &weights, "pets")?;
        let extra = &meta.extra;
        agent.ensemble.load_from(&weights, crate::common::checkpoint::extra_field(extra, "adam_steps")?)?;
        if data_len > 0 {
            agent.data.load_from(&weights, "data")?;
        }
        agent.ensemble.set_terminations_seen(agent.data.any_terminated());
        agent.step = meta.step;
        agent.fits = crate::common::checkpoint::extra_field(extra, "fits")?;
        agent.since_fit = crate::common::checkpoint::extra_field(extra, "since_fit")?;
        agent.explore_rng = crate::common::checkpoint::extra_field::<RngState>(extra, "explore_rng")?.restore()?;
        agent.fit_rng = crate::common::checkpoint::extra_field::<RngState>(extra, "fit_rng")?.restore()?;
        agent.model_rng = crate::common::checkpoint::extra_field::<RngState>(extra, "model_rng")?.restore()?;
        // A resumed run starts a fresh episode (and a fresh plan).
        agent.next_reset_seed = Some(deeprl_core::seeding::mix64(agent.seed ^ agent.step));
        Ok(agent)
    }
}

impl Agent for Pets {
    fn algo_name(&self) -> &'static str {
        "pets"
    }

    fn act(&mut self, obs: &[f32], _deterministic: bool) -> Result<Action> {
        self.check_obs(obs)?;
        let mut action = vec![0.0f32; self.act_dim];
        if self.fits == 0 {
            // No model yet: the middle of the action box.
            if let Space::Box(b) = &self.action_space {
                for ((a, lo), hi) in action.iter_mut().zip(&b.low).zip(&b.high) {
                    *a = 0.5 * (lo + hi);
                }
            }
        } else {
            let Self { act_planner, ensemble, action_space, config, act_model_rng, .. } = self;
            Self::plan(act_planner, ensemble, action_space, config, act_model_rng, obs, &mut action)?;
        }
        Ok(Action::Continuous(action))
    }

    fn start_episode(&mut self) {
        self.act_planner.reset();
    }

    fn learn(&mut self, total_steps: u64, ctx: &mut TrainContext) -> Result<()> {
        while self.step < total_steps && !ctx.should_stop() {
            if self.needs_reset {
                self.env.reset_into(self.next_reset_seed.take(), &mut self.obs)?;
                self.train_planner.reset();
                self.needs_reset = false;
                self.episode_return = 0.0;
                self.episode_length = 0;
            }
            if self.step < self.config.initial_random_steps || self.fits == 0 {
                if let Space::Box(b) = &self.action_space {
                    for ((a, &lo), &hi) in self.action.iter_mut().zip(&b.low).zip(&b.high) {
                        *a = self.explore_rng.random_range(lo..=hi);
                    }
                }
            } else {
                let Self { train_planner, ensemble, action_space, config, model_rng, obs, action, .. } = self;
                Self::plan(train_planner, ensemble, action_space, config, model_rng, obs, action)?;
                self.means.add("train/predicted_return", self.train_planner.last_predicted_return());
            }
            let outcome = self.env.step_into(&Action::Continuous(self.action.clone()), &mut self.next_obs)?;
            self.data.push(&self.obs, &self.action, outcome.reward as f32, &self.next_obs, outcome.terminated)?;
            self.step += 1;
            self.since_fit += 1;
            self.episode_return += outcome.reward;
            self.episode_length += 1;
            std::mem::swap(&mut self.obs, &mut self.next_obs);
            if outcome.done() {
                ctx.record_episode(self.step, self.episode_return, self.episode_length)?;
                self.needs_reset = true;
            }
            let warm = self.step >= self.config.initial_random_steps;
            let refit_due = self.config.refit && self.since_fit >= self.config.train_freq;
            if warm && (self.fits == 0 || refit_due) {
                let report = self.ensemble.fit(&self.data, self.config.model_epochs, &mut self.fit_rng, self.step)?;
                self.fits += 1;
                self.since_fit = 0;
                ctx.log(self.step, "train/model_nll", report.nll)?;
                ctx.log(self.step, "train/model_mse", report.mse)?;
                ctx.log(self.step, "train/model_termination_bce", report.termination_bce)?;
                ctx.log(self.step, "train/model_updates", report.updates as f64)?;
                self.means.flush(ctx, self.step)?;
            }
            let step = self.step;
            if ctx.on_step(self, step)?.is_break() {
                break;
            }
        }
        Ok(())
    }

    fn save_resume_state(&self, out: &mut SnapshotWriter) -> Result<()> {
        let episode = (self.episode_return, self.episode_length);
        save_single_env(out, self.env.as_ref(), &self.obs, episode, self.needs_reset, self.next_reset_seed)?;
        self.train_planner.save_snapshot(out)?;
        self.act_planner.save_snapshot(out)?;
        out.rng(&self.act_model_rng);
        self.means.save_snapshot(out);
        Ok(())
    }

    fn load_resume_state(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        let episode = (&mut self.episode_return, &mut self.episode_length);
        let (obs, needs_reset, seed) = (&mut self.obs, &mut self.needs_reset, &mut self.next_reset_seed);
        load_single_env(input, self.env.as_mut(), obs, episode, needs_reset, seed)?;
        self.train_planner.load_snapshot(input)?;
        self.act_planner.load_snapshot(input)?;
        self.act_model_rng = input.rng()?;
        self.means.load_snapshot(input)
    }

    fn save(&self, dir: &Path) -> Result<()> {
        let extra = serde_json::json!({
            "seed": self.seed,
            "fits": self.fits,
            "since_fit": self.since_fit,
            "data_len": self.data.len(),
            "adam_steps": self.ensemble.adam_steps(),
            "explore_rng": RngState::capture(&self.explore_rng),
            "fit_rng": RngState::capture(&self.fit_rng),
            "model_rng": RngState::capture(&self.model_rng),
        });
        let mut weights = self.ensemble.save_into(WeightSet::new())?;
        if !self.data.is_empty() {
            weights = self.data.save_into(weights, "data")?;
        }
        crate::common::checkpoint::save_weights(
            dir,
            &weights,
            "pets",
            &self.env_id,
            self.step,
            &self.config_toml,
            extra,
        )
    }
}
