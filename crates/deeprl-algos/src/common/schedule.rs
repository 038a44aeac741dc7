//! Learning-rate schedules named in configs (`"constant"`, `"linear"`).

use deeprl_nn::Schedule;

/// The schedule named `kind` from `start` to `end` over training progress.
pub fn schedule_of(kind: &str, start: f64, end: f64) -> std::result::Result<Schedule, String> {
    match kind {
        "constant" => Ok(Schedule::constant(start)),
        "linear" => Ok(Schedule::linear(start, end)),
        "cosine" => Ok(Schedule::cosine(start, end)),
        other => Err(format!("unknown schedule {other:?} (expected \"constant\", \"linear\" or \"cosine\")")),
    }
}

/// Checks a scheduled hyperparameter: known kind, finite non-negative ends, positive start.
pub(crate) fn check_schedule(name: &str, kind: &str, start: f64, end: f64) -> std::result::Result<(), String> {
    schedule_of(kind, start, end).map_err(|e| format!("{name}_schedule: {e}"))?;
    if !(start.is_finite() && start > 0.0 && end.is_finite() && end >= 0.0) {
        return Err(format!(
            "{name} must be finite and positive and {name}_end finite and >= 0, got {start} and {end}"
        ));
    }
    Ok(())
}
