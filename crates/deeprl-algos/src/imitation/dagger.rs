//! DAgger, dataset aggregation (notes §2.2.1): train on expert data, run the learner, have the
//! expert label the states the learner visited, aggregate, retrain — so the training
//! distribution moves towards p_πθ(o), the one the learner meets (§2.1).
//!
//! Every expert label counts against [`DaggerConfig::label_budget`] — the initial demonstrations
//! included — so DAgger and behaviour cloning can be compared at the same number of labels
//! ([`record_expert_labels`] gives BC its budget's worth of expert steps).

use deeprl_core::seeding::SeedSequence;
use deeprl_core::{Action, Env};
use rand::RngExt;
use serde::{Deserialize, Serialize};

use super::bc::Bc;
use crate::common::demonstrations::{DemoStep, Demonstrations};
use crate::common::expert::{CountingExpert, ExpertPolicy};
use crate::harness::evaluate::DEFAULT_MAX_EPISODE_STEPS;
use crate::harness::{HarnessError, Result};

/// DAgger's schedule.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DaggerConfig {
    /// Total expert labels allowed, initial demonstrations included.
    pub label_budget: usize,
    /// Expert steps recorded before the first training (step 1 of §2.2.1).
    pub initial_labels: usize,
    /// Learner steps labelled per iteration (steps 2–3).
    pub labels_per_iteration: usize,
    /// Upper bound on iterations (the budget usually ends the loop first).
    pub max_iterations: usize,
    /// β_i = beta_decay^i: probability that iteration i executes the expert's label instead of
    /// the learner's action (Ross et al.'s mixture policy); 0 runs the learner alone.
    pub beta_decay: f64,
    /// Whether the learner acts with its mode (true) or samples (false) during rollouts.
    pub deterministic_rollouts: bool,
}

impl Default for DaggerConfig {
    fn default() -> Self {
        Self {
            label_budget: 2000,
            initial_labels: 500,
            labels_per_iteration: 500,
            max_iterations: 100,
            beta_decay: 0.0,
            deterministic_rollouts: true,
        }
    }
}

impl DaggerConfig {
    /// Checks the schedule.
    pub fn validate(&self) -> std::result::Result<(), String> {
        if self.initial_labels == 0 || self.labels_per_iteration == 0 {
            return Err("initial_labels and labels_per_iteration must be at least 1".into());
        }
        if self.initial_labels > self.label_budget {
            return Err(format!("initial_labels {} exceeds label_budget {}", self.initial_labels, self.label_budget));
        }
        if !(0.0..=1.0).contains(&self.beta_decay) {
            return Err(format!("beta_decay {} must be in [0, 1]", self.beta_decay));
        }
        Ok(())
    }
}

/// What one DAgger round did.
#[derive(Clone, Debug, PartialEq)]
pub struct DaggerIteration {
    /// Round number (0: the initial expert demonstrations).
    pub iteration: usize,
    /// Expert labels used so far, in total.
    pub labels: usize,
    /// Size of the aggregated dataset.
    pub dataset_len: usize,
    /// Mean return of the episodes completed during this round's rollouts, if any.
    pub rollout_mean_return: Option<f64>,
    /// BC loss at the end of this round's training.
    pub loss: f64,
}

/// The outcome of [`run_dagger`].
#[derive(Clone, Debug)]
pub struct DaggerReport {
    /// One entry per round.
    pub iterations: Vec<DaggerIteration>,
    /// The aggregated dataset.
    pub dataset: Demonstrations,
    /// Total expert labels used.
    pub labels: usize,
}

/// Runs `max_labels` steps on `env` and labels each visited observation by `expert`;
/// `choose(obs, label)` picks the action actually executed. Episodes start with
/// `reset(Some(seed + k))` for k = `*episode`, `*episode + 1`, ...; an episode cut by the label
/// budget is flagged truncated. Returns the steps and the returns of completed episodes.
fn collect_labelled(
    env: &mut dyn Env,
    expert: &mut dyn ExpertPolicy,
    max_labels: usize,
    seed: u64,
    episode: &mut u64,
    source: &str,
    choose: &mut dyn FnMut(&[f32], &Action) -> Result<Action>,
) -> Result<(Demonstrations, Vec<f64>)> {
    let limit = env.spec().max_episode_steps.unwrap_or(DEFAULT_MAX_EPISODE_STEPS);
    let mut data = Demonstrations::for_env(env, source);
    let mut obs = vec![0.0f32; data.obs_dim()];
    let mut next = vec![0.0f32; data.obs_dim()];
    let mut returns = Vec::new();
    while data.len() < max_labels {
        env.reset_into(Some(seed.wrapping_add(*episode)), &mut obs)?;
        *episode += 1;
        let mut total = 0.0;
        for t in 0..limit {
            let label = expert.label(&obs)?;
            let action = choose(&obs, &label)?;
            let outcome = env.step_into(&action, &mut next)?;
            total += outcome.reward;
            let out_of_labels = data.len() + 1 == max_labels;
            let ended = outcome.terminated || outcome.truncated || t + 1 == limit;
            data.push(DemoStep {
                obs: &obs,
                action: &label,
                reward: outcome.reward,
                episode_start: t == 0,
                terminated: outcome.terminated,
                truncated: !outcome.terminated && (ended || out_of_labels),
            })?;
            if ended {
                returns.push(total);
            }
            if ended || out_of_labels {
                break;
            }
            std::mem::swap(&mut obs, &mut next);
        }
    }
    Ok((data, returns))
}

/// Expert episodes on `env` until `labels` steps (the last episode cut short if needed): the
/// behaviour-cloning baseline at a given label budget. Episode k starts with `reset(seed + k)`.
pub fn record_expert_labels(
    expert: &mut dyn ExpertPolicy,
    env: &mut dyn Env,
    labels: usize,
    seed: u64,
) -> Result<Demonstrations> {
    if labels == 0 {
        return Err(HarnessError::InvalidArgument("recording needs at least one label".into()));
    }
    let mut episode = 0;
    let (data, _) =
        collect_labelled(env, expert, labels, seed, &mut episode, "expert", &mut |_, label| Ok(label.clone()))?;
    Ok(data)
}

/// DAgger (notes §2.2.1) with `learner` on `env`, labels from `expert`:
///
/// 1. record `initial_labels` expert steps, train the learner on them (`fit_config`);
/// 2. run the learner (β-mixed with the expert) for `labels_per_iteration` steps;
/// 3. label every visited observation with the expert;
/// 4. aggregate 𝒟 ← 𝒟 ∪ 𝒟_π and retrain; repeat 2–4 until the label budget is spent.
///
/// Rollout episodes are seeded from `seed`'s `dagger-rollouts` stream, so evaluating afterwards
/// on other seeds measures the learner on unseen start states.
pub fn run_dagger(
    learner: &mut Bc,
    expert: &mut dyn ExpertPolicy,
    env: &mut dyn Env,
    config: &DaggerConfig,
    seed: u64,
) -> Result<DaggerReport> {
    config.validate().map_err(HarnessError::InvalidConfig)?;
    let seeds = SeedSequence::new(seed);
    let env_seed = seeds.component_seed("dagger-rollouts");
    let mut beta_rng = seeds.rng("dagger-beta");
    let mut counter = CountingExpert::new(expert);
    let mut episode = 0u64;

    // Step 1: expert demonstrations, then BC.
    let (mut dataset, expert_returns) =
        collect_labelled(env, &mut counter, config.initial_labels, env_seed, &mut episode, "dagger", &mut |_, l| {
            Ok(l.clone())
        })?;
    let loss = learner.fit_config(&dataset)?;
    let mut iterations = vec![DaggerIteration {
        iteration: 0,
        labels: counter.labels(),
        dataset_len: dataset.len(),
        rollout_mean_return: mean(&expert_returns),
        loss,
    }];

    for i in 1..=config.max_iterations {
        let remaining = config.label_budget.saturating_sub(counter.labels());
        if remaining == 0 {
            break;
        }
        let beta = config.beta_decay.powi(i as i32);
        let deterministic = config.deterministic_rollouts;
        // Steps 2–3: run the (β-mixed) learner; the expert labels every state it visits.
        let (new_data, returns) = collect_labelled(
            env,
            &mut counter,
            remaining.min(config.labels_per_iteration),
            env_seed,
            &mut episode,
            "dagger",
            &mut |obs, label| {
                if beta > 0.0 && beta_rng.random::<f64>() < beta {
                    Ok(label.clone())
                } else {
                    learner.predict(obs, deterministic)
                }
            },
        )?;
        // Step 4: aggregate and retrain.
        dataset.extend(&new_data)?;
        let loss = learner.fit_config(&dataset)?;
        iterations.push(DaggerIteration {
            iteration: i,
            labels: counter.labels(),
            dataset_len: dataset.len(),
            rollout_mean_return: mean(&returns),
            loss,
        });
    }
    Ok(DaggerReport { labels: counter.labels(), iterations, dataset })
}

fn mean(values: &[f64]) -> Option<f64> {
    if values.is_empty() { None } else { Some(values.iter().sum::<f64>() / values.len() as f64) }
}
