//! Collocation (notes §9.4, deterministic case: "optimise over actions and states, with the
//! dynamics as constraints", `min_{u,x} Σ c(x_t, u_t)` s.t. `x_t = f(x_{t−1}, u_{t−1})`).
//!
//! The states `x_1 … x_T` are decision variables next to the controls, so an iterate may be
//! dynamically infeasible; the defects `d_t = f(x_t, u_t) − x_{t+1}` measure by how much.
//! Each iteration is one step of sequential quadratic programming (SQP):
//!
//! - linearise the dynamics (eq. 66) and quadratise the cost (eq. 67; Gauss-Newton, so the
//!   curvature of the constraints is left out) around the current trajectory;
//! - solve the equality-constrained QP in `(δx, δu)`, whose constraints are
//!   `δx_{t+1} = f_x δx_t + f_u δu_t + d_t`, `δx_0 = 0`, exactly by the LQR recursion with the
//!   defects as affine terms (the banded KKT system, eliminated stage by stage), with
//!   Levenberg regularisation `Q_uu + μI`;
//! - box control limits are an interior-point log barrier `−τ Σ [ln(u − low) + ln(high − u)]`
//!   added to the cost (so each QP stays unconstrained and is solved exactly), with a
//!   fraction-to-boundary rule on the step and `τ` lowered each time its subproblem converges;
//! - step both states and controls by `α (δx, δu)` with a backtracking (Armijo) line search
//!   on the exact ℓ1 merit function `J + ν Σ_t ‖d_t‖₁`, `ν` above the largest QP multiplier.
//!
//! A full step makes the linearised defects vanish, so the defects shrink quadratically near
//! a solution; on a linear system with quadratic cost the first full step is the LQR solution.
//! Unlike iLQR the forward pass is linear (no rollout of the nonlinear model), and the
//! solver starts from any state trajectory: a shooting rollout ([`Collocation::initialize_with_rollout`],
//! [`Collocation::initialize_by_random_shooting`]) or a guess ([`Collocation::set_trajectory`]).

use deeprl_core::seeding::DeepRng;
use deeprl_core::{CoreError, Result};
use rand::{RngExt, SeedableRng};

use super::collocation_settings::{barrier_derivatives, barrier_value};
use super::dynamics::{CostDerivatives, DifferentiableDynamics, DynamicsModel};
use super::linalg::{
    Mat, add_assign, cholesky_in_place, cholesky_solve_in_place, dot, matmul_into, mul_vec_into, t_matmul_into,
    t_mul_vec_into,
};
use super::shooting::standard_normal;

pub use super::collocation_settings::{CollocationOptions, CollocationSummary};

/// A collocation (SQP) trajectory optimiser holding the trajectory and all work buffers;
/// an iteration does not allocate.
#[derive(Clone, Debug)]
pub struct Collocation {
    options: CollocationOptions,
    n: usize,
    m: usize,
    low: Vec<f64>,
    high: Vec<f64>,
    // The iterate: states x_0 … x_T (x_0 fixed), controls u_0 … u_{T−1}, defects d_0 … d_{T−1}.
    x: Vec<f64>,
    u: Vec<f64>,
    defects: Vec<f64>,
    cost: f64,
    defect_l1: f64,
    max_defect: f64,
    // τ times the barrier of the current controls.
    barrier_cost: f64,
    // The line search's candidate.
    candidate: Measures,
    x_new: Vec<f64>,
    u_new: Vec<f64>,
    defects_new: Vec<f64>,
    // The QP step.
    dx: Vec<f64>,
    du: Vec<f64>,
    // Local model, policy and value of the QP per step.
    fx: Vec<Mat>,
    fu: Vec<Mat>,
    derivs: Vec<CostDerivatives>,
    terminal_lx: Vec<f64>,
    terminal_lxx: Mat,
    gains: Vec<Mat>,
    offsets: Vec<Vec<f64>>,
    value_vecs: Vec<Vec<f64>>,
    value_mats: Vec<Mat>,
    mu: f64,
    merit_weight: f64,
    barrier: f64,
    rng: DeepRng,
    ws: Workspace,
}

/// Cost and defects of a candidate trajectory.
#[derive(Clone, Copy, Debug)]
struct Measures {
    cost: f64,
    barrier: f64,
    defect_l1: f64,
    max_defect: f64,
}

impl Measures {
    const INFEASIBLE: Self =
        Self { cost: f64::INFINITY, barrier: f64::INFINITY, defect_l1: f64::INFINITY, max_defect: f64::INFINITY };

    /// The ℓ1 merit `J + barrier + ν Σ‖d_t‖₁`.
    fn merit(&self, weight: f64) -> f64 {
        self.cost + self.barrier + weight * self.defect_l1
    }
}

#[derive(Clone, Debug)]
struct Workspace {
    lin: Vec<f64>,
    qx: Vec<f64>,
    qu: Vec<f64>,
    qxx: Mat,
    quu: Mat,
    qux: Mat,
    quu_reg: Mat,
    vxx_fx: Mat,
    vxx_fu: Mat,
    kt_quu: Mat,
    tmp_nn: Mat,
    tmp_n: Vec<f64>,
    col: Vec<f64>,
    next: Vec<f64>,
    best_u: Vec<f64>,
}

impl Collocation {
    /// A solver for `n` states and `m` controls; the initial trajectory is `u = 0` (moved into
    /// the bounds) and `x = 0` until a solve or an initialisation sets it.
    pub fn new(n: usize, m: usize, options: CollocationOptions) -> Result<Self> {
        let o = &options;
        if n == 0 || m == 0 || o.horizon == 0 {
            return Err(CoreError::InvalidArgument(format!(
                "collocation needs n, m and horizon ≥ 1 (got n={n}, m={m}, horizon={})",
                o.horizon
            )));
        }
        let finite_pos = |v: f64| v.is_finite() && v > 0.0;
        if !(finite_pos(o.mu_init)
            && finite_pos(o.mu_max)
            && o.mu_min >= 0.0
            && o.mu_factor > 1.0
            && o.tolerance >= 0.0
            && o.defect_tolerance > 0.0
            && finite_pos(o.barrier_init)
            && finite_pos(o.barrier_min)
            && o.barrier_min <= o.barrier_init)
            || o.line_search_steps == 0
            || o.max_iterations == 0
            || o.shooting_hold == 0
        {
            return Err(CoreError::InvalidArgument(format!(
                "collocation options: need mu_init, mu_max, defect_tolerance, barrier_min ≤ barrier_init > 0, \
                 mu_min, tolerance ≥ 0, mu_factor > 1, line_search_steps, max_iterations, shooting_hold ≥ 1, \
                 got {o:?}"
            )));
        }
        let (low, high) = match &o.control_bounds {
            None => (vec![f64::NEG_INFINITY; m], vec![f64::INFINITY; m]),
            Some((lo, hi)) => {
                if lo.len() != m || hi.len() != m {
                    return Err(CoreError::Shape(format!(
                        "collocation control bounds have {} and {} values, expected {m}",
                        lo.len(),
                        hi.len()
                    )));
                }
                if let Some(i) = (0..m).find(|&i| !(lo[i].is_finite() && hi[i].is_finite() && lo[i] < hi[i])) {
                    return Err(CoreError::InvalidArgument(format!(
                        "collocation control bound {i}: need finite low < high, got [{}, {}]",
                        lo[i], hi[i]
                    )));
                }
                (lo.clone(), hi.clone())
            }
        };
        let t = o.horizon;
        Ok(Self {
            n,
            m,
            u: vec![0.0; t * m],
            low,
            high,
            x: vec![0.0; (t + 1) * n],
            defects: vec![0.0; t * n],
            cost: f64::INFINITY,
            defect_l1: f64::INFINITY,
            max_defect: f64::INFINITY,
            candidate: Measures::INFEASIBLE,
            barrier_cost: 0.0,
            x_new: vec![0.0; (t + 1) * n],
            u_new: vec![0.0; t * m],
            defects_new: vec![0.0; t * n],
            dx: vec![0.0; (t + 1) * n],
            du: vec![0.0; t * m],
            fx: vec![Mat::zeros(n, n); t],
            fu: vec![Mat::zeros(n, m); t],
            derivs: vec![CostDerivatives::zeros(n, m); t],
            terminal_lx: vec![0.0; n],
            terminal_lxx: Mat::zeros(n, n),
            gains: vec![Mat::zeros(m, n); t],
            offsets: vec![vec![0.0; m]; t],
            value_vecs: vec![vec![0.0; n]; t + 1],
            value_mats: vec![Mat::zeros(n, n); t + 1],
            mu: o.mu_init,
            merit_weight: 0.0,
            barrier: o.barrier_init,
            rng: DeepRng::seed_from_u64(o.seed),
            ws: Workspace {
                lin: vec![0.0; n],
                qx: vec![0.0; n],
                qu: vec![0.0; m],
                qxx: Mat::zeros(n, n),
                quu: Mat::zeros(m, m),
                qux: Mat::zeros(m, n),
                quu_reg: Mat::zeros(m, m),
                vxx_fx: Mat::zeros(n, n),
                vxx_fu: Mat::zeros(n, m),
                kt_quu: Mat::zeros(n, m),
                tmp_nn: Mat::zeros(n, n),
                tmp_n: vec![0.0; n],
                col: vec![0.0; m],
                next: vec![0.0; n],
                best_u: vec![0.0; t * m],
            },
            options,
        }
        .with_centred_plan())
    }

    /// Sets `u = 0` moved inside the bounds.
    fn with_centred_plan(mut self) -> Self {
        self.centre_plan();
        self
    }

    fn centre_plan(&mut self) {
        for i in 0..self.u.len() {
            self.u[i] = self.interior(i % self.m, 0.0);
        }
    }

    /// The options.
    pub fn options(&self) -> &CollocationOptions {
        &self.options
    }

    /// The planned controls `u_0 … u_{T−1}` (`T × m`, row-major), inside the bounds.
    pub fn controls(&self) -> &[f64] {
        &self.u
    }

    /// The planned states `x_0 … x_T` (`(T+1) × n`, row-major).
    pub fn states(&self) -> &[f64] {
        &self.x
    }

    /// The defects `f(x_t, u_t) − x_{t+1}` of the current trajectory (`T × n`).
    pub fn defects(&self) -> &[f64] {
        &self.defects
    }

    /// The largest defect `max_t ‖f(x_t, u_t) − x_{t+1}‖_∞` of the current trajectory.
    pub fn max_defect(&self) -> f64 {
        self.max_defect
    }

    /// The cost of the current trajectory.
    pub fn cost(&self) -> f64 {
        self.cost
    }

    /// The feedback gains `K_t` of the last QP (the LQR policy of the linearised problem).
    pub fn gains(&self) -> &[Mat] {
        &self.gains
    }

    fn check_model<D: DynamicsModel>(&self, model: &D, x0: &[f64]) -> Result<()> {
        if x0.len() != self.n || model.state_dim() != self.n || model.action_dim() != self.m {
            return Err(CoreError::Shape(format!(
                "collocation built for n={}, m={}; model has n={}, m={}, start state has {} values",
                self.n,
                self.m,
                model.state_dim(),
                model.action_dim(),
                x0.len()
            )));
        }
        if let Some(i) = x0.iter().position(|v| !v.is_finite()) {
            return Err(CoreError::InvalidArgument(format!("collocation start state value {i} is not finite")));
        }
        Ok(())
    }

    /// `u` moved strictly inside the bounds of coordinate `j` (the barrier needs interior points).
    fn interior(&self, j: usize, u: f64) -> f64 {
        let (lo, hi) = (self.low[j], self.high[j]);
        if lo.is_finite() && hi.is_finite() {
            let margin = 1e-3 * (hi - lo);
            u.clamp(lo + margin, hi - margin)
        } else {
            u
        }
    }

    fn load_controls(&mut self, controls: &[f64]) -> Result<()> {
        if controls.len() != self.u.len() {
            return Err(CoreError::Shape(format!(
                "collocation plan needs {} control values (horizon {} × {}), got {}",
                self.u.len(),
                self.options.horizon,
                self.m,
                controls.len()
            )));
        }
        if let Some(i) = controls.iter().position(|v| !v.is_finite()) {
            return Err(CoreError::InvalidArgument(format!("collocation control value {i} is not finite")));
        }
        for (i, &u) in controls.iter().enumerate() {
            self.u[i] = self.interior(i % self.m, u);
        }
        Ok(())
    }

    /// Sets any trajectory guess: `states` (`(T+1) × n`; `x_0` is replaced by the start state
    /// of the next solve) and `controls` (`T × m`, clamped into the bounds). The guess need
    /// not satisfy the dynamics.
    pub fn set_trajectory(&mut self, states: &[f64], controls: &[f64]) -> Result<()> {
        if states.len() != self.x.len() {
            return Err(CoreError::Shape(format!(
                "collocation trajectory needs {} state values (horizon {} + 1 states × {}), got {}",
                self.x.len(),
                self.options.horizon,
                self.n,
                states.len()
            )));
        }
        if let Some(i) = states.iter().position(|v| !v.is_finite()) {
            return Err(CoreError::InvalidArgument(format!("collocation state value {i} is not finite")));
        }
        self.load_controls(controls)?;
        self.x.copy_from_slice(states);
        self.cost = f64::INFINITY;
        Ok(())
    }

    /// Initialises from a shooting rollout: the plan becomes `controls` (clamped into the
    /// bounds) and the states their rollout from `x0` through `model`, so the defects are zero.
    /// Returns the cost of the rollout.
    pub fn initialize_with_rollout<D: DifferentiableDynamics>(
        &mut self,
        model: &mut D,
        x0: &[f64],
        controls: &[f64],
    ) -> Result<f64> {
        self.check_model(model, x0)?;
        self.load_controls(controls)?;
        self.rollout_plan(model, x0)
    }

    /// Rolls the current plan out from `x0` into the states; returns its cost.
    fn rollout_plan<D: DifferentiableDynamics>(&mut self, model: &mut D, x0: &[f64]) -> Result<f64> {
        let (n, m) = (self.n, self.m);
        self.x[..n].copy_from_slice(x0);
        let mut cost = 0.0;
        for t in 0..self.options.horizon {
            let (cur, next) = self.x.split_at_mut((t + 1) * n);
            cost -= model.step(&cur[t * n..], &self.u[t * m..(t + 1) * m], &mut next[..n])?.reward;
        }
        cost += model.terminal_cost(&self.x[self.options.horizon * n..]);
        self.cost = cost;
        self.defects.iter_mut().for_each(|d| *d = 0.0);
        (self.defect_l1, self.max_defect) = (0.0, 0.0);
        Ok(cost)
    }

    /// Initialises by random shooting (§9.3): rolls out the current plan and
    /// `options.shooting_samples` random piecewise-constant plans from `x0`, and keeps the
    /// cheapest rollout as the trajectory. Returns its cost.
    pub fn initialize_by_random_shooting<D: DifferentiableDynamics>(
        &mut self,
        model: &mut D,
        x0: &[f64],
    ) -> Result<f64> {
        self.check_model(model, x0)?;
        let mut best = self.rollout_plan(model, x0)?;
        self.ws.best_u.copy_from_slice(&self.u);
        let (m, hold) = (self.m, self.options.shooting_hold);
        for _ in 0..self.options.shooting_samples {
            for t in 0..self.options.horizon {
                for j in 0..m {
                    self.u[t * m + j] = if t % hold == 0 {
                        let u = if self.low[j].is_finite() && self.high[j].is_finite() {
                            self.rng.random_range(self.low[j]..=self.high[j])
                        } else {
                            standard_normal(&mut self.rng)
                        };
                        self.interior(j, u)
                    } else {
                        self.u[(t - 1) * m + j]
                    };
                }
            }
            let cost = self.rollout_plan(model, x0)?;
            if cost < best {
                best = cost;
                self.ws.best_u.copy_from_slice(&self.u);
            }
        }
        self.u.copy_from_slice(&self.ws.best_u);
        self.rollout_plan(model, x0)
    }

    /// Shifts the trajectory one step earlier for warm-starting MPC: drops `(x_0, u_0)` and
    /// repeats the last control and state.
    pub fn shift(&mut self) {
        let (n, m) = (self.n, self.m);
        let (ul, xl) = (self.u.len(), self.x.len());
        self.u.copy_within(m.., 0);
        if ul >= 2 * m {
            self.u.copy_within(ul - 2 * m..ul - m, ul - m);
        }
        self.x.copy_within(n.., 0);
        self.x.copy_within(xl - 2 * n..xl - n, xl - n);
        self.mu = self.mu.max(self.options.mu_init);
    }

    /// Resets the plan to `u = 0` (moved inside the bounds) and forgets the states.
    pub fn reset_plan(&mut self) {
        self.centre_plan();
        self.x.iter_mut().for_each(|v| *v = 0.0);
        self.cost = f64::INFINITY;
        self.mu = self.options.mu_init;
    }

    /// Runs up to `options.max_iterations` SQP iterations from `x0`, starting at the current
    /// trajectory (its `x_0` replaced by `x0`).
    pub fn solve<D: DifferentiableDynamics>(&mut self, model: &mut D, x0: &[f64]) -> Result<CollocationSummary> {
        self.solve_iterations(model, x0, self.options.max_iterations)
    }

    /// Runs up to `max_iterations` SQP iterations from `x0`, starting at the current trajectory.
    pub fn solve_iterations<D: DifferentiableDynamics>(
        &mut self,
        model: &mut D,
        x0: &[f64],
        max_iterations: usize,
    ) -> Result<CollocationSummary> {
        self.check_model(model, x0)?;
        let n = self.n;
        self.x[..n].copy_from_slice(x0);
        self.barrier = self.options.barrier_init;
        let current = self.measure(model, false)?;
        if !current.merit(0.0).is_finite() {
            return Err(CoreError::InvalidArgument(
                "collocation: the initial trajectory has a non-finite cost or defect".into(),
            ));
        }
        self.set_current(current);
        let initial_cost = self.cost;
        self.merit_weight = 0.0;
        let (mut converged, mut iterations) = (false, 0);
        while iterations < max_iterations {
            iterations += 1;
            self.linearize(model)?;
            if !self.backward_pass() {
                if !self.raise_mu() {
                    break;
                }
                continue;
            }
            let gradient_step = self.linear_forward_pass();
            // ℓ1 merit: exact once ν exceeds every QP multiplier λ_{t+1} = V_x + V_xx δx.
            self.merit_weight = self.merit_weight.max(1.5 * self.max_multiplier() + 1e-6);
            let merit = self.current_merit();
            // Directional derivative: a full step removes the linearised defects.
            let slope = gradient_step - self.merit_weight * self.defect_l1;
            let scale = self.cost.abs().max(1.0);
            let stage_tolerance = self.options.tolerance.max(if self.bounded() { self.barrier } else { 0.0 });
            if slope >= 0.0 || -slope <= stage_tolerance * scale {
                if self.max_defect <= self.options.defect_tolerance && slope <= 0.0 {
                    // Nothing left to gain at this τ: take the (tiny) step unless round-off makes
                    // it worse, then lower τ or stop.
                    self.try_step(model, self.max_step())?;
                    if self.candidate.merit(self.merit_weight) <= merit + 1e-12 * scale {
                        self.accept_candidate();
                    }
                    if self.lower_barrier(model)? {
                        continue;
                    }
                    converged = true;
                    break;
                }
                // Not a descent direction (round-off or a poor model): regularise.
                if !self.raise_mu() {
                    break;
                }
                continue;
            }
            let mut accepted = None;
            let mut alpha = self.max_step();
            let full = alpha;
            for _ in 0..self.options.line_search_steps {
                self.try_step(model, alpha)?;
                let new_merit = self.candidate.merit(self.merit_weight);
                if new_merit.is_finite() && new_merit <= merit + 1e-4 * alpha * slope {
                    accepted = Some(merit - new_merit);
                    break;
                }
                alpha *= 0.5;
            }
            match accepted {
                Some(decrease) => {
                    self.accept_candidate();
                    self.mu = (self.mu / self.options.mu_factor).max(self.options.mu_min);
                    // A small decrease after a full step ends the quadratic convergence phase
                    // (after a short step the model may just be poor, so go on).
                    if alpha == full
                        && self.max_defect <= self.options.defect_tolerance
                        && decrease < stage_tolerance * self.cost.abs().max(1.0)
                    {
                        if self.lower_barrier(model)? {
                            continue;
                        }
                        converged = true;
                        break;
                    }
                }
                None => {
                    // The linearisation misleads the merit here (kinks such as a clipped speed,
                    // or the Maratos effect): project onto the dynamics by rolling the controls
                    // out (a shooting step), if that lowers the merit; else regularise.
                    self.project_candidate(model)?;
                    if self.candidate.merit(self.merit_weight) < merit && self.max_defect > 0.0 {
                        self.accept_candidate();
                        self.mu = self.options.mu_init;
                    } else if !self.raise_mu() {
                        break;
                    }
                }
            }
        }
        Ok(CollocationSummary {
            iterations,
            cost: self.cost,
            initial_cost,
            max_defect: self.max_defect,
            converged,
            mu: self.mu,
        })
    }

    fn bounded(&self) -> bool {
        self.low.iter().chain(&self.high).any(|v| v.is_finite())
    }

    /// Lowers the barrier weight after its subproblem converged; `false` when it is at its
    /// minimum (or there are no bounds), so the whole problem has converged.
    fn lower_barrier<D: DifferentiableDynamics>(&mut self, model: &mut D) -> Result<bool> {
        if !self.bounded() || self.barrier <= self.options.barrier_min {
            return Ok(false);
        }
        self.barrier = (self.barrier * 0.1).max(self.options.barrier_min);
        let current = self.measure(model, false)?;
        self.set_current(current);
        Ok(true)
    }

    /// Cost, barrier and defects of the current trajectory (`candidate = false`) or of the
    /// candidate buffers.
    fn measure<D: DifferentiableDynamics>(&mut self, model: &mut D, candidate: bool) -> Result<Measures> {
        let (x, u, defects) = if candidate {
            (&self.x_new, &self.u_new, &mut self.defects_new)
        } else {
            (&self.x, &self.u, &mut self.defects)
        };
        let (n, m) = (self.n, self.m);
        let horizon = self.options.horizon;
        let next = &mut self.ws.next;
        let (mut cost, mut l1, mut max, mut barrier) = (0.0, 0.0, 0.0f64, 0.0);
        for t in 0..horizon {
            cost -= model.step(&x[t * n..(t + 1) * n], &u[t * m..(t + 1) * m], next)?.reward;
            for i in 0..n {
                let d = next[i] - x[(t + 1) * n + i];
                defects[t * n + i] = d;
                l1 += d.abs();
                max = max.max(d.abs());
            }
            for j in 0..m {
                barrier += barrier_value(u[t * m + j], self.low[j], self.high[j]);
            }
        }
        cost += model.terminal_cost(&x[horizon * n..]);
        if !(cost.is_finite() && l1.is_finite() && barrier.is_finite()) {
            return Ok(Measures::INFEASIBLE);
        }
        Ok(Measures { cost, barrier: self.barrier * barrier, defect_l1: l1, max_defect: max })
    }

    fn set_current(&mut self, m: Measures) {
        (self.cost, self.barrier_cost, self.defect_l1, self.max_defect) =
            (m.cost, m.barrier, m.defect_l1, m.max_defect);
    }

    fn current_merit(&self) -> f64 {
        self.cost + self.barrier_cost + self.merit_weight * self.defect_l1
    }

    /// The largest step in `(0, 1]` that keeps every control strictly inside its bounds
    /// (fraction to the boundary 0.995).
    fn max_step(&self) -> f64 {
        let mut alpha = 1.0f64;
        for (i, (&u, &d)) in self.u.iter().zip(&self.du).enumerate() {
            let j = i % self.m;
            if d > 0.0 && self.high[j].is_finite() {
                alpha = alpha.min(0.995 * (self.high[j] - u) / d);
            } else if d < 0.0 && self.low[j].is_finite() {
                alpha = alpha.min(0.995 * (u - self.low[j]) / -d);
            }
        }
        alpha
    }

    /// Evaluates the point `(x, u) + α (δx, δu)` into the candidate buffers.
    fn try_step<D: DifferentiableDynamics>(&mut self, model: &mut D, alpha: f64) -> Result<()> {
        for (new, (x, d)) in self.x_new.iter_mut().zip(self.x.iter().zip(&self.dx)) {
            *new = x + alpha * d;
        }
        for (new, (u, d)) in self.u_new.iter_mut().zip(self.u.iter().zip(&self.du)) {
            *new = u + alpha * d;
        }
        self.candidate = self.measure(model, true)?;
        Ok(())
    }

    /// Rolls the current controls out from `x_0` into the candidate buffers (zero defects).
    fn project_candidate<D: DifferentiableDynamics>(&mut self, model: &mut D) -> Result<()> {
        let (n, m) = (self.n, self.m);
        self.u_new.copy_from_slice(&self.u);
        self.x_new[..n].copy_from_slice(&self.x[..n]);
        for t in 0..self.options.horizon {
            let (cur, next) = self.x_new.split_at_mut((t + 1) * n);
            model.step(&cur[t * n..], &self.u_new[t * m..(t + 1) * m], &mut next[..n])?;
        }
        self.candidate = self.measure(model, true)?;
        Ok(())
    }

    /// Makes the candidate the current trajectory.
    fn accept_candidate(&mut self) {
        std::mem::swap(&mut self.x, &mut self.x_new);
        std::mem::swap(&mut self.u, &mut self.u_new);
        std::mem::swap(&mut self.defects, &mut self.defects_new);
        self.set_current(self.candidate);
    }

    fn raise_mu(&mut self) -> bool {
        let next = (self.mu * self.options.mu_factor).max(self.options.mu_min.max(1e-8));
        if next > self.options.mu_max {
            return false;
        }
        self.mu = next;
        true
    }

    /// Derivatives of the dynamics and the cost (plus the barrier) at the current, possibly
    /// infeasible, trajectory.
    fn linearize<D: DifferentiableDynamics>(&mut self, model: &mut D) -> Result<()> {
        let (n, m) = (self.n, self.m);
        let horizon = self.options.horizon;
        model.terminal_cost_derivatives(&self.x[horizon * n..], &mut self.terminal_lx, &mut self.terminal_lxx);
        for t in 0..horizon {
            let x = &self.x[t * n..(t + 1) * n];
            let u = &self.u[t * m..(t + 1) * m];
            model.dynamics_jacobians(x, u, &mut self.fx[t], &mut self.fu[t])?;
            let d = &mut self.derivs[t];
            model.cost_derivatives(x, u, d)?;
            for (j, &u_j) in u.iter().enumerate() {
                let (g, h) = barrier_derivatives(u_j, self.low[j], self.high[j]);
                d.lu[j] += self.barrier * g;
                d.luu[(j, j)] += self.barrier * h;
            }
        }
        Ok(())
    }

    /// The QP's backward (Riccati) pass with the defects as affine dynamics terms (§9.4's LQR
    /// with `f_t = d_t`); `false` when a regularised `Q_uu` is not positive definite.
    fn backward_pass(&mut self) -> bool {
        let (n, m) = (self.n, self.m);
        let ws = &mut self.ws;
        let horizon = self.options.horizon;
        self.value_vecs[horizon].copy_from_slice(&self.terminal_lx);
        self.value_mats[horizon].copy_from(&self.terminal_lxx);
        for t in (0..horizon).rev() {
            let (fx, fu, d) = (&self.fx[t], &self.fu[t], &self.derivs[t]);
            let (vx_next, vxx_next) = (&self.value_vecs[t + 1], &self.value_mats[t + 1]);
            // V_x' + V_xx' d_t: the next value's gradient where the linearised step lands.
            mul_vec_into(vxx_next, &self.defects[t * n..(t + 1) * n], &mut ws.lin);
            ws.lin.iter_mut().zip(vx_next).for_each(|(a, b)| *a += b);
            // Q_x = l_x + f_xᵀ(V_x' + V_xx' d), Q_u = l_u + f_uᵀ(V_x' + V_xx' d).
            t_mul_vec_into(fx, &ws.lin, &mut ws.qx);
            ws.qx.iter_mut().zip(&d.lx).for_each(|(a, b)| *a += b);
            t_mul_vec_into(fu, &ws.lin, &mut ws.qu);
            ws.qu.iter_mut().zip(&d.lu).for_each(|(a, b)| *a += b);
            // Q_xx = l_xx + f_xᵀ V_xx' f_x, Q_uu = l_uu + f_uᵀ V_xx' f_u, Q_ux = l_ux + f_uᵀ V_xx' f_x.
            matmul_into(vxx_next, fx, &mut ws.vxx_fx);
            matmul_into(vxx_next, fu, &mut ws.vxx_fu);
            t_matmul_into(fx, &ws.vxx_fx, &mut ws.qxx);
            add_assign(&mut ws.qxx, &d.lxx);
            t_matmul_into(fu, &ws.vxx_fu, &mut ws.quu);
            add_assign(&mut ws.quu, &d.luu);
            ws.quu.symmetrize();
            t_matmul_into(fu, &ws.vxx_fx, &mut ws.qux);
            add_assign(&mut ws.qux, &d.lux);
            // k = −(Q_uu + μI)⁻¹ Q_u, K = −(Q_uu + μI)⁻¹ Q_ux (eq. 64 on the perturbations).
            ws.quu_reg.copy_from(&ws.quu);
            (0..m).for_each(|i| ws.quu_reg[(i, i)] += self.mu);
            if !cholesky_in_place(&mut ws.quu_reg) {
                return false;
            }
            let k = &mut self.offsets[t];
            k.iter_mut().zip(&ws.qu).for_each(|(a, b)| *a = -b);
            cholesky_solve_in_place(&ws.quu_reg, k);
            let gain = &mut self.gains[t];
            for j in 0..n {
                (0..m).for_each(|i| ws.col[i] = -ws.qux[(i, j)]);
                cholesky_solve_in_place(&ws.quu_reg, &mut ws.col);
                (0..m).for_each(|i| gain[(i, j)] = ws.col[i]);
            }
            // V_x = Q_x + Kᵀ Q_uu k + Kᵀ Q_u + Q_uxᵀ k.
            t_matmul_into(gain, &ws.quu, &mut ws.kt_quu);
            for i in 0..n {
                let mut s = ws.qx[i] + dot(ws.kt_quu.row(i), k);
                for j in 0..m {
                    s += gain[(j, i)] * ws.qu[j] + ws.qux[(j, i)] * k[j];
                }
                ws.tmp_n[i] = s;
            }
            self.value_vecs[t].copy_from_slice(&ws.tmp_n);
            // V_xx = Q_xx + Kᵀ Q_uu K + Kᵀ Q_ux + Q_uxᵀ K.
            matmul_into(&ws.kt_quu, gain, &mut ws.tmp_nn);
            add_assign(&mut ws.tmp_nn, &ws.qxx);
            for i in 0..n {
                for j in 0..n {
                    let mut s = 0.0;
                    for r in 0..m {
                        s += gain[(r, i)] * ws.qux[(r, j)] + ws.qux[(r, i)] * gain[(r, j)];
                    }
                    ws.tmp_nn[(i, j)] += s;
                }
            }
            ws.tmp_nn.symmetrize();
            self.value_mats[t].copy_from(&ws.tmp_nn);
        }
        true
    }

    /// The QP's forward pass through the linearised dynamics: `δu_t = k_t + K_t δx_t`,
    /// `δx_{t+1} = f_x δx_t + f_u δu_t + d_t`, `δx_0 = 0`. Returns the directional derivative
    /// `∇(J + barrier) · (δx, δu)`.
    fn linear_forward_pass(&mut self) -> f64 {
        let (n, m) = (self.n, self.m);
        let horizon = self.options.horizon;
        self.dx[..n].iter_mut().for_each(|v| *v = 0.0);
        let mut slope = 0.0;
        for t in 0..horizon {
            let dx_t = &self.dx[t * n..(t + 1) * n];
            for j in 0..m {
                self.du[t * m + j] = self.offsets[t][j] + dot(self.gains[t].row(j), dx_t);
            }
            let du_t = &self.du[t * m..(t + 1) * m];
            slope += dot(&self.derivs[t].lx, dx_t) + dot(&self.derivs[t].lu, du_t);
            for i in 0..n {
                self.ws.tmp_n[i] =
                    dot(self.fx[t].row(i), dx_t) + dot(self.fu[t].row(i), du_t) + self.defects[t * n + i];
            }
            self.dx[(t + 1) * n..(t + 2) * n].copy_from_slice(&self.ws.tmp_n);
        }
        slope + dot(&self.terminal_lx, &self.dx[horizon * n..])
    }

    /// `max_t ‖V_x(t) + V_xx(t) δx_t‖_∞` over `t = 1..T`: the QP's multipliers of the dynamics.
    fn max_multiplier(&mut self) -> f64 {
        let n = self.n;
        let mut max = 0.0f64;
        for t in 1..=self.options.horizon {
            mul_vec_into(&self.value_mats[t], &self.dx[t * n..(t + 1) * n], &mut self.ws.tmp_n);
            for i in 0..n {
                max = max.max((self.ws.tmp_n[i] + self.value_vecs[t][i]).abs());
            }
        }
        max
    }
}
