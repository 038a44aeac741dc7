//! k-armed bandits as environments: [`BernoulliBandit`] (arm `i` pays 1 with
//! probability `p_i`, else 0) and [`GaussianBandit`] (arm `i` pays `N(μ_i, σ_i²)`).
//!
//! The observation is the constant `0` of a `Discrete(1)` space; the action is the arm.
//! An episode is `horizon` pulls (default 1) and *terminates* after the last one: the
//! horizon is part of the problem, not a time limit.

use rand::{RngExt, SeedableRng};

use deeprl_core::env::check_action;
use deeprl_core::seeding::DeepRng;
use deeprl_core::space::Space;
use deeprl_core::tabular::{TabularMdp, Transition};
use deeprl_core::{Action, CoreError, Env, EnvSpec, Result, StepOutcome};

use crate::linear_gaussian::standard_normal;
use crate::options::{EnvOption, EnvOptions, finish};

/// Episode bookkeeping shared by both bandits.
#[derive(Clone, Debug)]
struct BanditCore {
    spec: EnvSpec,
    observation_space: Space,
    action_space: Space,
    means: Vec<f64>,
    horizon: usize,
    pulls: usize,
    started: bool,
    rng: DeepRng,
    /// One state, each arm a self-loop: the arms' reward distributions (Bernoulli) or
    /// means (Gaussian), for methods that need the true means (regret) or plan with them.
    mdp: TabularMdp,
}

impl BanditCore {
    /// `bernoulli`: rewards are 1 with probability `means[i]`, else 0 (listed as two
    /// outcomes in the table); otherwise the table holds each arm's mean.
    fn new(id: &str, means: Vec<f64>, bernoulli: bool) -> Self {
        let arm = |mean: f64| {
            let outcome = |prob, reward| Transition { prob, next_state: 0, reward, terminated: true };
            if bernoulli { vec![outcome(mean, 1.0), outcome(1.0 - mean, 0.0)] } else { vec![outcome(1.0, mean)] }
        };
        let mdp = TabularMdp {
            n_states: 1,
            n_actions: means.len(),
            transitions: vec![means.iter().map(|m| arm(*m)).collect()],
            initial: vec![1.0],
            state_features: None,
        };
        Self {
            spec: EnvSpec::new(id),
            observation_space: Space::Discrete(1),
            action_space: Space::Discrete(means.len()),
            means,
            horizon: 1,
            pulls: 0,
            started: false,
            rng: DeepRng::seed_from_u64(0),
            mdp,
        }
    }

    fn set_horizon(&mut self, horizon: usize) -> Result<()> {
        if horizon == 0 {
            return Err(CoreError::InvalidArgument(format!("{}: horizon must be at least 1 pull", self.spec.id)));
        }
        self.horizon = horizon;
        // With several pulls an episode ends by counting pulls, which one state cannot say:
        // the table then describes the continuing problem.
        for outcomes in &mut self.mdp.transitions[0] {
            for t in outcomes {
                t.terminated = horizon == 1;
            }
        }
        Ok(())
    }

    fn write_obs(&self, obs: &mut [f32]) -> Result<()> {
        match obs {
            [slot] => {
                *slot = 0.0;
                Ok(())
            }
            _ => Err(CoreError::Shape(format!(
                "{}: observation buffer has {} values, expected 1",
                self.spec.id,
                obs.len()
            ))),
        }
    }

    fn reset(&mut self, seed: Option<u64>, obs: &mut [f32]) -> Result<()> {
        if let Some(seed) = seed {
            self.rng = DeepRng::seed_from_u64(seed);
        }
        self.pulls = 0;
        self.started = true;
        self.write_obs(obs)
    }

    /// Validates the pull and returns the arm; the caller draws the reward.
    fn begin_pull(&mut self, action: &Action) -> Result<usize> {
        check_action(&self.spec.id, &self.action_space, action)?;
        if !self.started || self.pulls >= self.horizon {
            let reason = if self.started { "the episode has ended; call reset" } else { "step called before reset" };
            return Err(CoreError::NeedsReset { env: self.spec.id.clone(), reason: reason.into() });
        }
        Ok(action.as_discrete().unwrap_or_default())
    }

    fn end_pull(&mut self, reward: f64, obs: &mut [f32]) -> Result<StepOutcome> {
        self.pulls += 1;
        self.write_obs(obs)?;
        Ok(StepOutcome { reward, terminated: self.pulls >= self.horizon, truncated: false })
    }

    /// Lowest-index arm with the largest mean.
    fn optimal_arm(&self) -> usize {
        self.means.iter().enumerate().fold(0, |best, (i, m)| if *m > self.means[best] { i } else { best })
    }

    fn regret(&self, arm: usize) -> Result<f64> {
        match self.means.get(arm) {
            Some(m) => Ok(self.means[self.optimal_arm()] - m),
            None => Err(CoreError::InvalidArgument(format!(
                "{}: arm {arm} is out of range 0..{}",
                self.spec.id,
                self.means.len()
            ))),
        }
    }
}

/// Implements the [`Env`] methods both bandits share (all but `step_into`).
macro_rules! bandit_env_common {
    () => {
        fn spec(&self) -> &EnvSpec {
            &self.core.spec
        }
        fn observation_space(&self) -> &Space {
            &self.core.observation_space
        }
        fn action_space(&self) -> &Space {
            &self.core.action_space
        }
        fn reset_into(&mut self, seed: Option<u64>, obs: &mut [f32]) -> Result<()> {
            self.core.reset(seed, obs)
        }
        fn boxed_clone(&self) -> Option<Box<dyn Env>> {
            Some(Box::new(self.clone()))
        }
        fn save_snapshot(&self, out: &mut deeprl_core::snapshot::SnapshotWriter) -> Result<()> {
            out.section(&self.core.spec.id);
            out.usize(self.core.pulls);
            out.bool(self.core.started);
            out.rng(&self.core.rng);
            Ok(())
        }
        fn load_snapshot(&mut self, input: &mut deeprl_core::snapshot::SnapshotReader<'_>) -> Result<()> {
            input.section(&self.core.spec.id)?;
            self.core.pulls = input.usize()?;
            self.core.started = input.bool()?;
            self.core.rng = input.rng()?;
            Ok(())
        }
        fn elapsed_steps(&self) -> Option<usize> {
            Some(self.core.pulls)
        }
        fn mdp(&self) -> Option<&TabularMdp> {
            Some(&self.core.mdp)
        }
        fn tabular_state(&self) -> Option<usize> {
            Some(0)
        }
    };
}

/// A k-armed Bernoulli bandit (`BernoulliBandit-v0`).
#[derive(Clone, Debug)]
pub struct BernoulliBandit {
    core: BanditCore,
}

impl BernoulliBandit {
    /// A bandit whose arm `i` pays 1 with probability `probs[i]`; errors without arms or
    /// with a probability outside `[0, 1]`.
    pub fn new(probs: Vec<f64>) -> Result<Self> {
        if probs.is_empty() {
            return Err(CoreError::InvalidArgument("BernoulliBandit-v0: needs at least one arm".into()));
        }
        if let Some(i) = probs.iter().position(|p| !(0.0..=1.0).contains(p)) {
            return Err(CoreError::InvalidArgument(format!(
                "BernoulliBandit-v0: probability {} of arm {i} is outside [0, 1]",
                probs[i]
            )));
        }
        Ok(Self { core: BanditCore::new("BernoulliBandit-v0", probs, true) })
    }

    /// `k` arms with probabilities drawn uniformly from `[0, 1)` with `seed`.
    pub fn random(k: usize, seed: u64) -> Result<Self> {
        let mut rng = DeepRng::seed_from_u64(seed);
        Self::new((0..k).map(|_| rng.random::<f64>()).collect())
    }

    /// Sets the number of pulls per episode (at least 1).
    pub fn with_horizon(mut self, horizon: usize) -> Result<Self> {
        self.core.set_horizon(horizon)?;
        Ok(self)
    }

    /// Replaces the spec (id, time limit, reward threshold).
    pub fn with_spec(mut self, spec: EnvSpec) -> Self {
        self.core.spec = spec;
        self
    }

    /// Expected reward of each arm (its probability).
    pub fn arm_means(&self) -> &[f64] {
        &self.core.means
    }

    /// The arm with the highest probability (the lowest index among ties).
    pub fn optimal_arm(&self) -> usize {
        self.core.optimal_arm()
    }

    /// Expected regret of one pull of `arm`: `max_i p_i - p_arm`.
    pub fn regret(&self, arm: usize) -> Result<f64> {
        self.core.regret(arm)
    }

    /// Pulls per episode.
    pub fn horizon(&self) -> usize {
        self.core.horizon
    }
}

impl Env for BernoulliBandit {
    bandit_env_common!();

    fn step_into(&mut self, action: &Action, obs: &mut [f32]) -> Result<StepOutcome> {
        let arm = self.core.begin_pull(action)?;
        let reward = if self.core.rng.random::<f64>() < self.core.means[arm] { 1.0 } else { 0.0 };
        self.core.end_pull(reward, obs)
    }
}

/// A k-armed Gaussian bandit (`GaussianBandit-v0`).
#[derive(Clone, Debug)]
pub struct GaussianBandit {
    core: BanditCore,
    stds: Vec<f64>,
}

impl GaussianBandit {
    /// A bandit whose arm `i` pays `N(means[i], stds[i]²)`; errors without arms, with
    /// lengths that differ, a non-finite mean or a negative or non-finite deviation.
    pub fn new(means: Vec<f64>, stds: Vec<f64>) -> Result<Self> {
        let bad = |reason: String| CoreError::InvalidArgument(format!("GaussianBandit-v0: {reason}"));
        if means.is_empty() {
            return Err(bad("needs at least one arm".into()));
        }
        if means.len() != stds.len() {
            return Err(bad(format!("{} means but {} standard deviations", means.len(), stds.len())));
        }
        if let Some(i) = means.iter().position(|m| !m.is_finite()) {
            return Err(bad(format!("mean {} of arm {i} is not finite", means[i])));
        }
        if let Some(i) = stds.iter().position(|s| !s.is_finite() || *s < 0.0) {
            return Err(bad(format!("standard deviation {} of arm {i} is not a finite value >= 0", stds[i])));
        }
        Ok(Self { core: BanditCore::new("GaussianBandit-v0", means, false), stds })
    }

    /// All arms with the same standard deviation.
    pub fn with_common_std(means: Vec<f64>, std: f64) -> Result<Self> {
        let stds = vec![std; means.len()];
        Self::new(means, stds)
    }

    /// The k-armed testbed of Sutton & Barto (2.3): means drawn from `N(0, 1)` with
    /// `seed`, unit deviations.
    pub fn random(k: usize, seed: u64) -> Result<Self> {
        let mut rng = DeepRng::seed_from_u64(seed);
        Self::with_common_std((0..k).map(|_| standard_normal(&mut rng)).collect(), 1.0)
    }

    /// Sets the number of pulls per episode (at least 1).
    pub fn with_horizon(mut self, horizon: usize) -> Result<Self> {
        self.core.set_horizon(horizon)?;
        Ok(self)
    }

    /// Replaces the spec (id, time limit, reward threshold).
    pub fn with_spec(mut self, spec: EnvSpec) -> Self {
        self.core.spec = spec;
        self
    }

    /// Expected reward of each arm.
    pub fn arm_means(&self) -> &[f64] {
        &self.core.means
    }

    /// Standard deviation of each arm's reward.
    pub fn arm_stds(&self) -> &[f64] {
        &self.stds
    }

    /// The arm with the highest mean (the lowest index among ties).
    pub fn optimal_arm(&self) -> usize {
        self.core.optimal_arm()
    }

    /// Expected regret of one pull of `arm`: `max_i μ_i - μ_arm`.
    pub fn regret(&self, arm: usize) -> Result<f64> {
        self.core.regret(arm)
    }

    /// Pulls per episode.
    pub fn horizon(&self) -> usize {
        self.core.horizon
    }
}

impl Env for GaussianBandit {
    bandit_env_common!();

    fn step_into(&mut self, action: &Action, obs: &mut [f32]) -> Result<StepOutcome> {
        let arm = self.core.begin_pull(action)?;
        let reward = self.core.means[arm] + self.stds[arm] * standard_normal(&mut self.core.rng);
        self.core.end_pull(reward, obs)
    }
}

/// Options of `BernoulliBandit-v0` and `GaussianBandit-v0` in the registry.
pub(crate) const BANDIT_OPTIONS: &[EnvOption] = &[
    EnvOption::new("k", "10", "number of arms"),
    EnvOption::new("seed", "0", "seed of the random arm means (the instance, not the reward stream)"),
    EnvOption::new("horizon", "1", "pulls per episode"),
];

/// Registry builder of `BernoulliBandit-v0`: `k` arms with probabilities uniform in `[0, 1)`.
pub(crate) fn build_bernoulli_bandit(options: &EnvOptions, time_limit: bool) -> Result<Box<dyn Env>> {
    let (k, seed, horizon) = bandit_options(options)?;
    Ok(finish(BernoulliBandit::random(k, seed)?.with_horizon(horizon)?, time_limit))
}

/// Registry builder of `GaussianBandit-v0`: the Sutton & Barto k-armed testbed.
pub(crate) fn build_gaussian_bandit(options: &EnvOptions, time_limit: bool) -> Result<Box<dyn Env>> {
    let (k, seed, horizon) = bandit_options(options)?;
    Ok(finish(GaussianBandit::random(k, seed)?.with_horizon(horizon)?, time_limit))
}

fn bandit_options(options: &EnvOptions) -> Result<(usize, u64, usize)> {
    let seed = options.usize_or("seed", 0)? as u64;
    Ok((options.usize_or("k", 10)?, seed, options.usize_or("horizon", 1)?))
}
