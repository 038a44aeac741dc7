//! [`Action`]: what an agent sends to [`Env::step`](crate::Env::step), tagged with the kind of
//! space it belongs to (spaces check and sample actions; environments take them).

use serde::{Deserialize, Serialize};

/// An action, tagged with the kind of space it belongs to.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub enum Action {
    /// An index into a `Discrete` space.
    Discrete(usize),
    /// A point of a `Box` space.
    Continuous(Vec<f32>),
    /// An element of a `MultiDiscrete` space.
    MultiDiscrete(Vec<usize>),
    /// An element of a `MultiBinary` space.
    MultiBinary(Vec<bool>),
}

impl Action {
    /// The discrete index, if this is a discrete action.
    pub fn as_discrete(&self) -> Option<usize> {
        match self {
            Action::Discrete(a) => Some(*a),
            _ => None,
        }
    }

    /// The continuous values, if this is a continuous action.
    pub fn as_continuous(&self) -> Option<&[f32]> {
        match self {
            Action::Continuous(v) => Some(v),
            _ => None,
        }
    }

    /// Number of f32 values in the flat encoding.
    pub fn flat_len(&self) -> usize {
        match self {
            Action::Discrete(_) => 1,
            Action::Continuous(v) => v.len(),
            Action::MultiDiscrete(v) => v.len(),
            Action::MultiBinary(v) => v.len(),
        }
    }

    /// Writes the flat f32 encoding into `out` (which must have `flat_len()` values).
    pub fn write_flat(&self, out: &mut [f32]) {
        match self {
            Action::Discrete(a) => out[0] = *a as f32,
            Action::Continuous(v) => out.copy_from_slice(v),
            Action::MultiDiscrete(v) => out.iter_mut().zip(v).for_each(|(o, a)| *o = *a as f32),
            Action::MultiBinary(v) => out.iter_mut().zip(v).for_each(|(o, a)| *o = f32::from(u8::from(*a))),
        }
    }

    pub(crate) fn kind(&self) -> &'static str {
        match self {
            Action::Discrete(_) => "Discrete",
            Action::Continuous(_) => "continuous",
            Action::MultiDiscrete(_) => "MultiDiscrete",
            Action::MultiBinary(_) => "MultiBinary",
        }
    }
}
