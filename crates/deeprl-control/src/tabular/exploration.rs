//! Exploration for value-based methods (notes §6.4): ε-greedy and Boltzmann action
//! selection, with schedules that decay ε or the temperature over episodes.
//!
//! Selection never allocates: Boltzmann sampling recomputes the exponentials in a second
//! pass instead of storing them.

use rand::{Rng, RngExt};
use serde::{Deserialize, Serialize};

use super::{Result, invalid_option};

/// A value that changes with the episode index `t` (0-based).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum Schedule {
    /// The same value every episode.
    Constant {
        /// The value.
        value: f64,
    },
    /// From `start` to `end` linearly over `steps` episodes, then `end`.
    Linear {
        /// Value at episode 0.
        start: f64,
        /// Value from episode `steps` on.
        end: f64,
        /// Length of the ramp, in episodes.
        steps: usize,
    },
    /// `max(end, start · decay^t)` (or `min` when `end > start`).
    Exponential {
        /// Value at episode 0.
        start: f64,
        /// Floor (or ceiling) the value approaches.
        end: f64,
        /// Factor per episode, in `(0, 1]`.
        decay: f64,
    },
}

impl Schedule {
    /// A constant schedule.
    pub fn constant(value: f64) -> Self {
        Schedule::Constant { value }
    }

    /// The value at episode `t`.
    pub fn value(&self, t: usize) -> f64 {
        match *self {
            Schedule::Constant { value } => value,
            Schedule::Linear { start, end, steps } => {
                if steps == 0 || t >= steps {
                    end
                } else {
                    start + (end - start) * (t as f64 / steps as f64)
                }
            }
            Schedule::Exponential { start, end, decay } => {
                let raw = start * decay.powf(t as f64);
                if end <= start { raw.max(end) } else { raw.min(end) }
            }
        }
    }

    /// Checks that every value the schedule can take lies in `[min, max]` (or `(min, max]`
    /// when `min_exclusive`), naming the option `name` otherwise.
    pub fn validate(&self, name: &str, min: f64, max: f64, min_exclusive: bool) -> Result<()> {
        let in_range = |v: f64| v.is_finite() && v <= max && if min_exclusive { v > min } else { v >= min };
        let bound = format!("{}{min}, {max}]", if min_exclusive { "(" } else { "[" });
        let endpoints: Vec<f64> = match *self {
            Schedule::Constant { value } => vec![value],
            Schedule::Linear { start, end, .. } => vec![start, end],
            Schedule::Exponential { start, end, decay } => {
                if !(decay.is_finite() && decay > 0.0 && decay <= 1.0) {
                    return Err(invalid_option(name, format!("exponential decay must lie in (0, 1], got {decay}")));
                }
                vec![start, end]
            }
        };
        match endpoints.into_iter().find(|v| !in_range(*v)) {
            Some(bad) => Err(invalid_option(name, format!("schedule value {bad} is outside {bound}"))),
            None => Ok(()),
        }
    }
}

/// How a behaviour policy explores around the greedy action.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum Exploration {
    /// ε-greedy with ε following `epsilon` (values in `[0, 1]`).
    EpsilonGreedy {
        /// The ε schedule.
        epsilon: Schedule,
    },
    /// Boltzmann (softmax) exploration with the temperature following `temperature` (> 0).
    Boltzmann {
        /// The temperature schedule.
        temperature: Schedule,
    },
}

impl Exploration {
    /// Checks the schedule's range.
    pub fn validate(&self) -> Result<()> {
        match self {
            Exploration::EpsilonGreedy { epsilon } => epsilon.validate("epsilon", 0.0, 1.0, false),
            Exploration::Boltzmann { temperature } => temperature.validate("temperature", 0.0, f64::MAX, true),
        }
    }

    /// Picks an action for `q_row` at episode `episode`.
    pub fn select(&self, q_row: &[f64], episode: usize, rng: &mut impl Rng) -> usize {
        match self {
            Exploration::EpsilonGreedy { epsilon } => epsilon_greedy_action(q_row, epsilon.value(episode), rng),
            Exploration::Boltzmann { temperature } => boltzmann_action(q_row, temperature.value(episode), rng),
        }
    }
}

/// A greedy action, drawn uniformly among the actions tied for the maximum (reservoir
/// sampling, so no allocation). Random tie-breaking keeps an all-zero initial `Q` from
/// always pushing the agent the same way.
pub fn greedy_action_random_ties(q_row: &[f64], rng: &mut impl Rng) -> usize {
    let mut best = 0;
    let mut ties = 1u32;
    for (a, &v) in q_row.iter().enumerate().skip(1) {
        if v > q_row[best] {
            best = a;
            ties = 1;
        } else if v == q_row[best] {
            ties += 1;
            if rng.random_range(0..ties) == 0 {
                best = a;
            }
        }
    }
    best
}

/// ε-greedy as in the notes (§6.4): the greedy action with probability `1 − ε`, each other
/// action with probability `ε / (|A| − 1)`.
pub fn epsilon_greedy_action(q_row: &[f64], epsilon: f64, rng: &mut impl Rng) -> usize {
    let greedy = greedy_action_random_ties(q_row, rng);
    let n = q_row.len();
    if n <= 1 || rng.random::<f64>() >= epsilon {
        return greedy;
    }
    let other = rng.random_range(0..n - 1);
    if other >= greedy { other + 1 } else { other }
}

/// Boltzmann exploration (notes §6.4): `π(a) ∝ exp(Q(a) / τ)`, computed stably by
/// subtracting the maximum.
pub fn boltzmann_action(q_row: &[f64], temperature: f64, rng: &mut impl Rng) -> usize {
    let max = q_row.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let total: f64 = q_row.iter().map(|q| ((q - max) / temperature).exp()).sum();
    let mut u = rng.random::<f64>() * total;
    for (a, q) in q_row.iter().enumerate() {
        u -= ((q - max) / temperature).exp();
        if u < 0.0 {
            return a;
        }
    }
    // Rounding can leave a sliver of mass past the last action: give it to the greedy one.
    super::argmax(q_row)
}

#[cfg(test)]
mod tests {
    use super::*;
    use deeprl_core::seeding::rng_from_seed;

    #[test]
    fn schedules_follow_their_formulas() {
        let lin = Schedule::Linear { start: 1.0, end: 0.1, steps: 10 };
        assert_eq!(lin.value(0), 1.0);
        assert!((lin.value(5) - 0.55).abs() < 1e-12);
        assert_eq!(lin.value(10), 0.1);
        assert_eq!(lin.value(1000), 0.1);
        let exp = Schedule::Exponential { start: 1.0, end: 0.05, decay: 0.5 };
        assert!((exp.value(2) - 0.25).abs() < 1e-12);
        assert_eq!(exp.value(10), 0.05);
        assert!(Schedule::constant(1.5).validate("epsilon", 0.0, 1.0, false).is_err());
        assert!(
            Schedule::Exponential { start: 1.0, end: 0.0, decay: 1.5 }.validate("epsilon", 0.0, 1.0, false).is_err()
        );
        assert!(Schedule::constant(0.0).validate("temperature", 0.0, f64::MAX, true).is_err());
    }

    #[test]
    fn epsilon_greedy_and_boltzmann_frequencies_match_their_distributions() {
        let mut rng = rng_from_seed(7);
        let q = [0.0, 1.0, 0.5, -1.0];
        let n = 200_000;
        let mut counts = [0usize; 4];
        for _ in 0..n {
            counts[epsilon_greedy_action(&q, 0.3, &mut rng)] += 1;
        }
        // Greedy action 1 with 0.7, the others 0.1 each.
        let freq: Vec<f64> = counts.iter().map(|c| *c as f64 / n as f64).collect();
        for (f, want) in freq.iter().zip([0.1, 0.7, 0.1, 0.1]) {
            assert!((f - want).abs() < 0.005, "{freq:?}");
        }
        let mut counts = [0usize; 4];
        for _ in 0..n {
            counts[boltzmann_action(&q, 0.5, &mut rng)] += 1;
        }
        let z: f64 = q.iter().map(|v| (v / 0.5).exp()).sum();
        for (c, v) in counts.iter().zip(q) {
            let want = (v / 0.5).exp() / z;
            assert!((*c as f64 / n as f64 - want).abs() < 0.005, "{counts:?}");
        }
    }

    #[test]
    fn ties_are_broken_uniformly() {
        let mut rng = rng_from_seed(3);
        let q = [2.0, 1.0, 2.0, 2.0];
        let mut counts = [0usize; 4];
        for _ in 0..30_000 {
            counts[greedy_action_random_ties(&q, &mut rng)] += 1;
        }
        assert_eq!(counts[1], 0);
        for c in [counts[0], counts[2], counts[3]] {
            assert!((c as f64 / 30_000.0 - 1.0 / 3.0).abs() < 0.01, "{counts:?}");
        }
    }
}
