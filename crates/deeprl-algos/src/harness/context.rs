//! The interface every trainable algorithm implements.
//!
//! An algorithm is a struct holding its config, networks, optimiser state, environments and
//! random generators. It implements [`Agent`] and, besides, an inherent constructor and loader:
//!
//! ```text
//! impl Reinforce {
//!     pub fn new(config: ReinforceConfig, env: Box<dyn Env>, seed: u64) -> Result<Self>;
//!     pub fn load(dir: &Path, env: Box<dyn Env>) -> Result<Self>;   // reads what `save` wrote
//! }
//! ```
//!
//! Training goes through [`train`]:
//!
//! ```text
//! let run = RunDir::create("runs".as_ref(), "reinforce", "CartPole-v1", seed)?;
//! run.write_config(&config)?;
//! let mut ctx = TrainContext::for_run(run, TrainOptions::new(total_steps))?;
//! ctx.add_callback(EvalCallback::new(eval_env, 10_000, 10, eval_seed));
//! let summary = train(&mut agent, &mut ctx)?;   // learn, then `final` checkpoint, plot
//! ```
//!
//! # The contract of [`Agent::learn`]
//!
//! - Train until the agent's own step counter reaches `total_steps` (an absolute count, so a
//!   resumed agent continues where it stopped), or until told to stop.
//! - When a training episode ends: `ctx.record_episode(step, return, length)?`.
//! - Log losses and diagnostics with `ctx.log(step, "train/policy_loss", value)?`.
//! - After every update (at least every few thousand steps), call
//!   `if ctx.on_step(self, step)?.is_break() { break; }`: it updates progress, runs the
//!   callbacks (evaluation, checkpoints, reward threshold) and reports Ctrl-C.
//! - Return `Ok(())` when done or stopped; [`train`] then writes the
//!   `final` checkpoint (so an interrupted run can be resumed) and the learning curve.
//!
//! [`TrainContext`] bundles the metrics logger, the progress display, the callbacks, the run
//! directory and the stop flags; the concrete callbacks are in [`super::callbacks`].

use deeprl_core::Action;
use deeprl_core::snapshot::{SnapshotReader, SnapshotWriter};
use std::collections::VecDeque;
use std::ops::ControlFlow;
use std::path::Path;
use std::path::PathBuf;

use super::error::{HarnessError, Result};
use super::interrupt;
use super::metrics::{MetricsLogger, keys, read_metrics, series};
use super::plot::write_learning_curve;
use super::progress::{Progress, ProgressMode};
use super::run_dir::{CheckpointKind, CheckpointMeta, RunDir};

/// Why training stopped early.
#[derive(Clone, Debug, PartialEq)]
pub enum StopReason {
    /// Ctrl-C, or [`TrainContext::request_stop`].
    Interrupted,
    /// A return threshold was reached.
    RewardThreshold {
        /// The return that reached it.
        mean_return: f64,
        /// The threshold.
        threshold: f64,
    },
    /// A callback asked to stop, saying why.
    Callback(String),
}

impl std::fmt::Display for StopReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            StopReason::Interrupted => write!(f, "interrupted"),
            StopReason::RewardThreshold { mean_return, threshold } => {
                write!(f, "mean return {mean_return:.3} reached the threshold {threshold}")
            }
            StopReason::Callback(why) => write!(f, "{why}"),
        }
    }
}

/// Counts of finished training episodes and a window of the most recent ones.
#[derive(Clone, Debug)]
pub struct EpisodeStats {
    episodes: u64,
    window: VecDeque<(f64, usize)>,
    capacity: usize,
    mean_return: Option<f64>,
}

impl EpisodeStats {
    /// Statistics over a window of the last `window` episodes (at least 1).
    pub fn new(window: usize) -> Self {
        let capacity = window.max(1);
        Self { episodes: 0, window: VecDeque::with_capacity(capacity), capacity, mean_return: None }
    }

    /// Records a finished episode.
    pub fn push(&mut self, episode_return: f64, length: usize) {
        if self.window.len() == self.capacity {
            self.window.pop_front();
        }
        self.window.push_back((episode_return, length));
        self.episodes += 1;
        self.mean_return = Some(self.window.iter().map(|e| e.0).sum::<f64>() / self.window.len() as f64);
    }

    /// Episodes finished so far.
    pub fn episodes(&self) -> u64 {
        self.episodes
    }

    /// Mean return over the window, once an episode has finished.
    pub fn mean_return(&self) -> Option<f64> {
        self.mean_return
    }

    /// Mean length over the window, once an episode has finished.
    pub fn mean_length(&self) -> Option<f64> {
        (!self.window.is_empty())
            .then(|| self.window.iter().map(|e| e.1 as f64).sum::<f64>() / self.window.len() as f64)
    }

    /// Episodes currently in the window.
    pub fn window_len(&self) -> usize {
        self.window.len()
    }
}

/// What a callback sees.
pub struct CallbackContext<'a> {
    /// Environment steps so far.
    pub step: u64,
    /// The agent being trained.
    pub agent: &'a mut dyn Agent,
    /// The metrics logger.
    pub logger: &'a mut MetricsLogger,
    /// The run directory, if the run writes one.
    pub run_dir: Option<&'a RunDir>,
    /// Training episode statistics.
    pub episodes: &'a EpisodeStats,
    /// The progress display (for messages that must not break the bar).
    pub progress: &'a Progress,
    /// Whether checkpoints hold the exact-resume state.
    pub resume_state: bool,
}

impl CallbackContext<'_> {
    /// Saves a checkpoint of the agent if the run has a directory; returns its folder.
    pub fn save_checkpoint(&mut self, kind: CheckpointKind, eval_mean_return: Option<f64>) -> Result<Option<PathBuf>> {
        let Some(run) = self.run_dir else { return Ok(None) };
        // The history up to this step is on disk before the checkpoint that points at it.
        let log_mark = self.logger.mark()?;
        let meta = CheckpointMeta {
            algo: self.agent.algo_name().to_string(),
            kind,
            step: self.step,
            episodes: self.episodes.episodes(),
            wall_time_s: self.logger.elapsed_s(),
            eval_mean_return,
            log_mark,
        };
        let agent = &*self.agent;
        let resume_state = self.resume_state;
        run.save_checkpoint(&meta, |dir| {
            agent.save(dir)?;
            if resume_state { save_resume_state(agent, dir) } else { Ok(()) }
        })
        .map(Some)
    }
}

/// Something run during training at [`TrainContext::on_step`].
pub trait Callback {
    /// Called when the callback is added to a context whose training starts at `start_step`
    /// (non-zero on resume), so periodic callbacks can align to it.
    fn on_start(&mut self, _start_step: u64) {}

    /// Called at every `on_step`; return `ControlFlow::Break` to stop training.
    fn on_step(&mut self, ctx: &mut CallbackContext<'_>) -> Result<ControlFlow<StopReason>>;

    /// Called once when training ends (before the `final` checkpoint).
    fn on_end(&mut self, _ctx: &mut CallbackContext<'_>) -> Result<()> {
        Ok(())
    }
}

/// Settings of a [`TrainContext`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TrainOptions {
    /// Train until this many environment steps (absolute, including earlier ones on resume).
    pub total_steps: u64,
    /// Steps already done (the resumed checkpoint's step; 0 for a fresh run).
    pub start_step: u64,
    /// How progress is shown.
    pub progress: ProgressMode,
    /// Steps between rows of `rollout/return_mean`, `rollout/episodes` and `time/steps_per_s`.
    pub log_every: u64,
    /// Episodes in the window of recent returns.
    pub return_window: usize,
    /// Whether Ctrl-C (the process-wide flag of [`interrupt`]) stops training.
    pub stop_on_ctrl_c: bool,
    /// Whether [`TrainContext::finish`] writes the `final` checkpoint (when there is a run
    /// directory).
    pub save_final: bool,
    /// Whether checkpoints also hold the run-time state an exact resume needs (environments
    /// mid-episode, replay buffer, collector counters; see [`Agent::save_resume_state`]).
    pub resume_state: bool,
}

impl TrainOptions {
    /// Defaults: progress bar, a log row every 1000 steps, a window of 100 episodes, Ctrl-C
    /// honoured, `final` checkpoint saved.
    pub fn new(total_steps: u64) -> Self {
        Self {
            total_steps,
            start_step: 0,
            progress: ProgressMode::Bar,
            log_every: 1000,
            return_window: 100,
            stop_on_ctrl_c: true,
            save_final: true,
            resume_state: true,
        }
    }
}

/// What [`train`] returns.
#[derive(Clone, Debug, PartialEq)]
pub struct TrainSummary {
    /// Steps reached (the last step given to `on_step`).
    pub steps: u64,
    /// Training episodes finished.
    pub episodes: u64,
    /// Mean of the recent training returns.
    pub mean_return: Option<f64>,
    /// Why training stopped early, if it did.
    pub stop_reason: Option<StopReason>,
    /// The `final` checkpoint, if one was written.
    pub final_checkpoint: Option<PathBuf>,
    /// Seconds of training.
    pub wall_time_s: f64,
    /// Where the training time went, when the profile is on ([`deeprl_core::profile`]).
    pub profile: Option<deeprl_core::profile::Totals>,
}

/// Everything an [`Agent`] reports to while it learns (see the module docs).
pub struct TrainContext {
    options: TrainOptions,
    logger: MetricsLogger,
    progress: Progress,
    callbacks: Vec<Box<dyn Callback>>,
    run_dir: Option<RunDir>,
    episodes: EpisodeStats,
    stop: Option<StopReason>,
    log_period: Period,
    /// The step of the last rollout row, so `finish` does not repeat it.
    last_rollout_log: Option<u64>,
    step: u64,
}

impl TrainContext {
    /// A context writing `metrics.csv` and TensorBoard events into `run` (appending to them when
    /// `options.start_step > 0`, i.e. on resume).
    pub fn for_run(run: RunDir, options: TrainOptions) -> Result<Self> {
        let logger = if options.start_step > 0 {
            MetricsLogger::resume_at(run.path(), None, options.start_step)?
        } else {
            MetricsLogger::create(run.path())?
        };
        Ok(Self::new(Some(run), logger, options))
    }

    /// A context continuing `run` from the checkpoint described by `checkpoint` (its step is
    /// the start step): the run's logs are cut back to where they were when it was written.
    pub fn resume_run(run: RunDir, mut options: TrainOptions, checkpoint: &CheckpointMeta) -> Result<Self> {
        options.start_step = checkpoint.step;
        let step = checkpoint.step;
        let logger = MetricsLogger::resume_at(run.path(), checkpoint.log_mark.as_ref(), step)?;
        let rows = read_metrics(&run.metrics_path())?;
        let mut ctx = Self::new(Some(run), logger, options);
        // The episode count and return window continue from the history the checkpoint kept,
        // so `rollout/*` rows after the resume are those of the uninterrupted run.
        let returns = series(&rows, keys::EPISODE_RETURN);
        let lengths = series(&rows, keys::EPISODE_LENGTH);
        for ((_, episode_return), (_, length)) in returns.iter().zip(&lengths) {
            ctx.episodes.push(*episode_return, *length as usize);
        }
        ctx.step = step;
        if rows.iter().any(|r| r.step == step && r.key == keys::EPISODES) {
            ctx.last_rollout_log = Some(step);
        }
        Ok(ctx)
    }

    /// A context that writes no files (tests, quick experiments); the latest metric values are
    /// still available from [`logger`](Self::logger).
    pub fn in_memory(options: TrainOptions) -> Self {
        Self::new(None, MetricsLogger::in_memory(), options)
    }

    /// A context from its parts.
    pub fn new(run_dir: Option<RunDir>, logger: MetricsLogger, options: TrainOptions) -> Self {
        if deeprl_core::profile::enabled() {
            // The profile covers this run's training, not what ran before it.
            deeprl_core::profile::reset();
        }
        let mut log_period = Period::new(options.log_every);
        // On resume, the next rollout row is at the first multiple after the start.
        log_period.start_after(options.start_step);
        Self {
            progress: Progress::new(options.progress, options.total_steps, options.start_step),
            options,
            logger,
            callbacks: Vec::new(),
            run_dir,
            episodes: EpisodeStats::new(options.return_window),
            stop: None,
            log_period,
            last_rollout_log: None,
            step: options.start_step,
        }
    }

    /// Adds a callback; callbacks run in the order added.
    pub fn add_callback(&mut self, mut callback: impl Callback + 'static) {
        callback.on_start(self.options.start_step);
        self.callbacks.push(Box::new(callback));
    }

    /// The options.
    pub fn options(&self) -> &TrainOptions {
        &self.options
    }

    /// The step budget (`options.total_steps`).
    pub fn total_steps(&self) -> u64 {
        self.options.total_steps
    }

    /// The last step reported through [`on_step`](Self::on_step) or
    /// [`record_episode`](Self::record_episode).
    pub fn step(&self) -> u64 {
        self.step
    }

    /// The metrics logger.
    pub fn logger(&self) -> &MetricsLogger {
        &self.logger
    }

    /// The metrics logger, for writing.
    pub fn logger_mut(&mut self) -> &mut MetricsLogger {
        &mut self.logger
    }

    /// The run directory, if the run writes one.
    pub fn run_dir(&self) -> Option<&RunDir> {
        self.run_dir.as_ref()
    }

    /// Training episode statistics.
    pub fn episodes(&self) -> &EpisodeStats {
        &self.episodes
    }

    /// Logs a scalar (losses, entropies, learning rates, ...) at `step`.
    ///
    /// This is also the divergence guard of every learner: a non-finite value of a loss
    /// (`…loss…` keys) or a gradient norm stops training with [`HarnessError::Diverged`] after it
    /// is written, before the next checkpoint could save the broken weights.
    pub fn log(&mut self, step: u64, key: &str, value: f64) -> Result<()> {
        self.logger.log(step, key, value)?;
        if !value.is_finite() && (key.contains("loss") || key.ends_with("grad_norm")) {
            self.logger.flush()?;
            return Err(HarnessError::Diverged { step, what: format!("{key} = {value}") });
        }
        Ok(())
    }

    /// Records a finished training episode (logs `rollout/episode_return` and
    /// `rollout/episode_length`).
    pub fn record_episode(&mut self, step: u64, episode_return: f64, length: usize) -> Result<()> {
        self.step = self.step.max(step);
        self.episodes.push(episode_return, length);
        self.logger.log(step, keys::EPISODE_RETURN, episode_return)?;
        self.logger.log(step, keys::EPISODE_LENGTH, length as f64)
    }

    /// Asks training to stop at the next check.
    pub fn request_stop(&mut self, reason: StopReason) {
        self.stop.get_or_insert(reason);
    }

    /// Whether training should stop now (a callback asked, or Ctrl-C was pressed). Algorithms
    /// that do long updates between `on_step` calls check this after each update.
    pub fn should_stop(&self) -> bool {
        self.stop.is_some() || (self.options.stop_on_ctrl_c && interrupt::interrupted())
    }

    /// Why training stopped early, if it did.
    pub fn stop_reason(&self) -> Option<&StopReason> {
        self.stop.as_ref()
    }

    /// Prints a message without breaking the progress bar.
    pub fn println(&self, line: &str) {
        self.progress.println(line);
    }

    /// Reports that training reached `step`: updates progress, writes the periodic rollout rows,
    /// runs the callbacks. `Break` means stop now (Ctrl-C, a threshold reached, a callback's
    /// request); the reason is kept in [`stop_reason`](Self::stop_reason).
    pub fn on_step(&mut self, agent: &mut dyn Agent, step: u64) -> Result<ControlFlow<StopReason>> {
        self.step = self.step.max(step);
        if self.options.stop_on_ctrl_c && interrupt::interrupted() {
            self.request_stop(StopReason::Interrupted);
        }
        self.progress.update(step, self.episodes.episodes(), self.episodes.mean_return());
        if self.log_period.due(step) {
            self.log_rollout(step)?;
        }
        if self.stop.is_none() {
            let mut cb_ctx = CallbackContext {
                step,
                agent,
                logger: &mut self.logger,
                run_dir: self.run_dir.as_ref(),
                episodes: &self.episodes,
                progress: &self.progress,
                resume_state: self.options.resume_state,
            };
            for callback in &mut self.callbacks {
                if let ControlFlow::Break(reason) = callback.on_step(&mut cb_ctx)? {
                    self.stop = Some(reason);
                    break;
                }
            }
        }
        Ok(match &self.stop {
            Some(reason) => ControlFlow::Break(reason.clone()),
            None => ControlFlow::Continue(()),
        })
    }

    fn log_rollout(&mut self, step: u64) -> Result<()> {
        if self.last_rollout_log == Some(step) {
            return Ok(());
        }
        self.last_rollout_log = Some(step);
        if let Some(mean) = self.episodes.mean_return() {
            self.logger.log(step, keys::RETURN_MEAN, mean)?;
        }
        self.logger.log(step, keys::EPISODES, self.episodes.episodes() as f64)?;
        let secs = self.logger.elapsed_s();
        if secs > 0.0 {
            let done = step.saturating_sub(self.options.start_step) as f64;
            self.logger.log(step, keys::STEPS_PER_SECOND, done / secs)?;
        }
        Ok(())
    }

    /// Saves a checkpoint of `agent` at the current step, if the run has a directory.
    pub fn save_checkpoint(&mut self, agent: &mut dyn Agent, kind: CheckpointKind) -> Result<Option<PathBuf>> {
        let mut cb_ctx = CallbackContext {
            step: self.step,
            agent,
            logger: &mut self.logger,
            run_dir: self.run_dir.as_ref(),
            episodes: &self.episodes,
            progress: &self.progress,
            resume_state: self.options.resume_state,
        };
        cb_ctx.save_checkpoint(kind, None)
    }

    /// Ends training: runs the callbacks' `on_end`, writes the last rollout row, the `final`
    /// checkpoint (if enabled and there is a run directory) and `learning_curve.png`, flushes
    /// the metrics and closes the progress display. A failed plot is reported on stderr
    /// rather than failing a run whose checkpoint is already saved.
    pub fn finish(&mut self, agent: &mut dyn Agent) -> Result<TrainSummary> {
        let step = self.step;
        {
            let mut cb_ctx = CallbackContext {
                step,
                agent: &mut *agent,
                logger: &mut self.logger,
                run_dir: self.run_dir.as_ref(),
                episodes: &self.episodes,
                progress: &self.progress,
                resume_state: self.options.resume_state,
            };
            for callback in &mut self.callbacks {
                callback.on_end(&mut cb_ctx)?;
            }
        }
        self.log_rollout(step)?;
        let final_checkpoint =
            if self.options.save_final { self.save_checkpoint(agent, CheckpointKind::Final)? } else { None };
        self.logger.flush()?;
        if let Some(run) = &self.run_dir
            && let Err(e) = write_learning_curve(run)
        {
            self.progress.println(&format!("warning: learning curve not written: {e}"));
        }
        self.progress.finish(step, self.episodes.episodes(), self.episodes.mean_return());
        Ok(TrainSummary {
            steps: step,
            episodes: self.episodes.episodes(),
            mean_return: self.episodes.mean_return(),
            stop_reason: self.stop.clone(),
            final_checkpoint,
            wall_time_s: self.logger.elapsed_s(),
            profile: deeprl_core::profile::enabled().then(deeprl_core::profile::totals),
        })
    }
}

/// Trains `agent` under `ctx`: installs the Ctrl-C handler (if the options honour Ctrl-C),
/// runs [`Agent::learn`] up to `ctx.total_steps()`, then [`TrainContext::finish`] (the `final`
/// checkpoint, so a stopped run can be resumed, and the learning curve).
pub fn train(agent: &mut dyn Agent, ctx: &mut TrainContext) -> Result<TrainSummary> {
    if ctx.options.stop_on_ctrl_c {
        interrupt::install_handler()?;
    }
    if ctx.options.start_step > ctx.options.total_steps {
        return Err(HarnessError::InvalidArgument(format!(
            "the run is already at step {}, past the budget of {} steps",
            ctx.options.start_step, ctx.options.total_steps
        )));
    }
    let total = ctx.total_steps();
    agent.learn(total, ctx)?;
    if ctx.options.stop_on_ctrl_c && interrupt::interrupted() {
        ctx.request_stop(StopReason::Interrupted);
    }
    ctx.finish(agent)
}

/// A trainable agent (see the module docs for the contract).
pub trait Agent {
    /// Short lower-case algorithm name, as on the command line and in run folder names
    /// (`reinforce`, `ppo`, ...).
    fn algo_name(&self) -> &'static str;

    /// The action for observation `obs`: the mode of the policy if `deterministic`, else a
    /// sample drawn from the agent's own seeded generator.
    fn act(&mut self, obs: &[f32], deterministic: bool) -> Result<Action>;

    /// Called before the first `act` of every episode that evaluation, recording and rendering
    /// run: a recurrent policy forgets its hidden state here. Markovian agents need nothing.
    fn start_episode(&mut self) {}

    /// Trains until `total_steps` environment steps, reporting to `ctx`.
    fn learn(&mut self, total_steps: u64, ctx: &mut TrainContext) -> Result<()>;

    /// Writes everything `load` needs (weights, config, normalisation statistics, step count)
    /// into the existing, empty folder `dir`.
    fn save(&self, dir: &Path) -> Result<()>;

    /// Writes what an exact resume needs beyond [`save`](Agent::save): the environments
    /// mid-episode, the current observations, the replay buffer, collector counters. The
    /// harness stores it beside the checkpoint ([`RESUME_STATE_FILE`]); an agent (or an
    /// environment) that cannot says why, and its resume is approximate.
    fn save_resume_state(&self, _out: &mut SnapshotWriter) -> Result<()> {
        Err(HarnessError::InvalidArgument(format!("{} does not save its run-time state", self.algo_name())))
    }

    /// Restores what [`save_resume_state`](Agent::save_resume_state) wrote, after the agent
    /// was loaded from the same checkpoint.
    fn load_resume_state(&mut self, _input: &mut SnapshotReader<'_>) -> Result<()> {
        Err(HarnessError::InvalidArgument(format!("{} does not restore run-time state", self.algo_name())))
    }
}

/// The file of a checkpoint holding [`Agent::save_resume_state`]'s snapshot.
pub const RESUME_STATE_FILE: &str = "resume_state.bin";
/// Written instead of [`RESUME_STATE_FILE`] when the state could not be saved: why.
pub const RESUME_STATE_MISSING_FILE: &str = "resume_state.missing";

/// Saves `agent`'s resume state into the checkpoint folder `dir`; an agent or environment
/// that cannot save it leaves a note saying why instead (the checkpoint itself is fine).
pub fn save_resume_state(agent: &dyn Agent, dir: &Path) -> Result<()> {
    let mut out = SnapshotWriter::new();
    match agent.save_resume_state(&mut out) {
        Ok(()) => Ok(deeprl_core::snapshot::write_file(&dir.join(RESUME_STATE_FILE), &out.into_bytes())?),
        Err(e) => std::fs::write(dir.join(RESUME_STATE_MISSING_FILE), format!("{e}\n"))
            .map_err(|io| HarnessError::io(dir.join(RESUME_STATE_MISSING_FILE), io)),
    }
}

/// How a resumed agent continues: exactly (its run-time state was restored) or not, and why.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum ResumeKind {
    /// The checkpoint's run-time state (this many bytes) was restored: the run continues bit
    /// for bit.
    Exact(u64),
    /// Only weights and counters were restored; environments restart (the reason says why).
    Approximate(String),
}

/// Restores the resume state saved in the checkpoint folder `dir` into `agent` (loaded from
/// the same checkpoint). A corrupt or mismatched state is an error: it is refused, never
/// half-applied into a run that then looks exact.
pub fn load_resume_state(agent: &mut dyn Agent, dir: &Path) -> Result<ResumeKind> {
    let path = dir.join(RESUME_STATE_FILE);
    if !path.exists() {
        let why = std::fs::read_to_string(dir.join(RESUME_STATE_MISSING_FILE))
            .map(|s| s.trim().to_string())
            .unwrap_or_else(|_| "the checkpoint holds no run-time state".into());
        return Ok(ResumeKind::Approximate(why));
    }
    let hint = "delete the file to resume approximately (environments restart)";
    let bytes =
        deeprl_core::snapshot::read_file(&path).map_err(|e| HarnessError::parse(&path, format!("{e}; {hint}")))?;
    let mut input = SnapshotReader::new(&bytes);
    agent
        .load_resume_state(&mut input)
        .and_then(|()| Ok(input.finish()?))
        .map_err(|e| HarnessError::parse(&path, format!("cannot restore the run-time state: {e}; {hint}")))?;
    Ok(ResumeKind::Exact(bytes.len() as u64))
}

/// Fires when `step` reaches the next multiple of a period.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Period {
    every: u64,
    next: u64,
}

impl Period {
    /// Every `every` steps (0 never fires).
    pub(crate) fn new(every: u64) -> Self {
        Self { every, next: every }
    }

    /// Moves the next firing to the first multiple of the period after `step`.
    pub(crate) fn start_after(&mut self, step: u64) {
        if let Some(k) = step.checked_div(self.every) {
            self.next = (k + 1) * self.every;
        }
    }

    pub(crate) fn due(&mut self, step: u64) -> bool {
        if self.every == 0 || step < self.next {
            return false;
        }
        self.next = (step / self.every + 1) * self.every;
        true
    }
}
