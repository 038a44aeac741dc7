//! One entry point for the command line: [`run_tabular`] picks a tabular algorithm by
//! name, runs it on an environment with validated options, and returns a
//! [`TabularReport`] (values, greedy policy, learning curve, greedy evaluation).

use std::fmt;
use std::str::FromStr;

use deeprl_core::Env;
use deeprl_envs::registry::EnvOptions;
use serde::{Deserialize, Serialize};

use super::dp::{self, DpOptions, Evaluation};
use super::exploration::{Exploration, Schedule};
use super::soft_vi::{SoftViOptions, soft_value_iteration};
use super::td::{LearningRate, TdOptions, greedy_rollouts, tabular_shape};
use super::{QTable, Result, StochasticPolicy, TabularError, invalid_option, q_learning, sarsa};

/// The algorithms [`run_tabular`] knows.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TabularAlgorithm {
    /// [`dp::policy_iteration`] (needs the MDP).
    PolicyIteration,
    /// [`dp::value_iteration`] (needs the MDP).
    ValueIteration,
    /// [`soft_value_iteration`] (needs the MDP).
    SoftValueIteration,
    /// [`q_learning::q_learning`].
    QLearning,
    /// [`sarsa::sarsa`].
    Sarsa,
    /// [`dyna_q::dyna_q`](super::dyna_q::dyna_q).
    DynaQ,
    /// [`maxent_irl`](super::maxent_irl::maxent_irl) (needs the MDP): `episodes` demonstrations of
    /// the optimal policy, a reward learned from them alone, and its soft-optimal policy.
    MaxEntIrl,
}

impl TabularAlgorithm {
    /// Every algorithm, in the order the command line lists them.
    pub const ALL: [TabularAlgorithm; 7] = [
        TabularAlgorithm::PolicyIteration,
        TabularAlgorithm::ValueIteration,
        TabularAlgorithm::SoftValueIteration,
        TabularAlgorithm::QLearning,
        TabularAlgorithm::Sarsa,
        TabularAlgorithm::DynaQ,
        TabularAlgorithm::MaxEntIrl,
    ];

    /// The command-line name, e.g. `q-learning`.
    pub fn name(self) -> &'static str {
        match self {
            TabularAlgorithm::PolicyIteration => "policy-iteration",
            TabularAlgorithm::ValueIteration => "value-iteration",
            TabularAlgorithm::SoftValueIteration => "soft-value-iteration",
            TabularAlgorithm::QLearning => "q-learning",
            TabularAlgorithm::Sarsa => "sarsa",
            TabularAlgorithm::DynaQ => "dyna-q",
            TabularAlgorithm::MaxEntIrl => "maxent-irl",
        }
    }

    /// Whether the algorithm needs the environment's transition table.
    pub fn needs_model(self) -> bool {
        !matches!(self, TabularAlgorithm::QLearning | TabularAlgorithm::Sarsa | TabularAlgorithm::DynaQ)
    }
}

impl fmt::Display for TabularAlgorithm {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for TabularAlgorithm {
    type Err = TabularError;

    /// Parses a name case-insensitively, with `_` and `-` interchangeable.
    fn from_str(s: &str) -> Result<Self> {
        let normalized = s.trim().to_ascii_lowercase().replace('_', "-");
        TabularAlgorithm::ALL.into_iter().find(|a| a.name() == normalized).ok_or_else(|| {
            TabularError::UnknownAlgorithm {
                name: s.to_string(),
                expected: TabularAlgorithm::ALL.map(TabularAlgorithm::name).join(", "),
            }
        })
    }
}

/// Options of every tabular algorithm in one flat struct (each algorithm reads the fields
/// it needs). Deserialises from a TOML/JSON table with defaults for missing fields; on the
/// command line, [`TabularOptions::set`] applies `key=value` overrides.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TabularOptions {
    /// Discount factor `γ ∈ [0, 1]`.
    pub gamma: f64,
    /// DP / soft VI: sup-norm error bound on the values at stop.
    pub tolerance: f64,
    /// DP / soft VI: limit on sweeps or improvement steps.
    pub max_iterations: usize,
    /// Policy iteration: exact or iterative evaluation.
    pub evaluation: Evaluation,
    /// Soft VI: temperature `α > 0`.
    pub temperature: f64,
    /// Q-learning / SARSA: training episodes.
    pub episodes: usize,
    /// Q-learning / SARSA: step size.
    pub learning_rate: LearningRate,
    /// Q-learning / SARSA: behaviour policy.
    pub exploration: Exploration,
    /// Q-learning / SARSA: initial `Q` value.
    pub initial_q: f64,
    /// Dyna-Q: simulated updates per real step.
    pub planning_steps: usize,
    /// Step cap per episode (training and evaluation), on top of the env's time limit.
    pub max_steps_per_episode: usize,
    /// Run seed.
    pub seed: u64,
    /// Greedy evaluation episodes after training (0 to skip).
    pub eval_episodes: usize,
}

impl Default for TabularOptions {
    fn default() -> Self {
        let dp = DpOptions::default();
        let td = TdOptions::default();
        Self {
            gamma: dp.gamma,
            tolerance: dp.tolerance,
            max_iterations: dp.max_iterations,
            evaluation: dp.evaluation,
            temperature: SoftViOptions::default().temperature,
            episodes: td.episodes,
            learning_rate: td.learning_rate,
            exploration: td.exploration,
            initial_q: td.initial_q,
            planning_steps: 10,
            max_steps_per_episode: td.max_steps_per_episode,
            seed: td.seed,
            eval_episodes: 100,
        }
    }
}

impl TabularOptions {
    /// The keys [`set`](TabularOptions::set) accepts.
    pub const KEYS: [&'static str; 13] = [
        "gamma",
        "tolerance",
        "max-iterations",
        "evaluation",
        "temperature",
        "episodes",
        "learning-rate",
        "exploration",
        "initial-q",
        "planning-steps",
        "max-steps-per-episode",
        "seed",
        "eval-episodes",
    ];

    /// The DP part.
    pub fn dp(&self) -> DpOptions {
        DpOptions {
            gamma: self.gamma,
            tolerance: self.tolerance,
            max_iterations: self.max_iterations,
            evaluation: self.evaluation,
        }
    }

    /// The soft value iteration part.
    pub fn soft_vi(&self) -> SoftViOptions {
        SoftViOptions {
            gamma: self.gamma,
            temperature: self.temperature,
            tolerance: self.tolerance,
            max_iterations: self.max_iterations,
        }
    }

    /// The Q-learning / SARSA part.
    pub fn td(&self) -> TdOptions {
        TdOptions {
            episodes: self.episodes,
            gamma: self.gamma,
            learning_rate: self.learning_rate,
            exploration: self.exploration,
            initial_q: self.initial_q,
            max_steps_per_episode: self.max_steps_per_episode,
            seed: self.seed,
        }
    }

    /// Checks the fields `algorithm` reads, naming the first one out of range.
    pub fn validate(&self, algorithm: TabularAlgorithm) -> Result<()> {
        match algorithm {
            TabularAlgorithm::PolicyIteration | TabularAlgorithm::ValueIteration => self.dp().validate()?,
            TabularAlgorithm::SoftValueIteration | TabularAlgorithm::MaxEntIrl => self.soft_vi().validate()?,
            TabularAlgorithm::QLearning | TabularAlgorithm::Sarsa | TabularAlgorithm::DynaQ => self.td().validate()?,
        }
        if self.max_steps_per_episode == 0 {
            return Err(invalid_option("max-steps-per-episode", "must be at least 1"));
        }
        Ok(())
    }

    /// Applies one `key=value` override (keys as in [`KEYS`](TabularOptions::KEYS), `_` and
    /// `-` interchangeable). Structured values use a compact syntax:
    ///
    /// - schedules: `0.1` (constant), `linear:START:END:EPISODES`, `exp:START:END:DECAY`;
    /// - `learning-rate`: a schedule, or `inverse-visits:POWER`;
    /// - `exploration`: `epsilon:SCHEDULE` or `boltzmann:SCHEDULE` (e.g. `epsilon:linear:1:0.05:2000`);
    /// - `evaluation`: `exact` or `iterative`.
    ///
    /// Ranges are checked by [`validate`](TabularOptions::validate).
    pub fn set(&mut self, key: &str, value: &str) -> Result<()> {
        let key_norm = key.trim().to_ascii_lowercase().replace('_', "-");
        let value = value.trim();
        match key_norm.as_str() {
            "gamma" => self.gamma = parse_number(&key_norm, value)?,
            "tolerance" => self.tolerance = parse_number(&key_norm, value)?,
            "max-iterations" => self.max_iterations = parse_count(&key_norm, value)?,
            "evaluation" => {
                self.evaluation = match value.to_ascii_lowercase().as_str() {
                    "exact" => Evaluation::Exact,
                    "iterative" => Evaluation::Iterative,
                    _ => {
                        return Err(invalid_option(
                            "evaluation",
                            format!("expected exact or iterative, got {value:?}"),
                        ));
                    }
                }
            }
            "temperature" => self.temperature = parse_number(&key_norm, value)?,
            "episodes" => self.episodes = parse_count(&key_norm, value)?,
            "learning-rate" => {
                self.learning_rate = match value.strip_prefix("inverse-visits:") {
                    Some(power) => LearningRate::InverseVisits { power: parse_number(&key_norm, power)? },
                    None => match parse_schedule(&key_norm, value)? {
                        Schedule::Constant { value } => LearningRate::Constant { value },
                        schedule => LearningRate::Scheduled { schedule },
                    },
                }
            }
            "exploration" => {
                self.exploration = if let Some(rest) = value.strip_prefix("epsilon:") {
                    Exploration::EpsilonGreedy { epsilon: parse_schedule(&key_norm, rest)? }
                } else if let Some(rest) = value.strip_prefix("boltzmann:") {
                    Exploration::Boltzmann { temperature: parse_schedule(&key_norm, rest)? }
                } else {
                    return Err(invalid_option(
                        "exploration",
                        format!("expected epsilon:SCHEDULE or boltzmann:SCHEDULE, got {value:?}"),
                    ));
                }
            }
            "initial-q" => self.initial_q = parse_number(&key_norm, value)?,
            "planning-steps" => self.planning_steps = parse_count(&key_norm, value)?,
            "max-steps-per-episode" => self.max_steps_per_episode = parse_count(&key_norm, value)?,
            "seed" => self.seed = parse_count(&key_norm, value)?,
            "eval-episodes" => self.eval_episodes = parse_count(&key_norm, value)?,
            _ => {
                return Err(invalid_option(key, format!("unknown option; expected one of: {}", Self::KEYS.join(", "))));
            }
        }
        Ok(())
    }
}

fn parse_number(key: &str, value: &str) -> Result<f64> {
    value.parse::<f64>().map_err(|_| invalid_option(key, format!("expected a number, got {value:?}")))
}

fn parse_count<T: FromStr>(key: &str, value: &str) -> Result<T> {
    value.parse::<T>().map_err(|_| invalid_option(key, format!("expected a non-negative integer, got {value:?}")))
}

fn parse_schedule(key: &str, spec: &str) -> Result<Schedule> {
    let parts: Vec<&str> = spec.split(':').collect();
    match parts.as_slice() {
        [value] => Ok(Schedule::Constant { value: parse_number(key, value)? }),
        ["linear", start, end, steps] => Ok(Schedule::Linear {
            start: parse_number(key, start)?,
            end: parse_number(key, end)?,
            steps: parse_count(key, steps)?,
        }),
        ["exp", start, end, decay] => Ok(Schedule::Exponential {
            start: parse_number(key, start)?,
            end: parse_number(key, end)?,
            decay: parse_number(key, decay)?,
        }),
        _ => Err(invalid_option(
            key,
            format!("bad schedule {spec:?}; expected VALUE, linear:START:END:EPISODES or exp:START:END:DECAY"),
        )),
    }
}

/// What [`run_tabular`] returns.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TabularReport {
    /// The algorithm that ran.
    pub algorithm: TabularAlgorithm,
    /// Environment id.
    pub env_id: String,
    /// Action values.
    pub q: QTable,
    /// State values (DP: `V`; soft VI: soft `V`; TD: `max_a Q`).
    pub v: Vec<f64>,
    /// Greedy policy.
    pub policy: Vec<usize>,
    /// Soft VI: the soft-optimal stochastic policy.
    pub soft_policy: Option<StochasticPolicy>,
    /// DP sweeps / improvement steps, or training episodes.
    pub iterations: usize,
    /// TD: undiscounted return of each training episode (empty for DP).
    pub episode_returns: Vec<f64>,
    /// TD: length of each training episode (empty for DP).
    pub episode_lengths: Vec<usize>,
    /// Exact expected discounted return of the greedy policy from the initial
    /// distribution, `Σ_s p₀(s) V^π(s)`, when the env exposes its MDP and the value is
    /// finite (`None` for `γ = 1` with a greedy policy that never terminates).
    pub greedy_start_value: Option<f64>,
    /// Undiscounted returns of greedy evaluation episodes.
    pub eval_returns: Vec<f64>,
}

impl TabularReport {
    /// Mean of [`eval_returns`](TabularReport::eval_returns), if any ran.
    pub fn mean_eval_return(&self) -> Option<f64> {
        (!self.eval_returns.is_empty()).then(|| self.eval_returns.iter().sum::<f64>() / self.eval_returns.len() as f64)
    }

    /// A few human-readable lines for the terminal.
    pub fn summary(&self) -> String {
        let mut out = format!(
            "{} on {}: {} states x {} actions, {} {}\n",
            self.algorithm,
            self.env_id,
            self.q.n_states(),
            self.q.n_actions(),
            self.iterations,
            if self.algorithm.needs_model() { "iterations" } else { "episodes" }
        );
        if let Some(v0) = self.greedy_start_value {
            out.push_str(&format!("greedy policy value from the start distribution: {v0:.6}\n"));
        }
        if !self.episode_returns.is_empty() {
            let tail = &self.episode_returns[self.episode_returns.len().saturating_sub(100)..];
            out.push_str(&format!(
                "mean training return over the last {} episodes: {:.4}\n",
                tail.len(),
                tail.iter().sum::<f64>() / tail.len() as f64
            ));
        }
        if let Some(mean) = self.mean_eval_return() {
            out.push_str(&format!("mean greedy return over {} episodes: {mean:.4}\n", self.eval_returns.len()));
        }
        out
    }
}

/// Makes `env_id` with [`deeprl_envs::registry::make`] (its registered time limit included) and runs
/// `algorithm` on it (see [`run_tabular_on`]). `algorithm` is a name as
/// [`TabularAlgorithm::from_str`] parses it, e.g. `"q-learning"`.
pub fn run_tabular(algorithm: &str, env_id: &str, options: &TabularOptions) -> Result<TabularReport> {
    run_tabular_with(algorithm, env_id, &EnvOptions::new(), options)
}

/// [`run_tabular`] with environment options, e.g. FrozenLake's `map_name=8x8,is_slippery=false`.
pub fn run_tabular_with(
    algorithm: &str,
    env_id: &str,
    env_options: &EnvOptions,
    options: &TabularOptions,
) -> Result<TabularReport> {
    let algorithm = TabularAlgorithm::from_str(algorithm)?;
    options.validate(algorithm)?;
    let mut env = deeprl_envs::registry::make_with_options(env_id, env_options)?;
    run_tabular_on(algorithm, &mut env, options)
}

/// Runs `algorithm` on `env`: DP methods on `env.mdp()`, TD methods by interaction; then
/// evaluates the greedy policy exactly (when the MDP is known) and by
/// `options.eval_episodes` rollouts.
pub fn run_tabular_on<E: Env + ?Sized>(
    algorithm: TabularAlgorithm,
    env: &mut E,
    options: &TabularOptions,
) -> Result<TabularReport> {
    options.validate(algorithm)?;
    let shape = tabular_shape(env)?;
    let model = || {
        env.mdp().cloned().ok_or_else(|| TabularError::NotTabular {
            env: shape.env_id.clone(),
            reason: format!("{algorithm} needs the transition table, and mdp() returned None"),
        })
    };
    let mut report = match algorithm {
        TabularAlgorithm::PolicyIteration | TabularAlgorithm::ValueIteration => {
            let mdp = model()?;
            let solution = if algorithm == TabularAlgorithm::PolicyIteration {
                dp::policy_iteration(&mdp, &options.dp())?
            } else {
                dp::value_iteration(&mdp, &options.dp())?
            };
            new_report(algorithm, &shape.env_id, solution.q, solution.v, solution.policy, solution.iterations)
        }
        TabularAlgorithm::SoftValueIteration => {
            let mdp = model()?;
            let solution = soft_value_iteration(&mdp, &options.soft_vi())?;
            let policy = solution.q.greedy_policy();
            let mut report = new_report(algorithm, &shape.env_id, solution.q, solution.v, policy, solution.iterations);
            report.soft_policy = Some(solution.policy);
            report
        }
        TabularAlgorithm::MaxEntIrl => {
            let mdp = model()?;
            let result = irl_from_optimal_demonstrations(&mdp, options)?;
            // The learned reward's soft values, for the report; its policy is scored on the true
            // MDP below (exactly) and by rollouts in the real env.
            let mut learned = mdp.clone();
            for (s, row) in learned.transitions.iter_mut().enumerate() {
                for (a, outcomes) in row.iter_mut().enumerate() {
                    outcomes.iter_mut().for_each(|t| t.reward = result.rewards[s * mdp.n_actions + a]);
                }
            }
            let soft = soft_value_iteration(&learned, &options.soft_vi())?;
            let iterations = result.log_likelihoods.len();
            let mut report = new_report(algorithm, &shape.env_id, soft.q, soft.v, result.policy.mode(), iterations);
            report.soft_policy = Some(result.policy);
            report
        }
        TabularAlgorithm::QLearning | TabularAlgorithm::Sarsa | TabularAlgorithm::DynaQ => {
            let result = match algorithm {
                TabularAlgorithm::QLearning => q_learning::q_learning(env, &options.td())?,
                TabularAlgorithm::Sarsa => sarsa::sarsa(env, &options.td())?,
                _ => super::dyna_q::dyna_q(env, &options.td(), options.planning_steps)?,
            };
            let v = result.q.state_values();
            let mut report = new_report(algorithm, &shape.env_id, result.q, v, result.policy, options.episodes);
            report.episode_returns = result.episode_returns;
            report.episode_lengths = result.episode_lengths;
            report
        }
    };
    if let Some(mdp) = env.mdp() {
        // An error here only means the greedy policy's undiscounted value is infinite.
        let policy = StochasticPolicy::from_deterministic(&report.policy, mdp.n_actions)?;
        let values = if mdp.n_states <= dp::MAX_EXACT_STATES {
            dp::evaluate_policy_exact(mdp, &policy, options.gamma)
        } else {
            dp::evaluate_policy_iterative(mdp, &policy, &options.dp())
        };
        report.greedy_start_value = values.ok().map(|v| v.iter().zip(&mdp.initial).map(|(v, p)| v * p).sum());
    }
    if options.eval_episodes > 0 {
        report.eval_returns =
            greedy_rollouts(env, &report.policy, options.eval_episodes, options.seed, options.max_steps_per_episode)?
                .into_iter()
                .map(|(ret, _)| ret)
                .collect();
    }
    Ok(report)
}

/// MaxEnt IRL (notes §14.6) on `options.episodes` demonstrations of the optimal policy of `mdp`
/// (value iteration at `options.gamma`, episodes capped at `max_steps_per_episode`): a linear
/// reward of the MDP's state features where it has them, else one value per state-action pair
/// (a state reward cannot see a terminal goal, which is never acted in), fitted by
/// 500 Adam steps at learning rate 0.3 against the soft-optimal policy at `temperature`.
fn irl_from_optimal_demonstrations(
    mdp: &deeprl_core::tabular::TabularMdp,
    options: &TabularOptions,
) -> Result<super::MaxEntIrlResult> {
    use super::maxent_irl::{IrlHorizon, MaxEntIrlOptions, Optimizer, RewardModel, sample_demonstrations};
    let gamma = options.gamma.min(0.99);
    let expert = dp::value_iteration(mdp, &DpOptions { gamma, ..options.dp() })?;
    let expert_policy = StochasticPolicy::from_deterministic(&expert.policy, mdp.n_actions)?;
    let demos =
        sample_demonstrations(mdp, &expert_policy, options.episodes, options.max_steps_per_episode, options.seed)?;
    let reward_model =
        if mdp.state_features.is_some() { RewardModel::StateFeatures } else { RewardModel::TabularStateAction };
    let irl = MaxEntIrlOptions {
        reward_model,
        horizon: IrlHorizon::Discounted { gamma },
        temperature: options.temperature,
        iterations: 500,
        optimizer: Optimizer::Adam { learning_rate: 0.3 },
        ..MaxEntIrlOptions::default()
    };
    super::maxent_irl::maxent_irl(mdp, &demos, &irl)
}

fn new_report(
    algorithm: TabularAlgorithm,
    env_id: &str,
    q: QTable,
    v: Vec<f64>,
    policy: Vec<usize>,
    iterations: usize,
) -> TabularReport {
    TabularReport {
        algorithm,
        env_id: env_id.to_string(),
        q,
        v,
        policy,
        soft_policy: None,
        iterations,
        episode_returns: Vec::new(),
        episode_lengths: Vec::new(),
        greedy_start_value: None,
        eval_returns: Vec::new(),
    }
}
