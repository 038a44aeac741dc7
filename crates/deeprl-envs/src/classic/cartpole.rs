//! CartPole: balance a pole on a cart pushed left or right (Barto, Sutton & Anderson 1983),
//! as Gymnasium 1.4.0's `CartPoleEnv` with its default Euler integrator.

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

/// The cart-pole system: observation `[x, ẋ, θ, θ̇]`, actions `0` (push left) and `1`
/// (push right), reward `+1` per step including the terminating one, termination when
/// `|x| > 2.4` or `|θ| > 12°`.
///
/// Stepping after termination keeps integrating the physics, as Gymnasium does, and
/// returns reward `0` (Gymnasium also logs a warning once; this port stays silent and
/// counts the steps, see [`CartPole::steps_beyond_terminated`]).
#[derive(Clone, Debug)]
pub struct CartPole {
    spec: EnvSpec,
    observation_space: Space,
    action_space: Space,
    sutton_barto_reward: bool,
    physics: CartPolePhysics,
    state: [f64; 4],
    ready: bool,
    steps_beyond_terminated: Option<usize>,
    rng: DeepRng,
}

/// CartPole's physical constants, the ones domain randomisation may vary (Gymnasium's attribute
/// names). The defaults are Gymnasium's.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CartPolePhysics {
    /// Gravity (m/s²).
    pub gravity: f64,
    /// Mass of the cart (kg).
    pub masscart: f64,
    /// Mass of the pole (kg).
    pub masspole: f64,
    /// Half the pole's length (m).
    pub length: f64,
    /// Magnitude of the push (N).
    pub force_mag: f64,
}

impl Default for CartPolePhysics {
    fn default() -> Self {
        Self {
            gravity: CartPole::GRAVITY,
            masscart: CartPole::MASS_CART,
            masspole: CartPole::MASS_POLE,
            length: CartPole::LENGTH,
            force_mag: CartPole::FORCE_MAG,
        }
    }
}

impl CartPolePhysics {
    /// The parameters by name, for [`Env::parameters`].
    fn named(&self) -> Vec<(&'static str, f64)> {
        vec![
            ("gravity", self.gravity),
            ("masscart", self.masscart),
            ("masspole", self.masspole),
            ("length", self.length),
            ("force_mag", self.force_mag),
        ]
    }

    /// The parameter `name`, for [`Env::set_parameter`].
    fn slot(&mut self, name: &str) -> Option<&mut f64> {
        Some(match name {
            "gravity" => &mut self.gravity,
            "masscart" => &mut self.masscart,
            "masspole" => &mut self.masspole,
            "length" => &mut self.length,
            "force_mag" => &mut self.force_mag,
            _ => return None,
        })
    }
}

impl Default for CartPole {
    fn default() -> Self {
        Self::new()
    }
}

impl CartPole {
    /// Gravity (m/s²).
    pub const GRAVITY: f64 = 9.8;
    /// Mass of the cart (kg).
    pub const MASS_CART: f64 = 1.0;
    /// Mass of the pole (kg).
    pub const MASS_POLE: f64 = 0.1;
    /// Cart plus pole.
    pub const TOTAL_MASS: f64 = Self::MASS_POLE + Self::MASS_CART;
    /// Half the pole's length (m).
    pub const LENGTH: f64 = 0.5;
    /// Pole mass times half-length.
    pub const POLEMASS_LENGTH: f64 = Self::MASS_POLE * Self::LENGTH;
    /// Magnitude of the push (N).
    pub const FORCE_MAG: f64 = 10.0;
    /// Seconds between state updates.
    pub const TAU: f64 = 0.02;
    /// Pole angle beyond which the episode terminates (12°, in radians).
    pub const THETA_THRESHOLD: f64 = 12.0 * 2.0 * std::f64::consts::PI / 360.0;
    /// Cart position beyond which the episode terminates.
    pub const X_THRESHOLD: f64 = 2.4;

    /// `CartPole-v1`: 500-step limit, reward threshold 475.
    pub fn new() -> Self {
        Self::with_spec(EnvSpec {
            id: "CartPole-v1".into(),
            max_episode_steps: Some(500),
            reward_threshold: Some(475.0),
        })
    }

    /// `CartPole-v0`: the same dynamics with a 200-step limit and reward threshold 195.
    pub fn v0() -> Self {
        Self::with_spec(EnvSpec {
            id: "CartPole-v0".into(),
            max_episode_steps: Some(200),
            reward_threshold: Some(195.0),
        })
    }

    /// The dynamics of `CartPole-v1` under the id `CartPoleNoVel-v1` (500 steps, threshold 475),
    /// for the registry's velocity-masked task ([`Self::masked_velocity_space`]).
    pub fn no_velocity() -> Self {
        Self::with_spec(EnvSpec {
            id: "CartPoleNoVel-v1".into(),
            max_episode_steps: Some(500),
            reward_threshold: Some(475.0),
        })
    }

    /// The observation space of `CartPoleNoVel-v1`: position and angle as in `CartPole-v1`,
    /// both velocities always 0.
    pub fn masked_velocity_space() -> Space {
        let high = [(Self::X_THRESHOLD * 2.0) as f32, 0.0, (Self::THETA_THRESHOLD * 2.0) as f32, 0.0];
        Space::Box(BoxSpace::new(high.iter().map(|h| -h).collect(), high.to_vec()))
    }

    fn with_spec(spec: EnvSpec) -> Self {
        let high =
            [(Self::X_THRESHOLD * 2.0) as f32, f32::INFINITY, (Self::THETA_THRESHOLD * 2.0) as f32, f32::INFINITY];
        Self {
            spec,
            observation_space: Space::Box(BoxSpace::new(high.iter().map(|h| -h).collect(), high.to_vec())),
            action_space: Space::Discrete(2),
            sutton_barto_reward: false,
            physics: CartPolePhysics::default(),
            state: [0.0; 4],
            ready: false,
            steps_beyond_terminated: None,
            rng: default_rng(),
        }
    }

    /// Gymnasium's `sutton_barto_reward=True`: reward `0` per non-terminating step and `-1`
    /// on (and after) termination.
    pub fn with_sutton_barto_reward(mut self, enabled: bool) -> Self {
        self.sutton_barto_reward = enabled;
        self
    }

    /// One Euler step of length [`TAU`](Self::TAU) from `state = [x, ẋ, θ, θ̇]`; action `1`
    /// pushes right, any other value pushes left (as Gymnasium's `force_mag if action == 1`).
    #[inline]
    pub fn dynamics(state: [f64; 4], action: usize) -> [f64; 4] {
        Self::dynamics_with(&CartPolePhysics::default(), state, action)
    }

    /// [`dynamics`](Self::dynamics) with physical constants `p` (domain randomisation). With the
    /// defaults the derived masses come out as the constants do, so the bits are the same.
    #[inline]
    pub fn dynamics_with(p: &CartPolePhysics, state: [f64; 4], action: usize) -> [f64; 4] {
        let [x, x_dot, theta, theta_dot] = state;
        let (total_mass, polemass_length) = (p.masspole + p.masscart, p.masspole * p.length);
        let force = if action == 1 { p.force_mag } else { -p.force_mag };
        let (sintheta, costheta) = theta.sin_cos();
        let temp = (force + polemass_length * (theta_dot * theta_dot) * sintheta) / total_mass;
        let thetaacc = (p.gravity * sintheta - costheta * temp)
            / (p.length * (4.0 / 3.0 - p.masspole * (costheta * costheta) / total_mass));
        let xacc = temp - polemass_length * thetaacc * costheta / total_mass;
        [
            x + Self::TAU * x_dot,
            x_dot + Self::TAU * xacc,
            theta + Self::TAU * theta_dot,
            theta_dot + Self::TAU * thetaacc,
        ]
    }

    /// Whether `state` is terminal: the cart left `[-2.4, 2.4]` or the pole left `[-12°, 12°]`.
    #[inline]
    pub fn is_terminal(state: &[f64; 4]) -> bool {
        let [x, _, theta, _] = *state;
        !(-Self::X_THRESHOLD..=Self::X_THRESHOLD).contains(&x)
            || !(-Self::THETA_THRESHOLD..=Self::THETA_THRESHOLD).contains(&theta)
    }

    /// Steps taken since the step that first returned `terminated` (`None` before it).
    pub fn steps_beyond_terminated(&self) -> Option<usize> {
        self.steps_beyond_terminated
    }

    #[inline]
    fn write_obs(&self, obs: &mut [f32]) {
        for (o, s) in obs.iter_mut().zip(&self.state) {
            *o = *s as f32;
        }
    }
}

impl Env for CartPole {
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
        check_obs_len(&self.spec.id, obs, 4)?;
        maybe_reseed(&mut self.rng, seed);
        for s in &mut self.state {
            *s = uniform(&mut self.rng, -0.05, 0.05);
        }
        self.ready = true;
        self.steps_beyond_terminated = None;
        self.write_obs(obs);
        Ok(())
    }

    #[inline]
    fn step_into(&mut self, action: &Action, obs: &mut [f32]) -> Result<StepOutcome> {
        let a = match action {
            Action::Discrete(a @ (0 | 1)) => *a,
            _ => return Err(invalid_action(&self.spec.id, &self.action_space, action)),
        };
        check_obs_len(&self.spec.id, obs, 4)?;
        if !self.ready {
            return Err(needs_reset(&self.spec.id));
        }
        self.state = Self::dynamics_with(&self.physics, self.state, a);
        let terminated = Self::is_terminal(&self.state);
        let reward = if !terminated {
            if self.sutton_barto_reward { 0.0 } else { 1.0 }
        } else {
            // Gymnasium rewards the terminating step as usual and every later one with 0
            // (-1 for both under the Sutton-Barto reward).
            let after = self.steps_beyond_terminated.is_some();
            self.steps_beyond_terminated = Some(self.steps_beyond_terminated.map_or(0, |n| n + 1));
            match (self.sutton_barto_reward, after) {
                (true, _) => -1.0,
                (false, false) => 1.0,
                (false, true) => 0.0,
            }
        };
        self.write_obs(obs);
        Ok(StepOutcome { reward, terminated, truncated: false })
    }

    fn render(&self) -> Option<RgbFrame> {
        const W: usize = 600;
        const H: usize = 400;
        let scale = W as f64 / (Self::X_THRESHOLD * 2.0);
        let pole_width = 10.0;
        let pole_len = scale * (2.0 * self.physics.length);
        let (cart_w, cart_h) = (50.0, 30.0);
        let axle_offset = cart_h / 4.0;
        let cart_x = self.state[0] * scale + W as f64 / 2.0;
        let cart_y = 100.0;

        let mut frame = canvas(W, H);
        frame.fill_rect(0.0, cart_y, W as f64, cart_y + 1.0, BLACK);
        let (l, r, t, b) = (-cart_w / 2.0, cart_w / 2.0, cart_h / 2.0, -cart_h / 2.0);
        frame.fill_polygon(&place(&[(l, b), (l, t), (r, t), (r, b)], 0.0, (cart_x, cart_y)), BLACK);
        let (l, r, t, b) = (-pole_width / 2.0, pole_width / 2.0, pole_len - pole_width / 2.0, -pole_width / 2.0);
        let pole = place(&[(l, b), (l, t), (r, t), (r, b)], -self.state[2], (cart_x, cart_y + axle_offset));
        frame.fill_polygon(&pole, [202, 152, 101]);
        frame.fill_circle(cart_x.trunc(), (cart_y + axle_offset).trunc(), pole_width / 2.0, [129, 132, 203]);
        frame.flip_vertical();
        Some(frame)
    }

    fn state(&self) -> Option<Vec<f64>> {
        Some(self.state.to_vec())
    }

    fn set_state(&mut self, state: &[f64], obs: &mut [f32]) -> Result<()> {
        check_state(&self.spec.id, state, 4)?;
        check_obs_len(&self.spec.id, obs, 4)?;
        self.state.copy_from_slice(state);
        self.ready = true;
        self.steps_beyond_terminated = None;
        self.write_obs(obs);
        Ok(())
    }

    fn save_snapshot(&self, out: &mut SnapshotWriter) -> Result<()> {
        save_physics(out, &self.spec.id, &self.state, self.ready, &self.rng);
        out.opt_u64(self.steps_beyond_terminated.map(|v| v as u64));
        Ok(())
    }

    fn load_snapshot(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        load_physics(input, &self.spec.id, &mut self.state, &mut self.ready, &mut self.rng)?;
        self.steps_beyond_terminated = input.opt_u64()?.map(|v| v as usize);
        Ok(())
    }

    fn parameters(&self) -> Vec<(&'static str, f64)> {
        self.physics.named()
    }

    fn set_parameter(&mut self, name: &str, value: f64) -> Result<()> {
        check_parameter(&self.spec.id, &self.physics.named(), name, value)?;
        if let Some(slot) = self.physics.slot(name) {
            *slot = value;
        }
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
    fn a_light_pole_on_a_gentle_push_falls_as_a_uniform_rod_of_its_length() {
        // m_p, F -> 0: θ̈ = g sin θ / (l · 4/3) = 3 g sin θ / (4 l), the rod pendulum.
        let mut env = CartPole::new();
        let mut obs = [0.0f32; 4];
        env.reset_into(Some(0), &mut obs).unwrap();
        for (name, value) in [("masspole", 1e-9), ("force_mag", 1e-9), ("length", 2.0), ("gravity", 12.0)] {
            env.set_parameter(name, value).unwrap();
        }
        let theta = 0.1;
        env.set_state(&[0.0, 0.0, theta, 0.0], &mut obs).unwrap();
        env.step_into(&Action::Discrete(1), &mut obs).unwrap();
        let expected = 0.02 * 3.0 * 12.0 * theta.sin() / (4.0 * 2.0);
        assert!((f64::from(obs[3]) - expected).abs() < 1e-7, "{} vs {expected}", obs[3]);
        let named = env.parameters();
        assert_eq!(named[3], ("length", 2.0));
        assert!(env.set_parameter("mass", 1.0).unwrap_err().to_string().contains("it has: gravity"));
        assert!(env.set_parameter("length", f64::NAN).is_err());
        // The defaults are the constants, to the bit.
        assert_eq!(
            CartPole::dynamics_with(&CartPolePhysics::default(), [0.1, 0.2, 0.03, -0.4], 0),
            CartPole::dynamics([0.1, 0.2, 0.03, -0.4], 0)
        );
    }

    #[test]
    fn dynamics_from_rest_matches_hand_derivation() {
        // At θ = θ̇ = 0: temp = F / M, θ̈ = -temp / (l (4/3 - m_p / M)), ẍ = temp - m_p l θ̈ / M.
        let next = CartPole::dynamics([0.0; 4], 1);
        let temp = 10.0 / 1.1;
        let thetaacc = -temp / (0.5 * (4.0 / 3.0 - 0.1 / 1.1));
        let xacc = temp - 0.05 * thetaacc / 1.1;
        assert_eq!(next[0], 0.0);
        assert!((next[1] - 0.02 * xacc).abs() < 1e-15);
        assert_eq!(next[2], 0.0);
        assert!((next[3] - 0.02 * thetaacc).abs() < 1e-15);
        assert!(next[3] < 0.0, "pushing right tips the pole left");
    }

    #[test]
    fn stepping_after_termination_gives_zero_reward() {
        let mut env = CartPole::new();
        let mut obs = [0.0f32; 4];
        env.set_state(&[2.39, 1.0, 0.0, 0.0], &mut obs).unwrap();
        let first = env.step_into(&Action::Discrete(1), &mut obs).unwrap();
        assert!(first.terminated);
        assert_eq!(first.reward, 1.0);
        let later = env.step_into(&Action::Discrete(1), &mut obs).unwrap();
        assert!(later.terminated);
        assert_eq!(later.reward, 0.0);
        assert_eq!(env.steps_beyond_terminated(), Some(1));
    }
}
