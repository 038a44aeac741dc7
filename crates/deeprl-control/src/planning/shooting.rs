//! Shooting methods (notes §9.3, §9.4 "shooting vs. collocation"): optimise an open-loop
//! action sequence `A = (a_1, …, a_H)` by simulating the model forward — random
//! shooting (best of `N` random sequences) and the cross-entropy method — and [`Mpc`],
//! which replans every step, executes the first action and warm-starts from the shifted
//! previous plan.

use deeprl_core::seeding::DeepRng;
use deeprl_core::snapshot::{SnapshotReader, SnapshotWriter};
use deeprl_core::{CoreError, Result, Space};
use rand::{RngExt, SeedableRng};

use super::dynamics::{DynamicsModel, Transition};

/// An optimiser of open-loop action sequences, usable open loop or inside [`Mpc`].
pub trait SequenceOptimizer {
    /// Planning horizon `H` (number of actions in the plan).
    fn horizon(&self) -> usize;

    /// Flat values per action.
    fn action_dim(&self) -> usize;

    /// Improves the plan for the start `state`, beginning from the current plan (the warm
    /// start); returns the model's predicted return of the final plan.
    fn optimize<M: DynamicsModel + ?Sized>(&mut self, model: &mut M, state: &[f64]) -> Result<f64>;

    /// The plan, `H × action_dim` row-major.
    fn plan(&self) -> &[f64];

    /// Shifts the plan one step earlier (drops the first action, repeats the last), for
    /// warm-starting the next MPC step.
    fn shift(&mut self);

    /// Forgets the plan (a new episode).
    fn reset(&mut self);

    /// Writes the plan and the generator (for an exact resume of an agent that plans).
    fn save_snapshot(&self, _out: &mut SnapshotWriter) -> Result<()> {
        Err(CoreError::InvalidArgument("this sequence optimiser does not save its state".into()))
    }

    /// Restores what [`save_snapshot`](SequenceOptimizer::save_snapshot) wrote.
    fn load_snapshot(&mut self, _input: &mut SnapshotReader<'_>) -> Result<()> {
        Err(CoreError::InvalidArgument("this sequence optimiser does not restore its state".into()))
    }
}

/// Model-predictive control around a [`SequenceOptimizer`]: every step, shift the previous
/// plan, re-optimise from the current state and execute only the first action.
#[derive(Clone, Debug)]
pub struct Mpc<O> {
    optimizer: O,
    started: bool,
    action: Vec<f64>,
    last_predicted_return: f64,
    /// Steps between re-optimisations: 1 is MPC; `H` executes each plan open loop to its end
    /// (notes §10.1's version 1.0), in between the plan is shifted without re-optimising.
    replan_every: usize,
    /// Actions taken from the current plan.
    since_plan: usize,
}

impl<O: SequenceOptimizer> Mpc<O> {
    /// Wraps `optimizer`.
    pub fn new(optimizer: O) -> Self {
        let m = optimizer.action_dim();
        Self {
            optimizer,
            started: false,
            action: vec![0.0; m],
            last_predicted_return: f64::NAN,
            replan_every: 1,
            since_plan: 0,
        }
    }

    /// Re-optimises only every `steps` actions (1 ≤ steps ≤ the horizon), executing the plan
    /// open loop in between.
    pub fn with_replan_every(mut self, steps: usize) -> Result<Self> {
        if steps == 0 || steps > self.optimizer.horizon() {
            return Err(CoreError::InvalidArgument(format!(
                "replan_every must lie in 1..={} (the horizon), got {steps}",
                self.optimizer.horizon()
            )));
        }
        self.replan_every = steps;
        Ok(self)
    }

    /// The first action of a fresh plan from `state` (or, between re-optimisations, the
    /// current plan's next action).
    pub fn act<M: DynamicsModel + ?Sized>(&mut self, model: &mut M, state: &[f64]) -> Result<&[f64]> {
        if self.started {
            self.optimizer.shift();
        }
        if !self.started || self.since_plan >= self.replan_every {
            self.last_predicted_return = self.optimizer.optimize(model, state)?;
            self.since_plan = 0;
        }
        self.since_plan += 1;
        self.started = true;
        let m = self.action.len();
        self.action.copy_from_slice(&self.optimizer.plan()[..m]);
        Ok(&self.action)
    }

    /// Starts a new episode (no warm start from the last one).
    /// Writes the warm-start plan, the last action and the optimiser's state.
    pub fn save_snapshot(&self, out: &mut SnapshotWriter) -> Result<()> {
        out.section("Mpc");
        out.bool(self.started);
        out.usize(self.since_plan);
        out.f64s(&self.action);
        out.f64(self.last_predicted_return);
        self.optimizer.save_snapshot(out)
    }

    /// Restores what [`save_snapshot`](Self::save_snapshot) wrote.
    pub fn load_snapshot(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        input.section("Mpc")?;
        self.started = input.bool()?;
        self.since_plan = input.usize()?;
        input.f64s_into(&mut self.action, "MPC action")?;
        self.last_predicted_return = input.f64()?;
        self.optimizer.load_snapshot(input)
    }

    pub fn reset(&mut self) {
        self.started = false;
        self.since_plan = 0;
        self.optimizer.reset();
    }

    /// The model's predicted return of the latest plan.
    pub fn last_predicted_return(&self) -> f64 {
        self.last_predicted_return
    }

    /// The optimiser inside.
    pub fn optimizer(&self) -> &O {
        &self.optimizer
    }
}

/// Bounds of the action coordinates a shooting method samples in.
#[derive(Clone, Debug, PartialEq)]
pub(crate) enum ActionDomain {
    /// `{0, …, n−1}`, one value.
    Discrete(usize),
    /// A bounded box.
    Box { low: Vec<f64>, high: Vec<f64> },
}

impl ActionDomain {
    pub(crate) fn from_space(space: &Space, method: &str, allow_discrete: bool) -> Result<Self> {
        match space {
            Space::Discrete(n) if allow_discrete && *n > 0 => Ok(Self::Discrete(*n)),
            Space::Box(b) if b.is_bounded() => Ok(Self::Box {
                low: b.low.iter().map(|v| f64::from(*v)).collect(),
                high: b.high.iter().map(|v| f64::from(*v)).collect(),
            }),
            Space::Box(_) => {
                Err(CoreError::InvalidArgument(format!("{method} needs a bounded action space, got {space}")))
            }
            other => Err(CoreError::InvalidArgument(format!(
                "{method} plans over {} action spaces, not {other}",
                if allow_discrete { "Discrete or bounded Box" } else { "bounded Box" }
            ))),
        }
    }

    pub(crate) fn dim(&self) -> usize {
        match self {
            Self::Discrete(_) => 1,
            Self::Box { low, .. } => low.len(),
        }
    }

    fn center(&self) -> Vec<f64> {
        match self {
            Self::Discrete(_) => vec![0.0],
            Self::Box { low, high } => low.iter().zip(high).map(|(a, b)| 0.5 * (a + b)).collect(),
        }
    }

    pub(crate) fn clamp(&self, j: usize, v: f64) -> f64 {
        match self {
            Self::Discrete(n) => v.clamp(0.0, (*n - 1) as f64),
            Self::Box { low, high } => v.clamp(low[j], high[j]),
        }
    }

    pub(crate) fn half_range(&self, j: usize) -> f64 {
        match self {
            Self::Discrete(n) => 0.5 * (*n as f64),
            Self::Box { low, high } => 0.5 * (high[j] - low[j]),
        }
    }

    fn sample(&self, j: usize, rng: &mut DeepRng) -> f64 {
        match self {
            Self::Discrete(n) => rng.random_range(0..*n) as f64,
            Self::Box { low, high } => low[j] + (high[j] - low[j]) * rng.random::<f64>(),
        }
    }
}

/// A standard normal draw (Box–Muller).
pub(crate) fn standard_normal(rng: &mut DeepRng) -> f64 {
    let u1 = 1.0 - rng.random::<f64>();
    let u2 = rng.random::<f64>();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// Buffers for evaluating a population of action sequences with batched model steps.
#[derive(Clone, Debug, Default)]
pub(crate) struct PopulationEvaluator {
    states: Vec<f64>,
    next_states: Vec<f64>,
    actions: Vec<f64>,
    transitions: Vec<Transition>,
    alive: Vec<bool>,
}

impl PopulationEvaluator {
    /// Writes the return of each sequence in `sequences` (`pop × H × m`) from `state`
    /// into `returns`; rewards stop accruing once a sequence reaches a terminal state.
    pub(crate) fn evaluate<M: DynamicsModel + ?Sized>(
        &mut self,
        model: &mut M,
        state: &[f64],
        sequences: &[f64],
        horizon: usize,
        returns: &mut [f64],
    ) -> Result<()> {
        let pop = returns.len();
        let (n, m) = (model.state_dim(), model.action_dim());
        if state.len() != n {
            return Err(CoreError::Shape(format!("plan start state has {} values, the model {n}", state.len())));
        }
        self.states.resize(pop * n, 0.0);
        self.next_states.resize(pop * n, 0.0);
        self.actions.resize(pop * m, 0.0);
        self.transitions.resize(pop, Transition::default());
        self.alive.clear();
        self.alive.resize(pop, true);
        for i in 0..pop {
            self.states[i * n..(i + 1) * n].copy_from_slice(state);
        }
        returns.iter_mut().for_each(|r| *r = 0.0);
        for t in 0..horizon {
            for i in 0..pop {
                let src = (i * horizon + t) * m;
                self.actions[i * m..(i + 1) * m].copy_from_slice(&sequences[src..src + m]);
            }
            model.step_batch(&self.states, &self.actions, &mut self.next_states, &mut self.transitions)?;
            for ((ret, alive), tr) in returns.iter_mut().zip(self.alive.iter_mut()).zip(&self.transitions) {
                if *alive {
                    *ret += tr.reward;
                    *alive = !tr.done;
                }
            }
            if !self.alive.iter().any(|a| *a) {
                break;
            }
            std::mem::swap(&mut self.states, &mut self.next_states);
        }
        Ok(())
    }
}

fn check_common(method: &str, horizon: usize, population: usize) -> Result<()> {
    if horizon == 0 || population == 0 {
        return Err(CoreError::InvalidArgument(format!(
            "{method}: horizon and population must be ≥ 1 (got {horizon}, {population})"
        )));
    }
    Ok(())
}

fn shift_plan(plan: &mut [f64], m: usize) {
    let len = plan.len();
    plan.copy_within(m.., 0);
    if len >= 2 * m {
        plan.copy_within(len - 2 * m..len - m, len - m);
    }
}

/// Settings of [`RandomShooting`].
#[derive(Clone, Debug, PartialEq)]
pub struct RandomShootingOptions {
    /// Planning horizon.
    pub horizon: usize,
    /// Random sequences drawn per optimisation.
    pub population: usize,
    /// Seed of the sampler.
    pub seed: u64,
}

/// Random shooting: draw `population` uniform action sequences (plus the warm-started
/// previous plan) and keep the one with the highest simulated return (§9.3, "guess and
/// check"). Works with Discrete and bounded Box action spaces.
#[derive(Clone, Debug)]
pub struct RandomShooting {
    options: RandomShootingOptions,
    domain: ActionDomain,
    plan: Vec<f64>,
    has_plan: bool,
    sequences: Vec<f64>,
    returns: Vec<f64>,
    rng: DeepRng,
    evaluator: PopulationEvaluator,
}

impl RandomShooting {
    /// A random-shooting planner for `action_space`.
    pub fn new(action_space: &Space, options: RandomShootingOptions) -> Result<Self> {
        check_common("random shooting", options.horizon, options.population)?;
        let domain = ActionDomain::from_space(action_space, "random shooting", true)?;
        let m = domain.dim();
        let plan = domain.center().repeat(options.horizon);
        let pop = options.population + 1;
        Ok(Self {
            rng: DeepRng::seed_from_u64(options.seed),
            sequences: vec![0.0; pop * options.horizon * m],
            returns: vec![0.0; pop],
            plan,
            has_plan: false,
            domain,
            options,
            evaluator: PopulationEvaluator::default(),
        })
    }
}

impl SequenceOptimizer for RandomShooting {
    fn horizon(&self) -> usize {
        self.options.horizon
    }

    fn action_dim(&self) -> usize {
        self.domain.dim()
    }

    fn optimize<M: DynamicsModel + ?Sized>(&mut self, model: &mut M, state: &[f64]) -> Result<f64> {
        let m = self.domain.dim();
        check_model_action_dim("random shooting", model.action_dim(), m)?;
        let len = self.options.horizon * m;
        // Candidate 0 is the previous plan (so MPC never does worse than the shifted plan).
        self.sequences[..len].copy_from_slice(&self.plan);
        for (i, v) in self.sequences[len..].iter_mut().enumerate() {
            *v = self.domain.sample(i % m, &mut self.rng);
        }
        let pop = if self.has_plan { self.options.population + 1 } else { self.options.population };
        let offset = if self.has_plan { 0 } else { 1 };
        let (seqs, returns) = (&self.sequences[offset * len..], &mut self.returns[..pop]);
        self.evaluator.evaluate(model, state, seqs, self.options.horizon, returns)?;
        let best = argmax(returns);
        let best_return = returns[best];
        self.plan.copy_from_slice(&seqs[best * len..(best + 1) * len]);
        self.has_plan = true;
        Ok(best_return)
    }

    fn plan(&self) -> &[f64] {
        &self.plan
    }

    fn shift(&mut self) {
        shift_plan(&mut self.plan, self.domain.dim());
    }

    fn reset(&mut self) {
        self.plan = self.domain.center().repeat(self.options.horizon);
        self.has_plan = false;
    }
}

pub(crate) fn check_model_action_dim(method: &str, model: usize, planner: usize) -> Result<()> {
    if model != planner {
        return Err(CoreError::Shape(format!("{method} was built for {planner} action values, the model has {model}")));
    }
    Ok(())
}

/// Index of the largest value (the first on ties; NaN never wins).
pub(crate) fn argmax(v: &[f64]) -> usize {
    let mut best = 0;
    for (i, x) in v.iter().enumerate() {
        if *x > v[best] || v[best].is_nan() {
            best = i;
        }
    }
    best
}

/// Settings of [`Cem`].
#[derive(Clone, Debug, PartialEq)]
pub struct CemOptions {
    /// Planning horizon.
    pub horizon: usize,
    /// Sequences sampled per iteration.
    pub population: usize,
    /// Fraction of the population kept as elites (`M = ⌈fraction · population⌉ ≥ 1`).
    pub elite_fraction: f64,
    /// Sample–select–refit rounds per optimisation.
    pub iterations: usize,
    /// Smoothing `α`: the new mean/std is `α · fit + (1 − α) · old`.
    pub smoothing: f64,
    /// Initial standard deviation, as a fraction of each coordinate's half range.
    pub initial_std: f64,
    /// Lower bound on the standard deviation (same units), so the search never collapses.
    pub min_std: f64,
    /// Seed of the sampler.
    pub seed: u64,
}

impl Default for CemOptions {
    fn default() -> Self {
        Self {
            horizon: 30,
            population: 200,
            elite_fraction: 0.1,
            iterations: 5,
            smoothing: 0.9,
            initial_std: 0.5,
            min_std: 0.02,
            seed: 0,
        }
    }
}

/// The cross-entropy method over action sequences (§9.3): sample from a diagonal
/// Gaussian `p(A)`, evaluate `J(A_i)` by simulation, refit mean and variance to the `M`
/// elites, repeat. The plan is the final mean; the warm start shifts it.
#[derive(Clone, Debug)]
pub struct Cem {
    options: CemOptions,
    domain: ActionDomain,
    mean: Vec<f64>,
    std: Vec<f64>,
    sequences: Vec<f64>,
    returns: Vec<f64>,
    order: Vec<usize>,
    rng: DeepRng,
    evaluator: PopulationEvaluator,
}

impl Cem {
    /// A CEM planner for a bounded Box `action_space`.
    pub fn new(action_space: &Space, options: CemOptions) -> Result<Self> {
        check_common("CEM", options.horizon, options.population)?;
        let o = &options;
        let in_unit = |v: f64| v > 0.0 && v <= 1.0;
        let valid = in_unit(o.elite_fraction)
            && in_unit(o.smoothing)
            && o.initial_std > 0.0
            && o.initial_std.is_finite()
            && o.min_std >= 0.0
            && o.min_std <= o.initial_std
            && o.iterations > 0;
        if !valid {
            return Err(CoreError::InvalidArgument(format!(
                "CEM options: need 0 < elite_fraction ≤ 1, 0 < smoothing ≤ 1, initial_std > 0, \
                 0 ≤ min_std ≤ initial_std and iterations ≥ 1, got {o:?}"
            )));
        }
        let domain = ActionDomain::from_space(action_space, "CEM", false)?;
        let m = domain.dim();
        let mut cem = Self {
            rng: DeepRng::seed_from_u64(options.seed),
            mean: Vec::new(),
            std: Vec::new(),
            sequences: vec![0.0; options.population * options.horizon * m],
            returns: vec![0.0; options.population],
            order: (0..options.population).collect(),
            domain,
            options,
            evaluator: PopulationEvaluator::default(),
        };
        cem.reset();
        Ok(cem)
    }

    /// Number of elites `M`.
    pub fn elites(&self) -> usize {
        ((self.options.elite_fraction * self.options.population as f64).ceil() as usize)
            .clamp(1, self.options.population)
    }

    fn initial_std(&self, j: usize) -> f64 {
        self.options.initial_std * self.domain.half_range(j)
    }
}

impl SequenceOptimizer for Cem {
    fn horizon(&self) -> usize {
        self.options.horizon
    }

    fn action_dim(&self) -> usize {
        self.domain.dim()
    }

    fn optimize<M: DynamicsModel + ?Sized>(&mut self, model: &mut M, state: &[f64]) -> Result<f64> {
        let m = self.domain.dim();
        check_model_action_dim("CEM", model.action_dim(), m)?;
        let (horizon, pop) = (self.options.horizon, self.options.population);
        let len = horizon * m;
        let elites = self.elites();
        let alpha = self.options.smoothing;
        // A fresh spread each optimisation; the mean carries the warm start.
        for (i, s) in self.std.iter_mut().enumerate() {
            *s = self.options.initial_std * self.domain.half_range(i % m);
        }
        for _ in 0..self.options.iterations {
            for p in 0..pop {
                for i in 0..len {
                    let v = self.mean[i] + self.std[i] * standard_normal(&mut self.rng);
                    self.sequences[p * len + i] = self.domain.clamp(i % m, v);
                }
            }
            // Sample 0 is the current mean itself, so the elites never lose it.
            self.sequences[..len].copy_from_slice(&self.mean);
            self.evaluator.evaluate(model, state, &self.sequences, horizon, &mut self.returns)?;
            let returns = &self.returns;
            self.order.sort_unstable_by(|&a, &b| returns[b].total_cmp(&returns[a]));
            for i in 0..len {
                let mut mu = 0.0;
                for &e in &self.order[..elites] {
                    mu += self.sequences[e * len + i];
                }
                mu /= elites as f64;
                let mut var = 0.0;
                for &e in &self.order[..elites] {
                    let d = self.sequences[e * len + i] - mu;
                    var += d * d;
                }
                let sd = (var / elites as f64).sqrt();
                let min_sd = self.options.min_std * self.domain.half_range(i % m);
                self.mean[i] = alpha * mu + (1.0 - alpha) * self.mean[i];
                self.std[i] = (alpha * sd + (1.0 - alpha) * self.std[i]).max(min_sd);
            }
        }
        let mut ret = [0.0];
        self.evaluator.evaluate(model, state, &self.mean, horizon, &mut ret)?;
        Ok(ret[0])
    }

    fn plan(&self) -> &[f64] {
        &self.mean
    }

    fn shift(&mut self) {
        shift_plan(&mut self.mean, self.domain.dim());
    }

    fn reset(&mut self) {
        let m = self.domain.dim();
        self.mean = self.domain.center().repeat(self.options.horizon);
        self.std = (0..self.options.horizon * m).map(|i| self.initial_std(i % m)).collect();
    }

    fn save_snapshot(&self, out: &mut SnapshotWriter) -> Result<()> {
        out.section("Cem");
        out.f64s(&self.mean);
        out.f64s(&self.std);
        out.rng(&self.rng);
        Ok(())
    }

    fn load_snapshot(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        input.section("Cem")?;
        input.f64s_into(&mut self.mean, "CEM mean")?;
        input.f64s_into(&mut self.std, "CEM std")?;
        self.rng = input.rng()?;
        Ok(())
    }
}
