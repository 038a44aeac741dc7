//! Collocation as model-predictive control ([`CollocationMpc`]: warm-started from the previous
//! plan, shifted one step).

use deeprl_core::{CoreError, Result};

use super::collocation::Collocation;
use super::collocation_settings::{CollocationOptions, CollocationSummary};
use super::dynamics::DifferentiableDynamics;

/// Collocation as model-predictive control: the first call initialises by random shooting
/// and solves with `options.max_iterations`; later calls shift the previous trajectory, put
/// the current state at its start (the defect there is the model's surprise) and run
/// `iterations_per_step` more SQP iterations, then execute the first control.
#[derive(Clone, Debug)]
pub struct CollocationMpc {
    solver: Collocation,
    iterations_per_step: usize,
    started: bool,
    action: Vec<f64>,
    last: Option<CollocationSummary>,
}

impl CollocationMpc {
    /// MPC for `n` states and `m` controls.
    pub fn new(n: usize, m: usize, options: CollocationOptions, iterations_per_step: usize) -> Result<Self> {
        if iterations_per_step == 0 {
            return Err(CoreError::InvalidArgument("collocation MPC needs iterations_per_step ≥ 1".into()));
        }
        Ok(Self {
            solver: Collocation::new(n, m, options)?,
            iterations_per_step,
            started: false,
            action: vec![0.0; m],
            last: None,
        })
    }

    /// The control to apply in state `x`.
    pub fn act<D: DifferentiableDynamics>(&mut self, model: &mut D, x: &[f64]) -> Result<&[f64]> {
        self.last = Some(if self.started {
            self.solver.shift();
            self.solver.solve_iterations(model, x, self.iterations_per_step)?
        } else {
            self.solver.initialize_by_random_shooting(model, x)?;
            self.solver.solve(model, x)?
        });
        self.started = true;
        let m = self.action.len();
        self.action.copy_from_slice(&self.solver.controls()[..m]);
        Ok(&self.action)
    }

    /// Starts a new episode from a fresh plan.
    pub fn reset(&mut self) {
        self.started = false;
        self.solver.reset_plan();
    }

    /// The solver inside (trajectory, defects, gains).
    pub fn solver(&self) -> &Collocation {
        &self.solver
    }

    /// What the last solve did.
    pub fn last_summary(&self) -> Option<CollocationSummary> {
        self.last
    }
}
