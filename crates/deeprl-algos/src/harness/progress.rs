//! Training progress: an indicatif bar (steps/s, episodes, recent mean return, ETA), or, in
//! quiet mode, JSON lines such as
//! `{"step":20000,"episodes":311,"mean_return":145.2,"steps_per_s":48210.5}`, at most one per
//! interval, for logs and scripts.

use std::io::Write;
use std::time::{Duration, Instant};

use indicatif::{ProgressBar, ProgressStyle};

/// How progress is shown.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ProgressMode {
    /// A progress bar on stderr (hidden when stderr is not a terminal).
    Bar,
    /// JSON lines on stdout, at most one per `min_interval` (plus one at the end).
    JsonLines {
        /// Least time between two lines.
        min_interval: Duration,
    },
    /// Nothing.
    Silent,
}

/// Where the training stands, as shown.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ProgressSnapshot {
    /// Environment steps so far.
    pub step: u64,
    /// Finished training episodes.
    pub episodes: u64,
    /// Mean return of the recent episodes, once there is one.
    pub mean_return: Option<f64>,
    /// Steps per second since training started.
    pub steps_per_s: f64,
}

/// The quiet-mode line for a snapshot (no trailing newline). Non-finite numbers become `null`.
pub fn json_line(s: &ProgressSnapshot) -> String {
    let finite = |x: f64| if x.is_finite() { serde_json::json!(x) } else { serde_json::Value::Null };
    serde_json::json!({
        "step": s.step,
        "episodes": s.episodes,
        "mean_return": s.mean_return.map_or(serde_json::Value::Null, finite),
        "steps_per_s": finite(s.steps_per_s),
    })
    .to_string()
}

/// Lets an action through at most once per interval.
#[derive(Clone, Copy, Debug)]
pub struct RateLimiter {
    min_interval: Duration,
    last: Option<Instant>,
}

impl RateLimiter {
    /// A limiter that lets the first call through.
    pub fn new(min_interval: Duration) -> Self {
        Self { min_interval, last: None }
    }

    /// Whether to act at `now`; if so, `now` becomes the last time.
    pub fn ready(&mut self, now: Instant) -> bool {
        match self.last {
            Some(last) if now.saturating_duration_since(last) < self.min_interval => false,
            _ => {
                self.last = Some(now);
                true
            }
        }
    }
}

/// Shows training progress in one of the [`ProgressMode`]s.
pub struct Progress {
    bar: Option<ProgressBar>,
    json_out: Option<Box<dyn Write + Send>>,
    limiter: RateLimiter,
    start: Instant,
    start_step: u64,
    last: ProgressSnapshot,
}

impl Progress {
    /// Progress towards `total_steps`, starting from `start_step` (non-zero when resuming).
    pub fn new(mode: ProgressMode, total_steps: u64, start_step: u64) -> Self {
        match mode {
            ProgressMode::Bar => {
                let bar = ProgressBar::new(total_steps).with_position(start_step);
                if let Ok(style) = ProgressStyle::with_template(
                    "{spinner} [{elapsed_precise}] [{wide_bar}] {human_pos}/{human_len} steps ({per_sec}, ETA {eta}) {msg}",
                ) {
                    bar.set_style(style.progress_chars("=> "));
                }
                Self::with_parts(Some(bar), None, Duration::from_millis(200), start_step)
            }
            ProgressMode::JsonLines { min_interval } => {
                Self::with_parts(None, Some(Box::new(std::io::stdout())), min_interval, start_step)
            }
            ProgressMode::Silent => Self::with_parts(None, None, Duration::MAX, start_step),
        }
    }

    /// Quiet mode writing JSON lines to `out` instead of stdout.
    pub fn json_to(out: Box<dyn Write + Send>, min_interval: Duration, start_step: u64) -> Self {
        Self::with_parts(None, Some(out), min_interval, start_step)
    }

    fn with_parts(
        bar: Option<ProgressBar>,
        json_out: Option<Box<dyn Write + Send>>,
        min_interval: Duration,
        start_step: u64,
    ) -> Self {
        Self {
            bar,
            json_out,
            limiter: RateLimiter::new(min_interval),
            start: Instant::now(),
            start_step,
            last: ProgressSnapshot { step: start_step, episodes: 0, mean_return: None, steps_per_s: 0.0 },
        }
    }

    /// The latest snapshot.
    pub fn snapshot(&self) -> ProgressSnapshot {
        self.last
    }

    /// Reports the current step, finished episodes and recent mean return. Cheap enough to call
    /// every step: the display is refreshed at most once per interval.
    pub fn update(&mut self, step: u64, episodes: u64, mean_return: Option<f64>) {
        let now = Instant::now();
        if let Some(bar) = &self.bar {
            bar.set_position(step);
        }
        if !self.limiter.ready(now) {
            self.last.step = step;
            self.last.episodes = episodes;
            self.last.mean_return = mean_return;
            return;
        }
        self.last = self.snapshot_at(now, step, episodes, mean_return);
        self.show();
    }

    /// Shows the final state (always, whatever the rate limit) and closes the bar.
    pub fn finish(&mut self, step: u64, episodes: u64, mean_return: Option<f64>) {
        self.last = self.snapshot_at(Instant::now(), step, episodes, mean_return);
        self.show();
        if let Some(bar) = &self.bar {
            bar.finish();
        }
    }

    /// Prints a line without breaking the bar.
    pub fn println(&self, line: &str) {
        match &self.bar {
            Some(bar) if !bar.is_hidden() => bar.println(line),
            _ => eprintln!("{line}"),
        }
    }

    fn snapshot_at(&self, now: Instant, step: u64, episodes: u64, mean_return: Option<f64>) -> ProgressSnapshot {
        let secs = now.saturating_duration_since(self.start).as_secs_f64();
        let done = step.saturating_sub(self.start_step) as f64;
        let steps_per_s = if secs > 0.0 { done / secs } else { 0.0 };
        ProgressSnapshot { step, episodes, mean_return, steps_per_s }
    }

    fn show(&mut self) {
        let s = self.last;
        if let Some(bar) = &self.bar {
            let ret = s.mean_return.map_or_else(|| "-".to_string(), |r| format!("{r:.2}"));
            bar.set_message(format!("| episodes {} | mean return {ret}", s.episodes));
        }
        if let Some(out) = &mut self.json_out {
            // Progress output is best effort: a closed stdout must not stop training.
            let _ = writeln!(out, "{}", json_line(&s));
            let _ = out.flush();
        }
    }
}
