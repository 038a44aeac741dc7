//! The callbacks a [`TrainContext`] runs (the context itself, with [`Agent`](super::Agent), is in
//! [`super::context`]).
//!
//! [`TrainContext`] bundles the metrics logger, the progress display, the callbacks, the run
//! directory and the stop flags. Algorithms call [`TrainContext::record_episode`] when an
//! episode ends and [`TrainContext::on_step`] after each update; `on_step` runs the callbacks:
//!
//! - [`EvalCallback`]: every N steps, n deterministic episodes on a separate env; logs
//!   `eval/mean_return`, saves the `best` checkpoint, optionally stops at a return threshold;
//! - [`CheckpointCallback`]: every N steps, a `step_N` checkpoint (keeping the last K);
//! - [`StopOnReturn`]: stops once the mean of recent training returns reaches a threshold.
//!
//! Callbacks fire when the step *crosses* a multiple of their period, so `on_step` may be called
//! every step or once per rollout of thousands of steps.

use std::ops::ControlFlow;

use deeprl_core::Env;

use super::context::Period;
pub use super::context::{
    Callback, CallbackContext, EpisodeStats, StopReason, TrainContext, TrainOptions, TrainSummary, train,
};
use super::error::Result;
use super::evaluate::{EvalReport, evaluate_agent};
use super::metrics::keys;
use super::run_dir::CheckpointKind;

/// Periodic deterministic evaluation on a separate environment.
///
/// Every `every` steps: `n_episodes` episodes with `act(obs, true)`, episode `i` reset with
/// `seed + i` (the same initial states at every evaluation, so evaluations compare fairly); logs
/// `eval/mean_return`, `eval/std_return`, `eval/mean_length`; saves the `best` checkpoint when
/// the mean beats every earlier one; with [`stop_at`](Self::stop_at), stops once the mean reaches
/// the threshold.
pub struct EvalCallback {
    env: Box<dyn Env>,
    period: Period,
    n_episodes: usize,
    seed: u64,
    best: Option<f64>,
    stop_threshold: Option<f64>,
    last: Option<EvalReport>,
}

impl EvalCallback {
    /// Evaluates on `env` every `every` steps with `n_episodes` episodes seeded from `seed`.
    pub fn new(env: Box<dyn Env>, every: u64, n_episodes: usize, seed: u64) -> Self {
        Self { env, period: Period::new(every), n_episodes, seed, best: None, stop_threshold: None, last: None }
    }

    /// Also stop training once the evaluation mean return reaches `threshold`.
    pub fn stop_at(mut self, threshold: f64) -> Self {
        self.stop_threshold = Some(threshold);
        self
    }

    /// Starts from an earlier best mean return (a resumed run keeps its `best` checkpoint until
    /// an evaluation beats it).
    pub fn with_best(mut self, best: Option<f64>) -> Self {
        self.best = best;
        self
    }

    /// The best mean return so far.
    pub fn best(&self) -> Option<f64> {
        self.best
    }

    /// The latest report.
    pub fn last_report(&self) -> Option<&EvalReport> {
        self.last.as_ref()
    }

    /// Runs one evaluation now (logging it and saving `best`), whatever the period.
    pub fn run(&mut self, ctx: &mut CallbackContext<'_>) -> Result<ControlFlow<StopReason>> {
        let report = evaluate_agent(self.env.as_mut(), ctx.agent, self.n_episodes, self.seed)?;
        ctx.logger.log(ctx.step, keys::EVAL_MEAN_RETURN, report.mean)?;
        ctx.logger.log(ctx.step, keys::EVAL_STD_RETURN, report.std)?;
        ctx.logger.log(ctx.step, keys::EVAL_MEAN_LENGTH, report.mean_length())?;
        let mean = report.mean;
        self.last = Some(report);
        if self.best.is_none_or(|b| mean > b) {
            self.best = Some(mean);
            ctx.save_checkpoint(CheckpointKind::Best, Some(mean))?;
        }
        match self.stop_threshold {
            Some(threshold) if mean >= threshold => {
                Ok(ControlFlow::Break(StopReason::RewardThreshold { mean_return: mean, threshold }))
            }
            _ => Ok(ControlFlow::Continue(())),
        }
    }
}

impl Callback for EvalCallback {
    fn on_start(&mut self, start_step: u64) {
        self.period.start_after(start_step);
    }

    fn on_step(&mut self, ctx: &mut CallbackContext<'_>) -> Result<ControlFlow<StopReason>> {
        if self.period.due(ctx.step) { self.run(ctx) } else { Ok(ControlFlow::Continue(())) }
    }
}

/// Periodic `step_N` checkpoints, keeping the newest `keep_last` (0 keeps all).
pub struct CheckpointCallback {
    period: Period,
    keep_last: usize,
}

impl CheckpointCallback {
    /// A checkpoint every `every` steps, keeping the newest `keep_last`.
    pub fn new(every: u64, keep_last: usize) -> Self {
        Self { period: Period::new(every), keep_last }
    }
}

impl Callback for CheckpointCallback {
    fn on_start(&mut self, start_step: u64) {
        self.period.start_after(start_step);
    }

    fn on_step(&mut self, ctx: &mut CallbackContext<'_>) -> Result<ControlFlow<StopReason>> {
        if self.period.due(ctx.step) {
            ctx.save_checkpoint(CheckpointKind::Step(ctx.step), None)?;
            if let Some(run) = ctx.run_dir {
                run.prune_step_checkpoints(self.keep_last)?;
            }
        }
        Ok(ControlFlow::Continue(()))
    }
}

/// Stops training once the mean of the recent training returns reaches a threshold, counted
/// only after `min_episodes` episodes (so one lucky episode does not end training).
pub struct StopOnReturn {
    threshold: f64,
    min_episodes: usize,
}

impl StopOnReturn {
    /// Stop at `threshold` once the window holds at least `min_episodes` episodes.
    pub fn new(threshold: f64, min_episodes: usize) -> Self {
        Self { threshold, min_episodes }
    }
}

impl Callback for StopOnReturn {
    fn on_step(&mut self, ctx: &mut CallbackContext<'_>) -> Result<ControlFlow<StopReason>> {
        match ctx.episodes.mean_return() {
            Some(m) if ctx.episodes.window_len() >= self.min_episodes && m >= self.threshold => {
                Ok(ControlFlow::Break(StopReason::RewardThreshold { mean_return: m, threshold: self.threshold }))
            }
            _ => Ok(ControlFlow::Continue(())),
        }
    }
}
