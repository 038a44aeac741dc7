//! The tables and JSON `deeprl bench` prints and writes from finished rows.

use std::path::Path;

use super::{BenchResult, VEC_ENVS, VEC_WORKERS};
use crate::harness::{HarnessError, Result};

/// A return with one decimal, or two below 10 in magnitude (DeepSea's 0.99 is not 1.0).
pub(super) fn fmt_return(value: f64) -> String {
    if value.abs() < 10.0 { format!("{value:.2}") } else { format!("{value:.1}") }
}

/// The results as a Markdown table (the format of BENCHMARKS.md).
pub fn markdown_table(results: &[BenchResult]) -> String {
    let mut out = String::new();
    let train: Vec<&BenchResult> = results.iter().filter(|r| !r.seeds.is_empty()).collect();
    let thr: Vec<&BenchResult> = results.iter().filter(|r| r.steps_per_s.is_some()).collect();
    if !thr.is_empty() {
        out.push_str(&format!(
            "| env | steps/s, 1 env on 1 thread | steps/s, {VEC_ENVS} envs on {VEC_WORKERS} threads (all envs) \
             | reference | speed-up (1 thread) | target (1 thread) | met |\n|---|---|---|---|---|---|---|\n"
        ));
        for r in thr {
            let anchor = r.job.anchor.as_ref().and_then(|a| a.steps_per_s).map(|s| format!("{s:.0}"));
            let vec = r.vec_steps_per_s.as_ref().map(|v| format!("{:.0}", v.steps_per_s));
            out.push_str(&format!(
                "| {} | {:.0} | {} | {} | {} | {} | {} |\n",
                r.job.env_id,
                r.steps_per_s.unwrap_or(0.0),
                vec.unwrap_or_else(|| "—".into()),
                anchor.unwrap_or_else(|| "—".into()),
                r.speedup().map(|s| format!("{s:.1}x")).unwrap_or_else(|| "—".into()),
                r.job.target.min_steps_per_s.map(|t| format!("≥ {t:.0}")).unwrap_or_else(|| "—".into()),
                if r.passed { "yes" } else { "no" },
            ));
        }
    }
    if !train.is_empty() {
        if !out.is_empty() {
            out.push('\n');
        }
        out.push_str(
            "| job | steps | seeds | train s (median) | steps/s | eval (median) | eval per seed | reference | speed-up | target | met |\n\
             |---|---|---|---|---|---|---|---|---|---|---|\n",
        );
        for r in train {
            let per_seed: Vec<String> = r.seeds.iter().map(|s| fmt_return(s.eval_return)).collect();
            let anchor = r.job.anchor.as_ref().map(|a| {
                let mut parts = Vec::new();
                if let Some(s) = a.seconds {
                    parts.push(format!("{s:.1} s"));
                }
                if let Some(e) = a.eval_return {
                    parts.push(format!("{e:.1}"));
                }
                format!("{} ({})", parts.join(", "), a.source)
            });
            let mut target = Vec::new();
            if let Some(t) = r.job.target.min_return {
                target.push(format!("≥ {}", fmt_return(t).trim_end_matches(".0")));
            }
            if let Some(t) = r.job.target.max_seconds {
                target.push(format!("≤ {t} s"));
            }
            out.push_str(&format!(
                "| {} | {} | {} | {:.2} | {} | {} | {} | {} | {} | {} | {} |\n",
                r.job.name(),
                r.seeds.first().map(|s| s.steps).unwrap_or(0),
                r.seeds.len(),
                r.median_seconds.unwrap_or(0.0),
                match (r.seeds.first(), r.median_seconds) {
                    (Some(s), Some(t)) if t > 0.0 => format!("{:.0}", s.steps as f64 / t),
                    _ => "—".into(),
                },
                fmt_return(r.median_return.unwrap_or(f64::NAN)),
                per_seed.join(" / "),
                anchor.unwrap_or_else(|| "—".into()),
                r.speedup().map(|s| format!("{s:.1}x")).unwrap_or_else(|| "—".into()),
                if target.is_empty() { "—".into() } else { target.join(", ") },
                if r.passed { "yes" } else { "no" },
            ));
        }
    }
    out
}

/// A markdown table of where each profiled training row's time went, summed over its seeds:
/// seconds and share of the training wall time per phase, and what no phase covers ("other":
/// the algorithm's own loops, candle's networks, copies).
pub fn profile_table(results: &[BenchResult]) -> String {
    use deeprl_core::profile::Phase;
    let mut out = String::from("| job | train s |");
    for phase in Phase::ALL {
        out.push_str(&format!(" {} |", phase.name()));
    }
    out.push_str(" other |\n|---|---|");
    out.push_str(&"---|".repeat(Phase::ALL.len() + 1));
    out.push('\n');
    for r in results {
        let profiled: Vec<_> = r.seeds.iter().filter_map(|s| s.profile.map(|p| (s.train_seconds, p))).collect();
        if profiled.is_empty() {
            continue;
        }
        let wall: f64 = profiled.iter().map(|(w, _)| w).sum();
        let share = |s: f64| if wall > 0.0 { 100.0 * s / wall } else { 0.0 };
        out.push_str(&format!("| {} | {wall:.2} |", r.job.name()));
        let mut covered = 0.0;
        for phase in Phase::ALL {
            let s: f64 = profiled.iter().map(|(_, p)| p.of(phase)).sum();
            covered += s;
            out.push_str(&format!(" {s:.2} ({:.0}%) |", share(s)));
        }
        let other = (wall - covered).max(0.0);
        out.push_str(&format!(" {other:.2} ({:.0}%) |\n", share(other)));
    }
    out
}

/// Writes the results as JSON to `path` (through a temporary file and a rename).
pub fn write_json(results: &[BenchResult], path: &Path) -> Result<()> {
    let text = serde_json::to_string_pretty(results)
        .map_err(|e| HarnessError::InvalidArgument(format!("benchmark results do not serialise: {e}")))?;
    let tmp = path.with_extension("json.tmp");
    std::fs::write(&tmp, text).map_err(|e| HarnessError::io(&tmp, e))?;
    std::fs::rename(&tmp, path).map_err(|e| HarnessError::io(path, e))
}
