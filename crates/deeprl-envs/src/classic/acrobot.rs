//! Acrobot: swing a two-link pendulum, actuated at the elbow, above a line (Sutton 1996),
//! as Gymnasium 1.4.0's `AcrobotEnv` (`book_or_nips = "book"`, no torque noise, one RK4
//! step of 0.2 s per action).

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

/// The acrobot: state `[θ1, θ2, θ̇1, θ̇2]`, observation
/// `[cos θ1, sin θ1, cos θ2, sin θ2, θ̇1, θ̇2]`, actions `0, 1, 2` applying torque
/// `-1, 0, +1` at the elbow, reward `-1` per step and `0` on reaching the goal
/// (`-cos θ1 - cos(θ1 + θ2) > 1`), which terminates the episode.
#[derive(Clone, Debug)]
pub struct Acrobot {
    spec: EnvSpec,
    observation_space: Space,
    action_space: Space,
    link_masses: [f64; 2],
    state: [f64; 4],
    ready: bool,
    rng: DeepRng,
}

impl Default for Acrobot {
    fn default() -> Self {
        Self::new()
    }
}

impl Acrobot {
    /// Seconds per action (one RK4 step).
    pub const DT: f64 = 0.2;
    /// Length of link 1 (m).
    pub const LINK_LENGTH_1: f64 = 1.0;
    /// Length of link 2 (m).
    pub const LINK_LENGTH_2: f64 = 1.0;
    /// Mass of link 1 (kg).
    pub const LINK_MASS_1: f64 = 1.0;
    /// Mass of link 2 (kg).
    pub const LINK_MASS_2: f64 = 1.0;
    /// Position of link 1's centre of mass (m).
    pub const LINK_COM_POS_1: f64 = 0.5;
    /// Position of link 2's centre of mass (m).
    pub const LINK_COM_POS_2: f64 = 0.5;
    /// Moment of inertia of both links.
    pub const LINK_MOI: f64 = 1.0;
    /// Bound on |θ̇1| (4π).
    pub const MAX_VEL_1: f64 = 4.0 * PI;
    /// Bound on |θ̇2| (9π).
    pub const MAX_VEL_2: f64 = 9.0 * PI;
    /// Torque of each action.
    pub const AVAIL_TORQUE: [f64; 3] = [-1.0, 0.0, 1.0];
    /// Gravity (m/s²).
    pub const GRAVITY: f64 = 9.8;

    /// `Acrobot-v1`: 500-step limit, reward threshold -100.
    pub fn new() -> Self {
        let high = [1.0, 1.0, 1.0, 1.0, Self::MAX_VEL_1 as f32, Self::MAX_VEL_2 as f32];
        Self {
            spec: EnvSpec { id: "Acrobot-v1".into(), max_episode_steps: Some(500), reward_threshold: Some(-100.0) },
            observation_space: Space::Box(BoxSpace::new(high.iter().map(|h| -h).collect(), high.to_vec())),
            action_space: Space::Discrete(3),
            link_masses: [Self::LINK_MASS_1, Self::LINK_MASS_2],
            state: [0.0; 4],
            ready: false,
            rng: default_rng(),
        }
    }

    /// Time derivative of `[θ1, θ2, θ̇1, θ̇2]` under elbow torque `torque` (the "book"
    /// equations of motion, consistent with Sutton & Barto and the Java implementation).
    #[inline]
    pub fn derivatives(s: [f64; 4], torque: f64) -> [f64; 4] {
        Self::derivatives_with([Self::LINK_MASS_1, Self::LINK_MASS_2], s, torque)
    }

    /// [`derivatives`](Self::derivatives) with link masses `[m1, m2]` (domain randomisation).
    #[inline]
    pub fn derivatives_with([m1, m2]: [f64; 2], s: [f64; 4], torque: f64) -> [f64; 4] {
        let (l1, lc1, lc2) = (Self::LINK_LENGTH_1, Self::LINK_COM_POS_1, Self::LINK_COM_POS_2);
        let (i1, i2) = (Self::LINK_MOI, Self::LINK_MOI);
        let g = Self::GRAVITY;
        let [theta1, theta2, dtheta1, dtheta2] = s;
        let (sin2, cos2) = theta2.sin_cos();
        let d1 = m1 * (lc1 * lc1) + m2 * (l1 * l1 + lc2 * lc2 + 2.0 * l1 * lc2 * cos2) + i1 + i2;
        let d2 = m2 * (lc2 * lc2 + l1 * lc2 * cos2) + i2;
        let phi2 = m2 * lc2 * g * (theta1 + theta2 - PI / 2.0).cos();
        let phi1 = -m2 * l1 * lc2 * (dtheta2 * dtheta2) * sin2 - 2.0 * m2 * l1 * lc2 * dtheta2 * dtheta1 * sin2
            + (m1 * lc1 + m2 * l1) * g * (theta1 - PI / 2.0).cos()
            + phi2;
        let ddtheta2 = (torque + d2 / d1 * phi1 - m2 * l1 * lc2 * (dtheta1 * dtheta1) * sin2 - phi2)
            / (m2 * (lc2 * lc2) + i2 - (d2 * d2) / d1);
        let ddtheta1 = -(d2 * ddtheta2 + phi1) / d1;
        [dtheta1, dtheta2, ddtheta1, ddtheta2]
    }

    /// One environment step from `state` with action `action` (`0, 1, 2`; anything larger
    /// is treated as `2`): a single RK4 step of [`DT`](Self::DT), then both angles wrapped
    /// into `[-π, π]` and the velocities clipped to ±[`MAX_VEL_1`](Self::MAX_VEL_1),
    /// ±[`MAX_VEL_2`](Self::MAX_VEL_2).
    #[inline]
    pub fn dynamics(state: [f64; 4], action: usize) -> [f64; 4] {
        Self::dynamics_with([Self::LINK_MASS_1, Self::LINK_MASS_2], state, action)
    }

    /// [`dynamics`](Self::dynamics) with link masses `masses` (domain randomisation).
    #[inline]
    pub fn dynamics_with(masses: [f64; 2], state: [f64; 4], action: usize) -> [f64; 4] {
        let torque = Self::AVAIL_TORQUE[action.min(2)];
        let (dt, dt2) = (Self::DT, Self::DT / 2.0);
        let add = |y: &[f64; 4], h: f64, k: &[f64; 4]| std::array::from_fn::<f64, 4, _>(|i| y[i] + h * k[i]);
        let k1 = Self::derivatives_with(masses, state, torque);
        let k2 = Self::derivatives_with(masses, add(&state, dt2, &k1), torque);
        let k3 = Self::derivatives_with(masses, add(&state, dt2, &k2), torque);
        let k4 = Self::derivatives_with(masses, add(&state, dt, &k3), torque);
        let mut ns: [f64; 4] =
            std::array::from_fn(|i| state[i] + dt / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]));
        ns[0] = wrap(ns[0], -PI, PI);
        ns[1] = wrap(ns[1], -PI, PI);
        ns[2] = ns[2].clamp(-Self::MAX_VEL_1, Self::MAX_VEL_1);
        ns[3] = ns[3].clamp(-Self::MAX_VEL_2, Self::MAX_VEL_2);
        ns
    }

    /// Whether the tip is above the line one link-length over the pivot.
    #[inline]
    pub fn is_terminal(state: &[f64; 4]) -> bool {
        -state[0].cos() - (state[1] + state[0]).cos() > 1.0
    }

    #[inline]
    fn write_obs(&self, obs: &mut [f32]) {
        let [t1, t2, d1, d2] = self.state;
        let (s1, c1) = t1.sin_cos();
        let (s2, c2) = t2.sin_cos();
        obs.copy_from_slice(&[c1 as f32, s1 as f32, c2 as f32, s2 as f32, d1 as f32, d2 as f32]);
    }
}

/// Wraps `x` into `[lo, hi]` by whole periods, as Gymnasium's `wrap` (which leaves the
/// end points themselves alone).
fn wrap(mut x: f64, lo: f64, hi: f64) -> f64 {
    let period = hi - lo;
    while x > hi {
        x -= period;
    }
    while x < lo {
        x += period;
    }
    x
}

impl Env for Acrobot {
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
        check_obs_len(&self.spec.id, obs, 6)?;
        maybe_reseed(&mut self.rng, seed);
        for s in &mut self.state {
            // Gymnasium stores the initial state as float32.
            *s = f64::from(uniform(&mut self.rng, -0.1, 0.1) as f32);
        }
        self.ready = true;
        self.write_obs(obs);
        Ok(())
    }

    #[inline]
    fn step_into(&mut self, action: &Action, obs: &mut [f32]) -> Result<StepOutcome> {
        let a = match action {
            Action::Discrete(a @ 0..=2) => *a,
            _ => return Err(invalid_action(&self.spec.id, &self.action_space, action)),
        };
        check_obs_len(&self.spec.id, obs, 6)?;
        if !self.ready {
            return Err(needs_reset(&self.spec.id));
        }
        self.state = Self::dynamics_with(self.link_masses, self.state, a);
        let terminated = Self::is_terminal(&self.state);
        self.write_obs(obs);
        Ok(StepOutcome { reward: if terminated { 0.0 } else { -1.0 }, terminated, truncated: false })
    }

    fn render(&self) -> Option<RgbFrame> {
        const DIM: usize = 500;
        let bound = Self::LINK_LENGTH_1 + Self::LINK_LENGTH_2 + 0.2;
        let scale = DIM as f64 / (bound * 2.0);
        let offset = DIM as f64 / 2.0;
        let s = self.state;
        let mut frame = canvas(DIM, DIM);
        // The goal line, one link-length above the pivot.
        frame.fill_rect(-2.2 * scale + offset, scale + offset, 2.2 * scale + offset, scale + offset + 1.0, BLACK);
        // Pivots in (x, y) with y up: the base, then the elbow.
        let elbow = (Self::LINK_LENGTH_1 * s[0].sin() * scale, -Self::LINK_LENGTH_1 * s[0].cos() * scale);
        let pivots = [(0.0, 0.0), elbow];
        let angles = [s[0] - PI / 2.0, s[0] + s[1] - PI / 2.0];
        let lengths = [Self::LINK_LENGTH_1 * scale, Self::LINK_LENGTH_2 * scale];
        for ((p, angle), len) in pivots.iter().zip(angles).zip(lengths) {
            let (x, y) = (p.0 + offset, p.1 + offset);
            let (l, r, t, b) = (0.0, len, 0.1 * scale, -0.1 * scale);
            frame.fill_polygon(&place(&[(l, b), (l, t), (r, t), (r, b)], angle, (x, y)), [0, 204, 204]);
            frame.fill_circle(x.trunc(), y.trunc(), (0.1 * scale).trunc(), [204, 204, 0]);
        }
        frame.flip_vertical();
        Some(frame)
    }

    fn state(&self) -> Option<Vec<f64>> {
        Some(self.state.to_vec())
    }

    fn set_state(&mut self, state: &[f64], obs: &mut [f32]) -> Result<()> {
        check_state(&self.spec.id, state, 4)?;
        check_obs_len(&self.spec.id, obs, 6)?;
        self.state.copy_from_slice(state);
        self.ready = true;
        self.write_obs(obs);
        Ok(())
    }

    fn save_snapshot(&self, out: &mut SnapshotWriter) -> Result<()> {
        save_physics(out, &self.spec.id, &self.state, self.ready, &self.rng);
        Ok(())
    }

    fn load_snapshot(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        load_physics(input, &self.spec.id, &mut self.state, &mut self.ready, &mut self.rng)?;
        Ok(())
    }

    fn parameters(&self) -> Vec<(&'static str, f64)> {
        vec![("link_mass_1", self.link_masses[0]), ("link_mass_2", self.link_masses[1])]
    }

    fn set_parameter(&mut self, name: &str, value: f64) -> Result<()> {
        check_parameter(&self.spec.id, &self.parameters(), name, value)?;
        self.link_masses[usize::from(name == "link_mass_2")] = value;
        Ok(())
    }

    fn boxed_clone(&self) -> Option<Box<dyn Env>> {
        Some(Box::new(self.clone()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hanging_at_rest_is_an_equilibrium() {
        let d = Acrobot::derivatives([0.0; 4], 0.0);
        assert_eq!(d[0], 0.0);
        assert_eq!(d[1], 0.0);
        assert!(d[2].abs() < 1e-12 && d[3].abs() < 1e-12, "{d:?}");
    }

    #[test]
    fn wrap_keeps_angles_in_range() {
        assert!((wrap(3.5 * PI, -PI, PI) - (-0.5 * PI)).abs() < 1e-12);
        assert!((wrap(-1.5 * PI, -PI, PI) - 0.5 * PI).abs() < 1e-12);
        assert_eq!(wrap(PI, -PI, PI), PI);
    }

    #[test]
    fn upright_is_terminal_hanging_is_not() {
        assert!(Acrobot::is_terminal(&[PI, 0.0, 0.0, 0.0]));
        assert!(!Acrobot::is_terminal(&[0.0, 0.0, 0.0, 0.0]));
    }
}
