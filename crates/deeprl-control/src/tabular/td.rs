//! What tabular Q-learning and SARSA share: options, learning rates, the result type,
//! checking that an environment is tabular, and greedy rollouts.

use deeprl_core::seeding::SeedSequence;
use deeprl_core::{Action, Env};
use serde::{Deserialize, Serialize};

use super::exploration::{Exploration, Schedule};
use super::{QTable, Result, TabularError, check_gamma, invalid_option};

/// The step size `η` of the TD update `Q(s, a) += η (target − Q(s, a))`.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum LearningRate {
    /// The same step size throughout, in `(0, 1]`.
    Constant {
        /// The step size.
        value: f64,
    },
    /// A step size that follows a schedule over episodes (values in `(0, 1]`).
    Scheduled {
        /// The schedule.
        schedule: Schedule,
    },
    /// `η = 1 / n(s, a)^power`, with `n` the visits of the pair so far; `power ∈ (0.5, 1]`
    /// satisfies the Robbins–Monro conditions.
    InverseVisits {
        /// The exponent.
        power: f64,
    },
}

impl LearningRate {
    /// Checks the range of every value the step size can take.
    pub fn validate(&self) -> Result<()> {
        match *self {
            LearningRate::Constant { value } => Schedule::constant(value).validate("learning_rate", 0.0, 1.0, true),
            LearningRate::Scheduled { schedule } => schedule.validate("learning_rate", 0.0, 1.0, true),
            LearningRate::InverseVisits { power } => {
                if power.is_finite() && power > 0.0 && power <= 1.0 {
                    Ok(())
                } else {
                    Err(invalid_option(
                        "learning_rate",
                        format!("inverse-visits power must lie in (0, 1], got {power}"),
                    ))
                }
            }
        }
    }

    /// The step size at `episode` for a pair visited `visits` times (counting this visit).
    pub fn value(&self, episode: usize, visits: u64) -> f64 {
        match *self {
            LearningRate::Constant { value } => value,
            LearningRate::Scheduled { schedule } => schedule.value(episode),
            LearningRate::InverseVisits { power } => (visits.max(1) as f64).powf(-power),
        }
    }
}

/// Options of tabular Q-learning and SARSA.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TdOptions {
    /// Training episodes.
    pub episodes: usize,
    /// Discount factor `γ ∈ [0, 1]`.
    pub gamma: f64,
    /// Step size.
    pub learning_rate: LearningRate,
    /// Behaviour policy around the greedy action.
    pub exploration: Exploration,
    /// Initial value of every `Q(s, a)` (optimistic values encourage exploration).
    pub initial_q: f64,
    /// Cap on steps per episode, on top of any time limit of the environment; hitting it
    /// truncates the episode (the last transition still bootstraps).
    pub max_steps_per_episode: usize,
    /// Run seed: seeds the environment's first reset and the exploration stream.
    pub seed: u64,
}

impl Default for TdOptions {
    fn default() -> Self {
        Self {
            episodes: 5000,
            gamma: 0.99,
            learning_rate: LearningRate::Constant { value: 0.1 },
            exploration: Exploration::EpsilonGreedy {
                epsilon: Schedule::Linear { start: 1.0, end: 0.05, steps: 2500 },
            },
            initial_q: 0.0,
            max_steps_per_episode: 10_000,
            seed: 0,
        }
    }
}

impl TdOptions {
    /// Checks every field, naming the first one out of range.
    pub fn validate(&self) -> Result<()> {
        if self.episodes == 0 {
            return Err(invalid_option("episodes", "must be at least 1"));
        }
        check_gamma(self.gamma)?;
        self.learning_rate.validate()?;
        self.exploration.validate()?;
        if !self.initial_q.is_finite() {
            return Err(invalid_option("initial_q", format!("must be finite, got {}", self.initial_q)));
        }
        if self.max_steps_per_episode == 0 {
            return Err(invalid_option("max_steps_per_episode", "must be at least 1"));
        }
        Ok(())
    }
}

/// What tabular Q-learning and SARSA return.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TdResult {
    /// The learned action values.
    pub q: QTable,
    /// The greedy policy with respect to `q`.
    pub policy: Vec<usize>,
    /// Undiscounted return of each training episode.
    pub episode_returns: Vec<f64>,
    /// Length of each training episode.
    pub episode_lengths: Vec<usize>,
    /// Environment steps taken in total.
    pub total_steps: usize,
}

/// The sizes of a tabular environment.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct TabularShape {
    /// Environment id.
    pub env_id: String,
    /// Number of states.
    pub n_states: usize,
    /// Number of actions.
    pub n_actions: usize,
}

/// Checks that `env` has a `Discrete` action space and a finite state count (from its
/// `mdp()` or a `Discrete` observation space) and returns the sizes.
pub fn tabular_shape<E: Env + ?Sized>(env: &E) -> Result<TabularShape> {
    let env_id = env.spec().id.clone();
    let not_tabular = |reason: String| TabularError::NotTabular { env: env_id.clone(), reason };
    let n_actions = env
        .action_space()
        .n()
        .ok_or_else(|| not_tabular(format!("action space {} is not Discrete", env.action_space())))?;
    let n_states = match env.mdp() {
        Some(mdp) => mdp.n_states,
        None => env.observation_space().n().ok_or_else(|| {
            not_tabular(format!(
                "no transition table and observation space {} is not Discrete",
                env.observation_space()
            ))
        })?,
    };
    if n_states == 0 || n_actions == 0 {
        return Err(not_tabular(format!("{n_states} states and {n_actions} actions")));
    }
    Ok(TabularShape { env_id, n_states, n_actions })
}

/// The environment's current state index, checked against the state count.
pub(crate) fn current_state<E: Env + ?Sized>(env: &E, shape: &TabularShape) -> Result<usize> {
    match env.tabular_state() {
        Some(s) if s < shape.n_states => Ok(s),
        Some(s) => Err(TabularError::NotTabular {
            env: shape.env_id.clone(),
            reason: format!("tabular_state() returned {s}, outside 0..{}", shape.n_states),
        }),
        None => Err(TabularError::NotTabular {
            env: shape.env_id.clone(),
            reason: "tabular_state() returned None after reset/step".into(),
        }),
    }
}

/// The seeds a TD run derives from its run seed: the first reset's seed and the
/// exploration stream's seed.
pub(crate) fn run_seeds(seed: u64) -> (u64, deeprl_core::seeding::DeepRng) {
    let seq = SeedSequence::new(seed);
    (seq.env_seed(0), seq.rng("tabular-exploration"))
}

/// Runs `policy` greedily for `episodes` episodes (at most `max_steps` steps each) and
/// returns each episode's `(undiscounted return, length)`. The first reset uses a seed
/// derived from `seed`, so rollouts are reproducible.
pub fn greedy_rollouts<E: Env + ?Sized>(
    env: &mut E,
    policy: &[usize],
    episodes: usize,
    seed: u64,
    max_steps: usize,
) -> Result<Vec<(f64, usize)>> {
    let shape = tabular_shape(env)?;
    if policy.len() != shape.n_states {
        return Err(invalid_option("policy", format!("has {} actions for {} states", policy.len(), shape.n_states)));
    }
    let mut obs = vec![0.0f32; env.observation_space().flat_dim()];
    let mut out = Vec::with_capacity(episodes);
    let first_seed = SeedSequence::new(seed).child("greedy-rollouts").env_seed(0);
    for episode in 0..episodes {
        env.reset_into(if episode == 0 { Some(first_seed) } else { None }, &mut obs)?;
        let mut s = current_state(env, &shape)?;
        let (mut ret, mut len) = (0.0, 0);
        while len < max_steps {
            let outcome = env.step_into(&Action::Discrete(policy[s]), &mut obs)?;
            ret += outcome.reward;
            len += 1;
            if outcome.done() {
                break;
            }
            s = current_state(env, &shape)?;
        }
        out.push((ret, len));
    }
    Ok(out)
}
