//! Analytic models for planning: Gymnasium's Pendulum-v1 (with exact Jacobians), a
//! continuous-force cart-pole whose pole starts hanging down (swing-up, no termination), and
//! the linear system with quadratic cost that LQR solves exactly.

use deeprl_core::{BoxSpace, CoreError, Env, Result, Space};

use super::dynamics::{CostDerivatives, DifferentiableDynamics, DynamicsModel, Transition};
use super::linalg::{Mat, dot};
use super::lqr::{LqrProblem, LqrStage};

/// Wraps an angle into `[−π, π)`, as Gymnasium's `angle_normalize`.
pub fn angle_normalize(x: f64) -> f64 {
    (x + std::f64::consts::PI).rem_euclid(std::f64::consts::TAU) - std::f64::consts::PI
}

fn check_lengths(what: &str, state: &[f64], n: usize, action: &[f64], m: usize) -> Result<()> {
    if state.len() != n || action.len() != m {
        return Err(CoreError::Shape(format!(
            "{what}: expected a state of {n} and an action of {m} values, got {} and {}",
            state.len(),
            action.len()
        )));
    }
    Ok(())
}

/// Pendulum-v1's dynamics and reward as in Gymnasium 1.x: state `[θ, θ̇]` with `θ = 0`
/// upright, torque clipped to `±max_torque`, speed clipped to `±max_speed`, semi-implicit
/// Euler with step `dt`; cost `angle_normalize(θ)² + 0.1 θ̇² + 0.001 u²`.
#[derive(Clone, Debug)]
pub struct PendulumModel {
    /// Time step (0.05).
    pub dt: f64,
    /// Gravity (10).
    pub g: f64,
    /// Mass (1).
    pub m: f64,
    /// Length (1).
    pub l: f64,
    /// Speed limit (8).
    pub max_speed: f64,
    /// Torque limit (2).
    pub max_torque: f64,
    space: Space,
}

impl Default for PendulumModel {
    fn default() -> Self {
        Self::new()
    }
}

impl PendulumModel {
    /// The model with Gymnasium's constants.
    pub fn new() -> Self {
        Self {
            dt: 0.05,
            g: 10.0,
            m: 1.0,
            l: 1.0,
            max_speed: 8.0,
            max_torque: 2.0,
            space: Space::Box(BoxSpace::uniform(-2.0, 2.0, &[1])),
        }
    }

    /// `(θ̇ before the speed clip, the clipped torque)`.
    fn raw_speed(&self, x: &[f64], u: f64) -> (f64, f64) {
        let uc = u.clamp(-self.max_torque, self.max_torque);
        let acc = 3.0 * self.g / (2.0 * self.l) * x[0].sin() + 3.0 / (self.m * self.l * self.l) * uc;
        (x[1] + acc * self.dt, uc)
    }
}

impl DynamicsModel for PendulumModel {
    fn state_dim(&self) -> usize {
        2
    }

    fn action_space(&self) -> &Space {
        &self.space
    }

    fn step(&mut self, state: &[f64], action: &[f64], next_state: &mut [f64]) -> Result<Transition> {
        check_lengths("PendulumModel", state, 2, action, 1)?;
        let (raw, uc) = self.raw_speed(state, action[0]);
        let th = angle_normalize(state[0]);
        let cost = th * th + 0.1 * state[1] * state[1] + 0.001 * uc * uc;
        let speed = raw.clamp(-self.max_speed, self.max_speed);
        next_state[0] = state[0] + speed * self.dt;
        next_state[1] = speed;
        Ok(Transition { reward: -cost, done: false })
    }
}

impl DifferentiableDynamics for PendulumModel {
    fn dynamics_jacobians(&mut self, x: &[f64], u: &[f64], fx: &mut Mat, fu: &mut Mat) -> Result<()> {
        check_lengths("PendulumModel", x, 2, u, 1)?;
        let (raw, _) = self.raw_speed(x, u[0]);
        let speed_free = raw.abs() < self.max_speed;
        let torque_free = u[0].abs() <= self.max_torque;
        // Rows: ∂θ̇'/∂(θ, θ̇, u), zero where a clip is active.
        let (ds_dth, ds_dthd, ds_du) = if speed_free {
            let du = if torque_free { 3.0 / (self.m * self.l * self.l) * self.dt } else { 0.0 };
            (3.0 * self.g / (2.0 * self.l) * x[0].cos() * self.dt, 1.0, du)
        } else {
            (0.0, 0.0, 0.0)
        };
        fx[(1, 0)] = ds_dth;
        fx[(1, 1)] = ds_dthd;
        fx[(0, 0)] = 1.0 + self.dt * ds_dth;
        fx[(0, 1)] = self.dt * ds_dthd;
        fu[(1, 0)] = ds_du;
        fu[(0, 0)] = self.dt * ds_du;
        Ok(())
    }

    fn cost_derivatives(&mut self, x: &[f64], u: &[f64], d: &mut CostDerivatives) -> Result<()> {
        check_lengths("PendulumModel", x, 2, u, 1)?;
        let torque_free = u[0].abs() <= self.max_torque;
        d.lx[0] = 2.0 * angle_normalize(x[0]);
        d.lx[1] = 0.2 * x[1];
        d.lxx.fill_zero();
        d.lxx[(0, 0)] = 2.0;
        d.lxx[(1, 1)] = 0.2;
        d.lu[0] = if torque_free { 0.002 * u[0] } else { 0.0 };
        d.luu[(0, 0)] = if torque_free { 0.002 } else { 0.0 };
        d.lux.fill_zero();
        Ok(())
    }
}

/// A cart-pole with a continuous force and no termination, for swing-up: Gymnasium's
/// CartPole equations of motion (explicit Euler, `dt = 0.02`, pole half-length 0.5, pole
/// mass 0.1, cart mass 1), state `[x, ẋ, θ, θ̇]` with `θ = 0` upright and `θ = π` hanging
/// down, force clipped to `±max_force`. Cost `angle_normalize(θ)² + 0.1 θ̇² + 0.1 x² +
/// 0.01 ẋ² + 0.001 F²`.
#[derive(Clone, Debug)]
pub struct CartPoleSwingUp {
    /// Gravity (9.8).
    pub gravity: f64,
    /// Cart mass (1.0).
    pub mass_cart: f64,
    /// Pole mass (0.1).
    pub mass_pole: f64,
    /// Half the pole length (0.5).
    pub half_length: f64,
    /// Time step (0.02).
    pub dt: f64,
    /// Force limit in newtons (10).
    pub max_force: f64,
    space: Space,
}

impl Default for CartPoleSwingUp {
    fn default() -> Self {
        Self::new()
    }
}

impl CartPoleSwingUp {
    /// The model with CartPole-v1's physical constants and a ±10 N force.
    pub fn new() -> Self {
        Self {
            gravity: 9.8,
            mass_cart: 1.0,
            mass_pole: 0.1,
            half_length: 0.5,
            dt: 0.02,
            max_force: 10.0,
            space: Space::Box(BoxSpace::uniform(-10.0, 10.0, &[1])),
        }
    }

    /// The state with the pole hanging straight down, at rest, cart at the origin.
    pub fn hanging_down() -> [f64; 4] {
        [0.0, 0.0, std::f64::consts::PI, 0.0]
    }
}

impl DynamicsModel for CartPoleSwingUp {
    fn state_dim(&self) -> usize {
        4
    }

    fn action_space(&self) -> &Space {
        &self.space
    }

    fn step(&mut self, state: &[f64], action: &[f64], next_state: &mut [f64]) -> Result<Transition> {
        check_lengths("CartPoleSwingUp", state, 4, action, 1)?;
        let [x, x_dot, theta, theta_dot] = [state[0], state[1], state[2], state[3]];
        let force = action[0].clamp(-self.max_force, self.max_force);
        let total_mass = self.mass_cart + self.mass_pole;
        let pole_mass_length = self.mass_pole * self.half_length;
        let (sin, cos) = theta.sin_cos();
        let temp = (force + pole_mass_length * theta_dot * theta_dot * sin) / total_mass;
        let theta_acc = (self.gravity * sin - cos * temp)
            / (self.half_length * (4.0 / 3.0 - self.mass_pole * cos * cos / total_mass));
        let x_acc = temp - pole_mass_length * theta_acc * cos / total_mass;
        let th = angle_normalize(theta);
        let cost = th * th + 0.1 * theta_dot * theta_dot + 0.1 * x * x + 0.01 * x_dot * x_dot + 0.001 * force * force;
        next_state[0] = x + self.dt * x_dot;
        next_state[1] = x_dot + self.dt * x_acc;
        next_state[2] = theta + self.dt * theta_dot;
        next_state[3] = theta_dot + self.dt * theta_acc;
        Ok(Transition { reward: -cost, done: false })
    }
}

/// The deterministic linear system `x' = A x + B u` with cost `½ xᵀQx + ½ uᵀRu` (reward
/// `−cost`), as `LinearGaussian-v0` without its noise; exact derivatives, unbounded controls.
#[derive(Clone, Debug)]
pub struct LinearQuadraticModel {
    a: Mat,
    b: Mat,
    q: Mat,
    r: Mat,
    space: Space,
    ax: Vec<f64>,
}

impl LinearQuadraticModel {
    /// The model of `A` (`n × n`), `B` (`n × m`), `Q` (`n × n`) and `R` (`m × m`); errors on
    /// other shapes or non-finite entries.
    pub fn new(a: Mat, b: Mat, q: Mat, r: Mat) -> Result<Self> {
        let (n, m) = (a.rows(), b.cols());
        for (name, mat, rows, cols) in [("A", &a, n, n), ("B", &b, n, m), ("Q", &q, n, n), ("R", &r, m, m)] {
            if (mat.rows(), mat.cols()) != (rows, cols) || rows == 0 || cols == 0 {
                return Err(CoreError::Shape(format!(
                    "LinearQuadraticModel: {name} is {}x{}, expected {rows}x{cols} (n, m ≥ 1)",
                    mat.rows(),
                    mat.cols()
                )));
            }
            if mat.data().iter().any(|v| !v.is_finite()) {
                return Err(CoreError::InvalidArgument(format!("LinearQuadraticModel: {name} has a non-finite entry")));
            }
        }
        let space = Space::Box(BoxSpace::uniform(f32::NEG_INFINITY, f32::INFINITY, &[m]));
        Ok(Self { ax: vec![0.0; n], a, b, q, r, space })
    }

    /// Reads `A`, `B`, `Q` and `R` off a deterministic environment whose state `x` (from
    /// [`Env::state`]) evolves as `x' = A x + B u` with reward `−(½ xᵀQx + ½ uᵀRu)` at the state
    /// before the step (`LinearGaussian-v0` with `noise_std = 0`): one step from each unit
    /// state and control gives the columns of `A` and `B` and the diagonals of `Q` and `R`,
    /// one from each pair of them the off-diagonals. Steps from a few further states and
    /// controls then check the model predicts the environment; an error says where it does
    /// not (process noise, nonlinear dynamics, cross or linear cost terms).
    pub fn identify(env: &mut dyn Env) -> Result<Self> {
        let id = env.spec().id.clone();
        let m = match env.action_space() {
            Space::Box(b) => b.dim(),
            other => {
                return Err(CoreError::Unsupported {
                    env: id,
                    what: format!("a linear model of a {other} action space"),
                });
            }
        };
        let mut obs = vec![0.0; env.observation_space().flat_dim()];
        if env.state().is_none() {
            env.reset_into(Some(0), &mut obs)?;
        }
        let n = env
            .state()
            .ok_or_else(|| CoreError::Unsupported {
                env: id.clone(),
                what: "reading the state (state()), needed to identify a linear model".into(),
            })?
            .len();
        if n == 0 || m == 0 {
            return Err(CoreError::Unsupported {
                env: id,
                what: "a linear model with an empty state or action".into(),
            });
        }
        let mut probe = |x: &[f64], u: &[f64]| -> Result<(Vec<f64>, f64)> {
            env.set_state(x, &mut obs)?;
            let outcome = env.step_f64_into(u, &mut obs)?;
            let next = env.state().ok_or_else(|| CoreError::Unsupported {
                env: id.clone(),
                what: "reading the state after a step".into(),
            })?;
            Ok((next, -outcome.reward))
        };
        let unit = |len: usize, i: usize| -> Vec<f64> { (0..len).map(|k| if k == i { 1.0 } else { 0.0 }).collect() };
        let (zero_x, zero_u) = (vec![0.0; n], vec![0.0; m]);
        let (mut a, mut b, mut q, mut r) = (Mat::zeros(n, n), Mat::zeros(n, m), Mat::zeros(n, n), Mat::zeros(m, m));
        for i in 0..n {
            let (next, cost) = probe(&unit(n, i), &zero_u)?;
            (0..n).for_each(|row| a[(row, i)] = next[row]);
            q[(i, i)] = 2.0 * cost;
        }
        for j in 0..m {
            let (next, cost) = probe(&zero_x, &unit(m, j))?;
            (0..n).for_each(|row| b[(row, j)] = next[row]);
            r[(j, j)] = 2.0 * cost;
        }
        // ½ (e_i + e_j)ᵀ Q (e_i + e_j) = ½ Q_ii + ½ Q_jj + Q_ij for a symmetric Q.
        for i in 0..n {
            for k in i + 1..n {
                let x: Vec<f64> = (0..n).map(|c| if c == i || c == k { 1.0 } else { 0.0 }).collect();
                let q_ik = probe(&x, &zero_u)?.1 - 0.5 * (q[(i, i)] + q[(k, k)]);
                (q[(i, k)], q[(k, i)]) = (q_ik, q_ik);
            }
        }
        for j in 0..m {
            for k in j + 1..m {
                let u: Vec<f64> = (0..m).map(|c| if c == j || c == k { 1.0 } else { 0.0 }).collect();
                let r_jk = probe(&zero_x, &u)?.1 - 0.5 * (r[(j, j)] + r[(k, k)]);
                (r[(j, k)], r[(k, j)]) = (r_jk, r_jk);
            }
        }
        let mut model = Self::new(a, b, q, r)?;
        // Check points with f32-exact entries (the action reaches the env as f32), so only
        // f64 rounding separates a true linear-quadratic env from its model.
        let checks: [(&[f64], &[f64]); 3] =
            [(&[0.75, -1.5, 0.25], &[-0.5, 1.25]), (&[-2.0, 0.5], &[2.0]), (&[0.0], &[0.0])];
        for (xs, us) in checks {
            let x: Vec<f64> = (0..n).map(|i| xs[i % xs.len()] * (1.0 + 0.125 * i as f64)).collect();
            let u: Vec<f64> = (0..m).map(|j| us[j % us.len()] * (1.0 + 0.25 * j as f64)).collect();
            let (env_next, env_cost) = probe(&x, &u)?;
            let mut next = vec![0.0; n];
            let cost = -model.step(&x, &u, &mut next)?.reward;
            let scale = 1.0 + x.iter().chain(&u).map(|v| v.abs()).fold(0.0, f64::max);
            let state_err = env_next.iter().zip(&next).map(|(e, p)| (e - p).abs()).fold(0.0, f64::max);
            let cost_err = (env_cost - cost).abs();
            if !(state_err <= 1e-9 * scale && cost_err <= 1e-9 * scale * scale) {
                return Err(CoreError::InvalidArgument(format!(
                    "{id} is not x' = A x + B u with cost ½ xᵀQx + ½ uᵀRu: from x = {x:?}, u = {u:?} the \
                     identified model is off by {state_err:.3e} in the next state and {cost_err:.3e} in the cost \
                     (process noise, nonlinear dynamics, or cross/linear cost terms?)"
                )));
            }
        }
        Ok(model)
    }

    /// `A`.
    pub fn a(&self) -> &Mat {
        &self.a
    }

    /// `B`.
    pub fn b(&self) -> &Mat {
        &self.b
    }

    /// `Q`.
    pub fn q(&self) -> &Mat {
        &self.q
    }

    /// `R`.
    pub fn r(&self) -> &Mat {
        &self.r
    }

    /// The same problem over `horizon` steps for [`LqrProblem`]: `F = [A B]`, `C = diag(Q, R)`,
    /// with process noise of covariance `noise_cov` when given (it changes only the expected cost).
    pub fn lqr_problem(&self, horizon: usize, noise_cov: Option<Mat>) -> Result<LqrProblem> {
        let (n, m) = (self.a.rows(), self.b.cols());
        let mut f_mat = Mat::zeros(n, n + m);
        f_mat.set_block(0, 0, &self.a);
        f_mat.set_block(0, n, &self.b);
        let mut c_mat = Mat::zeros(n + m, n + m);
        c_mat.set_block(0, 0, &self.q);
        c_mat.set_block(n, n, &self.r);
        let stage = LqrStage { f_mat, f_vec: vec![0.0; n], c_mat, c_vec: vec![0.0; n + m], noise_cov };
        LqrProblem::time_invariant(n, m, stage, horizon)
    }
}

impl DynamicsModel for LinearQuadraticModel {
    fn state_dim(&self) -> usize {
        self.a.rows()
    }

    fn action_space(&self) -> &Space {
        &self.space
    }

    fn step(&mut self, state: &[f64], action: &[f64], next_state: &mut [f64]) -> Result<Transition> {
        let (n, m) = (self.a.rows(), self.b.cols());
        check_lengths("LinearQuadraticModel", state, n, action, m)?;
        let cost = 0.5 * dot(state, &self.q.mul_vec(state)) + 0.5 * dot(action, &self.r.mul_vec(action));
        super::linalg::mul_vec_into(&self.a, state, &mut self.ax);
        for (i, next) in next_state.iter_mut().enumerate() {
            *next = self.ax[i] + dot(self.b.row(i), action);
        }
        Ok(Transition { reward: -cost, done: false })
    }
}

impl DifferentiableDynamics for LinearQuadraticModel {
    fn dynamics_jacobians(&mut self, x: &[f64], u: &[f64], fx: &mut Mat, fu: &mut Mat) -> Result<()> {
        check_lengths("LinearQuadraticModel", x, self.a.rows(), u, self.b.cols())?;
        fx.copy_from(&self.a);
        fu.copy_from(&self.b);
        Ok(())
    }

    fn cost_derivatives(&mut self, x: &[f64], u: &[f64], d: &mut CostDerivatives) -> Result<()> {
        check_lengths("LinearQuadraticModel", x, self.a.rows(), u, self.b.cols())?;
        // The symmetric part is what the quadratic form sees.
        let (qs, rs) = (self.q.add(&self.q.transpose()).scale(0.5), self.r.add(&self.r.transpose()).scale(0.5));
        d.lx.copy_from_slice(&qs.mul_vec(x));
        d.lu.copy_from_slice(&rs.mul_vec(u));
        d.lxx.copy_from(&qs);
        d.luu.copy_from(&rs);
        d.lux.fill_zero();
        Ok(())
    }
}
