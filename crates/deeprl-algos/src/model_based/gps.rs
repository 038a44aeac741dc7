//! Guided policy search (notes §11.3): trajectory optimisation as the teacher of a neural
//! policy, the two tied by the constraint `u_t = π_θ(x_t)` and dual gradient descent on
//!
//! `L̄(τ, θ, λ) = c(τ) + Σ_t λ_tᵀ(π_θ(x_t) − u_t) + Σ_t ρ/2 ‖π_θ(x_t) − u_t‖²`.
//!
//! Each iteration, for every training condition (a start state `x_0` drawn by the environment's
//! own reset):
//! 1. **trajectory step**: iLQR minimises `L̄` over the controls (warm-started from the last
//!    plan; the first plan is what iLQR-MPC does from the start, pulled towards the policy
//!    fitted on the conditions before so that all take one mode of the task), with the
//!    environment's own dynamics as the model ([`KnownDynamics`]);
//! 2. **policy step**: `θ` minimises `L̄` over all conditions' states, which for fixed `τ, λ` is
//!    the regression of `π_θ(o(x_t))` onto `u_t − λ_t/ρ` (supervised learning);
//! 3. **dual step**: `λ_t ← λ_t + ρ (π_θ(x_t) − u_t)`, and `ρ` grows by `rho_growth` up to
//!    `rho_max` (the augmented Lagrangian's schedule).
//!
//! Then the policy runs alone from each condition in the real environment: those are the
//! run's episodes and its step budget. The policy sees observations `o(x)`, the optimiser the
//! physical state `x`.

use std::path::Path;

use deeprl_core::seeding::{SeedSequence, mix64};
use deeprl_core::snapshot::{SnapshotReader, SnapshotWriter};
use deeprl_core::{Action, Env};

pub use super::gps_config::GpsConfig;
use super::guided::{DistilledPolicy, KnownDynamics, PolicyPenalty, StateObserver, action_box};
use crate::common::EnvFn;
use crate::common::checkpoint::{RngState, WeightSet, extra_field, load_single_env, save_single_env};
use crate::harness::config::{AlgoConfig, ConfigBuilder, config_to_toml};
use crate::harness::{Agent, HarnessError, Result, TrainContext};
use crate::nets::critic;
use crate::off_policy::collect::LossMeans;
use crate::planning::{DynamicsModel, Ilqr, IlqrMpc, IlqrOptions};

/// The guided policy search learner of the module docs.
pub struct Gps {
    config: GpsConfig,
    config_toml: String,
    env: Box<dyn Env>,
    env_id: String,
    model: KnownDynamics,
    observer: StateObserver,
    policy: DistilledPolicy,
    bounds: Option<(Vec<f64>, Vec<f64>)>,
    obs_dim: usize,
    act_dim: usize,
    horizon: usize,
    /// Per condition: the start state, the plan `u_t` (`T × m`) and the multipliers `λ_t`.
    starts: Vec<Vec<f64>>,
    plans: Vec<Vec<f64>>,
    duals: Vec<Vec<f64>>,
    rho: f64,
    fit_rng: deeprl_core::seeding::DeepRng,
    seed: u64,
    step: u64,
    iterations: u64,
    /// The next step first runs an iteration (steps 1–3 of the module docs).
    pending_update: bool,
    /// The condition whose episode the policy is running.
    condition: usize,
    needs_reset: bool,
    obs: Vec<f32>,
    next_obs: Vec<f32>,
    episode: (f64, usize),
    losses: LossMeans,
}

impl Gps {
    /// A fresh learner on `env` (`Box` observations and actions, a physical state it exposes
    /// and accepts), seeded by `seed`.
    pub fn new(config: GpsConfig, mut env: Box<dyn Env>, seed: u64) -> Result<Self> {
        config.validate().map_err(HarnessError::InvalidConfig)?;
        let config_toml = config_to_toml(&config)?;
        let env_id = env.spec().id.clone();
        let (low, high, bounds) = action_box(env.as_ref(), "gps")?;
        let horizon = match (config.horizon, env.spec().max_episode_steps) {
            (0, Some(t)) => t,
            (0, None) => {
                return Err(HarnessError::InvalidArgument(format!(
                    "gps: {env_id} has no episode length; set `horizon`"
                )));
            }
            (t, _) => t,
        };
        let model = KnownDynamics::of(env.as_ref(), "gps")?;
        let observer = StateObserver::of(env.as_ref(), "gps")?;
        let obs_dim = env.observation_space().flat_dim();
        let act_dim = low.len();
        let seeds = SeedSequence::new(seed);
        let policy = DistilledPolicy::with_frozen(
            obs_dim,
            &config.policy_hidden,
            (low, high),
            config.learning_rate,
            &config.frozen_layers,
            &mut seeds.rng("policy-init"),
        )?;
        // The conditions: the environment's own start states.
        let mut obs = vec![0.0; obs_dim];
        let mut starts = Vec::with_capacity(config.conditions);
        for c in 0..config.conditions {
            env.reset_into(Some(seeds.env_seed(c)), &mut obs)?;
            starts.push(env.state().ok_or_else(|| {
                HarnessError::InvalidArgument(format!("gps needs the physical state of {env_id} (state())"))
            })?);
        }
        let zero_plan: Vec<f64> = (0..horizon * act_dim)
            .map(|i| bounds.as_ref().map_or(0.0, |(lo, hi)| 0.0f64.clamp(lo[i % act_dim], hi[i % act_dim])))
            .collect();
        Ok(Self {
            plans: vec![zero_plan; config.conditions],
            duals: vec![vec![0.0; horizon * act_dim]; config.conditions],
            rho: config.rho_init,
            fit_rng: seeds.rng("policy-fit"),
            obs,
            next_obs: vec![0.0; obs_dim],
            starts,
            model,
            observer,
            policy,
            bounds,
            obs_dim,
            act_dim,
            horizon,
            env,
            env_id,
            seed,
            step: 0,
            iterations: 0,
            pending_update: true,
            condition: 0,
            needs_reset: true,
            episode: (0.0, 0),
            losses: LossMeans::default(),
            config,
            config_toml,
        })
    }

    /// [`Gps::new`] with the env from a factory (the registry's signature).
    pub fn from_factory(config: GpsConfig, env_fn: &EnvFn, seed: u64) -> Result<Self> {
        Self::new(config, env_fn()?, seed)
    }

    /// [`Gps::load`] with the env from a factory (the registry's signature).
    pub fn load_from_factory(dir: &Path, env_fn: &EnvFn) -> Result<Self> {
        Self::load(dir, env_fn()?)
    }

    /// The training conditions: the start states the trajectories begin from.
    pub fn conditions(&self) -> &[Vec<f64>] {
        &self.starts
    }

    /// GPS iterations run so far.
    pub fn iterations(&self) -> u64 {
        self.iterations
    }

    /// One iteration: trajectory, policy and dual steps (module docs, 1–3).
    pub fn iterate(&mut self) -> Result<()> {
        let (n, m, d, horizon) = (self.model.state_dim(), self.act_dim, self.obs_dim, self.horizon);
        let first = self.iterations == 0;
        let conditions = self.starts.len();
        let mut nominal = Vec::with_capacity(conditions);
        let (mut inputs, mut targets) = (Vec::new(), Vec::new());
        let (mut surrogate, mut real_cost) = (0.0, 0.0);
        let mut first_trajectories = (Vec::new(), Vec::new());
        for c in 0..conditions {
            let mpc_start = first && self.config.init_mpc_horizon > 0;
            if mpc_start {
                self.plans[c] = self.mpc_trajectory(c, &mut first_trajectories)?;
            }
            let options = IlqrOptions {
                horizon,
                max_iterations: self.config.ilqr_iterations,
                control_bounds: self.bounds.clone(),
                restarts: if first && !mpc_start { self.config.restarts } else { 0 },
                seed: mix64(self.seed ^ c as u64),
                ..IlqrOptions::default()
            };
            let mut solver = Ilqr::new(n + 1, m, options)?;
            solver.set_controls(&self.plans[c])?;
            let mut x0 = self.starts[c].clone();
            x0.push(0.0);
            let mut penalised = PolicyPenalty::new(
                &mut self.model,
                &mut self.observer,
                &mut self.policy,
                self.rho,
                Some(&self.duals[c]),
            );
            // 1. The trajectory step on L̄ (§11.3).
            let summary = if first && !mpc_start {
                solver.solve_multistart(&mut penalised, &x0)?
            } else {
                solver.solve(&mut penalised, &x0)?
            };
            surrogate += summary.cost;
            self.plans[c].copy_from_slice(solver.controls());
            let xs: Vec<f64> = solver.states().chunks_exact(n + 1).flat_map(|x| x[..n].to_vec()).collect();
            let mut next = vec![0.0; n];
            for t in 0..horizon {
                real_cost -=
                    self.model.step(&xs[t * n..(t + 1) * n], &self.plans[c][t * m..(t + 1) * m], &mut next)?.reward;
            }
            // The regression rows of the policy step: u_t − λ_t/ρ at the nominal states, and the
            // local controller's mean û_t + K_t (x − x̂_t) − λ_t/ρ along noisy rollouts of it, so
            // the policy learns the feedback that holds it near the trajectory.
            // K_t is the task's own LQR feedback about the nominal (one backward pass on c
            // alone): the penalised problem's gains tend to the policy's own as ρ grows, and
            // rows labelled with them would only confirm the policy (on the LQ task the
            // trajectories then settled 40% above the optimal cost).
            let gains = if self.config.surrogate_gains {
                solver.gains().iter().map(|k| k.data().chunks(n + 1).flat_map(|r| r[..n].to_vec()).collect()).collect()
            } else {
                self.task_gains(c)?
            };
            let mut row = |x: &[f64], u: &[f64], t: usize, this: &mut Self| -> Result<()> {
                let start = inputs.len();
                inputs.resize(start + d, 0.0);
                this.observer.observe(x, &mut inputs[start..])?;
                targets.extend((0..m).map(|j| (u[j] - this.duals[c][t * m + j] / this.rho) as f32));
                Ok(())
            };
            for t in 0..horizon {
                let u = self.plans[c][t * m..(t + 1) * m].to_vec();
                row(&xs[t * n..(t + 1) * n], &u, t, self)?;
            }
            let (mut x, mut u, mut noise) = (vec![0.0; n], vec![0.0; m], vec![0.0f32; m]);
            for _ in 0..self.config.samples {
                x.copy_from_slice(&self.starts[c]);
                for t in 0..horizon {
                    for j in 0..m {
                        let feedback: f64 = (0..n).map(|i| gains[t][j * n + i] * (x[i] - xs[t * n + i])).sum();
                        u[j] = self.clamp(j, self.plans[c][t * m + j] + feedback);
                    }
                    row(&x, &u, t, self)?;
                    critic::fill_standard_normal(&mut self.fit_rng, &mut noise);
                    for j in 0..m {
                        u[j] = self.clamp(j, u[j] + self.config.sample_std * f64::from(noise[j]));
                    }
                    self.model.step(&x, &u, &mut next)?;
                    x.copy_from_slice(&next);
                }
            }

            nominal.push(xs);
        }
        // 2. The policy step: regress π(o(x)) onto those targets.
        let (epochs, batch) = (self.config.epochs, self.config.batch_size);
        let fit = self.policy.fit(&inputs, &targets, epochs, batch, &mut self.fit_rng)?;
        crate::harness::error::check_finite("policy regression loss", fit, self.step)?;
        // 3. The dual step at the nominal states: λ_t ← λ_t + ρ (π(x_t) − u_t).
        let mut gap = 0.0;
        let mut obs = vec![0.0f32; d];
        for (c, xs) in nominal.iter().enumerate() {
            for t in 0..horizon {
                self.observer.observe(&xs[t * n..(t + 1) * n], &mut obs)?;
                let mean = self.policy.mean(&obs)?;
                for (j, &a) in mean.iter().enumerate() {
                    let e = f64::from(a) - self.plans[c][t * m + j];
                    self.duals[c][t * m + j] += self.rho * e;
                    gap += e * e;
                }
            }
        }
        self.rho = (self.rho * self.config.rho_growth).min(self.config.rho_max);
        self.iterations += 1;
        let per = conditions as f64;
        self.losses.add("train/trajectory_cost", real_cost / per);
        self.losses.add("train/surrogate_cost", surrogate / per);
        self.losses.add("train/policy_gap", (gap / (conditions * horizon * m) as f64).sqrt());
        self.losses.add("train/policy_loss", fit);
        self.losses.add("train/rho", self.rho);
        Ok(())
    }

    /// The feedback gains `K_t` (`m × n` each) of one iLQR backward pass on the task's cost
    /// about condition `c`'s plan.
    fn task_gains(&mut self, c: usize) -> Result<Vec<Vec<f64>>> {
        let options = IlqrOptions {
            horizon: self.horizon,
            max_iterations: 1,
            control_bounds: self.bounds.clone(),
            ..IlqrOptions::default()
        };
        let mut local = Ilqr::new(self.model.state_dim(), self.act_dim, options)?;
        local.set_controls(&self.plans[c])?;
        local.solve_iterations(&mut self.model, &self.starts[c], 1)?;
        Ok(local.gains().iter().map(|k| k.data().to_vec()).collect())
    }

    /// Action coordinate `j` clamped into the box (unchanged where it is unbounded).
    fn clamp(&self, j: usize, u: f64) -> f64 {
        self.bounds.as_ref().map_or(u, |(lo, hi)| u.clamp(lo[j], hi[j]))
    }

    /// The controls iLQR-MPC applies over the horizon from condition `c`'s start, in the model:
    /// the first trajectory of the condition. With `init_kl_weight` > 0 the planner pays
    /// `λ/2 ‖u − π(o(x))‖²` to the policy fitted (10 passes) on the first trajectories of the
    /// conditions before `c` (their observations and controls, gathered in `first`), so all of
    /// them take one mode of the task (the same swing direction), which a single policy can fit.
    fn mpc_trajectory(&mut self, c: usize, first: &mut (Vec<f32>, Vec<f32>)) -> Result<Vec<f64>> {
        let (n, m) = (self.model.state_dim(), self.act_dim);
        let options = IlqrOptions {
            horizon: self.config.init_mpc_horizon,
            max_iterations: 100,
            control_bounds: self.bounds.clone(),
            restarts: self.config.restarts,
            seed: mix64(self.seed ^ c as u64),
            ..IlqrOptions::default()
        };
        let mut mpc = IlqrMpc::new(n, m, options, 5)?;
        let (mut x, mut next) = (self.starts[c].clone(), vec![0.0; n]);
        let mut plan = Vec::with_capacity(self.horizon * m);
        let mut obs = vec![0.0f32; self.obs_dim];
        let lambda = self.config.init_kl_weight;
        for _ in 0..self.horizon {
            // After the first condition, plan near the policy fitted to the ones before.
            let u = if c > 0 && lambda > 0.0 {
                let mut near = PolicyPenalty::new(&mut self.model, &mut self.observer, &mut self.policy, lambda, None);
                mpc.act(&mut near, &x)?.to_vec()
            } else {
                mpc.act(&mut self.model, &x)?.to_vec()
            };
            self.observer.observe(&x, &mut obs)?;
            first.0.extend_from_slice(&obs);
            first.1.extend(u.iter().map(|&v| v as f32));
            plan.extend_from_slice(&u);
            self.model.step(&x, &u, &mut next)?;
            x.copy_from_slice(&next);
        }
        if lambda > 0.0 {
            self.policy.fit(&first.0, &first.1, 10, self.config.batch_size, &mut self.fit_rng)?;
        }
        Ok(plan)
    }

    fn extra(&self) -> serde_json::Value {
        serde_json::json!({
            "seed": self.seed,
            "iterations": self.iterations,
            "pending_update": self.pending_update,
            "condition": self.condition,
            "rho": self.rho,
            "plans": self.plans,
            "duals": self.duals,
            "policy_adam_steps": self.policy.adam().steps(),
            "fit_rng": RngState::capture(&self.fit_rng),
        })
    }

    fn weights(&self) -> Result<WeightSet> {
        WeightSet::new().net("policy", self.policy.net())?.adam("policy", self.policy.adam())
    }

    /// Loads a learner saved by [`Agent::save`] in `dir`, for `env`.
    pub fn load(dir: &Path, env: Box<dyn Env>) -> Result<Self> {
        let meta = crate::common::checkpoint::read_meta(dir, "gps")?;
        let config: GpsConfig = ConfigBuilder::new()?.toml_str(&meta.config, "checkpoint config")?.build()?;
        let extra = &meta.extra;
        let mut agent = Self::new(config, env, extra_field(extra, "seed")?)?;
        let weights = agent.weights()?;
        let meta = crate::common::checkpoint::load_weights(dir, &weights, "gps")?;
        weights.load_net("policy", agent.policy.net_mut())?;
        let adam_steps = extra_field(&meta.extra, "policy_adam_steps")?;
        weights.load_adam("policy", agent.policy.adam_mut(), adam_steps)?;
        let plans: Vec<Vec<f64>> = extra_field(&meta.extra, "plans")?;
        let duals: Vec<Vec<f64>> = extra_field(&meta.extra, "duals")?;
        let per = agent.horizon * agent.act_dim;
        if plans.len() != agent.starts.len()
            || duals.len() != plans.len()
            || plans.iter().chain(&duals).any(|p| p.len() != per)
        {
            return Err(HarnessError::InvalidArgument(format!(
                "gps checkpoint in {}: plans and multipliers do not fit {} conditions of {per} values",
                dir.display(),
                agent.starts.len()
            )));
        }
        (agent.plans, agent.duals) = (plans, duals);
        agent.rho = extra_field(&meta.extra, "rho")?;
        agent.iterations = extra_field(&meta.extra, "iterations")?;
        agent.pending_update = extra_field(&meta.extra, "pending_update")?;
        agent.condition = extra_field::<usize>(&meta.extra, "condition")? % agent.starts.len();
        agent.fit_rng = extra_field::<RngState>(&meta.extra, "fit_rng")?.restore()?;
        agent.step = meta.step;
        Ok(agent)
    }
}

impl Agent for Gps {
    fn algo_name(&self) -> &'static str {
        "gps"
    }

    fn act(&mut self, obs: &[f32], _deterministic: bool) -> Result<Action> {
        self.policy.act_on(obs, "gps", &self.env_id)
    }

    fn learn(&mut self, total_steps: u64, ctx: &mut TrainContext) -> Result<()> {
        let mut action = vec![0.0f32; self.act_dim];
        while self.step < total_steps && !ctx.should_stop() {
            if self.pending_update {
                self.iterate()?;
                self.pending_update = false;
                self.losses.flush(ctx, self.step)?;
            }
            if self.needs_reset {
                // The policy alone from the next training condition.
                self.env.reset_into(None, &mut self.obs)?;
                self.env.set_state(&self.starts[self.condition], &mut self.obs)?;
                (self.needs_reset, self.episode) = (false, (0.0, 0));
            }
            self.policy.act(&self.obs, &mut action)?;
            let outcome = self.env.step_into(&Action::Continuous(action.clone()), &mut self.next_obs)?;
            self.step += 1;
            self.episode = (self.episode.0 + outcome.reward, self.episode.1 + 1);
            std::mem::swap(&mut self.obs, &mut self.next_obs);
            if outcome.done() || self.episode.1 >= self.horizon {
                ctx.record_episode(self.step, self.episode.0, self.episode.1)?;
                self.needs_reset = true;
                self.condition = (self.condition + 1) % self.starts.len();
                self.pending_update = self.condition == 0;
            }
            let step = self.step;
            if ctx.on_step(self, step)?.is_break() {
                break;
            }
        }
        Ok(())
    }

    fn save(&self, dir: &Path) -> Result<()> {
        let (id, step, config) = (&self.env_id, self.step, &self.config_toml);
        crate::common::checkpoint::save_weights(dir, &self.weights()?, "gps", id, step, config, self.extra())
    }

    fn save_resume_state(&self, out: &mut SnapshotWriter) -> Result<()> {
        save_single_env(out, self.env.as_ref(), &self.obs, self.episode, self.needs_reset, None)?;
        self.losses.save_snapshot(out);
        Ok(())
    }

    fn load_resume_state(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        let episode = (&mut self.episode.0, &mut self.episode.1);
        let mut seed = None;
        load_single_env(input, self.env.as_mut(), &mut self.obs, episode, &mut self.needs_reset, &mut seed)?;
        self.losses.load_snapshot(input)
    }
}
