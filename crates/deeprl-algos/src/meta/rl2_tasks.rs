//! RL²'s task family and its baselines: random finite MDPs (a Bernoulli bandit is the one-state,
//! one-step case), a trial of `episodes` episodes of one of them, the regret of a trial against
//! the MDP's optimal plan, and the §17 strategies that learn within a trial from scratch.

use deeprl_control::exploration::{BanditAgent, BanditStrategy, FiniteMdp, PsrlAgent, RewardModel};
use deeprl_core::seeding::{DeepRng, SeedSequence};
use rand::RngExt;

use super::rl2_config::Rl2Config;
use crate::harness::{HarnessError, Result};

/// One task being played: its MDP, the optimal value of an episode from each state, where the
/// agent is, and the expected return it has collected against the optimum.
pub(crate) struct TrialWalker {
    pub(crate) mdp: FiniteMdp,
    /// `V*_H(s)`: the optimal expected return of a whole episode from `s`.
    optimal: Vec<f64>,
    pub(crate) state: usize,
    /// `Σ (V*_H(s_0) − Σ_t r̄(s_t, a_t))` over the episodes so far (expected rewards, so the
    /// rewards' noise stays out of the regret).
    regret: f64,
}

impl TrialWalker {
    /// A walker for `mdp` with episodes of `horizon` steps.
    pub(crate) fn new(mdp: FiniteMdp, horizon: usize) -> Self {
        let (values, _) = mdp.plan(horizon);
        let optimal = values[horizon * mdp.states..].to_vec();
        Self { mdp, optimal, state: 0, regret: 0.0 }
    }

    /// Starts an episode in a uniformly drawn state (the only one of a bandit).
    pub(crate) fn begin_episode(&mut self, rng: &mut DeepRng) {
        self.state = if self.mdp.states == 1 { 0 } else { rng.random_range(0..self.mdp.states) };
        self.regret += self.optimal[self.state];
    }

    /// Takes `action`: returns the Bernoulli reward and moves to the next state.
    pub(crate) fn step(&mut self, action: usize, rng: &mut DeepRng) -> f64 {
        let mean = self.mdp.reward_means[self.state * self.mdp.actions + action];
        self.regret -= mean;
        let reward = f64::from(u8::from(rng.random::<f64>() < mean));
        self.state = self.mdp.sample_next(self.state, action, rng);
        reward
    }

    /// The regret of the episodes played so far.
    pub(crate) fn regret(&self) -> f64 {
        self.regret
    }
}

/// `n` random MDPs of the config's size.
pub(crate) fn draw_tasks(n: usize, config: &Rl2Config, rng: &mut DeepRng) -> Result<Vec<FiniteMdp>> {
    (0..n)
        .map(|_| {
            FiniteMdp::random(config.states, config.actions, rng)
                .map_err(|e| HarnessError::algorithm("a random MDP", e))
        })
        .collect()
}

/// A strategy that learns within a trial from scratch, RL²'s yardstick.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum Baseline {
    /// Uniformly random actions.
    Uniform,
    /// Posterior sampling for RL (§17.2.5): Thompson sampling over whole MDPs.
    Psrl,
    /// A bandit strategy of §17.1 (one-state, one-step tasks only).
    Bandit(BanditStrategy),
}

impl Baseline {
    /// The name the outcome and tables use.
    pub(crate) fn name(self) -> &'static str {
        match self {
            Self::Uniform => "uniform",
            Self::Psrl => "psrl",
            Self::Bandit(s) => s.name(),
        }
    }

    /// The baselines that apply to `config`'s tasks: Thompson sampling and UCB1 on bandits,
    /// PSRL (on a bandit it is Thompson sampling) on MDPs, uniform actions on both.
    pub(crate) fn for_config(config: &Rl2Config) -> Vec<Self> {
        if config.is_bandit() {
            vec![Self::Bandit(BanditStrategy::Thompson), Self::Bandit(BanditStrategy::Ucb { c: 1.0 }), Self::Uniform]
        } else {
            vec![Self::Psrl, Self::Uniform]
        }
    }
}

/// One agent of a baseline for one trial.
enum BaselineAgent {
    Uniform,
    Psrl(Box<PsrlAgent>),
    Bandit(Box<BanditAgent>),
}

/// The mean cumulative regret after each episode of `baseline` on `tasks`.
pub(crate) fn baseline_regret(
    baseline: Baseline,
    tasks: &[FiniteMdp],
    config: &Rl2Config,
    seed: u64,
) -> Result<Vec<f64>> {
    let wrap = |e| HarnessError::algorithm(format!("the {} baseline", baseline.name()), e);
    let mut curve = vec![0.0; config.episodes];
    let mut rng = SeedSequence::new(seed).rng("rl2.baseline");
    for (i, mdp) in tasks.iter().enumerate() {
        let agent_seed = seed ^ (i as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15);
        let mut agent = match baseline {
            Baseline::Uniform => BaselineAgent::Uniform,
            Baseline::Psrl => BaselineAgent::Psrl(Box::new(
                PsrlAgent::new(mdp.states, mdp.actions, config.episode_steps, agent_seed).map_err(wrap)?,
            )),
            Baseline::Bandit(strategy) => BaselineAgent::Bandit(Box::new(
                BanditAgent::new(mdp.actions, strategy, RewardModel::Bernoulli, agent_seed).map_err(wrap)?,
            )),
        };
        let mut walker = TrialWalker::new(mdp.clone(), config.episode_steps);
        for slot in curve.iter_mut() {
            walker.begin_episode(&mut rng);
            if let BaselineAgent::Psrl(psrl) = &mut agent {
                psrl.begin_episode().map_err(wrap)?;
            }
            for t in 0..config.episode_steps {
                let s = walker.state;
                let action = match &mut agent {
                    BaselineAgent::Uniform => rng.random_range(0..mdp.actions),
                    BaselineAgent::Psrl(psrl) => psrl.act(s, t),
                    BaselineAgent::Bandit(bandit) => bandit.select(),
                };
                let reward = walker.step(action, &mut rng);
                match &mut agent {
                    BaselineAgent::Uniform => {}
                    BaselineAgent::Psrl(psrl) => psrl.observe(s, action, reward, walker.state),
                    BaselineAgent::Bandit(bandit) => bandit.update(action, reward).map_err(wrap)?,
                }
            }
            *slot += walker.regret() / tasks.len() as f64;
        }
    }
    Ok(curve)
}
