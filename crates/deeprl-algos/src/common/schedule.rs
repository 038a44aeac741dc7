//! Learning-rate (and clip-range) schedules named in configs: `"constant"`, `"linear"`,
//! `"cosine"`. An unknown name is a serde error listing the valid ones.

use deeprl_nn::Schedule;
use serde::{Deserialize, Serialize};

/// How a scheduled hyperparameter moves from its start value to its `_end` value over training.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ScheduleKind {
    /// The start value throughout.
    #[default]
    Constant,
    /// Linear from start to end (SB3's `linear_schedule`).
    Linear,
    /// Half a cosine from start to end.
    Cosine,
}

impl ScheduleKind {
    /// The schedule of this kind from `start` to `end` over training progress.
    pub fn schedule(self, start: f64, end: f64) -> Schedule {
        match self {
            ScheduleKind::Constant => Schedule::constant(start),
            ScheduleKind::Linear => Schedule::linear(start, end),
            ScheduleKind::Cosine => Schedule::cosine(start, end),
        }
    }
}

/// SB3's linear schedule: `initial` at `progress = 0`, falling linearly to `final_value` at
/// `progress = fraction`, then constant (`fraction = 0` jumps straight to `final_value`).
pub fn linear_schedule(initial: f64, final_value: f64, fraction: f64, progress: f64) -> f64 {
    if progress >= fraction { final_value } else { initial + progress * (final_value - initial) / fraction }
}

/// Checks a scheduled hyperparameter's ends: a finite positive start, a finite non-negative end.
pub(crate) fn check_schedule(name: &str, start: f64, end: f64) -> std::result::Result<(), String> {
    if !(start.is_finite() && start > 0.0 && end.is_finite() && end >= 0.0) {
        return Err(format!(
            "{name} must be finite and positive and {name}_end finite and >= 0, got {start} and {end}"
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn schedule_names_parse_and_unknown_ones_list_the_valid_ones() {
        #[derive(Deserialize)]
        struct C {
            kind: ScheduleKind,
        }
        let c: C = toml::from_str("kind = \"linear\"").unwrap();
        assert_eq!(c.kind, ScheduleKind::Linear);
        let err = toml::from_str::<C>("kind = \"exponential\"").err().unwrap().to_string();
        assert!(err.contains("constant") && err.contains("linear") && err.contains("cosine"), "{err}");
        let s = ScheduleKind::Linear.schedule(1.0, 0.0);
        assert_eq!(s.value(0.5), 0.5);
    }

    #[test]
    fn linear_schedule_matches_sb3() {
        assert_eq!(linear_schedule(1.0, 0.04, 0.16, 0.0), 1.0);
        assert!((linear_schedule(1.0, 0.04, 0.16, 0.08) - 0.52).abs() < 1e-12);
        assert_eq!(linear_schedule(1.0, 0.04, 0.16, 0.5), 0.04);
        assert_eq!(linear_schedule(1.0, 0.04, 0.0, 0.0), 0.04);
    }
}
