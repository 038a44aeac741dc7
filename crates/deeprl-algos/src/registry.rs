//! The table of trainable algorithms: name → "train from a request" and "load from a run".
//!
//! Each algorithm adds one row to [`algorithms`], usually through the generic helpers:
//!
//! ```text
//! AlgoEntry {
//!     name: "reinforce",
//!     description: "Monte-Carlo policy gradient with reward-to-go and baselines (notes §4)",
//!     train: |req| train_with::<ReinforceConfig, Reinforce>(req, "reinforce", Reinforce::new, Reinforce::load),
//!     load: |dir, env| Ok(Box::new(Reinforce::load(dir, env)?)),
//! },
//! ```
//!
//! [`train_with`] does the common work: resolve the config (defaults, zoo preset, `--config`
//! file, `--set` overrides), create the run directory and write `config.toml` and
//! `train.json`, build the [`TrainContext`] with evaluation and checkpoint callbacks, call
//! [`train`], run the final evaluation and write `eval.json`. With
//! [`TrainRequest::resume`] it instead reopens the run, loads its latest checkpoint and
//! continues to the new step budget.
//!
//! A config whose serialised form has an integer `total_steps` key supplies the step budget
//! when the request gives none; otherwise it is [`DEFAULT_TOTAL_STEPS`].

use std::path::{Path, PathBuf};
use std::sync::Arc;

use deeprl_core::Env;
use deeprl_envs::registry::{EnvOptions, make_with_options};
use serde::{Deserialize, Serialize};

use crate::common::EnvFn;
use crate::common::expert::{CartPoleExpert, ExpertPolicy};
use crate::distributed::BrokerSettings;
use crate::harness::config::{closest_key, levenshtein, read_config, zoo_preset};
use crate::harness::evaluate::{EvalReport, evaluate_agent};
use crate::harness::run_dir::{CheckpointKind, ResolvedCheckpoint, RunDir, resolve_checkpoint, write_json_atomic};
pub use crate::harness::run_dir::{TRAIN_INFO_FILE, pick_checkpoint};
use crate::harness::{
    Agent, AlgoConfig, CheckpointCallback, EvalCallback, HarnessError, ProgressMode, Result, ResumeKind, TrainContext,
    TrainOptions, TrainSummary, load_config, load_resume_state, train,
};
use crate::imitation::DaggerConfig;

mod table;
pub mod transfer;
mod visits;
use deeprl_core::wrappers::{ParameterRange, SharedParameterLog};
use transfer::{
    TransferPlan, TransferRecord, TransferSource, initialise_from, parse_ranges, randomized_env_fn, write_parameter_log,
};
use visits::{visit_recorder, write_visitation};

/// Step budget when neither the request nor the config gives one.
pub const DEFAULT_TOTAL_STEPS: u64 = 100_000;
/// Seed of run 0's evaluation episodes (far from training resets, which start at the run seed).
pub const EVAL_SEED_OFFSET: u64 = 1_000_000;
/// Spacing of the evaluation seeds of consecutive run seeds: runs 0, 1, 2, … evaluate on
/// disjoint sets of start states as long as each evaluation has fewer episodes than this.
pub const EVAL_SEED_STRIDE: u64 = 10_000;

/// The seed of a run's evaluation episodes (episode `i` resets with `eval_seed(seed) + i`).
///
/// Runs of consecutive seeds must not share start states: with `seed + offset` the 20-episode
/// evaluations of seeds 0–4 overlapped in 16 of their 20 starts, so a hard draw of starts
/// showed up in every seed's score at once.
pub fn eval_seed(run_seed: u64) -> u64 {
    EVAL_SEED_OFFSET.wrapping_add(run_seed.wrapping_mul(EVAL_SEED_STRIDE))
}

/// One trainable algorithm.
pub struct AlgoEntry {
    /// Name on the command line (`reinforce`, `ppo`, ...).
    pub name: &'static str,
    /// One-line description.
    pub description: &'static str,
    /// Trains (or resumes) a run from a request.
    pub train: fn(&TrainRequest) -> Result<TrainOutcome>,
    /// Loads an agent from a checkpoint folder, with environments from the given factory.
    pub load: fn(&Path, &EnvFn) -> Result<Box<dyn Agent>>,
}

/// Every algorithm `deeprl train` knows.
pub fn algorithms() -> &'static [AlgoEntry] {
    table::ALGORITHMS
}

/// The entry called `name`; an unknown name is an error listing the closest known names.
pub fn find(name: &str) -> Result<&'static AlgoEntry> {
    if let Some(entry) = table::ALGORITHMS.iter().find(|e| e.name == name) {
        return Ok(entry);
    }
    let names: Vec<String> = table::ALGORITHMS.iter().map(|e| e.name.to_string()).collect();
    let mut ranked: Vec<(usize, &String)> = names.iter().map(|n| (levenshtein(&name.to_lowercase(), n), n)).collect();
    ranked.sort();
    let closest: Vec<&str> = ranked.iter().take(3).map(|(_, n)| n.as_str()).collect();
    let hint = match closest_key(&name.to_lowercase(), &names) {
        Some(best) => format!("did you mean `{best}`? "),
        None => String::new(),
    };
    Err(HarnessError::InvalidArgument(format!(
        "unknown algorithm `{name}`; {hint}closest: {}; known: {}",
        closest.join(", "),
        names.join(", ")
    )))
}

/// Everything `deeprl train` passes to an algorithm.
#[derive(Clone)]
pub struct TrainRequest {
    /// Algorithm name.
    pub algo: String,
    /// Environment id (a registered id, or the name of [`env_fn`](Self::env_fn)'s environment).
    pub env_id: String,
    /// Options of the registered environment (Gymnasium keyword arguments).
    pub env_options: EnvOptions,
    /// A custom environment factory used instead of the registry (for user-defined envs).
    pub env_fn: Option<EnvFn>,
    /// A TOML config file layered over the zoo preset.
    pub config_file: Option<PathBuf>,
    /// `key=value` overrides layered over the file.
    pub overrides: Vec<String>,
    /// Step budget (absolute; on resume, the new total).
    pub steps: Option<u64>,
    /// Run seed.
    pub seed: u64,
    /// Folder under which the run directory is created.
    pub runs_dir: PathBuf,
    /// Continue this run directory from its latest checkpoint instead of starting a new run.
    pub resume: Option<PathBuf>,
    /// How progress is shown.
    pub progress: ProgressMode,
    /// Steps between evaluations during training (0: none).
    pub eval_every: u64,
    /// Episodes per evaluation (during training and at the end).
    pub eval_episodes: usize,
    /// Stop once an evaluation during training reaches this mean return (SB3's
    /// `StopTrainingOnRewardThreshold`); needs `eval_every > 0`. On resume: the run's own unless given.
    pub stop_at: Option<f64>,
    /// Steps between periodic checkpoints (0: only `best` and `final`).
    pub checkpoint_every: u64,
    /// Periodic checkpoints kept (0 keeps all).
    pub keep_checkpoints: usize,
    /// Whether to use the zoo preset for the environment, if there is one.
    pub use_zoo: bool,
    /// Whether checkpoints hold the run-time state (environments, replay buffer) that makes
    /// `--resume` exact; off saves disk, and a resume then restarts the environments.
    pub resume_state: bool,
    /// Learn from actors over this broker instead of starting them in-process (IMPALA:
    /// `deeprl learner`); never written to the run directory (the URL may hold a password).
    pub broker: Option<BrokerSettings>,
    /// Count the training environments' states over observation coordinates 0 and 1 and write
    /// `visitation.png` and `visitation.json` into the run directory at the end (a Box
    /// observation with finite bounds on both; counts cover this process's steps).
    pub record_visits: bool,
    /// Start from this run's (or checkpoint folder's) weights, where they fit: forward transfer
    /// (notes §15.1, see [`transfer`]). Its config is the default config.
    pub init_from: Option<PathBuf>,
    /// With `init_from`: layers (`pi.2`) or tensors to leave freshly initialised.
    pub reinit: Vec<String>,
    /// Domain randomisation (notes §15.1c): physical parameters drawn anew each episode, for
    /// training and evaluation (recorded in `train.json`; each training episode's draw in
    /// `randomization.csv`).
    pub randomize: Vec<ParameterRange>,
    /// With `randomize`: append the drawn parameters to every observation, so the policy is told
    /// its task (a contextual policy, notes §15.2).
    pub randomize_context: bool,
}

impl TrainRequest {
    /// A request for `algo` on `env_id` with defaults: seed 0, `runs/`, progress bar, an
    /// evaluation of 10 episodes every 10 000 steps, checkpoints every 50 000 steps (keeping 3).
    pub fn new(algo: &str, env_id: &str) -> Self {
        Self {
            algo: algo.to_string(),
            env_id: env_id.to_string(),
            env_options: EnvOptions::new(),
            env_fn: None,
            config_file: None,
            overrides: Vec::new(),
            steps: None,
            seed: 0,
            runs_dir: PathBuf::from("runs"),
            resume: None,
            progress: ProgressMode::Bar,
            eval_every: 10_000,
            eval_episodes: 10,
            stop_at: None,
            checkpoint_every: 50_000,
            keep_checkpoints: 3,
            use_zoo: true,
            resume_state: true,
            broker: None,
            record_visits: false,
            init_from: None,
            reinit: Vec::new(),
            randomize: Vec::new(),
            randomize_context: false,
        }
    }

    /// The environment factory: [`env_fn`](Self::env_fn) or the registry with the options.
    pub fn env_factory(&self) -> EnvFn {
        match &self.env_fn {
            Some(f) => f.clone(),
            None => registry_env_fn(&self.env_id, &self.env_options),
        }
    }
}

/// A factory making the registered environment `id` with `options`.
pub fn registry_env_fn(id: &str, options: &EnvOptions) -> EnvFn {
    let id = id.to_string();
    let options = options.clone();
    Arc::new(move || make_with_options(&id, &options))
}

/// What a training run produced.
#[derive(Clone, Debug)]
pub struct TrainOutcome {
    /// The run directory.
    pub run_dir: PathBuf,
    /// The training summary.
    pub summary: TrainSummary,
    /// The final evaluation (also in `eval.json`).
    pub eval: EvalReport,
    /// What `init_from` transferred, and the source's 0-shot score (also in `transfer.json`).
    pub transfer: Option<TransferRecord>,
}

/// What `train.json` records: enough to resume, evaluate or render the run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainInfo {
    /// Algorithm name.
    pub algo: String,
    /// Environment id.
    pub env_id: String,
    /// Environment options as `(key, value)` pairs.
    pub env_options: Vec<(String, String)>,
    /// Run seed.
    pub seed: u64,
    /// Step budget.
    pub total_steps: u64,
    /// Steps between evaluations.
    pub eval_every: u64,
    /// Episodes per evaluation.
    pub eval_episodes: usize,
    /// Steps between periodic checkpoints.
    pub checkpoint_every: u64,
    /// Periodic checkpoints kept.
    pub keep_checkpoints: usize,
    /// Whether the environment was user-supplied (not in the registry).
    pub custom_env: bool,
    /// Whether checkpoints hold the exact-resume state (runs from before it existed: yes).
    #[serde(default = "default_true")]
    pub resume_state: bool,
    /// Domain-randomised parameters, `NAME=LOW:HIGH` (none: the nominal environment).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub randomize: Vec<String>,
    /// Whether the randomised parameters are appended to the observations.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub randomize_context: bool,
    /// The mean evaluation return that ends training early, if any.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stop_at: Option<f64>,
}

fn default_true() -> bool {
    true
}

impl TrainInfo {
    /// Reads `train.json` of the run directory `run`.
    pub fn read(run: &Path) -> Result<Self> {
        let path = run.join(TRAIN_INFO_FILE);
        let text = std::fs::read_to_string(&path).map_err(|e| HarnessError::io(&path, e))?;
        serde_json::from_str(&text).map_err(|e| HarnessError::parse(&path, e.to_string()))
    }

    /// The environment options.
    pub fn options(&self) -> Result<EnvOptions> {
        Ok(EnvOptions::from_pairs(&self.env_options)?)
    }

    /// The domain-randomised parameters.
    pub fn ranges(&self) -> Result<Vec<ParameterRange>> {
        parse_ranges(&self.randomize)
    }

    /// The run's own environments as evaluation makes them: the registry's env with the recorded
    /// options, ranges and context (not for a custom env).
    pub fn env_fn(&self) -> Result<EnvFn> {
        let nominal = registry_env_fn(&self.env_id, &self.options()?);
        Ok(randomized_env_fn(&nominal, &self.ranges()?, self.randomize_context, None))
    }
}

/// The environment options a learner publishes for its remote actors: the run's, on resume.
fn broker_env_options(request: &TrainRequest) -> Result<Vec<(String, String)>> {
    Ok(match &request.resume {
        Some(dir) => TrainInfo::read(dir)?.env_options,
        None => option_pairs(&request.env_options),
    })
}

/// DAgger's expert as its config names it: `"scripted"` (CartPole-v1's linear controller) or a
/// run directory whose best checkpoint acts on the same spaces as `env_fn`'s environment.
fn dagger_expert(config: &DaggerConfig, env_fn: &EnvFn) -> Result<Box<dyn ExpertPolicy>> {
    if config.expert == "scripted" {
        let id = env_fn()?.spec().id.clone();
        if id != "CartPole-v1" {
            return Err(HarnessError::InvalidConfig(format!(
                "expert = \"scripted\" is CartPole-v1's controller, not one for {id}: set expert to a run directory"
            )));
        }
        return Ok(Box::new(CartPoleExpert::new()));
    }
    let loaded = load_agent(Path::new(&config.expert), CheckpointKind::Best, Some(env_fn.clone()))
        .map_err(|e| HarnessError::InvalidConfig(format!("expert = {:?}: {e}", config.expert)))?;
    Ok(Box::new(loaded.agent))
}

fn option_pairs(options: &EnvOptions) -> Vec<(String, String)> {
    options.keys().map(|k| (k.to_string(), options.get(k).unwrap_or_default().to_string())).collect()
}

/// Trains with the entry of `request.algo` (or, on resume, of the run's algorithm).
pub fn train_request(request: &TrainRequest) -> Result<TrainOutcome> {
    if request.steps == Some(0) {
        return Err(HarnessError::InvalidArgument("a step budget of 0 trains nothing; give --steps 1 or more".into()));
    }
    let name = match &request.resume {
        Some(dir) => TrainInfo::read(dir)?.algo,
        None => request.algo.clone(),
    };
    if let Some(threshold) = request.stop_at {
        if !threshold.is_finite() {
            return Err(HarnessError::InvalidArgument(format!("--stop-at {threshold}: give a finite return")));
        }
        if request.eval_every == 0 && request.resume.is_none() {
            return Err(HarnessError::InvalidArgument(
                "--stop-at watches the evaluations during training: give --eval-every N too".into(),
            ));
        }
    }
    if request.broker.is_some() && request.env_fn.is_some() {
        return Err(HarnessError::InvalidArgument(
            "remote actors make their environments from the registry by id: a learner over a broker needs a \
             registered environment, not a custom env_fn"
                .into(),
        ));
    }
    if request.broker.is_some() && !["impala", "a3c", "apex", "r2d2"].contains(&name.as_str()) {
        return Err(HarnessError::InvalidArgument(format!(
            "`{name}` trains in one process (`deeprl train {name}`); over a broker only impala, a3c, apex and r2d2 learn \
             (`deeprl learner impala`)"
        )));
    }
    (find(&name)?.train)(request)
}

/// The generic training driver each registry row calls (see the module docs): `new` builds a
/// fresh agent from a resolved config, `load` restores one from a checkpoint folder.
pub fn train_with<C, A>(
    request: &TrainRequest,
    algo: &str,
    new: impl FnOnce(C, &EnvFn, u64) -> Result<A>,
    load: impl FnOnce(&Path, &EnvFn) -> Result<A>,
) -> Result<TrainOutcome>
where
    C: AlgoConfig,
    A: Agent + 'static,
{
    // The run's own record when resuming: it names the environment to rebuild.
    let resumed_info = request.resume.as_deref().map(TrainInfo::read).transpose()?;
    let (nominal_env_fn, ranges, context) = match (&request.resume, &resumed_info) {
        (Some(dir), Some(info)) => (resume_env_fn(request, info, dir)?, info.ranges()?, info.randomize_context),
        _ => (request.env_factory(), request.randomize.clone(), request.randomize_context),
    };
    if context && ranges.is_empty() {
        return Err(HarnessError::InvalidArgument("--context appends randomised parameters: give --randomize".into()));
    }
    // Evaluation draws from the same parameter ranges as training; the training episodes' draws
    // are logged, and their visits counted (`--visits`).
    let env_fn = randomized_env_fn(&nominal_env_fn, &ranges, context, None);
    let parameter_log = (!ranges.is_empty()).then(SharedParameterLog::default);
    let train_env_fn = randomized_env_fn(&nominal_env_fn, &ranges, context, parameter_log.clone());
    drop(env_fn()?); // an unknown parameter or a refused value is an error before anything starts
    let visits = if request.record_visits { Some(visit_recorder(&train_env_fn)?) } else { None };
    let agent_env_fn = visits.as_ref().map_or(&train_env_fn, |v| &v.1);
    if request.init_from.is_some() && (request.resume.is_some() || request.broker.is_some()) {
        return Err(HarnessError::InvalidArgument(
            "--init-from starts a new run in one process: not with --resume or a broker".into(),
        ));
    }
    if !request.reinit.is_empty() && request.init_from.is_none() {
        return Err(HarnessError::InvalidArgument("--reinit names layers to leave fresh with --init-from".into()));
    }
    let mut transfer = None;
    let (run, info, mut agent, resumed) = match (&request.resume, resumed_info) {
        (Some(dir), Some(mut info)) => {
            let run = RunDir::open(dir)?;
            // Validates config.toml as it stands (the agent itself restores from its checkpoint).
            let _: C = read_config(&run.config_path())?;
            let latest = run
                .latest_checkpoint()?
                .ok_or_else(|| HarnessError::parse(run.checkpoints_dir(), "no complete checkpoint to resume from"))?;
            let mut agent = load(&latest.path, agent_env_fn)?;
            let how = match load_resume_state(&mut agent, &latest.path)? {
                ResumeKind::Exact(bytes) => {
                    format!("exact: environments and buffers restored, {}", deeprl_core::resources::human_bytes(bytes))
                }
                ResumeKind::Approximate(why) => format!("approximate, environments restart: {why}"),
            };
            if request.progress != ProgressMode::Silent {
                eprintln!("resuming from {} (step {}; {how})", latest.path.display(), latest.meta.step);
            }
            if let Some(steps) = request.steps {
                // Refused before train.json is touched: a bad request changes nothing.
                if steps < latest.meta.step {
                    return Err(HarnessError::InvalidArgument(format!(
                        "the run is already at step {}, past the budget of {steps} steps",
                        latest.meta.step
                    )));
                }
                info.total_steps = steps;
            }
            if request.stop_at.is_some() {
                info.stop_at = request.stop_at;
            }
            write_json_atomic(&run.path().join(TRAIN_INFO_FILE), &info)?;
            (run, info, agent, Some(latest.meta))
        }
        _ => {
            let source = request.init_from.as_deref().map(|p| TransferSource::open(p, algo)).transpose()?;
            let preset = match &source {
                Some(source) => Some(source.config.clone()),
                None if request.use_zoo => zoo_preset(algo, &request.env_id)?,
                None => None,
            };
            if preset.is_some() && source.is_none() && request.progress != ProgressMode::Silent {
                eprintln!("using zoo preset for {}", request.env_id);
            }
            let config: C = load_config(preset.as_ref(), request.config_file.as_deref(), &request.overrides)?;
            let total_steps = request.steps.or_else(|| config_total_steps(&config)).unwrap_or(DEFAULT_TOTAL_STEPS);
            let mut agent = new(config_clone(&config)?, agent_env_fn, request.seed)?;
            if let Some(source) = &source {
                if let Some(note) = &source.note
                    && request.progress != ProgressMode::Silent
                {
                    eprintln!("--init-from: {note}");
                }
                let plan = TransferPlan {
                    source,
                    reinit: &request.reinit,
                    env_fn: agent_env_fn,
                    eval_env_fn: &env_fn,
                    episodes: request.eval_episodes.max(1),
                    seed: eval_seed(request.seed),
                    scratch: request.runs_dir.join(format!(".init-from-{}", std::process::id())),
                };
                let load_source = |dir: &Path, env_fn: &EnvFn| {
                    load_agent(dir, CheckpointKind::Best, Some(env_fn.clone())).map(|loaded| loaded.agent)
                };
                let (transferred, record) = initialise_from(&plan, agent, load, load_source)?;
                if request.progress != ProgressMode::Silent {
                    eprintln!("{}", record.summary());
                }
                agent = transferred;
                transfer = Some(record);
            }
            let run = RunDir::create(&request.runs_dir, algo, &request.env_id, request.seed)?;
            run.write_config(&config)?;
            if let Some(record) = &transfer {
                record.write(run.path())?;
            }
            let info = TrainInfo {
                algo: algo.to_string(),
                env_id: request.env_id.clone(),
                env_options: option_pairs(&request.env_options),
                seed: request.seed,
                total_steps,
                eval_every: request.eval_every,
                eval_episodes: request.eval_episodes.max(1),
                checkpoint_every: request.checkpoint_every,
                keep_checkpoints: request.keep_checkpoints,
                custom_env: request.env_fn.is_some(),
                resume_state: request.resume_state,
                randomize: request.randomize.iter().map(ToString::to_string).collect(),
                randomize_context: request.randomize_context,
                stop_at: request.stop_at,
            };
            write_json_atomic(&run.path().join(TRAIN_INFO_FILE), &info)?;
            (run, info, agent, None)
        }
    };
    let run_path = run.path().to_path_buf();
    let previous_best = if request.resume.is_some() { run.best_eval_return()? } else { None };
    let mut options = TrainOptions::new(info.total_steps);
    options.progress = request.progress;
    options.resume_state = info.resume_state;
    let mut ctx = match &resumed {
        Some(checkpoint) => TrainContext::resume_run(run, options, checkpoint)?,
        None => TrainContext::for_run(run, options)?,
    };
    let eval_seed = eval_seed(info.seed);
    if info.eval_every > 0 {
        let eval =
            EvalCallback::new(env_fn()?, info.eval_every, info.eval_episodes, eval_seed).with_best(previous_best);
        ctx.add_callback(match info.stop_at {
            Some(threshold) => eval.stop_at(threshold),
            None => eval,
        });
    }
    if info.checkpoint_every > 0 {
        ctx.add_callback(CheckpointCallback::new(info.checkpoint_every, info.keep_checkpoints));
    }
    let summary = train(&mut agent, &mut ctx)?;
    if let Some(reason) = &summary.stop_reason {
        ctx.println(&format!("stopped early: {reason}"));
    }
    let mut eval_env = env_fn()?;
    let eval = evaluate_agent(eval_env.as_mut(), &mut agent, info.eval_episodes, eval_seed)?;
    eval.write_json(&run_path.join(crate::harness::run_dir::EVAL_FILE))?;
    if let Some(log) = &parameter_log {
        write_parameter_log(&run_path, &ranges, log)?;
    }
    if let Some((grid, _)) = visits {
        let grid = grid.lock().unwrap_or_else(std::sync::PoisonError::into_inner).clone();
        write_visitation(&grid, &format!("{} on {}", info.algo, info.env_id), &run_path)?;
    }
    Ok(TrainOutcome { run_dir: run_path, summary, eval, transfer })
}

/// The environment factory of the run in `dir` (recorded in `info`): the request's own, or the
/// registry's with the recorded options (a custom environment must come with the request).
fn resume_env_fn(request: &TrainRequest, info: &TrainInfo, dir: &Path) -> Result<EnvFn> {
    match (&request.env_fn, info.custom_env) {
        (Some(f), _) => Ok(f.clone()),
        (None, false) => Ok(registry_env_fn(&info.env_id, &info.options()?)),
        (None, true) => Err(HarnessError::InvalidArgument(format!(
            "{}: the run used a custom environment `{}`; resume it from code with TrainRequest::env_fn",
            dir.display(),
            info.env_id
        ))),
    }
}

/// A copy of a config through its TOML form (configs need not be `Clone`).
fn config_clone<C: AlgoConfig>(config: &C) -> Result<C> {
    let table = toml::Table::try_from(config)
        .map_err(|e| HarnessError::Config(format!("the config does not serialise to TOML: {e}")))?;
    table.try_into().map_err(|e| HarnessError::Config(format!("the config does not round-trip through TOML: {e}")))
}

/// The `total_steps` key of a config, if it has one.
fn config_total_steps<C: AlgoConfig>(config: &C) -> Option<u64> {
    let table = toml::Table::try_from(config).ok()?;
    table.get("total_steps")?.as_integer().and_then(|v| u64::try_from(v).ok())
}

/// An agent loaded for evaluation or rendering, with the environment it was trained on.
pub struct LoadedAgent {
    /// The agent.
    pub agent: Box<dyn Agent>,
    /// Makes the run's environment.
    pub env_fn: EnvFn,
    /// The checkpoint folder it came from.
    pub checkpoint: PathBuf,
    /// The run directory, when the checkpoint sits in one.
    pub run_dir: Option<PathBuf>,
    /// The run's `train.json`, when there is one.
    pub info: Option<TrainInfo>,
    /// What the caller should tell the user: which checkpoint was taken instead of the one
    /// asked for (a killed run has no `final`).
    pub notes: Vec<String>,
}

/// Loads an agent from a run directory (its `kind` checkpoint; `best` falls back to `final`)
/// or from a checkpoint folder. The environment comes from the run's `train.json` (or, for
/// a bare checkpoint, the env id its metadata records) unless `env_fn` is given.
pub fn load_agent(path: &Path, kind: CheckpointKind, env_fn: Option<EnvFn>) -> Result<LoadedAgent> {
    let ResolvedCheckpoint { checkpoint, run_dir, meta, note } = resolve_checkpoint(path, kind)?;
    let notes: Vec<String> = note.into_iter().collect();
    let info = match &run_dir {
        Some(r) => Some(TrainInfo::read(r)?),
        None => None,
    };
    let other_env = env_fn.is_some();
    let env_fn = match (env_fn, &info) {
        (Some(f), _) => f,
        (None, Some(info)) if !info.custom_env => info.env_fn()?,
        (None, Some(info)) => {
            return Err(HarnessError::InvalidArgument(format!(
                "the run used a custom environment `{}`; load it from code with an environment factory",
                info.env_id
            )));
        }
        (None, None) => {
            let nn_meta = deeprl_nn::read_checkpoint_meta(&checkpoint)
                .map_err(|e| HarnessError::algorithm("reading the checkpoint", e))?;
            registry_env_fn(&nn_meta.env_id, &EnvOptions::new())
        }
    };
    // A checkpoint loaded with another env than its own fails on shapes deep inside the
    // loader; say what is wrong first.
    if let Some(info) = &info
        && let Ok(nn_meta) = deeprl_nn::read_checkpoint_meta(&checkpoint)
        && !nn_meta.env_id.is_empty()
        && nn_meta.env_id != info.env_id
    {
        return Err(HarnessError::InvalidArgument(format!(
            "{}: the checkpoint was trained on {}, but the run's train.json names {}",
            checkpoint.display(),
            nn_meta.env_id,
            info.env_id
        )));
    }
    // On another environment (direct transfer) the spaces must be the run's own.
    if other_env && let Some(info) = info.as_ref().filter(|i| !i.custom_env) {
        refuse_other_spaces(&checkpoint, &meta.algo, &info.env_fn()?, &env_fn)?;
    }
    let entry = find(&meta.algo)?;
    let agent = (entry.load)(&checkpoint, &env_fn)?;
    Ok(LoadedAgent { agent, env_fn, checkpoint, run_dir, info, notes })
}

/// Refuses to act with the policy of `checkpoint` (trained by `algo` on `own`'s environment) on
/// `other`'s environment unless their spaces agree. [`load_agent`] checks this itself for runs on
/// registered environments; a caller that can remake a custom run's environment checks it here.
pub fn refuse_other_spaces(checkpoint: &Path, algo: &str, own: &EnvFn, other: &EnvFn) -> Result<()> {
    match transfer::space_mismatch(own()?.as_ref(), other()?.as_ref()) {
        None => Ok(()),
        Some(why) => Err(HarnessError::InvalidArgument(format!(
            "{}: {why}; a policy acts on another environment only with the same spaces (to adapt it, \
             fine-tune: deeprl train {algo} --env ID --init-from RUN)",
            checkpoint.display()
        ))),
    }
}

/// Makes one environment with `env_fn` (for evaluation and rendering).
pub fn make_env(env_fn: &EnvFn) -> Result<Box<dyn Env>> {
    Ok(env_fn()?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn evaluation_seeds_of_nearby_runs_do_not_overlap() {
        // Run 0 keeps the seed it always had, so its recorded evaluations stay reproducible.
        assert_eq!(eval_seed(0), 1_000_000);
        assert_eq!(eval_seed(3), 1_030_000);
        // The 20 (and up to 10,000) episode starts of runs 0..10 are pairwise disjoint.
        let episodes = 10_000u64;
        for a in 0..10u64 {
            for b in (a + 1)..10 {
                let (lo, hi) = (eval_seed(a), eval_seed(b));
                assert!(lo + episodes <= hi, "runs {a} and {b} share evaluation starts");
            }
        }
        // Huge run seeds wrap instead of overflowing.
        let _ = eval_seed(u64::MAX);
    }
}
