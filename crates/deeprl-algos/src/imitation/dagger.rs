//! DAgger, dataset aggregation (notes §2.2.1): train on expert data, run the learner, have the
//! expert label the states the learner visited, aggregate, retrain — so the training
//! distribution moves towards p_πθ(o), the one the learner meets (§2.1).
//!
//! Every expert label counts against the budget — the initial demonstrations included — so
//! DAgger and behaviour cloning can be compared at the same number of labels
//! ([`record_expert_labels`] gives BC its budget's worth of expert steps). [`run_dagger`] runs
//! the loop on a learner and an expert the caller holds; [`Dagger`] is the same loop as an
//! [`Agent`] (`deeprl train dagger --env ID --set expert=RUN_DIR`), whose steps are expert
//! labels and whose checkpoints keep the aggregated dataset, so a resumed run goes on exactly.

use std::path::Path;

use deeprl_core::seeding::{DeepRng, SeedSequence};
use deeprl_core::snapshot::{SnapshotReader, SnapshotWriter};
use deeprl_core::{Action, Env};
use rand::RngExt;
use serde::{Deserialize, Serialize};

use super::bc::{Bc, BcConfig};
use crate::common::EnvFn;
use crate::common::checkpoint::RngState;
use crate::common::demonstrations::{DemoStep, Demonstrations};
use crate::common::expert::{CountingExpert, ExpertPolicy};
use crate::harness::config::{AlgoConfig, ConfigBuilder, config_to_toml};
use crate::harness::evaluate::DEFAULT_MAX_EPISODE_STEPS;
use crate::harness::{Agent, HarnessError, Result, TrainContext};

/// DAgger's schedule, its expert and its learner.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DaggerConfig {
    /// Total expert labels allowed, initial demonstrations included (the agent's steps: the
    /// command line's `--steps` overrides it).
    pub total_steps: u64,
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
    /// The expert of [`Dagger`]: a run directory (its best checkpoint acts deterministically) or
    /// `"scripted"` (the linear controller of CartPole-v1). [`run_dagger`] takes its expert as
    /// an argument instead.
    pub expert: String,
    /// The behaviour-cloning learner of [`Dagger`] (`--set bc.learning_rate=...`); each round
    /// retrains it for `bc.gradient_steps` updates on the aggregated data.
    pub bc: BcConfig,
}

impl Default for DaggerConfig {
    fn default() -> Self {
        Self {
            total_steps: 2000,
            initial_labels: 500,
            labels_per_iteration: 500,
            max_iterations: 100,
            beta_decay: 0.0,
            deterministic_rollouts: true,
            expert: "scripted".into(),
            bc: BcConfig::default(),
        }
    }
}

impl AlgoConfig for DaggerConfig {
    fn validate(&self) -> std::result::Result<(), String> {
        if self.initial_labels == 0 || self.labels_per_iteration == 0 {
            return Err("initial_labels and labels_per_iteration must be at least 1".into());
        }
        if self.initial_labels as u64 > self.total_steps {
            return Err(format!(
                "initial_labels {} exceeds the label budget total_steps {}",
                self.initial_labels, self.total_steps
            ));
        }
        if !(0.0..=1.0).contains(&self.beta_decay) {
            return Err(format!("beta_decay {} must be in [0, 1]", self.beta_decay));
        }
        if self.expert.trim().is_empty() {
            return Err("expert must name a run directory or be \"scripted\"".into());
        }
        if !self.bc.dataset.is_empty() {
            return Err("bc.dataset is not used: DAgger asks its expert for every label".into());
        }
        self.bc.validate().map_err(|e| format!("bc: {e}"))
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
    /// (Return, length) of each episode completed during this round's rollouts.
    pub episodes: Vec<(f64, usize)>,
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
/// budget is flagged truncated. Returns the steps and the (return, length) of completed episodes.
fn collect_labelled(
    env: &mut dyn Env,
    expert: &mut dyn ExpertPolicy,
    max_labels: usize,
    seed: u64,
    episode: &mut u64,
    source: &str,
    choose: &mut dyn FnMut(&[f32], &Action) -> Result<Action>,
) -> Result<(Demonstrations, Vec<(f64, usize)>)> {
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
                returns.push((total, t + 1));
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

/// Where the loop stands between rounds: the aggregated dataset and the episode and β streams
/// of the rollouts (all a checkpoint needs to go on exactly).
#[derive(Debug)]
pub struct DaggerRounds {
    dataset: Option<Demonstrations>,
    iteration: usize,
    episode: u64,
    env_seed: u64,
    beta_rng: DeepRng,
}

/// [`DaggerRounds`]' counters as a checkpoint stores them.
#[derive(Clone, Debug, Serialize, Deserialize)]
struct RoundCounters {
    iteration: usize,
    episode: u64,
    env_seed: u64,
    beta_rng: RngState,
}

impl DaggerRounds {
    /// Before round 0. Rollout episodes are seeded from `seed`'s `dagger-rollouts` stream, so
    /// evaluating afterwards on other seeds measures the learner on unseen start states.
    pub fn new(seed: u64) -> Self {
        let seeds = SeedSequence::new(seed);
        let (env_seed, beta_rng) = (seeds.component_seed("dagger-rollouts"), seeds.rng("dagger-beta"));
        Self { dataset: None, iteration: 0, episode: 0, env_seed, beta_rng }
    }

    /// Expert labels so far (the aggregated dataset's size).
    pub fn labels(&self) -> usize {
        self.dataset.as_ref().map_or(0, Demonstrations::len)
    }

    /// The aggregated dataset (none before round 0).
    pub fn dataset(&self) -> Option<&Demonstrations> {
        self.dataset.as_ref()
    }

    /// One round of §2.2.1 within `budget` labels in all: round 0 records `initial_labels`
    /// expert steps (step 1); round i runs the learner, β_i-mixed with the expert, for
    /// `labels_per_iteration` steps and has the expert label every state it visits (steps 2–3);
    /// each round aggregates 𝒟 ← 𝒟 ∪ 𝒟_π and retrains (step 4). `None` once the budget or
    /// `max_iterations` is spent.
    pub fn next_round(
        &mut self,
        learner: &mut Bc,
        expert: &mut dyn ExpertPolicy,
        env: &mut dyn Env,
        config: &DaggerConfig,
        budget: usize,
    ) -> Result<Option<DaggerIteration>> {
        let remaining = budget.saturating_sub(self.labels());
        let i = self.iteration;
        if remaining == 0 || i > config.max_iterations {
            return Ok(None);
        }
        let (new_data, episodes) =
            if i == 0 {
                let labels = config.initial_labels.min(remaining);
                collect_labelled(env, expert, labels, self.env_seed, &mut self.episode, "dagger", &mut |_, l| {
                    Ok(l.clone())
                })?
            } else {
                let beta = config.beta_decay.powi(i as i32);
                let (deterministic, beta_rng) = (config.deterministic_rollouts, &mut self.beta_rng);
                let labels = config.labels_per_iteration.min(remaining);
                collect_labelled(env, expert, labels, self.env_seed, &mut self.episode, "dagger", &mut |obs, label| {
                    if beta > 0.0 && beta_rng.random::<f64>() < beta {
                        Ok(label.clone())
                    } else {
                        learner.predict(obs, deterministic)
                    }
                })?
            };
        let dataset = match self.dataset.take() {
            Some(mut dataset) => {
                dataset.extend(&new_data)?;
                dataset
            }
            None => new_data,
        };
        let loss = learner.fit_config(&dataset);
        let dataset_len = dataset.len();
        self.dataset = Some(dataset);
        self.iteration += 1;
        let returns: Vec<f64> = episodes.iter().map(|e| e.0).collect();
        Ok(Some(DaggerIteration {
            iteration: i,
            labels: dataset_len,
            dataset_len,
            rollout_mean_return: mean(&returns),
            episodes,
            loss: loss?,
        }))
    }

    fn counters(&self) -> RoundCounters {
        RoundCounters {
            iteration: self.iteration,
            episode: self.episode,
            env_seed: self.env_seed,
            beta_rng: RngState::capture(&self.beta_rng),
        }
    }
}

/// DAgger (notes §2.2.1) with `learner` on `env`, labels from `expert`, within
/// `config.total_steps` labels: the rounds of [`DaggerRounds::next_round`] until the budget is
/// spent (`config.expert` and `config.bc` are [`Dagger`]'s; here the caller holds both).
pub fn run_dagger(
    learner: &mut Bc,
    expert: &mut dyn ExpertPolicy,
    env: &mut dyn Env,
    config: &DaggerConfig,
    seed: u64,
) -> Result<DaggerReport> {
    if config.initial_labels == 0
        || config.labels_per_iteration == 0
        || config.initial_labels as u64 > config.total_steps
    {
        return Err(HarnessError::InvalidConfig(
            "DAgger needs 1 ≤ initial_labels ≤ total_steps and labels_per_iteration ≥ 1".into(),
        ));
    }
    let budget = usize::try_from(config.total_steps).unwrap_or(usize::MAX);
    let mut counter = CountingExpert::new(expert);
    let mut rounds = DaggerRounds::new(seed);
    let mut iterations = Vec::new();
    while let Some(round) = rounds.next_round(learner, &mut counter, env, config, budget)? {
        iterations.push(round);
    }
    let dataset = rounds.dataset.take().ok_or_else(|| HarnessError::InvalidConfig("no labels in the budget".into()))?;
    Ok(DaggerReport { labels: counter.labels(), iterations, dataset })
}

/// The aggregated dataset's file inside a [`Dagger`] checkpoint.
const DATASET_FILE: &str = "dagger_dataset.safetensors";

/// DAgger as an [`Agent`]: a [`Bc`] learner, its expert and the rollout environment. Its steps
/// are expert labels; each round is logged (`train/loss`, `train/dataset_size`, the rollouts'
/// episodes) and then offered to the callbacks (evaluation, checkpoints).
pub struct Dagger {
    config: DaggerConfig,
    learner: Bc,
    expert: Box<dyn ExpertPolicy>,
    env: Box<dyn Env>,
    rounds: DaggerRounds,
}

impl Dagger {
    /// A learner fresh from `config.bc` on an environment from `env_fn`, labelled by `expert`
    /// (the registry resolves `config.expert` into one).
    pub fn new(config: DaggerConfig, env_fn: &EnvFn, seed: u64, expert: Box<dyn ExpertPolicy>) -> Result<Self> {
        config.validate().map_err(HarnessError::InvalidConfig)?;
        let env = env_fn()?;
        let learner = Bc::for_env(config.bc.clone(), env.as_ref(), seed)?;
        Ok(Self { config, learner, expert, env, rounds: DaggerRounds::new(seed) })
    }

    /// Restores a checkpoint written by [`Agent::save`] to go on training; `expert_for` makes
    /// the expert its config names.
    pub fn load(
        dir: &Path,
        env_fn: &EnvFn,
        expert_for: impl FnOnce(&DaggerConfig) -> Result<Box<dyn ExpertPolicy>>,
    ) -> Result<Self> {
        let meta = deeprl_nn::read_checkpoint_meta(dir)
            .map_err(|e| HarnessError::algorithm("reading the DAgger checkpoint", e))?;
        let bad = |what: String| HarnessError::parse(dir.join("meta.json"), what);
        let state = meta.extra.get("dagger").ok_or_else(|| bad("no `dagger` state: not a DAgger checkpoint".into()))?;
        let config_toml = state["config"].as_str().ok_or_else(|| bad("extra.dagger.config: expected TOML".into()))?;
        let config: DaggerConfig = ConfigBuilder::new()?.toml_str(config_toml, "the checkpoint's config")?.build()?;
        let counters: RoundCounters =
            serde_json::from_value(state["rounds"].clone()).map_err(|e| bad(format!("extra.dagger.rounds: {e}")))?;
        let path = dir.join(DATASET_FILE);
        let dataset = if path.exists() { Some(Demonstrations::load(&path)?) } else { None };
        let rounds = DaggerRounds {
            dataset,
            iteration: counters.iteration,
            episode: counters.episode,
            env_seed: counters.env_seed,
            beta_rng: counters.beta_rng.restore()?,
        };
        let expert = expert_for(&config)?;
        Ok(Self { learner: Bc::load(dir)?, expert, env: env_fn()?, rounds, config })
    }

    /// The behaviour-cloning learner.
    pub fn learner(&self) -> &Bc {
        &self.learner
    }

    /// Where the rounds stand.
    pub fn rounds(&self) -> &DaggerRounds {
        &self.rounds
    }
}

impl Agent for Dagger {
    fn algo_name(&self) -> &'static str {
        "dagger"
    }

    fn act(&mut self, obs: &[f32], deterministic: bool) -> Result<Action> {
        self.learner.predict(obs, deterministic)
    }

    fn start_episode(&mut self) {
        self.learner.reset_memory();
    }

    /// Rounds until `total_steps` expert labels (or `max_iterations` rounds).
    fn learn(&mut self, total_steps: u64, ctx: &mut TrainContext) -> Result<()> {
        let budget = usize::try_from(total_steps).unwrap_or(usize::MAX);
        while !ctx.should_stop() {
            let (learner, expert, env) = (&mut self.learner, self.expert.as_mut(), self.env.as_mut());
            let Some(round) = self.rounds.next_round(learner, expert, env, &self.config, budget)? else { break };
            let step = round.labels as u64;
            for &(episode_return, length) in &round.episodes {
                ctx.record_episode(step, episode_return, length)?;
            }
            ctx.log(step, "train/loss", round.loss)?;
            ctx.log(step, "train/dataset_size", round.dataset_len as f64)?;
            ctx.log(step, "train/iteration", round.iteration as f64)?;
            if ctx.on_step(self, step)?.is_break() {
                break;
            }
        }
        Ok(())
    }

    fn save(&self, dir: &Path) -> Result<()> {
        let json = |e: serde_json::Error| HarnessError::InvalidArgument(format!("serialising DAgger's state: {e}"));
        let state = serde_json::json!({
            "config": config_to_toml(&self.config)?,
            "rounds": serde_json::to_value(self.rounds.counters()).map_err(json)?,
        });
        let mut extra = serde_json::Map::new();
        extra.insert("dagger".into(), state);
        self.learner.save_as(dir, "dagger", extra)?;
        match &self.rounds.dataset {
            Some(dataset) => dataset.save(&dir.join(DATASET_FILE)),
            None => Ok(()),
        }
    }

    fn save_resume_state(&self, out: &mut SnapshotWriter) -> Result<()> {
        self.learner.save_resume_state(out)
    }

    fn load_resume_state(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        self.learner.load_resume_state(input)
    }
}

fn mean(values: &[f64]) -> Option<f64> {
    if values.is_empty() { None } else { Some(values.iter().sum::<f64>() / values.len() as f64) }
}
