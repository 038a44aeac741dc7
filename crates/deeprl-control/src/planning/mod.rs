//! Planning and optimal control with known (or learned) dynamics (notes §9).
//!
//! - [`dynamics`]: the [`DynamicsModel`] trait planners take, [`SimulatorModel`] over a
//!   clonable environment, [`DifferentiableDynamics`] and the [`FiniteDifference`] adapter;
//! - [`models`]: analytic Pendulum-v1 (exact Jacobians) and a cart-pole swing-up model;
//! - [`shooting`]: random shooting, the cross-entropy method and the [`Mpc`] wrapper (§9.3);
//! - [`mppi`]: model-predictive path integral control;
//! - [`mcts`]: Monte Carlo tree search with UCT (§9.3);
//! - [`lqr`]: finite- and infinite-horizon LQR with linear terms and Gaussian noise (§9.4);
//! - [`ilqr`]: iterative LQR with regularisation, line search, box limits, and as MPC (§9.4);
//! - [`collocation`]: optimisation over states and controls with the dynamics as constraints
//!   (SQP on the linearised KKT system, box limits, ℓ1-merit line search), and as MPC (§9.4);
//! - [`linalg`]: the small dense matrix helper they share.
//!
//! [`run_planner`] runs a planner by name on a registered environment (the `deeprl plan`
//! command).

pub mod collocation;
pub mod collocation_mpc;
pub mod collocation_settings;
pub mod dynamics;
pub mod ilqr;
pub mod linalg;
pub mod lqr;
pub mod mcts;
pub mod models;
pub mod mppi;
pub mod shooting;

use std::time::Instant;

use deeprl_core::seeding::SeedSequence;
use deeprl_core::{Action, CoreError, Env, Result, Space};

pub use collocation::{Collocation, CollocationOptions, CollocationSummary};
pub use collocation_mpc::CollocationMpc;
pub use dynamics::{
    CostDerivatives, DifferentiableDynamics, DynamicsModel, FiniteDifference, SimulatorModel, Transition,
};
pub use ilqr::{Ilqr, IlqrMpc, IlqrOptions, IlqrPlanState, IlqrSummary};
pub use linalg::Mat;
pub use lqr::{LqrProblem, LqrSolution, LqrStage};
pub use mcts::{Mcts, MctsOptions, RolloutPolicy, UniformRollout};
pub use models::LinearQuadraticModel;
pub use mppi::{Mppi, MppiOptions};
pub use shooting::{Cem, CemOptions, Mpc, RandomShooting, RandomShootingOptions, SequenceOptimizer};

/// Names [`run_planner`] accepts.
pub const PLANNERS: &[&str] = &["random-shooting", "cem", "mppi", "mcts", "ilqr", "collocation", "lqr"];

/// Settings of [`run_planner`], shared by all planners.
#[derive(Clone, Debug, PartialEq)]
pub struct PlannerOptions {
    /// Planning horizon (shooting, CEM, MPPI, iLQR, collocation) or rollout depth (MCTS); LQR
    /// plans over the environment's whole episode.
    pub horizon: usize,
    /// Population (random shooting, CEM), samples (MPPI), simulations (MCTS) per step, or the
    /// random-shooting rollouts that initialise collocation.
    pub budget: usize,
    /// Optimisation rounds per step (CEM, MPPI, iLQR, collocation); MCTS and LQR ignore it.
    pub iterations: usize,
    /// The UCT constant `C` of MCTS (scale it with the returns of a rollout).
    pub exploration: f64,
    /// Episodes to run.
    pub episodes: usize,
    /// Cap on steps per episode (the environment's own time limit applies as well).
    pub max_steps: Option<usize>,
    /// Seed of the planner and the episodes' resets.
    pub seed: u64,
}

impl Default for PlannerOptions {
    fn default() -> Self {
        Self { horizon: 30, budget: 200, iterations: 5, exploration: 10.0, episodes: 1, max_steps: None, seed: 0 }
    }
}

impl PlannerOptions {
    /// Checks that every count is at least 1 and `exploration` is finite and ≥ 0.
    pub fn validate(&self) -> Result<()> {
        for (name, v) in [
            ("horizon", self.horizon),
            ("budget", self.budget),
            ("iterations", self.iterations),
            ("episodes", self.episodes),
        ] {
            if v == 0 {
                return Err(CoreError::InvalidArgument(format!("planner option {name} must be at least 1")));
            }
        }
        if self.max_steps == Some(0) {
            return Err(CoreError::InvalidArgument("planner option max_steps must be at least 1".into()));
        }
        if !(self.exploration.is_finite() && self.exploration >= 0.0) {
            return Err(CoreError::InvalidArgument(format!(
                "planner option exploration must be finite and ≥ 0, got {}",
                self.exploration
            )));
        }
        Ok(())
    }
}

/// Settings of a planner tuned for one task (as `zoo/` holds for the learners): what `deeprl
/// plan PLANNER --env ID` uses when no flag overrides them.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PlannerPreset {
    /// Planner name (one of [`PLANNERS`]).
    pub planner: &'static str,
    /// Environment id.
    pub env_id: &'static str,
    /// [`PlannerOptions::horizon`].
    pub horizon: usize,
    /// [`PlannerOptions::budget`].
    pub budget: usize,
    /// [`PlannerOptions::iterations`].
    pub iterations: usize,
    /// [`PlannerOptions::exploration`].
    pub exploration: f64,
    /// The mean return these settings reach (checked by `tests/it/planning.rs`).
    pub reaches: f64,
}

const fn preset(
    planner: &'static str,
    env_id: &'static str,
    (horizon, budget, iterations, exploration): (usize, usize, usize, f64),
    reaches: f64,
) -> PlannerPreset {
    PlannerPreset { planner, env_id, horizon, budget, iterations, exploration, reaches }
}

/// The per-task presets (measured over 10 episodes of seeds 0-2 with `deeprl plan`). MCTS rolls
/// out uniformly, so a rollout's return is up to its depth (100 here) and the UCT constant must
/// be of that scale: with the default 10 it exploits noisy early estimates and averages 330-470;
/// with 100 it averages 490-500. iLQR's default horizon of 30 is too short to plan the swing-up
/// from some starts (−199 mean); 40 gives −163 to −165.
pub const PLANNER_PRESETS: &[PlannerPreset] = &[
    preset("mcts", "CartPole-v1", (100, 1000, 1, 100.0), 475.0),
    preset("cem", "Pendulum-v1", (30, 200, 5, 10.0), -200.0),
    preset("ilqr", "Pendulum-v1", (40, 200, 5, 10.0), -200.0),
];

/// The preset of `planner` for `env_id`, if there is one.
pub fn planner_preset(planner: &str, env_id: &str) -> Option<&'static PlannerPreset> {
    PLANNER_PRESETS.iter().find(|p| p.planner == planner && p.env_id == env_id)
}

impl PlannerOptions {
    /// The defaults with `preset`'s settings.
    pub fn from_preset(preset: &PlannerPreset) -> Self {
        Self {
            horizon: preset.horizon,
            budget: preset.budget,
            iterations: preset.iterations,
            exploration: preset.exploration,
            ..Self::default()
        }
    }
}

/// What [`run_planner`] measured.
#[derive(Clone, Debug, PartialEq)]
pub struct PlanReport {
    /// The planner's name.
    pub planner: String,
    /// The environment id.
    pub env_id: String,
    /// Undiscounted return of each episode.
    pub episode_returns: Vec<f64>,
    /// Length of each episode.
    pub episode_lengths: Vec<usize>,
    /// Mean of `episode_returns`.
    pub mean_return: f64,
    /// Mean wall-clock seconds the planner took per control step.
    pub seconds_per_step: f64,
}

enum Planner {
    Shooting(Mpc<RandomShooting>),
    Cem(Mpc<Cem>),
    Mppi(Mpc<Mppi>),
    Mcts(Mcts),
    Ilqr(Box<IlqrMpc>),
    Collocation(Box<CollocationMpc>),
    /// The time-varying LQR policy of the whole episode and the step index within it.
    Lqr(Box<LqrSolution>, usize),
}

impl Planner {
    fn build(name: &str, space: &Space, model: &SimulatorModel, o: &PlannerOptions) -> Result<Self> {
        Ok(match name {
            "random-shooting" => Planner::Shooting(Mpc::new(RandomShooting::new(
                space,
                RandomShootingOptions { horizon: o.horizon, population: o.budget, seed: o.seed },
            )?)),
            "cem" => Planner::Cem(Mpc::new(Cem::new(
                space,
                CemOptions {
                    horizon: o.horizon,
                    population: o.budget,
                    iterations: o.iterations,
                    seed: o.seed,
                    ..Default::default()
                },
            )?)),
            "mppi" => Planner::Mppi(Mpc::new(Mppi::new(
                space,
                MppiOptions {
                    horizon: o.horizon,
                    samples: o.budget,
                    iterations: o.iterations,
                    seed: o.seed,
                    ..Default::default()
                },
            )?)),
            "mcts" => {
                let n = space.n().ok_or_else(|| {
                    CoreError::InvalidArgument(format!("mcts plans over Discrete action spaces, not {space}"))
                })?;
                let options = MctsOptions {
                    simulations: o.budget,
                    rollout_depth: o.horizon,
                    exploration: o.exploration,
                    discount: 1.0,
                    seed: o.seed,
                };
                Planner::Mcts(Mcts::new(n, options)?)
            }
            "ilqr" => {
                let b = space.as_box().filter(|b| b.is_bounded()).ok_or_else(|| {
                    CoreError::InvalidArgument(format!("ilqr plans over bounded Box action spaces, not {space}"))
                })?;
                let bounds =
                    (b.low.iter().map(|v| f64::from(*v)).collect(), b.high.iter().map(|v| f64::from(*v)).collect());
                let options = IlqrOptions {
                    horizon: o.horizon,
                    max_iterations: 20 * o.iterations,
                    control_bounds: Some(bounds),
                    restarts: 4,
                    seed: o.seed,
                    ..Default::default()
                };
                Planner::Ilqr(Box::new(IlqrMpc::new(model.state_dim(), b.dim(), options, o.iterations)?))
            }
            "collocation" => {
                let b = space.as_box().filter(|b| b.is_bounded()).ok_or_else(|| {
                    CoreError::InvalidArgument(format!("collocation plans over bounded Box action spaces, not {space}"))
                })?;
                let bounds =
                    (b.low.iter().map(|v| f64::from(*v)).collect(), b.high.iter().map(|v| f64::from(*v)).collect());
                let options = CollocationOptions {
                    horizon: o.horizon,
                    max_iterations: 20 * o.iterations,
                    defect_tolerance: 1e-6,
                    control_bounds: Some(bounds),
                    shooting_samples: o.budget,
                    seed: o.seed,
                    ..Default::default()
                };
                Planner::Collocation(Box::new(CollocationMpc::new(model.state_dim(), b.dim(), options, o.iterations)?))
            }
            "lqr" => {
                let id = model.env().spec().id.clone();
                if id != "LinearGaussian-v0" {
                    return Err(CoreError::InvalidArgument(format!(
                        "lqr plans on LinearGaussian-v0 (linear dynamics, quadratic cost), not {id}"
                    )));
                }
                let horizon = model.env().spec().max_episode_steps.unwrap_or(o.horizon);
                let solution = linear_gaussian_model()?.lqr_problem(horizon, None)?.solve()?;
                Planner::Lqr(Box::new(solution), 0)
            }
            other => {
                return Err(CoreError::InvalidArgument(format!(
                    "unknown planner '{other}'; expected one of {}",
                    PLANNERS.join(", ")
                )));
            }
        })
    }

    fn reset(&mut self) {
        match self {
            Planner::Shooting(p) => p.reset(),
            Planner::Cem(p) => p.reset(),
            Planner::Mppi(p) => p.reset(),
            Planner::Mcts(_) => {}
            Planner::Ilqr(p) => p.reset(),
            Planner::Collocation(p) => p.reset(),
            Planner::Lqr(_, step) => *step = 0,
        }
    }

    fn act(&mut self, model: &mut SimulatorModel, space: &Space, x: &[f64]) -> Result<Action> {
        let flat: Vec<f64> = match self {
            Planner::Shooting(p) => p.act(model, x)?.to_vec(),
            Planner::Cem(p) => p.act(model, x)?.to_vec(),
            Planner::Mppi(p) => p.act(model, x)?.to_vec(),
            Planner::Mcts(p) => return Ok(Action::Discrete(p.plan(model, x)?)),
            Planner::Ilqr(p) => p.act(&mut FiniteDifference::new(&mut *model), x)?.to_vec(),
            Planner::Collocation(p) => p.act(&mut FiniteDifference::new(&mut *model), x)?.to_vec(),
            Planner::Lqr(solution, step) => {
                // Past the planned horizon (a longer `max_steps`) the last gain is kept.
                let t = (*step).min(solution.gains.len() - 1);
                *step += 1;
                solution.control(t, x)
            }
        };
        match space {
            Space::Discrete(_) => Ok(Action::Discrete(flat[0].round().max(0.0) as usize)),
            _ => Ok(Action::Continuous(flat.iter().map(|v| *v as f32).collect())),
        }
    }
}

/// The deterministic part of the registered `LinearGaussian-v0`: its `A`, `B`, `Q` and `R`
/// as a [`LinearQuadraticModel`], read off the registry's environment with its process noise
/// switched off (`noise_std = 0`) by [`LinearQuadraticModel::identify`], so the model follows
/// whatever the registry builds.
pub fn linear_gaussian_model() -> Result<LinearQuadraticModel> {
    let mut env = deeprl_envs::registry::make_unwrapped_with_options(
        "LinearGaussian-v0",
        &deeprl_envs::registry::EnvOptions::from_pairs(&[("noise_std", "0")])?,
    )?;
    LinearQuadraticModel::identify(env.as_mut())
}

/// Runs planner `name` (one of [`PLANNERS`]) as MPC on the registered environment
/// `env_id`, planning with a [`SimulatorModel`] of the same environment (iLQR and
/// collocation take its derivatives by finite differences; `lqr` solves the exact linear model
/// of `LinearGaussian-v0` once per run and applies its time-varying gains in closed loop);
/// returns the episode returns and the planner's time per step.
pub fn run_planner(name: &str, env_id: &str, options: &PlannerOptions) -> Result<PlanReport> {
    run_planner_with(name, env_id, options, &mut |_, _| {})
}

/// [`run_planner`] that calls `observe(episode, env)` after every reset and every step, so a
/// caller can draw frames (`env.render()`) or show progress without the planner knowing.
pub fn run_planner_with(
    name: &str,
    env_id: &str,
    options: &PlannerOptions,
    observe: &mut dyn FnMut(usize, &dyn Env),
) -> Result<PlanReport> {
    options.validate()?;
    if !PLANNERS.contains(&name) {
        return Err(CoreError::InvalidArgument(format!(
            "unknown planner '{name}'; expected one of {}",
            PLANNERS.join(", ")
        )));
    }
    let mut env = deeprl_envs::make(env_id)?;
    let mut model = SimulatorModel::new(deeprl_envs::registry::make_unwrapped(env_id)?)?;
    let space = env.action_space().clone();
    let mut planner = Planner::build(name, &space, &model, options)?;
    let seeds = SeedSequence::new(options.seed);
    let mut obs = vec![0.0; env.observation_space().flat_dim()];
    let (mut returns, mut lengths) = (Vec::new(), Vec::new());
    let (mut planning_seconds, mut steps) = (0.0, 0usize);
    for episode in 0..options.episodes {
        env.reset_into(Some(seeds.env_seed(episode)), &mut obs)?;
        observe(episode, env.as_ref());
        planner.reset();
        let (mut total, mut length) = (0.0, 0);
        loop {
            let x = env.state().ok_or_else(|| CoreError::Unsupported {
                env: env_id.to_string(),
                what: "reading the physical state, needed for planning".into(),
            })?;
            let start = Instant::now();
            let action = planner.act(&mut model, &space, &x)?;
            planning_seconds += start.elapsed().as_secs_f64();
            let outcome = env.step_into(&action, &mut obs)?;
            observe(episode, env.as_ref());
            total += outcome.reward;
            length += 1;
            steps += 1;
            if outcome.done() || options.max_steps.is_some_and(|m| length >= m) {
                break;
            }
        }
        returns.push(total);
        lengths.push(length);
    }
    let mean_return = returns.iter().sum::<f64>() / returns.len() as f64;
    Ok(PlanReport {
        planner: name.to_string(),
        env_id: env_id.to_string(),
        episode_returns: returns,
        episode_lengths: lengths,
        mean_return,
        seconds_per_step: planning_seconds / steps.max(1) as f64,
    })
}
