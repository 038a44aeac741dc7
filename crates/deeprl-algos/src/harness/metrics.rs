//! Scalar metrics: a CSV file and TensorBoard events.
//!
//! `metrics.csv` is in *long* format, one scalar per row:
//!
//! ```text
//! step,time,key,value
//! 200,0.153,rollout/episode_return,23
//! 200,0.153,train/policy_loss,-0.0412
//! ```
//!
//! `time` is seconds since training started (continued across a resume). Long format lets new
//! series appear at any point (an evaluation every 10k steps, a loss per update) without a
//! column set declared up front; `pandas.read_csv(...).pivot_table(index="step",
//! columns="key", values="value")` turns it wide. Keys are `group/name`; [`keys`] lists the
//! ones the harness itself writes.

use std::collections::BTreeMap;
use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::time::{Instant, SystemTime};

use super::error::{HarnessError, Result};
use super::run_dir::{LogMark, METRICS_FILE};
use super::tfevents::EventWriter;

/// Metric keys written by the harness.
pub mod keys {
    /// Return of one finished training episode.
    pub const EPISODE_RETURN: &str = "rollout/episode_return";
    /// Length of one finished training episode.
    pub const EPISODE_LENGTH: &str = "rollout/episode_length";
    /// Mean return of the most recent training episodes (a window of 100).
    pub const RETURN_MEAN: &str = "rollout/return_mean";
    /// Training episodes finished so far.
    pub const EPISODES: &str = "rollout/episodes";
    /// Mean return of a deterministic evaluation.
    pub const EVAL_MEAN_RETURN: &str = "eval/mean_return";
    /// Standard deviation of the evaluation returns.
    pub const EVAL_STD_RETURN: &str = "eval/std_return";
    /// Mean length of the evaluation episodes.
    pub const EVAL_MEAN_LENGTH: &str = "eval/mean_length";
    /// Environment steps per second of wall time since training started.
    pub const STEPS_PER_SECOND: &str = "time/steps_per_s";
}

/// The CSV header.
pub const CSV_HEADER: &str = "step,time,key,value";

/// One row of `metrics.csv`.
#[derive(Clone, Debug, PartialEq)]
pub struct MetricRow {
    /// Environment step.
    pub step: u64,
    /// Seconds since training started.
    pub time: f64,
    /// Series name.
    pub key: String,
    /// Value.
    pub value: f64,
}

struct CsvSink {
    out: BufWriter<File>,
    path: PathBuf,
}

/// Writes named scalars to `metrics.csv` and a TensorBoard event file, and remembers the latest
/// value of each key. Buffered; flushed on [`flush`](Self::flush) and on drop.
pub struct MetricsLogger {
    csv: Option<CsvSink>,
    tb: Option<EventWriter>,
    start: Instant,
    time_offset: f64,
    latest: BTreeMap<String, (u64, f64)>,
}

impl MetricsLogger {
    /// A logger that writes no files and only remembers the latest values (tests, quick runs).
    pub fn in_memory() -> Self {
        Self { csv: None, tb: None, start: Instant::now(), time_offset: 0.0, latest: BTreeMap::new() }
    }

    /// Starts `dir/metrics.csv` (replacing any) and a new TensorBoard event file in `dir`.
    pub fn create(dir: &Path) -> Result<Self> {
        let mut logger = Self::csv_only(&dir.join(METRICS_FILE))?;
        logger.tb = Some(EventWriter::create(dir)?);
        Ok(logger)
    }

    /// Continues a run's `dir/metrics.csv` (appending; times go on from its last row) and starts
    /// a new event file beside the old ones (TensorBoard merges them).
    pub fn resume(dir: &Path) -> Result<Self> {
        Self::resume_at(dir, None, u64::MAX)
    }

    /// Continues a run from a checkpoint at `step` whose log files reached `mark`: cuts
    /// `metrics.csv` and the event files back to the mark (without a mark, as older checkpoints
    /// have: drops the rows after `step` and a torn last line), then appends.
    pub fn resume_at(dir: &Path, mark: Option<&LogMark>, step: u64) -> Result<Self> {
        let path = dir.join(METRICS_FILE);
        if std::fs::metadata(&path).is_err() {
            return Self::create(dir);
        }
        match mark {
            Some(mark) => cut_back(dir, mark)?,
            None => drop_rows_after(&path, step)?,
        }
        let time_offset = read_metrics(&path)?.iter().map(|r| r.time).fold(0.0, f64::max);
        let file = OpenOptions::new().append(true).open(&path).map_err(|e| HarnessError::io(&path, e))?;
        Ok(Self {
            csv: Some(CsvSink { out: BufWriter::new(file), path }),
            tb: Some(EventWriter::create(dir)?),
            start: Instant::now(),
            time_offset,
            latest: BTreeMap::new(),
        })
    }

    /// A logger writing only a CSV file at `path` (created or replaced, header written).
    pub fn csv_only(path: &Path) -> Result<Self> {
        let file = File::create(path).map_err(|e| HarnessError::io(path, e))?;
        let mut out = BufWriter::new(file);
        writeln!(out, "{CSV_HEADER}").map_err(|e| HarnessError::io(path, e))?;
        Ok(Self {
            csv: Some(CsvSink { out, path: path.to_path_buf() }),
            tb: None,
            start: Instant::now(),
            time_offset: 0.0,
            latest: BTreeMap::new(),
        })
    }

    /// Seconds since training started (including the time before a resume).
    pub fn elapsed_s(&self) -> f64 {
        self.time_offset + self.start.elapsed().as_secs_f64()
    }

    /// Logs `key = value` at `step`. Keys must be non-empty and free of commas, quotes and line
    /// breaks (they are CSV fields).
    pub fn log(&mut self, step: u64, key: &str, value: f64) -> Result<()> {
        let _profile = deeprl_core::profile::scope(deeprl_core::profile::Phase::Logging);
        check_key(key)?;
        let time = self.elapsed_s();
        if let Some(csv) = &mut self.csv {
            writeln!(csv.out, "{step},{time:.3},{key},{value}").map_err(|e| HarnessError::io(&csv.path, e))?;
        }
        if let Some(tb) = &mut self.tb {
            let step = i64::try_from(step).unwrap_or(i64::MAX);
            tb.add_scalar_at(key, value as f32, step, SystemTime::now())?;
        }
        match self.latest.get_mut(key) {
            Some(entry) => *entry = (step, value),
            None => {
                self.latest.insert(key.to_string(), (step, value));
            }
        }
        Ok(())
    }

    /// Logs several scalars at one step.
    pub fn log_all(&mut self, step: u64, scalars: &[(&str, f64)]) -> Result<()> {
        scalars.iter().try_for_each(|(k, v)| self.log(step, k, *v))
    }

    /// The latest value logged under `key`.
    pub fn latest(&self, key: &str) -> Option<f64> {
        self.latest.get(key).map(|(_, v)| *v)
    }

    /// The latest `(step, value)` logged under `key`.
    pub fn latest_entry(&self, key: &str) -> Option<(u64, f64)> {
        self.latest.get(key).copied()
    }

    /// The CSV file, if one is written.
    pub fn csv_path(&self) -> Option<&Path> {
        self.csv.as_ref().map(|c| c.path.as_path())
    }

    /// The TensorBoard event file, if one is written.
    pub fn tfevents_path(&self) -> Option<&Path> {
        self.tb.as_ref().map(EventWriter::path)
    }

    /// Flushes, then says how far the files reach (`None` for an in-memory logger).
    pub fn mark(&mut self) -> Result<Option<LogMark>> {
        self.flush()?;
        let Some(csv) = &self.csv else { return Ok(None) };
        let len = |p: &Path| std::fs::metadata(p).map(|m| m.len()).map_err(|e| HarnessError::io(p, e));
        let metrics_bytes = len(&csv.path)?;
        let mut events = Vec::new();
        if let Some(dir) = csv.path.parent() {
            for entry in std::fs::read_dir(dir).map_err(|e| HarnessError::io(dir, e))? {
                let entry = entry.map_err(|e| HarnessError::io(dir, e))?;
                let name = entry.file_name().to_string_lossy().into_owned();
                if name.contains("tfevents") {
                    events.push((name, len(&entry.path())?));
                }
            }
        }
        events.sort();
        Ok(Some(LogMark { metrics_bytes, events }))
    }

    /// Writes buffered rows and events to their files.
    pub fn flush(&mut self) -> Result<()> {
        if let Some(csv) = &mut self.csv {
            csv.out.flush().map_err(|e| HarnessError::io(&csv.path, e))?;
        }
        if let Some(tb) = &mut self.tb {
            tb.flush()?;
        }
        Ok(())
    }
}

impl Drop for MetricsLogger {
    fn drop(&mut self) {
        // Errors cannot be reported from drop; call `flush` to see them.
        let _ = self.flush();
    }
}

fn check_key(key: &str) -> Result<()> {
    if key.is_empty() || key.contains([',', '"', '\n', '\r']) {
        return Err(HarnessError::InvalidArgument(format!(
            "metric key {key:?} must be non-empty, without commas, quotes or line breaks"
        )));
    }
    Ok(())
}

/// Cuts `dir`'s log files back to `mark` (see [`LogMark`]).
fn cut_back(dir: &Path, mark: &LogMark) -> Result<()> {
    truncate(&dir.join(METRICS_FILE), mark.metrics_bytes)?;
    for entry in std::fs::read_dir(dir).map_err(|e| HarnessError::io(dir, e))? {
        let entry = entry.map_err(|e| HarnessError::io(dir, e))?;
        let name = entry.file_name().to_string_lossy().into_owned();
        if !name.contains("tfevents") {
            continue;
        }
        match mark.events.iter().find(|(n, _)| *n == name) {
            Some((_, bytes)) => truncate(&entry.path(), *bytes)?,
            // Written after the checkpoint (a later resume, or the killed run's own tail).
            None => std::fs::remove_file(entry.path()).map_err(|e| HarnessError::io(entry.path(), e))?,
        }
    }
    Ok(())
}

/// Cuts `path` to `bytes` (a file shorter than that was not written by this run: an error).
fn truncate(path: &Path, bytes: u64) -> Result<()> {
    let file = OpenOptions::new().write(true).open(path).map_err(|e| HarnessError::io(path, e))?;
    let len = file.metadata().map_err(|e| HarnessError::io(path, e))?.len();
    if len < bytes {
        return Err(HarnessError::parse(
            path,
            format!("{len} bytes, shorter than the {bytes} the checkpoint recorded: the file was cut or replaced"),
        ));
    }
    file.set_len(bytes).map_err(|e| HarnessError::io(path, e))?;
    file.sync_all().map_err(|e| HarnessError::io(path, e))
}

/// Keeps the header and the complete rows of `path` up to `step` (for checkpoints without a
/// [`LogMark`]); a torn last line, as a kill leaves, is dropped.
fn drop_rows_after(path: &Path, step: u64) -> Result<()> {
    let text = std::fs::read_to_string(path).map_err(|e| HarnessError::io(path, e))?;
    let mut keep = 0;
    for (i, line) in text.split_inclusive('\n').enumerate() {
        let complete = line.ends_with('\n') && line.split(',').count() >= 4;
        let row_step = line.split(',').next().and_then(|s| s.parse::<u64>().ok());
        if i > 0 && !(complete && row_step.is_some_and(|s| s <= step)) {
            break;
        }
        keep += line.len();
    }
    truncate(path, keep as u64)
}

/// Reads a long-format `metrics.csv`.
pub fn read_metrics(path: &Path) -> Result<Vec<MetricRow>> {
    let text = std::fs::read_to_string(path).map_err(|e| HarnessError::io(path, e))?;
    let mut lines = text.lines().enumerate();
    match lines.next() {
        Some((_, header)) if header.trim() == CSV_HEADER => {}
        _ => return Err(HarnessError::parse(path, format!("the first line should be `{CSV_HEADER}`"))),
    }
    let mut rows = Vec::new();
    for (i, line) in lines {
        if line.trim().is_empty() {
            continue;
        }
        let bad = |what: &str| HarnessError::parse(path, format!("line {}: {what}: `{line}`", i + 1));
        let mut fields = line.splitn(4, ',');
        let (Some(step), Some(time), Some(key), Some(value)) =
            (fields.next(), fields.next(), fields.next(), fields.next())
        else {
            return Err(bad("expected 4 fields"));
        };
        rows.push(MetricRow {
            step: step.parse().map_err(|_| bad("step is not an integer"))?,
            time: time.parse().map_err(|_| bad("time is not a number"))?,
            key: key.to_string(),
            value: value.parse().map_err(|_| bad("value is not a number"))?,
        });
    }
    Ok(rows)
}

/// The `(step, value)` points of one series, in file order.
pub fn series(rows: &[MetricRow], key: &str) -> Vec<(u64, f64)> {
    rows.iter().filter(|r| r.key == key).map(|r| (r.step, r.value)).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("deeprl-metrics-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    #[test]
    fn resuming_without_a_mark_drops_later_rows_and_a_torn_tail() {
        let dir = scratch("torn");
        let text = "step,time,key,value\n10,0.1,a,1\n20,0.2,a,2\n30,0.3,a,3\n40,0.4,a";
        std::fs::write(dir.join(METRICS_FILE), text).unwrap();
        drop(MetricsLogger::resume_at(&dir, None, 20).unwrap());
        let rows = read_metrics(&dir.join(METRICS_FILE)).unwrap();
        assert_eq!(rows.iter().map(|r| r.step).collect::<Vec<_>>(), vec![10, 20]);
        // A torn line even before the checkpoint's step ends the kept history there.
        std::fs::write(dir.join(METRICS_FILE), "step,time,key,value\n10,0.1,a,1\n20,0.2").unwrap();
        drop(MetricsLogger::resume_at(&dir, None, 20).unwrap());
        assert_eq!(read_metrics(&dir.join(METRICS_FILE)).unwrap().len(), 1);
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn resuming_at_a_mark_cuts_the_files_back_to_it() {
        let dir = scratch("mark");
        let mut logger = MetricsLogger::create(&dir).unwrap();
        logger.log(1, "a", 1.0).unwrap();
        let mark = logger.mark().unwrap().unwrap();
        logger.log(2, "a", 2.0).unwrap();
        drop(logger);
        // A second event file, as a later (killed) resume leaves.
        std::fs::write(dir.join("events.out.tfevents.9.later"), b"junk").unwrap();
        let mut resumed = MetricsLogger::resume_at(&dir, Some(&mark), 1).unwrap();
        resumed.log(2, "a", 5.0).unwrap();
        drop(resumed);
        let rows = read_metrics(&dir.join(METRICS_FILE)).unwrap();
        assert_eq!(rows.iter().map(|r| (r.step, r.value)).collect::<Vec<_>>(), vec![(1, 1.0), (2, 5.0)]);
        assert!(!dir.join("events.out.tfevents.9.later").exists());
        // The marked event file is back at its marked length.
        let (name, bytes) = &mark.events[0];
        assert_eq!(std::fs::metadata(dir.join(name)).unwrap().len(), *bytes);
        // A file shorter than its mark was cut or replaced: an error, not a silent resume.
        std::fs::write(dir.join(METRICS_FILE), "step,time,key,value\n").unwrap();
        let err = MetricsLogger::resume_at(&dir, Some(&mark), 1).err().expect("refused").to_string();
        assert!(err.contains("shorter than"), "{err}");
        let _ = std::fs::remove_dir_all(&dir);
    }
}
