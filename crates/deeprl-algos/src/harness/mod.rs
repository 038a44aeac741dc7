//! The training harness shared by every algorithm: configs, run directories, metrics (CSV and
//! TensorBoard), plots, progress, callbacks, evaluation and Ctrl-C handling.
//!
//! - [`config`]: serde configs with defaults, zoo presets, TOML files and `--set` overrides;
//! - [`run_dir`]: `runs/ALGO-ENV-SEED-TIMESTAMP/` with checkpoints and atomic writes;
//! - [`metrics`]: the `MetricsLogger` (long-format `metrics.csv` + TensorBoard events);
//! - [`tfevents`]: TensorBoard event files written by hand;
//! - [`plot`]: `learning_curve.png` and multi-run overlays;
//! - [`progress`]: progress bar or rate-limited JSON lines;
//! - [`context`]: the [`Agent`] trait every algorithm implements, [`TrainContext`] and [`train`];
//! - [`callbacks`]: the evaluation, checkpoint and threshold callbacks;
//! - [`evaluate`](mod@evaluate): deterministic evaluation and `eval.json`;
//! - [`interrupt`]: the Ctrl-C handler.

pub mod callbacks;
pub mod config;
pub mod context;
pub mod error;
pub mod evaluate;
pub mod interrupt;
pub mod metrics;
pub mod plot;
pub mod progress;
pub mod run_dir;
pub mod tfevents;

pub use callbacks::{CheckpointCallback, EvalCallback, StopOnReturn};
pub use config::{AlgoConfig, ConfigBuilder, load_config};
pub use context::{
    Agent, Callback, CallbackContext, EpisodeStats, RESUME_STATE_FILE, RESUME_STATE_MISSING_FILE, ResumeKind,
    StopReason, TrainContext, TrainOptions, TrainSummary, load_resume_state, save_resume_state, train,
};
pub use error::{HarnessError, Result, check_finite};
pub use evaluate::{EvalReport, evaluate, evaluate_agent};
pub use metrics::MetricsLogger;
pub use progress::{Progress, ProgressMode};
pub use run_dir::{CheckpointKind, RunDir};
