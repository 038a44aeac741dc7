//! Exploration in multi-armed bandits (notes §17.1): ε-greedy, optimism (UCB), posterior
//! sampling (Thompson) and information-directed sampling, with the regret of §17.1
//! measured against the arms' true means.
//!
//! A [`BanditAgent`] keeps per-arm statistics and a posterior of the family its
//! [`RewardModel`] names: Beta for rewards in `[0, 1]` (conjugate to Bernoulli arms;
//! a reward `r` counts as `r` successes and `1 − r` failures), Normal with known noise for
//! Gaussian arms. [`run_bandit`] plays it against any environment whose `mdp()` gives the
//! arms' expected rewards, such as `BernoulliBandit-v0` and `GaussianBandit-v0`.

use deeprl_core::seeding::{DeepRng, SeedSequence};
use deeprl_core::{Action, Env};
use rand::RngExt;
use rand_distr::{Beta, Distribution, Normal};
use serde::{Deserialize, Serialize};

use super::special::{beta_entropy, normal_entropy};
use super::{ExplorationError, Result, invalid_option};

/// How the agent chooses the next arm.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum BanditStrategy {
    /// A uniformly random arm with probability `epsilon`, else the best empirical mean:
    /// constant exploration, so regret grows linearly.
    EpsilonGreedy {
        /// Probability of a random arm.
        epsilon: f64,
    },
    /// Optimism in the face of uncertainty (§17.1.1): `argmax_a μ̂_a + c √(2 ln t / N(a))`
    /// after pulling every arm once; `c = 1` is UCB1, whose regret is `O(log T)`.
    Ucb {
        /// Width of the confidence bonus.
        c: f64,
    },
    /// Posterior sampling (§17.1.2): draw every arm's parameter from the posterior, pull
    /// the arm that is best under the draw, update the posterior.
    Thompson,
    /// Information-directed sampling (§17.1.3): `argmin_a Δ(a)² / g(a)` with the expected
    /// regret `Δ(a) = E[r(a*) − r(a)]` estimated from `samples` posterior draws and the
    /// information gain `g(a) = IG(θ_a, r_a | a)` in closed form. Information about an
    /// arm's own mean, as the notes define it, can lock onto a good arm when the best one's
    /// first rewards were unlucky (BENCHMARKS.md); Thompson sampling does not.
    InformationDirected {
        /// Posterior draws per step that estimate `E[max_a θ_a]`.
        samples: usize,
    },
}

impl BanditStrategy {
    /// Every strategy by its command-line name: `epsilon-greedy`, `ucb`, `thompson`, `ids`,
    /// with the defaults ε = 0.1, c = 1 and 256 draws.
    pub fn parse(name: &str) -> Result<Self> {
        match name {
            "epsilon-greedy" | "egreedy" => Ok(Self::EpsilonGreedy { epsilon: 0.1 }),
            "ucb" | "ucb1" => Ok(Self::Ucb { c: 1.0 }),
            "thompson" => Ok(Self::Thompson),
            "ids" | "information-directed" => Ok(Self::InformationDirected { samples: 256 }),
            other => Err(invalid_option(
                "strategy",
                format!("unknown bandit strategy {other:?}; expected one of: {}", Self::NAMES.join(", ")),
            )),
        }
    }

    /// The names [`BanditStrategy::parse`] accepts (canonical forms).
    pub const NAMES: [&'static str; 4] = ["epsilon-greedy", "ucb", "thompson", "ids"];

    /// The canonical name.
    pub fn name(&self) -> &'static str {
        match self {
            Self::EpsilonGreedy { .. } => "epsilon-greedy",
            Self::Ucb { .. } => "ucb",
            Self::Thompson => "thompson",
            Self::InformationDirected { .. } => "ids",
        }
    }

    fn validate(&self) -> Result<()> {
        match *self {
            Self::EpsilonGreedy { epsilon } if !(0.0..=1.0).contains(&epsilon) => {
                Err(invalid_option("epsilon", format!("must lie in [0, 1], got {epsilon}")))
            }
            Self::Ucb { c } if !(c.is_finite() && c >= 0.0) => {
                Err(invalid_option("c", format!("must be finite and ≥ 0, got {c}")))
            }
            Self::InformationDirected { samples: 0 } => Err(invalid_option("samples", "must be at least 1")),
            _ => Ok(()),
        }
    }
}

/// The agent's model of an arm's rewards, which fixes the posterior of Thompson sampling
/// and information-directed sampling.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum RewardModel {
    /// Rewards in `[0, 1]` with a uniform `Beta(1, 1)` prior on each arm's mean.
    Bernoulli,
    /// Gaussian rewards of known standard deviation `noise_std` with a `N(0, prior_std²)`
    /// prior on each arm's mean.
    Gaussian {
        /// Standard deviation of a reward around its arm's mean.
        noise_std: f64,
        /// Standard deviation of the prior on a mean.
        prior_std: f64,
    },
}

impl RewardModel {
    fn validate(&self) -> Result<()> {
        if let Self::Gaussian { noise_std, prior_std } = *self {
            for (name, value) in [("noise_std", noise_std), ("prior_std", prior_std)] {
                if !(value.is_finite() && value > 0.0) {
                    return Err(invalid_option(name, format!("must be finite and > 0, got {value}")));
                }
            }
        }
        Ok(())
    }
}

/// Per-arm statistics and the chosen strategy.
#[derive(Clone, Debug)]
pub struct BanditAgent {
    strategy: BanditStrategy,
    model: RewardModel,
    counts: Vec<u64>,
    sums: Vec<f64>,
    rng: DeepRng,
    /// Scratch: one posterior draw per arm.
    draws: Vec<f64>,
    /// Scratch: per-arm sums of `max_j θ_j − θ_a` over IDS's draws.
    regret_sums: Vec<f64>,
}

impl BanditAgent {
    /// An agent for `arms` arms; `seed` drives its own randomness (not the rewards').
    pub fn new(arms: usize, strategy: BanditStrategy, model: RewardModel, seed: u64) -> Result<Self> {
        if arms == 0 {
            return Err(invalid_option("arms", "a bandit needs at least one arm"));
        }
        strategy.validate()?;
        model.validate()?;
        Ok(Self {
            strategy,
            model,
            counts: vec![0; arms],
            sums: vec![0.0; arms],
            rng: SeedSequence::new(seed).rng("bandit-agent"),
            draws: vec![0.0; arms],
            regret_sums: Vec::with_capacity(arms),
        })
    }

    /// Number of arms.
    pub fn arms(&self) -> usize {
        self.counts.len()
    }

    /// Pulls of each arm so far.
    pub fn counts(&self) -> &[u64] {
        &self.counts
    }

    /// The empirical mean reward of `arm` (0 before its first pull).
    pub fn empirical_mean(&self, arm: usize) -> f64 {
        if self.counts[arm] == 0 { 0.0 } else { self.sums[arm] / self.counts[arm] as f64 }
    }

    /// Records the reward of one pull; a Bernoulli model takes rewards in `[0, 1]` only.
    pub fn update(&mut self, arm: usize, reward: f64) -> Result<()> {
        if arm >= self.arms() {
            return Err(invalid_option("arm", format!("arm {arm} is out of range 0..{}", self.arms())));
        }
        if !reward.is_finite() {
            return Err(invalid_option("reward", format!("arm {arm} paid a non-finite reward {reward}")));
        }
        if self.model == RewardModel::Bernoulli && !(0.0..=1.0).contains(&reward) {
            return Err(invalid_option(
                "reward",
                format!("arm {arm} paid {reward}, outside [0, 1]: use the Gaussian reward model for such rewards"),
            ));
        }
        self.counts[arm] += 1;
        self.sums[arm] += reward;
        Ok(())
    }

    /// Posterior `Beta(α, β)` of a Bernoulli arm: `1 + successes`, `1 + failures`.
    fn beta_posterior(&self, arm: usize) -> (f64, f64) {
        let successes = self.sums[arm];
        (1.0 + successes, 1.0 + self.counts[arm] as f64 - successes)
    }

    /// Posterior `N(mean, variance)` of a Gaussian arm (conjugate update with known noise).
    fn normal_posterior(&self, arm: usize, noise_std: f64, prior_std: f64) -> (f64, f64) {
        let noise_var = noise_std * noise_std;
        let precision = 1.0 / (prior_std * prior_std) + self.counts[arm] as f64 / noise_var;
        (self.sums[arm] / noise_var / precision, 1.0 / precision)
    }

    /// The posterior mean of `arm`'s expected reward.
    pub fn posterior_mean(&self, arm: usize) -> f64 {
        match self.model {
            RewardModel::Bernoulli => {
                let (a, b) = self.beta_posterior(arm);
                a / (a + b)
            }
            RewardModel::Gaussian { noise_std, prior_std } => self.normal_posterior(arm, noise_std, prior_std).0,
        }
    }

    /// `g(a) = IG(θ_a, r_a | a)` (§17.1.3): the expected drop in the entropy of `arm`'s
    /// posterior from observing one more of its rewards.
    pub fn information_gain(&self, arm: usize) -> f64 {
        match self.model {
            RewardModel::Bernoulli => {
                let (a, b) = self.beta_posterior(arm);
                let p_success = a / (a + b);
                let after = p_success * beta_entropy(a + 1.0, b) + (1.0 - p_success) * beta_entropy(a, b + 1.0);
                beta_entropy(a, b) - after
            }
            RewardModel::Gaussian { noise_std, prior_std } => {
                // The posterior variance after one more reward does not depend on the reward.
                let (_, var) = self.normal_posterior(arm, noise_std, prior_std);
                let var_after = 1.0 / (1.0 / var + 1.0 / (noise_std * noise_std));
                normal_entropy(var) - normal_entropy(var_after)
            }
        }
    }

    /// Fills `self.draws` with one posterior draw of every arm's mean.
    fn draw_posterior(&mut self) {
        for arm in 0..self.arms() {
            self.draws[arm] = match self.model {
                RewardModel::Bernoulli => {
                    let (a, b) = self.beta_posterior(arm);
                    // α, β ≥ 1 always, so the distribution is valid.
                    Beta::new(a, b).map_or(a / (a + b), |d| d.sample(&mut self.rng))
                }
                RewardModel::Gaussian { noise_std, prior_std } => {
                    let (m, v) = self.normal_posterior(arm, noise_std, prior_std);
                    Normal::new(m, v.sqrt()).map_or(m, |d| d.sample(&mut self.rng))
                }
            };
        }
    }

    /// The arm to pull next.
    pub fn select(&mut self) -> usize {
        let arms = self.arms();
        match self.strategy {
            BanditStrategy::EpsilonGreedy { epsilon } => {
                if self.rng.random::<f64>() < epsilon {
                    self.rng.random_range(0..arms)
                } else {
                    argmax((0..arms).map(|a| self.empirical_mean(a)))
                }
            }
            BanditStrategy::Ucb { c } => {
                if let Some(untried) = self.counts.iter().position(|&n| n == 0) {
                    return untried;
                }
                // §17.1.1: μ̂_a + √(2 ln T / N(a)), T the number of pulls so far.
                let ln_t = (self.counts.iter().sum::<u64>() as f64).ln();
                argmax((0..arms).map(|a| self.empirical_mean(a) + c * (2.0 * ln_t / self.counts[a] as f64).sqrt()))
            }
            BanditStrategy::Thompson => {
                self.draw_posterior();
                argmax(self.draws.iter().copied())
            }
            BanditStrategy::InformationDirected { samples } => {
                // Δ(a) = E[max_j θ_j − θ_a], both terms from the same posterior draws: each
                // draw's term is ≥ 0, so Δ(a) = 0 only for an arm that was best in every draw
                // (a separate estimate of E[max_j θ_j] can fall below the best posterior mean
                // by sampling noise, and a zero Δ then locks onto that arm for good).
                let mut regret = std::mem::take(&mut self.regret_sums);
                regret.clear();
                regret.resize(arms, 0.0);
                for _ in 0..samples {
                    self.draw_posterior();
                    let best = self.draws.iter().copied().fold(f64::NEG_INFINITY, f64::max);
                    for (sum, theta) in regret.iter_mut().zip(&self.draws) {
                        *sum += best - theta;
                    }
                }
                let ratio = |a: usize| {
                    let delta = regret[a] / samples as f64;
                    let gain = self.information_gain(a);
                    if gain > 0.0 { delta * delta / gain } else { f64::INFINITY }
                };
                let choice = argmax((0..arms).map(|a| -ratio(a)));
                self.regret_sums = regret;
                choice
            }
        }
    }
}

/// Index of the largest value (the first among ties).
fn argmax(values: impl Iterator<Item = f64>) -> usize {
    let mut best = (0, f64::NEG_INFINITY);
    for (i, v) in values.enumerate() {
        if v > best.1 {
            best = (i, v);
        }
    }
    best.0
}

/// What one run of [`run_bandit`] measured.
#[derive(Clone, Debug, PartialEq)]
pub struct BanditReport {
    /// The strategy's name.
    pub strategy: String,
    /// Expected reward of every arm (from the environment's `mdp()`).
    pub arm_means: Vec<f64>,
    /// Pulls of each arm.
    pub counts: Vec<u64>,
    /// `Σ_t (max_a μ_a − μ_{a_t})` after each pull: the expected regret of the arms chosen
    /// (the pseudo-regret; it has none of the rewards' noise).
    pub pseudo_regret: Vec<f64>,
    /// `T max_a μ_a − Σ_t r_t` at the end: §17.1's regret, with the rewards received.
    pub regret: f64,
    /// Sum of the rewards received.
    pub total_reward: f64,
}

impl BanditReport {
    /// The pseudo-regret after all pulls.
    pub fn final_pseudo_regret(&self) -> f64 {
        self.pseudo_regret.last().copied().unwrap_or(0.0)
    }

    /// The fraction of pulls that went to an optimal arm.
    pub fn optimal_fraction(&self) -> f64 {
        let best = self.arm_means.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let total: u64 = self.counts.iter().sum();
        let optimal: u64 = self.counts.iter().zip(&self.arm_means).filter(|(_, m)| **m == best).map(|(n, _)| n).sum();
        if total == 0 { 0.0 } else { optimal as f64 / total as f64 }
    }
}

/// The expected reward of every arm of a one-state environment with a transition table.
pub fn arm_means(env: &dyn Env) -> Result<Vec<f64>> {
    let not_bandit = |reason: &str| ExplorationError::NotABandit { env: env.spec().id.clone(), reason: reason.into() };
    let mdp = env.mdp().ok_or_else(|| not_bandit("it has no transition table with the arms' expected rewards"))?;
    if mdp.n_states != 1 {
        return Err(not_bandit(&format!("it has {} states; a bandit has one", mdp.n_states)));
    }
    Ok((0..mdp.n_actions).map(|a| mdp.expected_reward(0, a)).collect())
}

/// Plays `agent` on `env` for `pulls` pulls (resetting whenever an episode ends; the first
/// reset is seeded with `seed`) and measures its regret against the arms' true means.
pub fn run_bandit(env: &mut dyn Env, agent: &mut BanditAgent, pulls: usize, seed: u64) -> Result<BanditReport> {
    let means = arm_means(env)?;
    if means.len() != agent.arms() {
        return Err(invalid_option(
            "arms",
            format!("the agent has {} arms but {} has {}", agent.arms(), env.spec().id, means.len()),
        ));
    }
    let best = means.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let mut obs = vec![0.0f32; env.observation_space().flat_dim()];
    env.reset_into(Some(seed), &mut obs)?;
    let mut pseudo_regret = Vec::with_capacity(pulls);
    let (mut regret_sum, mut total_reward) = (0.0, 0.0);
    for _ in 0..pulls {
        let arm = agent.select();
        let outcome = env.step_into(&Action::Discrete(arm), &mut obs)?;
        agent.update(arm, outcome.reward)?;
        total_reward += outcome.reward;
        regret_sum += best - means[arm];
        pseudo_regret.push(regret_sum);
        if outcome.terminated || outcome.truncated {
            env.reset_into(None, &mut obs)?;
        }
    }
    Ok(BanditReport {
        strategy: agent.strategy.name().to_string(),
        arm_means: means,
        counts: agent.counts.clone(),
        pseudo_regret,
        regret: pulls as f64 * best - total_reward,
        total_reward,
    })
}
