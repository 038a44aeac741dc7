//! Run directories: `runs/ALGO-ENV-SEED-TIMESTAMP/`.
//!
//! ```text
//! runs/reinforce-CartPole-v1-0-20250314-092653/
//!     run.json                 algorithm, env id, seed, creation time
//!     config.toml              the resolved config
//!     metrics.csv              long format: step,time,key,value
//!     events.out.tfevents.*    the same scalars for TensorBoard
//!     learning_curve.png
//!     eval.json                the final evaluation
//!     checkpoints/
//!         step_10000/  step_20000/  best/  final/
//!             ...whatever the agent saves...  checkpoint.json
//! ```
//!
//! A checkpoint folder is complete once its `checkpoint.json` exists: it is written after the
//! agent's files, into a temporary folder that is renamed into place, so a crash while saving
//! never leaves a half-written checkpoint for resume to pick up. Small files are written
//! atomically (temporary file + rename).

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::{SystemTime, UNIX_EPOCH};

use serde::{Deserialize, Serialize};

use super::config::config_to_toml;
use super::error::{HarnessError, Result};

/// File name of the resolved config in a run directory.
pub const CONFIG_FILE: &str = "config.toml";
/// File name of the metrics CSV.
pub const METRICS_FILE: &str = "metrics.csv";
/// File name of the learning-curve plot.
pub const LEARNING_CURVE_FILE: &str = "learning_curve.png";
/// File name of the final evaluation report.
pub const EVAL_FILE: &str = "eval.json";
/// File name of the run's identity (algorithm, env, seed).
pub const RUN_INFO_FILE: &str = "run.json";
/// Folder of checkpoints.
pub const CHECKPOINTS_DIR: &str = "checkpoints";
/// File that marks a checkpoint folder complete and describes it.
pub const CHECKPOINT_META_FILE: &str = "checkpoint.json";
/// File in a run directory recording how it was trained (env options, budget, evaluation).
pub const TRAIN_INFO_FILE: &str = "train.json";

/// Which checkpoint: periodic, best evaluation so far, or end of training.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CheckpointKind {
    /// Periodic checkpoint at a step (`step_N`).
    Step(u64),
    /// The agent with the best evaluation return so far (`best`).
    Best,
    /// The agent at the end of training, or when it was interrupted (`final`).
    Final,
}

impl CheckpointKind {
    /// The folder name under `checkpoints/`.
    pub fn dir_name(&self) -> String {
        match self {
            CheckpointKind::Step(n) => format!("step_{n}"),
            CheckpointKind::Best => "best".into(),
            CheckpointKind::Final => "final".into(),
        }
    }
}

/// What `checkpoint.json` records about a checkpoint.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CheckpointMeta {
    /// Algorithm name (as [`Agent::algo_name`](super::Agent::algo_name)).
    pub algo: String,
    /// Which checkpoint this is.
    pub kind: CheckpointKind,
    /// Environment steps trained when it was saved.
    pub step: u64,
    /// Training episodes finished when it was saved.
    pub episodes: u64,
    /// Seconds since training started.
    pub wall_time_s: f64,
    /// The evaluation mean return that made it the best, for `best`.
    pub eval_mean_return: Option<f64>,
    /// How far `metrics.csv` and the event files reached (resume cuts them back to it);
    /// absent in checkpoints written before 0.2.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub log_mark: Option<LogMark>,
}

/// How far the run's log files reached when a checkpoint was taken (after a flush): resuming
/// from that checkpoint cuts them back to it, so rows written after it (or torn by a kill) are
/// dropped and written again by the resumed run.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct LogMark {
    /// Length of `metrics.csv` in bytes.
    pub metrics_bytes: u64,
    /// Each TensorBoard event file of the run and its length; files not listed were created
    /// after the checkpoint.
    pub events: Vec<(String, u64)>,
}

/// A complete checkpoint found on disk.
#[derive(Clone, Debug, PartialEq)]
pub struct CheckpointInfo {
    /// Its folder (pass this to the algorithm's `load`).
    pub path: PathBuf,
    /// Its `checkpoint.json`.
    pub meta: CheckpointMeta,
}

/// What `run.json` records about a run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunInfo {
    /// Algorithm name.
    pub algo: String,
    /// Environment id.
    pub env_id: String,
    /// Run seed.
    pub seed: u64,
    /// UTC creation time, `YYYYMMDD-HHMMSS`.
    pub created: String,
}

/// A run directory.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RunDir {
    root: PathBuf,
}

impl RunDir {
    /// Creates `base/ALGO-ENV-SEED-TIMESTAMP/` (and `checkpoints/`, `run.json`) now.
    pub fn create(base: &Path, algo: &str, env_id: &str, seed: u64) -> Result<Self> {
        Self::create_at(base, algo, env_id, seed, SystemTime::now())
    }

    /// As [`create`](Self::create) with an explicit creation time. If the folder already exists
    /// (two runs started in the same second), `-2`, `-3`, ... is appended.
    pub fn create_at(base: &Path, algo: &str, env_id: &str, seed: u64, time: SystemTime) -> Result<Self> {
        fs::create_dir_all(base).map_err(|e| HarnessError::io(base, e))?;
        let name = run_name(algo, env_id, seed, time);
        let mut attempt = 1;
        let root = loop {
            let candidate = if attempt == 1 { base.join(&name) } else { base.join(format!("{name}-{attempt}")) };
            match fs::create_dir(&candidate) {
                Ok(()) => break candidate,
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists && attempt < 1000 => attempt += 1,
                Err(e) => return Err(HarnessError::io(&candidate, e)),
            }
        };
        let run = RunDir { root };
        let checkpoints = run.checkpoints_dir();
        fs::create_dir(&checkpoints).map_err(|e| HarnessError::io(&checkpoints, e))?;
        let info = RunInfo { algo: algo.to_string(), env_id: env_id.to_string(), seed, created: utc_timestamp(time) };
        write_json_atomic(&run.root.join(RUN_INFO_FILE), &info)?;
        Ok(run)
    }

    /// Opens an existing run directory (for resume, evaluation or plotting).
    pub fn open(path: &Path) -> Result<Self> {
        if !path.is_dir() {
            return Err(HarnessError::io(
                path,
                std::io::Error::new(std::io::ErrorKind::NotFound, "no such run folder"),
            ));
        }
        let marks = [RUN_INFO_FILE, "train.json", CHECKPOINTS_DIR, METRICS_FILE, CONFIG_FILE];
        if !marks.iter().any(|m| path.join(m).exists()) {
            return Err(HarnessError::parse(
                path,
                format!("not a run directory (it has none of {}); pass a folder under runs/", marks.join(", ")),
            ));
        }
        Ok(RunDir { root: path.to_path_buf() })
    }

    /// The folder itself.
    pub fn path(&self) -> &Path {
        &self.root
    }

    /// `run.json`: algorithm, env id, seed. Falls back to parsing the folder name
    /// (`ALGO-ENV-SEED-YYYYMMDD-HHMMSS`) for folders without one.
    pub fn info(&self) -> Result<RunInfo> {
        let path = self.root.join(RUN_INFO_FILE);
        match fs::read_to_string(&path) {
            Ok(text) => serde_json::from_str(&text).map_err(|e| HarnessError::parse(&path, e.to_string())),
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
                let name = self.root.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
                parse_run_name(&name).ok_or_else(|| {
                    HarnessError::parse(&self.root, "no run.json and the name is not ALGO-ENV-SEED-YYYYMMDD-HHMMSS")
                })
            }
            Err(e) => Err(HarnessError::io(&path, e)),
        }
    }

    /// `checkpoints/`.
    pub fn checkpoints_dir(&self) -> PathBuf {
        self.root.join(CHECKPOINTS_DIR)
    }

    /// `checkpoints/<kind>/`.
    pub fn checkpoint_path(&self, kind: CheckpointKind) -> PathBuf {
        self.checkpoints_dir().join(kind.dir_name())
    }

    /// `config.toml`.
    pub fn config_path(&self) -> PathBuf {
        self.root.join(CONFIG_FILE)
    }

    /// `metrics.csv`.
    pub fn metrics_path(&self) -> PathBuf {
        self.root.join(METRICS_FILE)
    }

    /// `learning_curve.png`.
    pub fn learning_curve_path(&self) -> PathBuf {
        self.root.join(LEARNING_CURVE_FILE)
    }

    /// `eval.json`.
    pub fn eval_path(&self) -> PathBuf {
        self.root.join(EVAL_FILE)
    }

    /// Writes the resolved config to `config.toml` (atomically).
    pub fn write_config<C: Serialize>(&self, config: &C) -> Result<()> {
        write_atomic(&self.config_path(), config_to_toml(config)?.as_bytes())
    }

    /// Saves a checkpoint: `save` writes the agent's files into a fresh folder, then
    /// `checkpoint.json` is added and the folder renamed to `checkpoints/<kind>/`, replacing
    /// any previous checkpoint of that name. Returns the final folder.
    pub fn save_checkpoint(&self, meta: &CheckpointMeta, save: impl FnOnce(&Path) -> Result<()>) -> Result<PathBuf> {
        let dir = self.checkpoints_dir();
        fs::create_dir_all(&dir).map_err(|e| HarnessError::io(&dir, e))?;
        let name = meta.kind.dir_name();
        let target = dir.join(&name);
        let tmp = dir.join(format!(".tmp-{name}-{}", std::process::id()));
        let old = dir.join(format!(".old-{name}-{}", std::process::id()));
        remove_dir_if_exists(&tmp)?;
        remove_dir_if_exists(&old)?;
        fs::create_dir(&tmp).map_err(|e| HarnessError::io(&tmp, e))?;
        save(&tmp)?;
        write_json_atomic(&tmp.join(CHECKPOINT_META_FILE), meta)?;
        // A folder cannot be renamed over a non-empty one: move the old one aside first.
        if target.exists() {
            fs::rename(&target, &old).map_err(|e| HarnessError::io(&target, e))?;
        }
        fs::rename(&tmp, &target).map_err(|e| HarnessError::io(&target, e))?;
        remove_dir_if_exists(&old)?;
        Ok(target)
    }

    /// Every complete checkpoint (those with a readable `checkpoint.json`), ordered by step.
    pub fn checkpoints(&self) -> Result<Vec<CheckpointInfo>> {
        let dir = self.checkpoints_dir();
        let entries = match fs::read_dir(&dir) {
            Ok(e) => e,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
            Err(e) => return Err(HarnessError::io(&dir, e)),
        };
        let mut found = Vec::new();
        for entry in entries {
            let entry = entry.map_err(|e| HarnessError::io(&dir, e))?;
            let path = entry.path();
            if entry.file_name().to_string_lossy().starts_with('.') || !path.is_dir() {
                continue;
            }
            let meta_path = path.join(CHECKPOINT_META_FILE);
            let Ok(text) = fs::read_to_string(&meta_path) else { continue };
            let meta: CheckpointMeta =
                serde_json::from_str(&text).map_err(|e| HarnessError::parse(&meta_path, e.to_string()))?;
            found.push(CheckpointInfo { path, meta });
        }
        found.sort_by(|a, b| a.meta.step.cmp(&b.meta.step).then_with(|| a.path.cmp(&b.path)));
        Ok(found)
    }

    /// The evaluation mean return recorded by the `best` checkpoint, if there is one: a resumed
    /// run only replaces `best` with a better evaluation.
    pub fn best_eval_return(&self) -> Result<Option<f64>> {
        Ok(self
            .checkpoints()?
            .into_iter()
            .find(|c| matches!(c.meta.kind, CheckpointKind::Best))
            .and_then(|c| c.meta.eval_mean_return))
    }

    /// The checkpoint to resume from: the complete periodic or final checkpoint with the most
    /// steps (`best` is never a resume point: it may be older than the latest state).
    pub fn latest_checkpoint(&self) -> Result<Option<CheckpointInfo>> {
        Ok(self.checkpoints()?.into_iter().filter(|c| !matches!(c.meta.kind, CheckpointKind::Best)).max_by(|a, b| {
            // On equal steps prefer `final`.
            a.meta.step.cmp(&b.meta.step).then_with(|| {
                let rank = |c: &CheckpointInfo| u8::from(matches!(c.meta.kind, CheckpointKind::Final));
                rank(a).cmp(&rank(b))
            })
        }))
    }

    /// Deletes all but the `keep_last` newest periodic `step_N` checkpoints (`0` keeps all).
    pub fn prune_step_checkpoints(&self, keep_last: usize) -> Result<()> {
        if keep_last == 0 {
            return Ok(());
        }
        let steps: Vec<CheckpointInfo> =
            self.checkpoints()?.into_iter().filter(|c| matches!(c.meta.kind, CheckpointKind::Step(_))).collect();
        for old in steps.iter().take(steps.len().saturating_sub(keep_last)) {
            fs::remove_dir_all(&old.path).map_err(|e| HarnessError::io(&old.path, e))?;
        }
        Ok(())
    }
}

fn remove_dir_if_exists(path: &Path) -> Result<()> {
    match fs::remove_dir_all(path) {
        Ok(()) => Ok(()),
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(e) => Err(HarnessError::io(path, e)),
    }
}

/// `ALGO-ENV-SEED-YYYYMMDD-HHMMSS`, with characters other than letters, digits, `.`, `_`, `-`
/// in the algorithm and env id replaced by `_` (so `ALE/Pong-v5` stays one folder).
pub fn run_name(algo: &str, env_id: &str, seed: u64, time: SystemTime) -> String {
    format!("{}-{}-{seed}-{}", sanitize_component(algo), sanitize_component(env_id), utc_timestamp(time))
}

/// Replaces characters unsafe in a folder name by `_`.
pub fn sanitize_component(s: &str) -> String {
    s.chars().map(|c| if c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-') { c } else { '_' }).collect()
}

/// Parses `ALGO-ENV-SEED-YYYYMMDD-HHMMSS` (the env id may contain `-`; the algorithm may not).
pub fn parse_run_name(name: &str) -> Option<RunInfo> {
    let mut tail = name.rsplitn(4, '-');
    let time = tail.next()?;
    let date = tail.next()?;
    let seed = tail.next()?.parse().ok()?;
    let (algo, env_id) = tail.next()?.split_once('-')?;
    let well_formed =
        date.len() == 8 && time.len() == 6 && (date.bytes().chain(time.bytes())).all(|b| b.is_ascii_digit());
    (well_formed && !algo.is_empty() && !env_id.is_empty()).then(|| RunInfo {
        algo: algo.to_string(),
        env_id: env_id.to_string(),
        seed,
        created: format!("{date}-{time}"),
    })
}

/// A UTC timestamp `YYYYMMDD-HHMMSS` (times before 1970 clamp to the epoch).
pub fn utc_timestamp(time: SystemTime) -> String {
    let secs = time.duration_since(UNIX_EPOCH).map(|d| d.as_secs()).unwrap_or(0);
    let days = (secs / 86_400) as i64;
    let rem = secs % 86_400;
    let (y, m, d) = civil_from_days(days);
    format!("{y:04}{m:02}{d:02}-{:02}{:02}{:02}", rem / 3600, rem % 3600 / 60, rem % 60)
}

/// The proleptic Gregorian date `(year, month, day)` of `days` since 1970-01-01 (Howard
/// Hinnant's `civil_from_days`: shift to eras of 400 years starting on 0000-03-01).
pub fn civil_from_days(days: i64) -> (i64, u32, u32) {
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097); // day of era, [0, 146096]
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365; // year of era, [0, 399]
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100); // day of year from March 1st, [0, 365]
    let mp = (5 * doy + 2) / 153; // month from March, [0, 11]
    let day = (doy - (153 * mp + 2) / 5 + 1) as u32;
    let month = if mp < 10 { mp + 3 } else { mp - 9 } as u32;
    let year = yoe + era * 400 + i64::from(month <= 2);
    (year, month, day)
}

/// Writes `bytes` to `path` atomically: a temporary file beside it, synced, then renamed over.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    let file_name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "file".into());
    let tmp = path.with_file_name(format!(".{file_name}.tmp{}", std::process::id()));
    let write = || -> std::io::Result<()> {
        let mut f = fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()
    };
    if let Err(e) = write() {
        let _ = fs::remove_file(&tmp);
        return Err(HarnessError::io(&tmp, e));
    }
    fs::rename(&tmp, path).map_err(|e| HarnessError::io(path, e))
}

/// Serialises `value` as pretty JSON and writes it atomically.
pub fn write_json_atomic<T: Serialize>(path: &Path, value: &T) -> Result<()> {
    let mut text = serde_json::to_string_pretty(value)
        .map_err(|e| HarnessError::InvalidArgument(format!("{}: cannot serialise: {e}", path.display())))?;
    text.push('\n');
    write_atomic(path, text.as_bytes())
}
/// The folder of `run`'s `kind` checkpoint, or, when it is missing or incomplete (a run killed
/// before it finished), of the next best: `best` falls back to `final`, and both to the newest
/// complete checkpoint; the second value says which was taken instead.
pub fn pick_checkpoint(run: &RunDir, kind: CheckpointKind) -> Result<(PathBuf, Option<String>)> {
    let complete = |k: CheckpointKind| {
        let p = run.checkpoint_path(k);
        p.join(CHECKPOINT_META_FILE).is_file().then_some(p)
    };
    if let Some(p) = complete(kind) {
        return Ok((p, None));
    }
    let asked = kind.dir_name();
    if kind == CheckpointKind::Best
        && let Some(p) = complete(CheckpointKind::Final)
    {
        return Ok((p, Some(format!("no complete `{asked}` checkpoint; using `final`"))));
    }
    match run.latest_checkpoint()? {
        Some(latest) => {
            let why = format!(
                "no complete `{asked}` checkpoint (was the run killed?); using the newest complete one, {} (step {})",
                latest.meta.kind.dir_name(),
                latest.meta.step
            );
            Ok((latest.path, Some(why)))
        }
        None => Err(HarnessError::parse(
            run.checkpoints_dir(),
            format!(
                "no complete checkpoint in this run (no `{asked}`, and no periodic or final checkpoint has a checkpoint.json)"
            ),
        )),
    }
}

/// A checkpoint chosen by [`resolve_checkpoint`].
#[derive(Clone, Debug)]
pub struct ResolvedCheckpoint {
    /// The checkpoint folder.
    pub checkpoint: PathBuf,
    /// The run directory it sits in, when it sits in one.
    pub run_dir: Option<PathBuf>,
    /// Its `checkpoint.json`.
    pub meta: CheckpointMeta,
    /// Which checkpoint was taken instead of the one asked for, when it was.
    pub note: Option<String>,
}

/// The checkpoint that `path` names: a checkpoint folder itself, or the `kind` checkpoint of a
/// run directory (with [`pick_checkpoint`]'s fallbacks).
pub fn resolve_checkpoint(path: &Path, kind: CheckpointKind) -> Result<ResolvedCheckpoint> {
    let (checkpoint, run_dir, note) = if path.join(CHECKPOINT_META_FILE).is_file() {
        let run = path.parent().and_then(Path::parent).filter(|r| r.join(TRAIN_INFO_FILE).is_file());
        (path.to_path_buf(), run.map(Path::to_path_buf), None)
    } else {
        let run = RunDir::open(path)?;
        let (checkpoint, note) = pick_checkpoint(&run, kind)?;
        (checkpoint, Some(path.to_path_buf()), note)
    };
    let meta_path = checkpoint.join(CHECKPOINT_META_FILE);
    let text = fs::read_to_string(&meta_path).map_err(|e| HarnessError::io(&meta_path, e))?;
    let meta: CheckpointMeta =
        serde_json::from_str(&text).map_err(|e| HarnessError::parse(&meta_path, e.to_string()))?;
    Ok(ResolvedCheckpoint { checkpoint, run_dir, meta, note })
}
