//! Pendulum: swing up and balance an inverted pendulum with a bounded torque, as
//! Gymnasium 1.4.0's `PendulumEnv`.

use std::f64::consts::PI;

use deeprl_core::env::{check_parameter, check_state};
use deeprl_core::render::RgbFrame;
use deeprl_core::seeding::DeepRng;
use deeprl_core::snapshot::{SnapshotReader, SnapshotWriter};
use deeprl_core::space::BoxSpace;
use deeprl_core::{Action, Env, EnvSpec, Result, Space, StepOutcome};

use super::{
    BLACK, canvas, check_obs_len, default_rng, invalid_action, load_physics, maybe_reseed, needs_reset, place,
    save_physics, uniform,
};

/// The pendulum: state `[θ, θ̇]` with `θ = 0` upright, observation `[cos θ, sin θ, θ̇]`,
/// action a torque in `[-2, 2]` (clipped inside `step`, as Gymnasium does), reward
/// `-(θ̂² + 0.1 θ̇² + 0.001 u²)` with `θ̂` the angle normalised into `[-π, π)`; it never
/// terminates (the registry's 200-step limit truncates it).
#[derive(Clone, Debug)]
pub struct Pendulum {
    spec: EnvSpec,
    observation_space: Space,
    action_space: Space,
    gravity: f64,
    mass: f64,
    length: f64,
    state: [f64; 2],
    last_u: Option<f64>,
    ready: bool,
    rng: DeepRng,
}

impl Default for Pendulum {
    fn default() -> Self {
        Self::new()
    }
}

impl Pendulum {
    /// Bound on |θ̇|.
    pub const MAX_SPEED: f64 = 8.0;
    /// Bound on |u|.
    pub const MAX_TORQUE: f64 = 2.0;
    /// Seconds per step.
    pub const DT: f64 = 0.05;
    /// Gymnasium's default gravity (`g=10.0`).
    pub const DEFAULT_GRAVITY: f64 = 10.0;
    /// Mass (kg).
    pub const MASS: f64 = 1.0;
    /// Length (m).
    pub const LENGTH: f64 = 1.0;

    /// `Pendulum-v1` with `g = 10`: 200-step limit, no reward threshold.
    pub fn new() -> Self {
        let high = [1.0, 1.0, Self::MAX_SPEED as f32];
        Self {
            spec: EnvSpec { id: "Pendulum-v1".into(), max_episode_steps: Some(200), reward_threshold: None },
            observation_space: Space::Box(BoxSpace::new(high.iter().map(|h| -h).collect(), high.to_vec())),
            action_space: Space::Box(BoxSpace::uniform(-Self::MAX_TORQUE as f32, Self::MAX_TORQUE as f32, &[1])),
            gravity: Self::DEFAULT_GRAVITY,
            mass: Self::MASS,
            length: Self::LENGTH,
            state: [0.0; 2],
            last_u: None,
            ready: false,
            rng: default_rng(),
        }
    }

    /// Gymnasium's `g` option: the gravitational acceleration.
    pub fn with_gravity(mut self, g: f64) -> Self {
        self.gravity = g;
        self
    }

    /// This pendulum's gravitational acceleration.
    pub fn gravity(&self) -> f64 {
        self.gravity
    }

    /// One step of the default pendulum (`g = 10`) from `[θ, θ̇]` under torque `u`
    /// (clipped to ±2): semi-implicit Euler with the velocity clipped to ±8.
    #[inline]
    pub fn dynamics(state: [f64; 2], u: f64) -> [f64; 2] {
        Self::dynamics_with_gravity(Self::DEFAULT_GRAVITY, state, u)
    }

    /// [`dynamics`](Self::dynamics) with gravity `g`.
    #[inline]
    pub fn dynamics_with_gravity(g: f64, state: [f64; 2], u: f64) -> [f64; 2] {
        Self::dynamics_with(g, Self::MASS, Self::LENGTH, state, u)
    }

    /// [`dynamics`](Self::dynamics) with gravity `g`, mass `m` and length `l` (domain
    /// randomisation).
    #[inline]
    pub fn dynamics_with(g: f64, m: f64, l: f64, state: [f64; 2], u: f64) -> [f64; 2] {
        let [th, thdot] = state;
        let u = u.clamp(-Self::MAX_TORQUE, Self::MAX_TORQUE);
        let dt = Self::DT;
        let newthdot = thdot + (3.0 * g / (2.0 * l) * th.sin() + 3.0 / (m * (l * l)) * u) * dt;
        let newthdot = newthdot.clamp(-Self::MAX_SPEED, Self::MAX_SPEED);
        [th + newthdot * dt, newthdot]
    }

    /// The cost (negative reward) of applying torque `u` (clipped to ±2) in `[θ, θ̇]`:
    /// `θ̂² + 0.1 θ̇² + 0.001 u²`, with `θ̂` the angle normalised into `[-π, π)`.
    #[inline]
    pub fn cost(state: [f64; 2], u: f64) -> f64 {
        let u = u.clamp(-Self::MAX_TORQUE, Self::MAX_TORQUE);
        let th = angle_normalize(state[0]);
        th * th + 0.1 * (state[1] * state[1]) + 0.001 * (u * u)
    }

    /// `step` with the torque given in f64 (as Gymnasium receives a float64 array), for
    /// planners and for replaying recordings whose actions are not float32 values; `u` is
    /// clipped to ±2 and must be finite.
    #[inline]
    pub fn step_torque(&mut self, u: f64, obs: &mut [f32]) -> Result<StepOutcome> {
        if !u.is_finite() {
            return Err(invalid_action(&self.spec.id, &self.action_space, &Action::Continuous(vec![u as f32])));
        }
        check_obs_len(&self.spec.id, obs, 3)?;
        if !self.ready {
            return Err(needs_reset(&self.spec.id));
        }
        let u = u.clamp(-Self::MAX_TORQUE, Self::MAX_TORQUE);
        let cost = Self::cost(self.state, u);
        self.state = Self::dynamics_with(self.gravity, self.mass, self.length, self.state, u);
        self.last_u = Some(u);
        self.write_obs(obs);
        Ok(StepOutcome { reward: -cost, terminated: false, truncated: false })
    }

    #[inline]
    fn write_obs(&self, obs: &mut [f32]) {
        let (s, c) = self.state[0].sin_cos();
        obs[0] = c as f32;
        obs[1] = s as f32;
        obs[2] = self.state[1] as f32;
    }
}

/// `((x + π) mod 2π) - π` with a floored modulo, as NumPy's `%`.
#[inline]
pub(crate) fn angle_normalize(x: f64) -> f64 {
    let shifted = x + PI;
    // Within one period the modulo is the identity (exactly), so skip the slow fmod.
    if (0.0..2.0 * PI).contains(&shifted) { shifted - PI } else { shifted.rem_euclid(2.0 * PI) - PI }
}

impl Env for Pendulum {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn observation_space(&self) -> &Space {
        &self.observation_space
    }

    fn action_space(&self) -> &Space {
        &self.action_space
    }

    fn reset_into(&mut self, seed: Option<u64>, obs: &mut [f32]) -> Result<()> {
        check_obs_len(&self.spec.id, obs, 3)?;
        maybe_reseed(&mut self.rng, seed);
        let theta = uniform(&mut self.rng, -PI, PI);
        let theta_dot = uniform(&mut self.rng, -1.0, 1.0);
        self.state = [theta, theta_dot];
        self.last_u = None;
        self.ready = true;
        self.write_obs(obs);
        Ok(())
    }

    #[inline]
    fn step_into(&mut self, action: &Action, obs: &mut [f32]) -> Result<StepOutcome> {
        match action {
            Action::Continuous(v) if v.len() == 1 && v[0].is_finite() => self.step_torque(f64::from(v[0]), obs),
            _ => Err(invalid_action(&self.spec.id, &self.action_space, action)),
        }
    }

    fn step_f64_into(&mut self, action: &[f64], obs: &mut [f32]) -> Result<StepOutcome> {
        match action {
            [u] if u.is_finite() => self.step_torque(*u, obs),
            _ => {
                let rounded = Action::Continuous(action.iter().map(|v| *v as f32).collect());
                Err(invalid_action(&self.spec.id, &self.action_space, &rounded))
            }
        }
    }

    fn render(&self) -> Option<RgbFrame> {
        const DIM: usize = 500;
        let scale = DIM as f64 / (2.2 * 2.0);
        let offset = (DIM / 2) as f64;
        let rod_length = scale;
        let rod_width = 0.2 * scale;
        let red = [204, 77, 77];
        let angle = self.state[0] + PI / 2.0;
        let mut frame = canvas(DIM, DIM);
        let (l, r, t, b) = (0.0, rod_length, rod_width / 2.0, -rod_width / 2.0);
        frame.fill_polygon(&place(&[(l, b), (l, t), (r, t), (r, b)], angle, (offset, offset)), red);
        let radius = (rod_width / 2.0).trunc();
        frame.fill_circle(offset, offset, radius, red);
        let end = super::rotate((rod_length, 0.0), angle);
        frame.fill_circle((end.0 + offset).trunc(), (end.1 + offset).trunc(), radius, red);
        if let Some(u) = self.last_u {
            draw_torque_arrow(&mut frame, (offset, offset), scale * u.abs() / 4.0, u > 0.0);
        }
        frame.fill_circle(offset, offset, (0.05 * scale).trunc(), BLACK);
        frame.flip_vertical();
        Some(frame)
    }

    fn state(&self) -> Option<Vec<f64>> {
        Some(self.state.to_vec())
    }

    fn set_state(&mut self, state: &[f64], obs: &mut [f32]) -> Result<()> {
        check_state(&self.spec.id, state, 2)?;
        check_obs_len(&self.spec.id, obs, 3)?;
        self.state.copy_from_slice(state);
        self.last_u = None;
        self.ready = true;
        self.write_obs(obs);
        Ok(())
    }

    fn save_snapshot(&self, out: &mut SnapshotWriter) -> Result<()> {
        save_physics(out, &self.spec.id, &self.state, self.ready, &self.rng);
        out.opt_u64(self.last_u.map(f64::to_bits));
        Ok(())
    }

    fn load_snapshot(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        load_physics(input, &self.spec.id, &mut self.state, &mut self.ready, &mut self.rng)?;
        self.last_u = input.opt_u64()?.map(f64::from_bits);
        Ok(())
    }

    fn parameters(&self) -> Vec<(&'static str, f64)> {
        vec![("g", self.gravity), ("m", self.mass), ("l", self.length)]
    }

    fn set_parameter(&mut self, name: &str, value: f64) -> Result<()> {
        check_parameter(&self.spec.id, &self.parameters(), name, value)?;
        match name {
            "g" => self.gravity = value,
            "m" => self.mass = value,
            _ => self.length = value,
        }
        Ok(())
    }

    fn boxed_clone(&self) -> Option<Box<dyn Env>> {
        Some(Box::new(self.clone()))
    }
}

/// Draws a three-quarter circular arrow around `centre` (Gymnasium blits a picture of one,
/// sized by |u|), pointing counter-clockwise for a positive torque.
fn draw_torque_arrow(frame: &mut RgbFrame, centre: (f64, f64), radius: f64, counter_clockwise: bool) {
    if radius < 2.0 {
        return;
    }
    let colour = [60, 60, 60];
    let sweep = 1.5 * PI;
    let start = PI / 4.0;
    let dir = if counter_clockwise { 1.0 } else { -1.0 };
    let point = |a: f64| (centre.0 + radius * a.cos(), centre.1 + radius * a.sin());
    let arc: Vec<(f64, f64)> = (0..=32).map(|i| point(start + dir * sweep * f64::from(i) / 32.0)).collect();
    let width = (radius / 6.0).max(2.0);
    frame.draw_polyline(&arc, width, colour);
    let tip_angle = start + dir * sweep;
    let tip = point(tip_angle);
    // The arrowhead points along the tangent of the arc at its end.
    let tangent = (-tip_angle.sin() * dir, tip_angle.cos() * dir);
    let normal = (tip_angle.cos(), tip_angle.sin());
    let (head, half) = (width * 2.5, width * 1.5);
    frame.fill_polygon(
        &[
            (tip.0 + tangent.0 * head, tip.1 + tangent.1 * head),
            (tip.0 + normal.0 * half, tip.1 + normal.1 * half),
            (tip.0 - normal.0 * half, tip.1 - normal.1 * half),
        ],
        colour,
    );
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn angle_normalize_matches_floored_modulo() {
        assert!((angle_normalize(3.0 * PI / 2.0) + PI / 2.0).abs() < 1e-12);
        assert!((angle_normalize(-3.0 * PI / 2.0) - PI / 2.0).abs() < 1e-12);
        assert!((angle_normalize(0.3) - 0.3).abs() < 1e-15);
    }

    #[test]
    fn dynamics_hand_computed() {
        // θ̇' = θ̇ + (15 sin θ + 3 u) dt, θ' = θ + θ̇' dt, with u clipped to 2.
        let [th, thdot] = Pendulum::dynamics([0.5, 0.1], 3.0);
        let expected_thdot = 0.1 + (15.0 * 0.5f64.sin() + 6.0) * 0.05;
        assert!((thdot - expected_thdot).abs() < 1e-14);
        assert!((th - (0.5 + expected_thdot * 0.05)).abs() < 1e-14);
        assert!((Pendulum::cost([0.5, 0.1], -3.0) - (0.25 + 0.001 + 0.004)).abs() < 1e-14);
    }
}
