//! Analytic models for planning: Gymnasium's Pendulum-v1 (with exact Jacobians) and a
//! continuous-force cart-pole whose pole starts hanging down (swing-up, no termination).

use deeprl_core::{BoxSpace, CoreError, Result, Space};

use super::dynamics::{CostDerivatives, DifferentiableDynamics, DynamicsModel, Transition};
use super::linalg::Mat;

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
