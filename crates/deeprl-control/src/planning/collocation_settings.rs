//! [`super::collocation::Collocation`]'s settings, the report of one solve, and the log
//! barrier that keeps its controls inside their bounds.

/// Settings of [`super::collocation::Collocation`].
#[derive(Clone, Debug, PartialEq)]
pub struct CollocationOptions {
    /// Number of controls `T` (and of free states `x_1 … x_T`).
    pub horizon: usize,
    /// SQP iterations per [`super::collocation::Collocation::solve`] call.
    pub max_iterations: usize,
    /// Converged when the defects are within `defect_tolerance` and an accepted step lowers
    /// the merit by less than `tolerance · max(|J|, 1)` (or the QP predicts no descent).
    pub tolerance: f64,
    /// Largest dynamics defect `max_t ‖f(x_t, u_t) − x_{t+1}‖_∞` of a converged trajectory.
    pub defect_tolerance: f64,
    /// Initial regulariser `μ` of `Q_uu`.
    pub mu_init: f64,
    /// Smallest `μ`.
    pub mu_min: f64,
    /// Largest `μ`; the solve stops when a failure would push `μ` past it.
    pub mu_max: f64,
    /// Factor by which `μ` grows on a failed step and shrinks on an accepted one.
    pub mu_factor: f64,
    /// Line-search steps `α = 1, ½, ¼, …`.
    pub line_search_steps: usize,
    /// Per-coordinate control bounds `(low, high)`; every iterate stays strictly inside them.
    pub control_bounds: Option<(Vec<f64>, Vec<f64>)>,
    /// Initial weight `τ` of the log barrier of the bounds.
    pub barrier_init: f64,
    /// Final weight of the barrier: the solve converges once the subproblem of this `τ` has.
    pub barrier_min: f64,
    /// Random piecewise-constant control sequences that
    /// [`super::collocation::Collocation::initialize_by_random_shooting`] rolls out (uniform
    /// within the bounds, standard normal without) besides the current plan.
    pub shooting_samples: usize,
    /// Steps each random control of a shooting sample is held.
    pub shooting_hold: usize,
    /// Seed of the shooting samples.
    pub seed: u64,
}

impl Default for CollocationOptions {
    fn default() -> Self {
        Self {
            horizon: 50,
            max_iterations: 100,
            tolerance: 1e-9,
            defect_tolerance: 1e-8,
            mu_init: 1e-6,
            mu_min: 1e-9,
            mu_max: 1e10,
            mu_factor: 10.0,
            line_search_steps: 14,
            control_bounds: None,
            barrier_init: 1e-2,
            barrier_min: 1e-8,
            shooting_samples: 64,
            shooting_hold: 10,
            seed: 0,
        }
    }
}

/// What one [`super::collocation::Collocation::solve`] did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CollocationSummary {
    /// SQP iterations run.
    pub iterations: usize,
    /// Cost `J` of the final trajectory (running plus terminal, evaluated at its own states).
    pub cost: f64,
    /// Cost of the trajectory the solve started from.
    pub initial_cost: f64,
    /// Largest dynamics defect of the final trajectory.
    pub max_defect: f64,
    /// Whether the convergence test stopped the solve.
    pub converged: bool,
    /// The regulariser at the end.
    pub mu: f64,
}

/// `−ln(u − low) − ln(high − u)` over the finite bounds (`inf` outside them).
pub(super) fn barrier_value(u: f64, low: f64, high: f64) -> f64 {
    let mut v = 0.0;
    if low.is_finite() {
        v -= if u > low { (u - low).ln() } else { f64::NEG_INFINITY };
    }
    if high.is_finite() {
        v -= if u < high { (high - u).ln() } else { f64::NEG_INFINITY };
    }
    v
}

/// First and second derivatives of [`barrier_value`] at an interior `u`.
pub(super) fn barrier_derivatives(u: f64, low: f64, high: f64) -> (f64, f64) {
    let (mut g, mut h) = (0.0, 0.0);
    if low.is_finite() {
        g -= 1.0 / (u - low);
        h += 1.0 / ((u - low) * (u - low));
    }
    if high.is_finite() {
        g += 1.0 / (high - u);
        h += 1.0 / ((high - u) * (high - u));
    }
    (g, h)
}
