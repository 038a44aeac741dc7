//! Iterative LQR (notes §9.4, "Nonlinear systems: DDP and iterative LQR"; Tassa, Erez &
//! Todorov 2012): linearise the dynamics and quadratise the cost around the nominal
//! trajectory (eqs. 66–67), run the LQR backward pass on the perturbations with
//! Levenberg-style regularisation `Q_uu + μI`, and roll the new policy out with a
//! backtracking line search on the feed-forward step `α`.
//!
//! Box-bounded controls (Tassa, Mansard & Todorov 2014, "control-limited DDP") are
//! handled in the backward pass by an active-set solve of the box-constrained quadratic
//! in `δu`: coordinates the step would push past a bound are clamped to it and get no
//! feedback; the forward pass clamps too, so every control the dynamics see is feasible.

use deeprl_core::seeding::DeepRng;
use deeprl_core::{CoreError, Result};
use rand::{RngExt, SeedableRng};

use super::dynamics::{CostDerivatives, DifferentiableDynamics};
use super::linalg::{Mat, cholesky_in_place, cholesky_solve_in_place, dot, matmul_into, t_matmul_into, t_mul_vec_into};
use super::shooting::standard_normal;

/// Settings of [`Ilqr`].
#[derive(Clone, Debug, PartialEq)]
pub struct IlqrOptions {
    /// Number of controls `T` in the plan.
    pub horizon: usize,
    /// Iterations per [`Ilqr::solve`] call.
    pub max_iterations: usize,
    /// Stop when an accepted step lowers the cost by less than `tolerance · max(|J|, 1)`.
    pub tolerance: f64,
    /// Initial regulariser `μ`.
    pub mu_init: f64,
    /// Smallest `μ` (a successful step divides `μ` by `mu_factor` down to this).
    pub mu_min: f64,
    /// Largest `μ`; the solve stops when a failure would push `μ` past it.
    pub mu_max: f64,
    /// Factor by which `μ` grows on failure and shrinks on success.
    pub mu_factor: f64,
    /// Number of line-search steps `α = 1, ½, ¼, …`.
    pub line_search_steps: usize,
    /// Per-coordinate control bounds `(low, high)`, enforced by the box-constrained
    /// backward pass and clamping in the forward pass.
    pub control_bounds: Option<(Vec<f64>, Vec<f64>)>,
    /// Random restarts of [`Ilqr::solve_multistart`] (iLQR finds local optima; e.g. a
    /// torque-limited pendulum from rest needs a pumping start to find the swing-up).
    pub restarts: usize,
    /// Steps each random control of a restart is held (piecewise-constant plans).
    pub restart_hold: usize,
    /// Seed of the restarts.
    pub seed: u64,
}

impl Default for IlqrOptions {
    fn default() -> Self {
        Self {
            horizon: 50,
            max_iterations: 100,
            tolerance: 1e-6,
            mu_init: 1e-3,
            mu_min: 1e-6,
            mu_max: 1e10,
            mu_factor: 10.0,
            line_search_steps: 10,
            control_bounds: None,
            restarts: 0,
            restart_hold: 10,
            seed: 0,
        }
    }
}

/// What one [`Ilqr::solve`] did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IlqrSummary {
    /// Iterations run (backward + forward passes).
    pub iterations: usize,
    /// Total cost of the final nominal trajectory (running plus terminal).
    pub cost: f64,
    /// Cost of the trajectory the solve started from.
    pub initial_cost: f64,
    /// Whether the relative-improvement test stopped the solve.
    pub converged: bool,
    /// The regulariser at the end.
    pub mu: f64,
}

/// An iLQR solver holding the nominal trajectory and all work buffers (the solve does
/// not allocate).
#[derive(Clone, Debug)]
pub struct Ilqr {
    options: IlqrOptions,
    n: usize,
    m: usize,
    low: Vec<f64>,
    high: Vec<f64>,
    // Nominal trajectory: controls u, states x.
    u: Vec<f64>,
    x: Vec<f64>,
    cost: f64,
    // Candidate trajectory of the line search.
    u_new: Vec<f64>,
    x_new: Vec<f64>,
    // Local model and policy per step.
    fx: Vec<Mat>,
    fu: Vec<Mat>,
    derivs: Vec<CostDerivatives>,
    terminal_lx: Vec<f64>,
    terminal_lxx: Mat,
    gains: Vec<Mat>,
    offsets: Vec<Vec<f64>>,
    mu: f64,
    best_u: Vec<f64>,
    best_x: Vec<f64>,
    rng: DeepRng,
    ws: Workspace,
}

#[derive(Clone, Debug)]
struct Workspace {
    vx: Vec<f64>,
    vxx: Mat,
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
    dx: Vec<f64>,
    clamped: Vec<bool>,
}

impl Ilqr {
    /// A solver for `n` states and `m` controls; the initial plan is `u = 0` (moved into
    /// the bounds, if any).
    pub fn new(n: usize, m: usize, options: IlqrOptions) -> Result<Self> {
        let o = &options;
        if n == 0 || m == 0 || o.horizon == 0 {
            return Err(CoreError::InvalidArgument(format!(
                "iLQR needs n, m and horizon ≥ 1 (got n={n}, m={m}, horizon={})",
                o.horizon
            )));
        }
        let finite_pos = |v: f64| v.is_finite() && v > 0.0;
        if !(finite_pos(o.mu_init)
            && finite_pos(o.mu_max)
            && o.mu_min >= 0.0
            && o.mu_factor > 1.0
            && o.tolerance >= 0.0)
            || o.line_search_steps == 0
            || o.max_iterations == 0
            || o.restart_hold == 0
        {
            return Err(CoreError::InvalidArgument(format!(
                "iLQR options: need mu_init, mu_max > 0, mu_min ≥ 0, mu_factor > 1, tolerance ≥ 0, \
                 line_search_steps, max_iterations, restart_hold ≥ 1, got {o:?}"
            )));
        }
        let (low, high) = match &o.control_bounds {
            None => (vec![f64::NEG_INFINITY; m], vec![f64::INFINITY; m]),
            Some((lo, hi)) => {
                if lo.len() != m || hi.len() != m {
                    return Err(CoreError::Shape(format!(
                        "iLQR control bounds have {} and {} values, expected {m}",
                        lo.len(),
                        hi.len()
                    )));
                }
                if let Some(i) = (0..m).find(|&i| !(lo[i].is_finite() && hi[i].is_finite() && lo[i] < hi[i])) {
                    return Err(CoreError::InvalidArgument(format!(
                        "iLQR control bound {i}: need finite low < high, got [{}, {}]",
                        lo[i], hi[i]
                    )));
                }
                (lo.clone(), hi.clone())
            }
        };
        let t = o.horizon;
        let mu = o.mu_init;
        Ok(Self {
            n,
            m,
            u: (0..t * m).map(|i| 0.0f64.clamp(low[i % m], high[i % m])).collect(),
            low,
            high,
            x: vec![0.0; (t + 1) * n],
            cost: f64::INFINITY,
            u_new: vec![0.0; t * m],
            x_new: vec![0.0; (t + 1) * n],
            fx: vec![Mat::zeros(n, n); t],
            fu: vec![Mat::zeros(n, m); t],
            derivs: vec![CostDerivatives::zeros(n, m); t],
            terminal_lx: vec![0.0; n],
            terminal_lxx: Mat::zeros(n, n),
            gains: vec![Mat::zeros(m, n); t],
            offsets: vec![vec![0.0; m]; t],
            mu,
            best_u: vec![0.0; t * m],
            best_x: vec![0.0; (t + 1) * n],
            rng: DeepRng::seed_from_u64(o.seed),
            ws: Workspace {
                vx: vec![0.0; n],
                vxx: Mat::zeros(n, n),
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
                dx: vec![0.0; n],
                clamped: vec![false; m],
            },
            options,
        })
    }

    /// The options.
    pub fn options(&self) -> &IlqrOptions {
        &self.options
    }

    /// The planned controls `u_0 … u_{T−1}` (`T × m`, row-major), inside the bounds.
    pub fn controls(&self) -> &[f64] {
        &self.u
    }

    /// The nominal states `x_0 … x_T` (`(T+1) × n`) of the last solve.
    pub fn states(&self) -> &[f64] {
        &self.x
    }

    /// The feedback gains `K_t` of the last backward pass.
    pub fn gains(&self) -> &[Mat] {
        &self.gains
    }

    /// The total cost of the nominal trajectory after the last solve.
    pub fn cost(&self) -> f64 {
        self.cost
    }

    /// The Levenberg regulariser `μ` the next solve starts from (it carries over between
    /// solves, so a warm-started solver's state is its plan and `μ`).
    pub fn mu(&self) -> f64 {
        self.mu
    }

    /// Sets `μ` (restoring a saved solver); clamped into `[mu_min, mu_max]`.
    pub fn set_mu(&mut self, mu: f64) {
        self.mu =
            if mu.is_finite() { mu.clamp(self.options.mu_min, self.options.mu_max) } else { self.options.mu_init };
    }

    /// Replaces the plan by `controls` (`T × m`), clamped into the bounds.
    pub fn set_controls(&mut self, controls: &[f64]) -> Result<()> {
        if controls.len() != self.u.len() {
            return Err(CoreError::Shape(format!(
                "iLQR plan needs {} control values (horizon {} × {}), got {}",
                self.u.len(),
                self.options.horizon,
                self.m,
                controls.len()
            )));
        }
        if let Some(i) = controls.iter().position(|v| !v.is_finite()) {
            return Err(CoreError::InvalidArgument(format!("iLQR plan value {i} is not finite")));
        }
        for (i, (dst, &u)) in self.u.iter_mut().zip(controls).enumerate() {
            *dst = u.clamp(self.low[i % self.m], self.high[i % self.m]);
        }
        Ok(())
    }

    /// Shifts the plan one step earlier for warm-starting MPC: drops `u_0` and repeats
    /// the last control.
    pub fn shift(&mut self) {
        let m = self.m;
        let len = self.u.len();
        self.u.copy_within(m.., 0);
        if len >= 2 * m {
            self.u.copy_within(len - 2 * m..len - m, len - m);
        }
        self.mu = self.mu.max(self.options.mu_init);
    }

    /// Resets the plan to `u = 0` (moved into the bounds).
    pub fn reset_plan(&mut self) {
        for (i, u) in self.u.iter_mut().enumerate() {
            *u = 0.0f64.clamp(self.low[i % self.m], self.high[i % self.m]);
        }
        self.cost = f64::INFINITY;
        self.mu = self.options.mu_init;
    }

    /// Solves from the current plan and from `options.restarts` random piecewise-constant
    /// plans (uniform within the bounds, standard normal without), keeping the cheapest
    /// local optimum; each start runs up to `options.max_iterations` iterations.
    pub fn solve_multistart<D: DifferentiableDynamics>(&mut self, model: &mut D, x0: &[f64]) -> Result<IlqrSummary> {
        let mut best = self.solve(model, x0)?;
        self.best_u.copy_from_slice(&self.u);
        self.best_x.copy_from_slice(&self.x);
        let (m, hold) = (self.m, self.options.restart_hold);
        for _ in 0..self.options.restarts {
            for t in 0..self.options.horizon {
                for j in 0..m {
                    self.u[t * m + j] = if t % hold == 0 {
                        if self.low[j].is_finite() && self.high[j].is_finite() {
                            self.rng.random_range(self.low[j]..=self.high[j])
                        } else {
                            standard_normal(&mut self.rng).clamp(self.low[j], self.high[j])
                        }
                    } else {
                        self.u[(t - 1) * m + j]
                    };
                }
            }
            self.mu = self.options.mu_init;
            let summary = self.solve(model, x0)?;
            if summary.cost < best.cost {
                best = IlqrSummary { iterations: best.iterations + summary.iterations, ..summary };
                self.best_u.copy_from_slice(&self.u);
                self.best_x.copy_from_slice(&self.x);
            } else {
                best.iterations += summary.iterations;
            }
        }
        self.u.copy_from_slice(&self.best_u);
        self.x.copy_from_slice(&self.best_x);
        self.cost = best.cost;
        Ok(best)
    }

    /// Runs up to `options.max_iterations` iterations from `x0`, starting at the current plan.
    pub fn solve<D: DifferentiableDynamics>(&mut self, model: &mut D, x0: &[f64]) -> Result<IlqrSummary> {
        self.solve_iterations(model, x0, self.options.max_iterations)
    }

    /// Runs up to `max_iterations` iterations from `x0`, starting at the current plan.
    pub fn solve_iterations<D: DifferentiableDynamics>(
        &mut self,
        model: &mut D,
        x0: &[f64],
        max_iterations: usize,
    ) -> Result<IlqrSummary> {
        let (n, m) = (self.n, self.m);
        if x0.len() != n || model.state_dim() != n || model.action_dim() != m {
            return Err(CoreError::Shape(format!(
                "iLQR built for n={n}, m={m}; model has n={}, m={}, start state has {} values",
                model.state_dim(),
                model.action_dim(),
                x0.len()
            )));
        }
        self.x[..n].copy_from_slice(x0);
        let cost = rollout_nominal(model, &mut self.x, &self.u, n, m)?;
        self.cost = cost;
        let initial_cost = cost;
        let mut converged = false;
        let mut iterations = 0;
        while iterations < max_iterations {
            iterations += 1;
            self.linearize(model)?;
            let Some((dv1, dv2)) = self.backward_pass() else {
                if !self.raise_mu() {
                    break;
                }
                continue;
            };
            let mut accepted = None;
            let mut alpha = 1.0;
            for _ in 0..self.options.line_search_steps {
                let new_cost = self.forward_pass(model, alpha)?;
                let expected = -(alpha * dv1 + alpha * alpha * dv2);
                let actual = self.cost - new_cost;
                if new_cost.is_finite() && actual > 0.0 && (expected <= 0.0 || actual / expected > 1e-4) {
                    accepted = Some(new_cost);
                    break;
                }
                alpha *= 0.5;
            }
            match accepted {
                Some(new_cost) => {
                    let improvement = self.cost - new_cost;
                    std::mem::swap(&mut self.u, &mut self.u_new);
                    std::mem::swap(&mut self.x, &mut self.x_new);
                    self.cost = new_cost;
                    self.mu = (self.mu / self.options.mu_factor).max(self.options.mu_min);
                    if improvement < self.options.tolerance * self.cost.abs().max(1.0) {
                        converged = true;
                        break;
                    }
                }
                None => {
                    // No descent even for tiny α: at a (local) optimum when the model
                    // predicts no gain, otherwise regularise harder.
                    if -(dv1 + dv2) < self.options.tolerance * self.cost.abs().max(1.0) {
                        converged = true;
                        break;
                    }
                    if !self.raise_mu() {
                        break;
                    }
                }
            }
        }
        Ok(IlqrSummary { iterations, cost: self.cost, initial_cost, converged, mu: self.mu })
    }

    fn raise_mu(&mut self) -> bool {
        let next = (self.mu * self.options.mu_factor).max(self.options.mu_min.max(1e-8));
        if next > self.options.mu_max {
            return false;
        }
        self.mu = next;
        true
    }

    /// Derivatives of dynamics and cost along the nominal trajectory.
    fn linearize<D: DifferentiableDynamics>(&mut self, model: &mut D) -> Result<()> {
        let (n, m) = (self.n, self.m);
        let horizon = self.options.horizon;
        model.terminal_cost_derivatives(&self.x[horizon * n..], &mut self.terminal_lx, &mut self.terminal_lxx);
        for t in 0..horizon {
            let x = &self.x[t * n..(t + 1) * n];
            let u = &self.u[t * m..(t + 1) * m];
            model.dynamics_jacobians(x, u, &mut self.fx[t], &mut self.fu[t])?;
            model.cost_derivatives(x, u, &mut self.derivs[t])?;
        }
        Ok(())
    }

    /// The backward pass (§9.4 LQR recursion on the perturbations δx, δu); returns the
    /// expected-improvement terms `(Σ kᵀQ_u, Σ ½ kᵀQ_uu k)`, or `None` when a regularised
    /// `Q_uu` is not positive definite.
    fn backward_pass(&mut self) -> Option<(f64, f64)> {
        let (n, m) = (self.n, self.m);
        let ws = &mut self.ws;
        let horizon = self.options.horizon;
        // The terminal value: V_T = l_T (derivatives filled by `linearize`).
        ws.vx.copy_from_slice(&self.terminal_lx);
        ws.vxx.copy_from(&self.terminal_lxx);
        let (mut dv1, mut dv2) = (0.0, 0.0);
        for t in (0..horizon).rev() {
            let (fx, fu, d) = (&self.fx[t], &self.fu[t], &self.derivs[t]);
            // Q_x = l_x + f_xᵀ V_x, Q_u = l_u + f_uᵀ V_x.
            t_mul_vec_into(fx, &ws.vx, &mut ws.qx);
            ws.qx.iter_mut().zip(&d.lx).for_each(|(a, b)| *a += b);
            t_mul_vec_into(fu, &ws.vx, &mut ws.qu);
            ws.qu.iter_mut().zip(&d.lu).for_each(|(a, b)| *a += b);
            // Q_xx = l_xx + f_xᵀ V_xx f_x, Q_uu = l_uu + f_uᵀ V_xx f_u, Q_ux = l_ux + f_uᵀ V_xx f_x.
            matmul_into(&ws.vxx, fx, &mut ws.vxx_fx);
            matmul_into(&ws.vxx, fu, &mut ws.vxx_fu);
            t_matmul_into(fx, &ws.vxx_fx, &mut ws.qxx);
            add_assign(&mut ws.qxx, &d.lxx);
            t_matmul_into(fu, &ws.vxx_fu, &mut ws.quu);
            add_assign(&mut ws.quu, &d.luu);
            ws.quu.symmetrize();
            t_matmul_into(fu, &ws.vxx_fx, &mut ws.qux);
            add_assign(&mut ws.qux, &d.lux);
            // Levenberg regularisation: K, k from (Q_uu + μI)⁻¹, with the box active set.
            let u_nom = &self.u[t * m..(t + 1) * m];
            let k = &mut self.offsets[t];
            if !box_qp_step(&ws.quu, &ws.qu, self.mu, u_nom, &self.low, &self.high, &mut ws.quu_reg, &mut ws.clamped, k)
            {
                return None;
            }
            let gain = &mut self.gains[t];
            for j in 0..n {
                (0..m).for_each(|i| ws.col[i] = if ws.clamped[i] { 0.0 } else { -ws.qux[(i, j)] });
                cholesky_solve_in_place(&ws.quu_reg, &mut ws.col);
                (0..m).for_each(|i| gain[(i, j)] = ws.col[i]);
            }
            dv1 += dot(k, &ws.qu);
            let mut quu_k = 0.0;
            for i in 0..m {
                for j in 0..m {
                    quu_k += k[i] * ws.quu[(i, j)] * k[j];
                }
            }
            dv2 += 0.5 * quu_k;
            // V_x = Q_x + Kᵀ Q_uu k + Kᵀ Q_u + Q_uxᵀ k.
            t_matmul_into(gain, &ws.quu, &mut ws.kt_quu);
            for i in 0..n {
                let mut s = ws.qx[i] + dot(ws.kt_quu.row(i), k);
                for j in 0..m {
                    s += gain[(j, i)] * ws.qu[j] + ws.qux[(j, i)] * k[j];
                }
                ws.tmp_n[i] = s;
            }
            ws.vx.copy_from_slice(&ws.tmp_n);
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
            ws.vxx.copy_from(&ws.tmp_nn);
            ws.vxx.symmetrize();
        }
        Some((dv1, dv2))
    }

    /// Rolls out `clamp(û_t + α k_t + K_t (x_t − x̂_t))` into the candidate buffers; returns its cost.
    fn forward_pass<D: DifferentiableDynamics>(&mut self, model: &mut D, alpha: f64) -> Result<f64> {
        let (n, m) = (self.n, self.m);
        self.x_new[..n].copy_from_slice(&self.x[..n]);
        let mut cost = 0.0;
        for t in 0..self.options.horizon {
            for i in 0..n {
                self.ws.dx[i] = self.x_new[t * n + i] - self.x[t * n + i];
            }
            for j in 0..m {
                let idx = t * m + j;
                let fb = dot(self.gains[t].row(j), &self.ws.dx);
                self.u_new[idx] = (self.u[idx] + alpha * self.offsets[t][j] + fb).clamp(self.low[j], self.high[j]);
            }
            let (cur, next) = self.x_new.split_at_mut((t + 1) * n);
            let tr = model.step(&cur[t * n..], &self.u_new[t * m..(t + 1) * m], &mut next[..n])?;
            cost -= tr.reward;
            if !cost.is_finite() {
                return Ok(f64::INFINITY);
            }
        }
        Ok(cost + model.terminal_cost(&self.x_new[self.options.horizon * n..]))
    }
}

/// iLQR as model-predictive control: the first call solves with `options.max_iterations`
/// (with `options.restarts` random restarts), later calls shift the previous plan and run `iterations_per_step` more iterations from
/// the current state, then execute the first control.
#[derive(Clone, Debug)]
pub struct IlqrMpc {
    solver: Ilqr,
    iterations_per_step: usize,
    started: bool,
    action: Vec<f64>,
    last: Option<IlqrSummary>,
}

impl IlqrMpc {
    /// MPC for `n` states and `m` controls.
    pub fn new(n: usize, m: usize, options: IlqrOptions, iterations_per_step: usize) -> Result<Self> {
        if iterations_per_step == 0 {
            return Err(CoreError::InvalidArgument("iLQR-MPC needs iterations_per_step ≥ 1".into()));
        }
        Ok(Self {
            solver: Ilqr::new(n, m, options)?,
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
            self.solver.solve_multistart(model, x)?
        });
        self.started = true;
        let m = self.action.len();
        self.action.copy_from_slice(&self.solver.controls()[..m]);
        Ok(&self.action)
    }

    /// Starts a new episode from a fresh (zero) plan.
    pub fn reset(&mut self) {
        self.started = false;
        self.solver.reset_plan();
    }

    /// The solver inside (plan, gains, cost).
    pub fn solver(&self) -> &Ilqr {
        &self.solver
    }

    /// What the last solve did.
    pub fn last_summary(&self) -> Option<IlqrSummary> {
        self.last
    }

    /// What the next [`act`](Self::act) continues from: the plan, `μ`, and whether the
    /// episode has started (a learner's resume snapshot holds it).
    pub fn plan_state(&self) -> IlqrPlanState {
        IlqrPlanState { controls: self.solver.controls().to_vec(), mu: self.solver.mu(), started: self.started }
    }

    /// Continues from a saved [`plan_state`](Self::plan_state); errors if the plan does not
    /// fit this solver.
    pub fn restore_plan_state(&mut self, state: &IlqrPlanState) -> Result<()> {
        self.solver.set_controls(&state.controls)?;
        self.solver.set_mu(state.mu);
        self.started = state.started;
        Ok(())
    }
}

/// The state of an [`IlqrMpc`] between two steps ([`IlqrMpc::plan_state`]).
#[derive(Clone, Debug, PartialEq)]
pub struct IlqrPlanState {
    /// The plan `u_0 … u_{T−1}` (`T × m`).
    pub controls: Vec<f64>,
    /// The regulariser `μ`.
    pub mu: f64,
    /// Whether the episode's first (multistart) solve has run.
    pub started: bool,
}

/// Solves `min_k ½ kᵀ(Q_uu + μI)k + kᵀQ_u` subject to `low ≤ û + k ≤ high` by an active
/// set: clamp the coordinates the free solution pushes past a bound, re-solve the rest
/// with them fixed, repeat until no new bound is hit. Leaves in `factor` the Cholesky
/// factor of the free block (identity on clamped coordinates) and in `clamped` the
/// active set; returns `false` if the free block is not positive definite.
#[allow(clippy::too_many_arguments)]
fn box_qp_step(
    quu: &Mat,
    qu: &[f64],
    mu: f64,
    u_nom: &[f64],
    low: &[f64],
    high: &[f64],
    factor: &mut Mat,
    clamped: &mut [bool],
    k: &mut [f64],
) -> bool {
    let m = qu.len();
    clamped.iter_mut().for_each(|c| *c = false);
    for _ in 0..=m {
        for i in 0..m {
            for j in 0..m {
                factor[(i, j)] = if clamped[i] || clamped[j] {
                    if i == j { 1.0 } else { 0.0 }
                } else {
                    quu[(i, j)] + if i == j { mu } else { 0.0 }
                };
            }
        }
        if !cholesky_in_place(factor) {
            return false;
        }
        // Clamped coordinates keep their step (to the bound); the free right-hand side
        // moves their coupling over: −(Q_u,F + Q_uu,FC k_C).
        for i in 0..m {
            if !clamped[i] {
                let mut s = -qu[i];
                for j in 0..m {
                    if clamped[j] {
                        s -= quu[(i, j)] * k[j];
                    }
                }
                k[i] = s;
            }
        }
        cholesky_solve_in_place(factor, k);
        let mut changed = false;
        for i in 0..m {
            if clamped[i] {
                continue;
            }
            let target = u_nom[i] + k[i];
            if target < low[i] {
                k[i] = low[i] - u_nom[i];
                clamped[i] = true;
                changed = true;
            } else if target > high[i] {
                k[i] = high[i] - u_nom[i];
                clamped[i] = true;
                changed = true;
            }
        }
        if !changed {
            return true;
        }
    }
    true
}

fn add_assign(a: &mut Mat, b: &Mat) {
    a.data_mut().iter_mut().zip(b.data()).for_each(|(x, y)| *x += y);
}

/// Rolls `u` out from `x[..n]`, filling `x`; returns the total cost.
fn rollout_nominal<D: DifferentiableDynamics>(
    model: &mut D,
    x: &mut [f64],
    u: &[f64],
    n: usize,
    m: usize,
) -> Result<f64> {
    let horizon = u.len() / m;
    let mut cost = 0.0;
    for t in 0..horizon {
        let (cur, next) = x.split_at_mut((t + 1) * n);
        cost -= model.step(&cur[t * n..], &u[t * m..(t + 1) * m], &mut next[..n])?.reward;
    }
    Ok(cost + model.terminal_cost(&x[horizon * n..]))
}
