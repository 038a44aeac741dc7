//! Policy evaluation: run whole episodes, report returns and lengths, write `eval.json`.

use std::path::Path;

use deeprl_core::{Action, Env};
use serde::{Deserialize, Serialize};

use super::context::Agent;
use super::error::{HarnessError, Result};
use super::run_dir::write_json_atomic;

/// Step cap for an episode when the environment declares no time limit, so a policy that never
/// ends an episode cannot hang an evaluation.
pub const DEFAULT_MAX_EPISODE_STEPS: usize = 100_000;

/// The outcome of an evaluation (the content of `eval.json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalReport {
    /// Environment id.
    pub env_id: String,
    /// Seed of the first episode; episode `i` is reset with `seed + i`.
    pub seed: u64,
    /// Undiscounted return of each episode.
    pub returns: Vec<f64>,
    /// Length of each episode in steps.
    pub lengths: Vec<usize>,
    /// Mean return.
    pub mean: f64,
    /// Population standard deviation of the returns (divided by n, as NumPy's default).
    pub std: f64,
}

impl EvalReport {
    /// A report from per-episode returns and lengths.
    pub fn from_episodes(env_id: &str, seed: u64, returns: Vec<f64>, lengths: Vec<usize>) -> Self {
        let (mean, std) = mean_std(&returns);
        Self { env_id: env_id.to_string(), seed, returns, lengths, mean, std }
    }

    /// Mean episode length.
    pub fn mean_length(&self) -> f64 {
        if self.lengths.is_empty() {
            0.0
        } else {
            self.lengths.iter().sum::<usize>() as f64 / self.lengths.len() as f64
        }
    }

    /// Writes the report as pretty JSON (atomically), e.g. to a run's `eval.json`.
    pub fn write_json(&self, path: &Path) -> Result<()> {
        write_json_atomic(path, self)
    }

    /// Reads a report written by [`write_json`](Self::write_json).
    pub fn read_json(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| HarnessError::io(path, e))?;
        serde_json::from_str(&text).map_err(|e| HarnessError::parse(path, e.to_string()))
    }
}

/// Mean and population standard deviation; `(NaN, NaN)` for no values.
pub fn mean_std(values: &[f64]) -> (f64, f64) {
    if values.is_empty() {
        return (f64::NAN, f64::NAN);
    }
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    let var = values.iter().map(|v| (v - mean) * (v - mean)).sum::<f64>() / n;
    (mean, var.sqrt())
}

/// Runs `n_episodes` episodes of `policy` on `env` and reports their returns. Episode `i` starts
/// with `reset(Some(seed + i))`, so an evaluation is reproducible and two evaluations with the
/// same seed face the same initial states. Episodes end on `terminated` or `truncated`, or after
/// the env's `max_episode_steps` (else [`DEFAULT_MAX_EPISODE_STEPS`]) steps.
pub fn evaluate(
    env: &mut dyn Env,
    n_episodes: usize,
    seed: u64,
    policy: &mut dyn FnMut(&[f32]) -> Result<Action>,
) -> Result<EvalReport> {
    let limit = env.spec().max_episode_steps.unwrap_or(DEFAULT_MAX_EPISODE_STEPS);
    evaluate_with_limit(env, n_episodes, seed, limit, policy)
}

/// As [`evaluate`] with an explicit cap on episode length.
pub fn evaluate_with_limit(
    env: &mut dyn Env,
    n_episodes: usize,
    seed: u64,
    max_episode_steps: usize,
    policy: &mut dyn FnMut(&[f32]) -> Result<Action>,
) -> Result<EvalReport> {
    evaluate_episodes(env, n_episodes, seed, max_episode_steps, &mut || {}, policy)
}

/// As [`evaluate_with_limit`], calling `start_episode` before each episode's first action (for
/// policies with memory).
pub fn evaluate_episodes(
    env: &mut dyn Env,
    n_episodes: usize,
    seed: u64,
    max_episode_steps: usize,
    start_episode: &mut dyn FnMut(),
    policy: &mut dyn FnMut(&[f32]) -> Result<Action>,
) -> Result<EvalReport> {
    if n_episodes == 0 {
        return Err(HarnessError::InvalidArgument("evaluation needs at least one episode".into()));
    }
    if max_episode_steps == 0 {
        return Err(HarnessError::InvalidArgument("max_episode_steps must be at least 1".into()));
    }
    let mut obs = vec![0.0f32; env.observation_space().flat_dim()];
    let mut returns = Vec::with_capacity(n_episodes);
    let mut lengths = Vec::with_capacity(n_episodes);
    for i in 0..n_episodes {
        env.reset_into(Some(seed.wrapping_add(i as u64)), &mut obs)?;
        start_episode();
        let mut total = 0.0;
        let mut length = 0;
        while length < max_episode_steps {
            let action = policy(&obs)?;
            let outcome = env.step_into(&action, &mut obs)?;
            total += outcome.reward;
            length += 1;
            if outcome.done() {
                break;
            }
        }
        returns.push(total);
        lengths.push(length);
    }
    Ok(EvalReport::from_episodes(&env.spec().id, seed, returns, lengths))
}

/// Evaluates an agent's deterministic policy (`act(obs, true)`).
/// [`Agent::start_episode`] is called before every episode.
pub fn evaluate_agent(env: &mut dyn Env, agent: &mut dyn Agent, n_episodes: usize, seed: u64) -> Result<EvalReport> {
    let limit = env.spec().max_episode_steps.unwrap_or(DEFAULT_MAX_EPISODE_STEPS);
    let agent = std::cell::RefCell::new(agent);
    evaluate_episodes(env, n_episodes, seed, limit, &mut || agent.borrow_mut().start_episode(), &mut |obs| {
        agent.borrow_mut().act(obs, true)
    })
}
