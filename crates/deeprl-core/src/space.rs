//! Action and observation spaces, with Gymnasium's meaning.

use std::fmt;

use rand::{Rng, RngExt};
use serde::{Deserialize, Serialize};

use crate::action::Action;

/// A box in `R^n` (f32), possibly unbounded in some coordinates (`±inf`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BoxSpace {
    /// Lower bound per flat coordinate.
    pub low: Vec<f32>,
    /// Upper bound per flat coordinate.
    pub high: Vec<f32>,
    /// Shape; the product of its entries equals `low.len()`.
    pub shape: Vec<usize>,
}

impl BoxSpace {
    /// A box with per-coordinate bounds and a flat shape `[low.len()]`.
    ///
    /// # Panics
    /// If `low` and `high` differ in length (a programming error, never user input).
    pub fn new(low: Vec<f32>, high: Vec<f32>) -> Self {
        assert_eq!(low.len(), high.len(), "BoxSpace bounds must have equal length");
        let shape = vec![low.len()];
        Self { low, high, shape }
    }

    /// A box with the same bounds in every coordinate of `shape`.
    pub fn uniform(low: f32, high: f32, shape: &[usize]) -> Self {
        let n: usize = shape.iter().product();
        Self { low: vec![low; n], high: vec![high; n], shape: shape.to_vec() }
    }

    /// Number of flat coordinates.
    pub fn dim(&self) -> usize {
        self.low.len()
    }

    /// Whether every coordinate has finite bounds.
    pub fn is_bounded(&self) -> bool {
        self.low.iter().chain(&self.high).all(|v| v.is_finite())
    }

    /// Whether `x` has the right length and lies inside the bounds.
    pub fn contains(&self, x: &[f32]) -> bool {
        x.len() == self.dim()
            && x.iter().zip(self.low.iter().zip(&self.high)).all(|(v, (lo, hi))| *v >= *lo && *v <= *hi)
    }

    /// Clips `x` into the box in place.
    pub fn clip(&self, x: &mut [f32]) {
        for (v, (lo, hi)) in x.iter_mut().zip(self.low.iter().zip(&self.high)) {
            *v = v.clamp(*lo, *hi);
        }
    }

    /// A sample as Gymnasium draws it: uniform where bounded on both sides, exponential
    /// where bounded on one side, normal where unbounded.
    pub fn sample(&self, rng: &mut impl Rng) -> Vec<f32> {
        self.low
            .iter()
            .zip(&self.high)
            .map(|(&lo, &hi)| match (lo.is_finite(), hi.is_finite()) {
                (true, true) => lo + (hi - lo) * rng.random::<f32>(),
                (true, false) => lo + exponential(rng),
                (false, true) => hi - exponential(rng),
                (false, false) => standard_normal(rng),
            })
            .collect()
    }
}

fn exponential(rng: &mut impl Rng) -> f32 {
    -(1.0 - rng.random::<f32>()).ln()
}

fn standard_normal(rng: &mut impl Rng) -> f32 {
    // Box-Muller; one value is enough here.
    let u1 = 1.0 - rng.random::<f32>();
    let u2 = rng.random::<f32>();
    (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
}

/// A space of actions or observations.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum Space {
    /// `{0, 1, ..., n-1}`.
    Discrete(usize),
    /// A box of f32 values.
    Box(BoxSpace),
    /// A vector of discrete values, coordinate `i` in `{0, ..., nvec[i]-1}`.
    MultiDiscrete(Vec<usize>),
    /// A vector of `n` bits.
    MultiBinary(usize),
}

impl Space {
    /// Size of the flat f32 encoding of one element: 1 for `Discrete` (its index),
    /// the box dimension, the number of coordinates otherwise.
    pub fn flat_dim(&self) -> usize {
        match self {
            Space::Discrete(_) => 1,
            Space::Box(b) => b.dim(),
            Space::MultiDiscrete(n) => n.len(),
            Space::MultiBinary(n) => *n,
        }
    }

    /// Size of a one-hot encoding: `n` for `Discrete`, the sum of `nvec` for
    /// `MultiDiscrete`, the flat dimension otherwise.
    pub fn one_hot_dim(&self) -> usize {
        match self {
            Space::Discrete(n) => *n,
            Space::MultiDiscrete(n) => n.iter().sum(),
            other => other.flat_dim(),
        }
    }

    /// Number of discrete actions, if the space is `Discrete`.
    pub fn n(&self) -> Option<usize> {
        match self {
            Space::Discrete(n) => Some(*n),
            _ => None,
        }
    }

    /// The box, if the space is a `Box`.
    pub fn as_box(&self) -> Option<&BoxSpace> {
        match self {
            Space::Box(b) => Some(b),
            _ => None,
        }
    }

    /// Whether the action is an element of the space (right kind, length and range).
    pub fn contains(&self, action: &Action) -> bool {
        self.check(action).is_ok()
    }

    /// Checks that `action` belongs to the space, saying why not. Continuous actions
    /// must be finite and of the right length; bounds are *not* enforced here (Gymnasium's
    /// envs clip or accept out-of-bound finite actions; see `ClipAction`).
    pub fn check(&self, action: &Action) -> Result<(), String> {
        match (self, action) {
            (Space::Discrete(n), Action::Discrete(a)) => {
                if a < n {
                    Ok(())
                } else {
                    Err(format!("discrete action {a} is out of range 0..{n}"))
                }
            }
            (Space::Box(b), Action::Continuous(v)) => {
                if v.len() != b.dim() {
                    Err(format!("expected {} values, got {}", b.dim(), v.len()))
                } else if let Some(i) = v.iter().position(|x| !x.is_finite()) {
                    Err(format!("value {} at index {i} is not finite", v[i]))
                } else {
                    Ok(())
                }
            }
            (Space::MultiDiscrete(nvec), Action::MultiDiscrete(v)) => {
                if v.len() != nvec.len() {
                    return Err(format!("expected {} values, got {}", nvec.len(), v.len()));
                }
                match v.iter().zip(nvec).position(|(a, n)| a >= n) {
                    Some(i) => Err(format!("value {} at index {i} is out of range 0..{}", v[i], nvec[i])),
                    None => Ok(()),
                }
            }
            (Space::MultiBinary(n), Action::MultiBinary(v)) => {
                if v.len() == *n {
                    Ok(())
                } else {
                    Err(format!("expected {n} bits, got {}", v.len()))
                }
            }
            (space, action) => Err(format!("a {} action does not belong to a {} space", action.kind(), space.kind())),
        }
    }

    /// Whether `x` (a flat f32 encoding) lies in the space.
    pub fn contains_flat(&self, x: &[f32]) -> bool {
        match self {
            Space::Box(b) => b.contains(x),
            Space::Discrete(n) => x.len() == 1 && x[0] >= 0.0 && x[0].fract() == 0.0 && (x[0] as usize) < *n,
            Space::MultiDiscrete(nvec) => {
                x.len() == nvec.len()
                    && x.iter().zip(nvec).all(|(v, n)| *v >= 0.0 && v.fract() == 0.0 && (*v as usize) < *n)
            }
            Space::MultiBinary(n) => x.len() == *n && x.iter().all(|v| *v == 0.0 || *v == 1.0),
        }
    }

    /// A uniformly random element, drawn from `rng`.
    pub fn sample(&self, rng: &mut impl Rng) -> Action {
        match self {
            Space::Discrete(n) => Action::Discrete(rng.random_range(0..*n)),
            Space::Box(b) => Action::Continuous(b.sample(rng)),
            Space::MultiDiscrete(nvec) => Action::MultiDiscrete(nvec.iter().map(|n| rng.random_range(0..*n)).collect()),
            Space::MultiBinary(n) => Action::MultiBinary((0..*n).map(|_| rng.random::<bool>()).collect()),
        }
    }

    /// Builds an action of this space from its flat f32 encoding (the inverse of
    /// [`Action::write_flat`]); errors if the values do not fit.
    pub fn action_from_flat(&self, x: &[f32]) -> Result<Action, String> {
        if x.len() != self.flat_dim() {
            return Err(format!("expected {} values, got {}", self.flat_dim(), x.len()));
        }
        if !self.contains_flat(x) && !matches!(self, Space::Box(_)) {
            return Err(format!("{x:?} is not an element of {self}"));
        }
        Ok(match self {
            Space::Discrete(_) => Action::Discrete(x[0] as usize),
            Space::Box(_) => Action::Continuous(x.to_vec()),
            Space::MultiDiscrete(_) => Action::MultiDiscrete(x.iter().map(|v| *v as usize).collect()),
            Space::MultiBinary(_) => Action::MultiBinary(x.iter().map(|v| *v == 1.0).collect()),
        })
    }

    fn kind(&self) -> &'static str {
        match self {
            Space::Discrete(_) => "Discrete",
            Space::Box(_) => "Box",
            Space::MultiDiscrete(_) => "MultiDiscrete",
            Space::MultiBinary(_) => "MultiBinary",
        }
    }
}

fn fmt_bound(v: &[f32]) -> String {
    match v.first() {
        Some(first) if v.iter().all(|x| x == first) => format!("{first}"),
        _ => format!("{v:?}"),
    }
}

impl fmt::Display for Space {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Space::Discrete(n) => write!(f, "Discrete({n})"),
            Space::Box(b) => write!(f, "Box({}, {}, {:?})", fmt_bound(&b.low), fmt_bound(&b.high), b.shape),
            Space::MultiDiscrete(n) => write!(f, "MultiDiscrete({n:?})"),
            Space::MultiBinary(n) => write!(f, "MultiBinary({n})"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn discrete_contains_and_check() {
        let s = Space::Discrete(3);
        assert!(s.contains(&Action::Discrete(2)));
        assert!(!s.contains(&Action::Discrete(3)));
        assert!(s.check(&Action::Continuous(vec![0.0])).unwrap_err().contains("does not belong"));
        assert_eq!(s.flat_dim(), 1);
        assert_eq!(s.one_hot_dim(), 3);
    }

    #[test]
    fn box_check_rejects_nan_and_wrong_length() {
        let s = Space::Box(BoxSpace::uniform(-1.0, 1.0, &[2]));
        assert!(s.contains(&Action::Continuous(vec![0.5, 3.0])), "bounds are not enforced by check");
        assert!(s.check(&Action::Continuous(vec![f32::NAN, 0.0])).unwrap_err().contains("not finite"));
        assert!(s.check(&Action::Continuous(vec![0.0])).unwrap_err().contains("expected 2"));
        assert!(!s.as_box().unwrap().contains(&[0.5, 3.0]));
    }

    #[test]
    fn seeded_samples_are_in_space_and_reproducible() {
        let spaces = [
            Space::Discrete(5),
            Space::Box(BoxSpace::new(vec![-2.0, 0.0, f32::NEG_INFINITY], vec![2.0, f32::INFINITY, 1.0])),
            Space::MultiDiscrete(vec![2, 3, 4]),
            Space::MultiBinary(6),
        ];
        for s in &spaces {
            let mut a = ChaCha8Rng::seed_from_u64(7);
            let mut b = ChaCha8Rng::seed_from_u64(7);
            for _ in 0..200 {
                let x = s.sample(&mut a);
                assert!(s.contains(&x), "{s}: {x:?}");
                if let (Space::Box(bx), Action::Continuous(v)) = (s, &x) {
                    assert!(bx.contains(v));
                }
                assert_eq!(x, s.sample(&mut b));
            }
        }
    }

    #[test]
    fn discrete_samples_cover_all_values() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut counts = [0usize; 4];
        for _ in 0..4000 {
            if let Action::Discrete(a) = Space::Discrete(4).sample(&mut rng) {
                counts[a] += 1;
            }
        }
        assert!(counts.iter().all(|c| (850..1150).contains(c)), "{counts:?}");
    }

    #[test]
    fn flat_round_trip() {
        let s = Space::MultiDiscrete(vec![2, 3]);
        let a = s.action_from_flat(&[1.0, 2.0]).unwrap();
        assert_eq!(a, Action::MultiDiscrete(vec![1, 2]));
        let mut buf = vec![0.0; 2];
        a.write_flat(&mut buf);
        assert_eq!(buf, vec![1.0, 2.0]);
        assert!(s.action_from_flat(&[1.0, 3.0]).is_err());
        assert_eq!(format!("{}", Space::Box(BoxSpace::uniform(-2.0, 2.0, &[1]))), "Box(-2, 2, [1])");
    }
}
