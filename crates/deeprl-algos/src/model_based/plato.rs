//! PLATO (notes §11.3.1; Kahn et al. 2017): imitation of optimal control with an adaptive
//! teacher, DAgger-style.
//!
//! At every state `x_t` of the run two iLQR-MPC planners look ahead with the environment's own
//! dynamics ([`KnownDynamics`]):
//! - the **teacher** minimises the task's cost alone, `Σ_{t'≥t} c(x_{t'}, u_{t'})` (iLQR started
//!   from the adaptive teacher's plan); its first control is the label stored with the
//!   observation `o_t`;
//! - the **adaptive teacher** `π̂(u_t | x_t) = N(K_t x_t + k_t, Σ)` minimises
//!   `Σ_{t'≥t} E_π̂[c(x_{t'}, u_{t'})] + λ D_KL(π̂ ‖ π_θ)`, which for Gaussians of the same fixed
//!   covariance is the cost plus `λ/2 ‖u − π_θ(o(x))‖²` along its plan ([`PolicyPenalty`]); a
//!   sample of it (its first control plus noise of `exploration_std`) is what the robot does.
//!
//! Every `fit_every` steps the policy `π_θ(o)` is refit by regression on all labels so far
//! (DAgger's aggregation). Executing the adaptive teacher keeps the visited states close to
//! those the learner itself would reach — the mismatch DAgger corrects by running the learner —
//! while staying safe and good enough to learn from; the labels stay the teacher's optimal
//! controls. Until the first fit there is no learner to stay near, so the teacher acts.

use std::path::Path;

use deeprl_core::seeding::{DeepRng, SeedSequence, mix64};
use deeprl_core::snapshot::{SnapshotReader, SnapshotWriter};
use deeprl_core::{Action, Env};

use super::guided::{DistilledPolicy, KnownDynamics, PolicyPenalty, StateObserver, action_box};
pub use super::plato_config::PlatoConfig;
use crate::common::EnvFn;
use crate::common::checkpoint::{RngState, WeightSet, extra_field, load_single_env, save_single_env};
use crate::harness::config::{AlgoConfig, ConfigBuilder, config_to_toml};
use crate::harness::{Agent, HarnessError, Result, TrainContext};
use crate::nets::critic;
use crate::off_policy::collect::LossMeans;
use crate::planning::{DynamicsModel, Ilqr, IlqrMpc, IlqrOptions, IlqrPlanState};

/// The PLATO learner of the module docs.
pub struct Plato {
    config: PlatoConfig,
    config_toml: String,
    env: Box<dyn Env>,
    env_id: String,
    model: KnownDynamics,
    observer: StateObserver,
    policy: DistilledPolicy,
    bounds: Option<(Vec<f64>, Vec<f64>)>,
    obs_dim: usize,
    act_dim: usize,
    /// The adaptive teacher (the teacher is a fresh iLQR solve each step, see `plan`).
    adaptive: IlqrMpc,
    /// The aggregated data: observations and the teacher's labels.
    data_obs: Vec<f32>,
    data_labels: Vec<f32>,
    explore_rng: DeepRng,
    fit_rng: DeepRng,
    seed: u64,
    step: u64,
    fits: u64,
    episodes: u64,
    needs_reset: bool,
    next_reset_seed: Option<u64>,
    obs: Vec<f32>,
    next_obs: Vec<f32>,
    episode: (f64, usize),
    losses: LossMeans,
}

impl Plato {
    /// A fresh learner on `env` (`Box` observations and actions, a physical state it exposes
    /// and accepts), seeded by `seed`.
    pub fn new(config: PlatoConfig, env: Box<dyn Env>, seed: u64) -> Result<Self> {
        config.validate().map_err(HarnessError::InvalidConfig)?;
        let config_toml = config_to_toml(&config)?;
        let env_id = env.spec().id.clone();
        let (low, high, bounds) = action_box(env.as_ref(), "plato")?;
        let model = KnownDynamics::of(env.as_ref(), "plato")?;
        let observer = StateObserver::of(env.as_ref(), "plato")?;
        let (obs_dim, act_dim) = (env.observation_space().flat_dim(), low.len());
        let seeds = SeedSequence::new(seed);
        let policy = DistilledPolicy::with_frozen(
            obs_dim,
            &config.policy_hidden,
            (low, high),
            config.learning_rate,
            &config.frozen_layers,
            &mut seeds.rng("policy-init"),
        )?;
        let planner = |stream: u64| mpc(&config, model.state_dim(), act_dim, bounds.clone(), mix64(seed ^ stream));
        Ok(Self {
            adaptive: planner(1)?,
            explore_rng: seeds.rng("exploration"),
            fit_rng: seeds.rng("policy-fit"),
            next_reset_seed: Some(seeds.env_seed(0)),
            obs: vec![0.0; obs_dim],
            next_obs: vec![0.0; obs_dim],
            data_obs: Vec::new(),
            data_labels: Vec::new(),
            model,
            observer,
            policy,
            bounds,
            obs_dim,
            act_dim,
            env,
            env_id,
            seed,
            step: 0,
            fits: 0,
            episodes: 0,
            needs_reset: true,
            episode: (0.0, 0),
            losses: LossMeans::default(),
            config,
            config_toml,
        })
    }

    /// [`Plato::new`] with the env from a factory (the registry's signature).
    pub fn from_factory(config: PlatoConfig, env_fn: &EnvFn, seed: u64) -> Result<Self> {
        Self::new(config, env_fn()?, seed)
    }

    /// [`Plato::load`] with the env from a factory (the registry's signature).
    pub fn load_from_factory(dir: &Path, env_fn: &EnvFn) -> Result<Self> {
        Self::load(dir, env_fn()?)
    }

    /// Labels gathered so far.
    pub fn labels(&self) -> usize {
        self.data_labels.len() / self.act_dim
    }

    /// A fresh adaptive planner for episode `e` (its restarts are seeded by the episode, so a resumed
    /// run plans as the uninterrupted one did).
    fn start_planners(&mut self, e: u64) -> Result<()> {
        let (n, m) = (self.model.state_dim(), self.act_dim);
        self.adaptive = mpc(&self.config, n, m, self.bounds.clone(), mix64(self.seed ^ (2 * e + 1)))?;
        Ok(())
    }

    /// The label and the executed action at physical state `x` (module docs), into `action`.
    fn plan(&mut self, x: &[f64], action: &mut [f32]) -> Result<()> {
        let m = self.act_dim;
        // The adaptive teacher: cost + λ/2 ‖u − π_θ(o(x))‖² (no learner before the first fit).
        let planned = if self.fits == 0 {
            self.adaptive.act(&mut self.model, x)?.to_vec()
        } else {
            let lambda = self.config.kl_weight;
            let mut adaptive = PolicyPenalty::new(&mut self.model, &mut self.observer, &mut self.policy, lambda, None);
            self.adaptive.act(&mut adaptive, x)?.to_vec()
        };
        // The teacher: iLQR on the cost alone, started from the adaptive plan. iLQR is local, and
        // the swing-up's optimal controls are not unique (pump left or right first; near the top
        // the cheap torque leaves the cost flat), so a teacher warm-started from its own past
        // plans labels alike states differently (a fresh solve's first control differs from the
        // warm one by a mean squared 0.3–0.6 on Pendulum-v1) and the regression cannot fit them
        // (loss ≈ 1, the learner never swings up); started from the adaptive plan it labels the
        // optimum of the mode the learner is in.
        let mut teacher = Ilqr::new(self.model.state_dim(), m, self.teacher_options())?;
        teacher.set_controls(self.adaptive.solver().controls())?;
        teacher.solve_iterations(&mut self.model, x, self.config.mpc_iterations)?;
        let label = &teacher.controls()[..m];
        self.data_obs.extend_from_slice(&self.obs);
        self.data_labels.extend(label.iter().map(|&u| u as f32));
        let mut noise = vec![0.0f32; m];
        critic::fill_standard_normal(&mut self.explore_rng, &mut noise);
        for j in 0..m {
            let u = planned[j] + self.config.exploration_std * f64::from(noise[j]);
            action[j] = self.bounds.as_ref().map_or(u, |(lo, hi)| u.clamp(lo[j], hi[j])) as f32;
        }
        Ok(())
    }

    fn teacher_options(&self) -> IlqrOptions {
        IlqrOptions {
            horizon: self.config.mpc_horizon,
            max_iterations: self.config.mpc_iterations,
            control_bounds: self.bounds.clone(),
            ..IlqrOptions::default()
        }
    }

    /// Refits the policy on every label so far (DAgger's aggregated dataset).
    fn fit(&mut self) -> Result<()> {
        let (epochs, batch) = (self.config.epochs, self.config.batch_size);
        let loss = self.policy.fit(&self.data_obs, &self.data_labels, epochs, batch, &mut self.fit_rng)?;
        crate::harness::error::check_finite("policy regression loss", loss, self.step)?;
        self.fits += 1;
        self.losses.add("train/policy_loss", loss);
        self.losses.add("train/labels", self.labels() as f64);
        Ok(())
    }

    fn weights(&self) -> Result<WeightSet> {
        let w = WeightSet::new().net("policy", self.policy.net())?.adam("policy", self.policy.adam())?;
        if self.data_labels.is_empty() {
            return Ok(w);
        }
        w.vector("data.obs", &self.data_obs)?.vector("data.labels", &self.data_labels)
    }

    /// Loads a learner saved by [`Agent::save`] in `dir`, for `env`.
    pub fn load(dir: &Path, env: Box<dyn Env>) -> Result<Self> {
        let meta = crate::common::checkpoint::read_meta(dir, "plato")?;
        let config: PlatoConfig = ConfigBuilder::new()?.toml_str(&meta.config, "checkpoint config")?.build()?;
        let field = |key| extra_field::<u64>(&meta.extra, key);
        let mut agent = Self::new(config, env, field("seed")?)?;
        let labels = field("labels")? as usize;
        agent.data_obs = vec![0.0; labels * agent.obs_dim];
        agent.data_labels = vec![0.0; labels * agent.act_dim];
        let weights = agent.weights()?;
        let loaded = crate::common::checkpoint::load_weights(dir, &weights, "plato")?;
        weights.load_net("policy", agent.policy.net_mut())?;
        weights.load_adam("policy", agent.policy.adam_mut(), field("policy_adam_steps")?)?;
        if labels > 0 {
            agent.data_obs = weights.load_vector("data.obs")?;
            agent.data_labels = weights.load_vector("data.labels")?;
        }
        agent.step = loaded.step;
        agent.fits = field("fits")?;
        agent.episodes = field("episodes")?;
        let rng = |key| extra_field::<RngState>(&loaded.extra, key)?.restore();
        agent.explore_rng = rng("explore_rng")?;
        agent.fit_rng = rng("fit_rng")?;
        agent.next_reset_seed = Some(mix64(agent.seed ^ agent.step));
        agent.start_planners(agent.episodes)?;
        Ok(agent)
    }
}

/// An iLQR-MPC planner with PLATO's settings.
fn mpc(config: &PlatoConfig, n: usize, m: usize, bounds: Option<(Vec<f64>, Vec<f64>)>, seed: u64) -> Result<IlqrMpc> {
    let options = IlqrOptions {
        horizon: config.mpc_horizon,
        max_iterations: 20 * config.mpc_iterations,
        control_bounds: bounds,
        restarts: config.restarts,
        seed,
        ..IlqrOptions::default()
    };
    Ok(IlqrMpc::new(n, m, options, config.mpc_iterations)?)
}

fn save_plan(out: &mut SnapshotWriter, state: &IlqrPlanState) {
    out.f64s(&state.controls);
    out.f64(state.mu);
    out.bool(state.started);
}

fn load_plan(input: &mut SnapshotReader<'_>) -> Result<IlqrPlanState> {
    Ok(IlqrPlanState { controls: input.f64s()?, mu: input.f64()?, started: input.bool()? })
}

impl Agent for Plato {
    fn algo_name(&self) -> &'static str {
        "plato"
    }

    fn act(&mut self, obs: &[f32], _deterministic: bool) -> Result<Action> {
        self.policy.act_on(obs, "plato", &self.env_id)
    }

    fn learn(&mut self, total_steps: u64, ctx: &mut TrainContext) -> Result<()> {
        let mut action = vec![0.0f32; self.act_dim];
        while self.step < total_steps && !ctx.should_stop() {
            if self.needs_reset {
                self.env.reset_into(self.next_reset_seed.take(), &mut self.obs)?;
                self.start_planners(self.episodes)?;
                (self.needs_reset, self.episode) = (false, (0.0, 0));
            }
            let x = self.env.state().ok_or_else(|| {
                HarnessError::InvalidArgument(format!("plato needs the physical state of {} (state())", self.env_id))
            })?;
            self.plan(&x, &mut action)?;
            let outcome = self.env.step_into(&Action::Continuous(action.clone()), &mut self.next_obs)?;
            self.step += 1;
            self.episode = (self.episode.0 + outcome.reward, self.episode.1 + 1);
            std::mem::swap(&mut self.obs, &mut self.next_obs);
            if outcome.done() {
                ctx.record_episode(self.step, self.episode.0, self.episode.1)?;
                self.needs_reset = true;
                self.episodes += 1;
            }
            if self.step.is_multiple_of(self.config.fit_every) {
                self.fit()?;
                self.losses.flush(ctx, self.step)?;
            }
            let step = self.step;
            if ctx.on_step(self, step)?.is_break() {
                break;
            }
        }
        Ok(())
    }

    fn save(&self, dir: &Path) -> Result<()> {
        let extra = serde_json::json!({
            "seed": self.seed,
            "fits": self.fits,
            "episodes": self.episodes,
            "labels": self.labels(),
            "policy_adam_steps": self.policy.adam().steps(),
            "explore_rng": RngState::capture(&self.explore_rng),
            "fit_rng": RngState::capture(&self.fit_rng),
        });
        let (id, step, config) = (&self.env_id, self.step, &self.config_toml);
        crate::common::checkpoint::save_weights(dir, &self.weights()?, "plato", id, step, config, extra)
    }

    fn save_resume_state(&self, out: &mut SnapshotWriter) -> Result<()> {
        save_single_env(out, self.env.as_ref(), &self.obs, self.episode, self.needs_reset, self.next_reset_seed)?;
        out.section("PlatoPlanners");
        save_plan(out, &self.adaptive.plan_state());
        self.losses.save_snapshot(out);
        Ok(())
    }

    fn load_resume_state(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        let episode = (&mut self.episode.0, &mut self.episode.1);
        let (obs, needs_reset, seed) = (&mut self.obs, &mut self.needs_reset, &mut self.next_reset_seed);
        load_single_env(input, self.env.as_mut(), obs, episode, needs_reset, seed)?;
        input.section("PlatoPlanners")?;
        self.adaptive.restore_plan_state(&load_plan(input)?)?;
        self.losses.load_snapshot(input)
    }
}
