//! [`RecordVisits`]: a histogram of the states an agent visits, over two observation
//! coordinates (the state-visitation pictures of exploration methods, notes §17).

use std::sync::{Arc, Mutex, PoisonError};

use crate::env::{Action, Env, StepOutcome};
use crate::error::{CoreError, Result};
use crate::space::Space;
use crate::wrappers::forward_env;

/// Visit counts on a `width × height` grid over two observation coordinates, shared by every
/// environment that records into it (the copies of a vector env).
#[derive(Clone, Debug, PartialEq)]
pub struct VisitGrid {
    /// The observation coordinates on the horizontal and vertical axes.
    pub axes: (usize, usize),
    /// `(low, high)` of each axis.
    pub bounds: [(f32, f32); 2],
    /// Cells across and down.
    pub width: usize,
    /// Cells down.
    pub height: usize,
    /// `counts[row * width + col]`, row 0 at `bounds[1].0`.
    pub counts: Vec<u64>,
}

impl VisitGrid {
    /// A grid of `width × height` cells over coordinates `axes` of `space`, which must be a Box
    /// with finite bounds on them; errors say why not.
    pub fn for_space(space: &Space, axes: (usize, usize), width: usize, height: usize) -> Result<Self> {
        let Space::Box(b) = space else {
            return Err(CoreError::InvalidArgument(format!(
                "a visitation map needs a Box observation space, got {space:?}"
            )));
        };
        let bound = |i: usize| -> Result<(f32, f32)> {
            match (b.low.get(i), b.high.get(i)) {
                (Some(&l), Some(&h)) if l.is_finite() && h.is_finite() && h > l => Ok((l, h)),
                (Some(l), Some(h)) => Err(CoreError::InvalidArgument(format!(
                    "a visitation map needs finite bounds on coordinate {i}, got [{l}, {h}]"
                ))),
                _ => Err(CoreError::InvalidArgument(format!(
                    "a visitation map over coordinate {i}: the observation has {} values",
                    b.low.len()
                ))),
            }
        };
        if width == 0 || height == 0 {
            return Err(CoreError::InvalidArgument("a visitation map needs at least one cell".into()));
        }
        Ok(Self { axes, bounds: [bound(axes.0)?, bound(axes.1)?], width, height, counts: vec![0; width * height] })
    }

    /// Counts the state `obs` (values outside the bounds fall in the edge cells).
    pub fn add(&mut self, obs: &[f32]) {
        let cell = |v: f32, (lo, hi): (f32, f32), n: usize| {
            let t = ((v - lo) / (hi - lo) * n as f32).floor();
            if t.is_nan() { 0 } else { (t.max(0.0) as usize).min(n - 1) }
        };
        let (Some(&x), Some(&y)) = (obs.get(self.axes.0), obs.get(self.axes.1)) else { return };
        let (col, row) = (cell(x, self.bounds[0], self.width), cell(y, self.bounds[1], self.height));
        self.counts[row * self.width + col] += 1;
    }

    /// States counted.
    pub fn total(&self) -> u64 {
        self.counts.iter().sum()
    }

    /// Cells visited at least once.
    pub fn covered(&self) -> usize {
        self.counts.iter().filter(|&&c| c > 0).count()
    }
}

/// A handle on a [`VisitGrid`] that several environments record into.
pub type SharedVisits = Arc<Mutex<VisitGrid>>;

/// Counts every state the wrapped environment arrives at (resets included) into a shared
/// [`VisitGrid`]. The counts are a picture of training, not part of the environment's
/// future: snapshots and clones forward to the inner environment (a clone records into the
/// same grid).
#[derive(Clone, Debug)]
pub struct RecordVisits<E> {
    inner: E,
    grid: SharedVisits,
}

impl<E: Env> RecordVisits<E> {
    /// Wraps `env`, recording into `grid`.
    pub fn new(env: E, grid: SharedVisits) -> Self {
        Self { inner: env, grid }
    }

    fn record(&self, obs: &[f32]) {
        // A poisoned lock only means another recorder panicked mid-count; keep counting.
        self.grid.lock().unwrap_or_else(PoisonError::into_inner).add(obs);
    }
}

impl<E: Env> Env for RecordVisits<E> {
    forward_env!(
        spec,
        observation_space,
        action_space,
        render,
        state,
        set_state,
        elapsed_steps,
        last_episode,
        mdp,
        snapshot,
        tabular_state,
        parameters
    );

    fn reset_into(&mut self, seed: Option<u64>, obs: &mut [f32]) -> Result<()> {
        self.inner.reset_into(seed, obs)?;
        self.record(obs);
        Ok(())
    }

    fn step_into(&mut self, action: &Action, obs: &mut [f32]) -> Result<StepOutcome> {
        let outcome = self.inner.step_into(action, obs)?;
        self.record(obs);
        Ok(outcome)
    }

    fn boxed_clone(&self) -> Option<Box<dyn Env>> {
        let inner = self.inner.boxed_clone()?;
        Some(Box::new(RecordVisits { inner, grid: self.grid.clone() }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::space::BoxSpace;

    #[test]
    fn states_fall_in_their_cells_and_the_edges_catch_the_rest() {
        let space = Space::Box(BoxSpace::new(vec![0.0, -1.0, 5.0], vec![4.0, 1.0, 6.0]));
        let mut grid = VisitGrid::for_space(&space, (0, 1), 4, 2).unwrap();
        grid.add(&[0.5, -0.5, 0.0]);
        grid.add(&[3.99, 0.5, 0.0]);
        grid.add(&[9.0, -7.0, 0.0]);
        grid.add(&[f32::NAN, 0.0, 0.0]);
        assert_eq!(grid.counts, vec![1, 0, 0, 1, 1, 0, 0, 1]);
        assert_eq!((grid.total(), grid.covered()), (4, 4));
        assert!(VisitGrid::for_space(&space, (0, 3), 4, 2).is_err(), "no coordinate 3");
        assert!(VisitGrid::for_space(&Space::Discrete(3), (0, 1), 4, 2).is_err());
        let unbounded = Space::Box(BoxSpace::new(vec![0.0, f32::NEG_INFINITY], vec![1.0, 1.0]));
        assert!(VisitGrid::for_space(&unbounded, (0, 1), 4, 2).unwrap_err().to_string().contains("finite"));
    }
}
