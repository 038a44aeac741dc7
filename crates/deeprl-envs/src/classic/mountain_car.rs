//! MountainCar: drive an under-powered car up a hill by rocking it (Moore 1990), as
//! Gymnasium 1.4.0's `MountainCarEnv`.

use deeprl_core::env::check_state;
use deeprl_core::render::RgbFrame;
use deeprl_core::seeding::DeepRng;
use deeprl_core::snapshot::{SnapshotReader, SnapshotWriter};
use deeprl_core::space::BoxSpace;
use deeprl_core::{Action, Env, EnvSpec, Result, Space, StepOutcome};

use super::{
    check_obs_len, default_rng, invalid_action, load_physics, maybe_reseed, needs_reset, save_physics, uniform,
};

/// The discrete mountain car: observation `[position, velocity]`, actions `0` (accelerate
/// left), `1` (coast), `2` (accelerate right), reward `-1` per step, termination at
/// `position >= 0.5` with `velocity >= goal_velocity`.
#[derive(Clone, Debug)]
pub struct MountainCar {
    spec: EnvSpec,
    observation_space: Space,
    action_space: Space,
    goal_velocity: f64,
    /// Reward 1 at the flag and 0 elsewhere instead of −1 per step.
    sparse_reward: bool,
    state: [f64; 2],
    ready: bool,
    rng: DeepRng,
}

impl Default for MountainCar {
    fn default() -> Self {
        Self::new()
    }
}

impl MountainCar {
    /// Left end of the track.
    pub const MIN_POSITION: f64 = -1.2;
    /// Right end of the track.
    pub const MAX_POSITION: f64 = 0.6;
    /// Bound on |velocity|.
    pub const MAX_SPEED: f64 = 0.07;
    /// Position of the flag.
    pub const GOAL_POSITION: f64 = 0.5;
    /// Acceleration per unit of action.
    pub const FORCE: f64 = 0.001;
    /// Gravity's coefficient on the slope term `cos(3 x)`.
    pub const GRAVITY: f64 = 0.0025;

    /// `MountainCar-v0`: 200-step limit, reward threshold -110, goal velocity 0.
    pub fn new() -> Self {
        Self {
            spec: EnvSpec { id: "MountainCar-v0".into(), max_episode_steps: Some(200), reward_threshold: Some(-110.0) },
            observation_space: Space::Box(BoxSpace::new(
                vec![Self::MIN_POSITION as f32, -Self::MAX_SPEED as f32],
                vec![Self::MAX_POSITION as f32, Self::MAX_SPEED as f32],
            )),
            action_space: Space::Discrete(3),
            goal_velocity: 0.0,
            sparse_reward: false,
            state: [0.0; 2],
            ready: false,
            rng: default_rng(),
        }
    }

    /// `MountainCarSparse-v0`: the same car and 200-step limit, rewarded only for reaching the
    /// flag (1 on that step, 0 on every other): a hard-exploration task (notes §17.2), since
    /// nothing tells a dithering agent it got closer.
    pub fn sparse() -> Self {
        let mut env = Self::new();
        env.spec =
            EnvSpec { id: "MountainCarSparse-v0".into(), max_episode_steps: Some(200), reward_threshold: Some(0.9) };
        env.sparse_reward = true;
        env
    }

    /// Gymnasium's `goal_velocity` option: the velocity the car needs at the flag.
    pub fn with_goal_velocity(mut self, goal_velocity: f64) -> Self {
        self.goal_velocity = goal_velocity;
        self
    }

    /// One step from `[position, velocity]` with action `action` (`0, 1, 2`): velocity
    /// update and clip, position update and clip, and an inelastic stop at the left wall.
    #[inline]
    pub fn dynamics(state: [f64; 2], action: usize) -> [f64; 2] {
        let [mut position, mut velocity] = state;
        velocity += (action as f64 - 1.0) * Self::FORCE + (3.0 * position).cos() * (-Self::GRAVITY);
        velocity = velocity.clamp(-Self::MAX_SPEED, Self::MAX_SPEED);
        position += velocity;
        position = position.clamp(Self::MIN_POSITION, Self::MAX_POSITION);
        if position == Self::MIN_POSITION && velocity < 0.0 {
            velocity = 0.0;
        }
        [position, velocity]
    }

    /// Whether the car is at the flag with at least the goal velocity.
    #[inline]
    pub fn is_terminal(&self, state: &[f64; 2]) -> bool {
        state[0] >= Self::GOAL_POSITION && state[1] >= self.goal_velocity
    }

    #[inline]
    fn write_obs(&self, obs: &mut [f32]) {
        obs[0] = self.state[0] as f32;
        obs[1] = self.state[1] as f32;
    }
}

/// Draws the mountain-car scene (shared with [`MountainCarContinuous`](super::MountainCarContinuous)).
pub(crate) fn render_mountain(position: f64, goal_position: f64) -> RgbFrame {
    const W: usize = 600;
    const H: usize = 400;
    let (min, max) = (MountainCar::MIN_POSITION, MountainCar::MAX_POSITION);
    let scale = W as f64 / (max - min);
    let height = |x: f64| (3.0 * x).sin() * 0.45 + 0.55;
    let mut frame = super::canvas(W, H);
    let track: Vec<(f64, f64)> = (0..100)
        .map(|i| {
            let x = min + (max - min) * i as f64 / 99.0;
            ((x - min) * scale, height(x) * scale)
        })
        .collect();
    frame.draw_polyline(&track, 2.0, super::BLACK);
    let (car_w, car_h, clearance) = (40.0, 20.0, 10.0);
    let angle = (3.0 * position).cos();
    let base = ((position - min) * scale, clearance + height(position) * scale);
    let (l, r, t, b) = (-car_w / 2.0, car_w / 2.0, car_h, 0.0);
    frame.fill_polygon(&super::place(&[(l, b), (l, t), (r, t), (r, b)], angle, base), super::BLACK);
    for wheel in [(car_w / 4.0, 0.0), (-car_w / 4.0, 0.0)] {
        let c = super::rotate(wheel, angle);
        frame.fill_circle((c.0 + base.0).trunc(), (c.1 + base.1).trunc(), (car_h / 2.5).trunc(), [128, 128, 128]);
    }
    let flag_x = ((goal_position - min) * scale).trunc();
    let flag_y1 = (height(goal_position) * scale).trunc();
    let flag_y2 = flag_y1 + 50.0;
    frame.fill_rect(flag_x, flag_y1, flag_x + 1.0, flag_y2, super::BLACK);
    frame.fill_polygon(&[(flag_x, flag_y2), (flag_x, flag_y2 - 10.0), (flag_x + 25.0, flag_y2 - 5.0)], [204, 204, 0]);
    frame.flip_vertical();
    frame
}

impl Env for MountainCar {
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
        check_obs_len(&self.spec.id, obs, 2)?;
        maybe_reseed(&mut self.rng, seed);
        self.state = [uniform(&mut self.rng, -0.6, -0.4), 0.0];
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
        check_obs_len(&self.spec.id, obs, 2)?;
        if !self.ready {
            return Err(needs_reset(&self.spec.id));
        }
        self.state = Self::dynamics(self.state, a);
        let terminated = self.is_terminal(&self.state);
        self.write_obs(obs);
        let reward = match (self.sparse_reward, terminated) {
            (false, _) => -1.0,
            (true, reached) => f64::from(u8::from(reached)),
        };
        Ok(StepOutcome { reward, terminated, truncated: false })
    }

    fn render(&self) -> Option<RgbFrame> {
        Some(render_mountain(self.state[0], Self::GOAL_POSITION))
    }

    fn state(&self) -> Option<Vec<f64>> {
        Some(self.state.to_vec())
    }

    fn set_state(&mut self, state: &[f64], obs: &mut [f32]) -> Result<()> {
        check_state(&self.spec.id, state, 2)?;
        check_obs_len(&self.spec.id, obs, 2)?;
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

    fn boxed_clone(&self) -> Option<Box<dyn Env>> {
        Some(Box::new(self.clone()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn left_wall_stops_the_car() {
        let [p, v] = MountainCar::dynamics([-1.19, -0.05], 0);
        assert_eq!(p, MountainCar::MIN_POSITION);
        assert_eq!(v, 0.0);
    }

    #[test]
    fn velocity_is_clipped() {
        let [_, v] = MountainCar::dynamics([-0.5, 0.07], 2);
        assert_eq!(v, MountainCar::MAX_SPEED);
    }

    #[test]
    fn the_sparse_car_pays_one_at_the_flag_and_nothing_before() {
        let mut env = MountainCar::sparse();
        let mut obs = [0.0f32; 2];
        env.reset_into(Some(0), &mut obs).unwrap();
        let out = env.step_into(&Action::Discrete(2), &mut obs).unwrap();
        assert_eq!((out.reward, out.terminated), (0.0, false));
        // Just short of the flag, moving right: the step that reaches it pays 1.
        env.set_state(&[0.499, 0.02], &mut obs).unwrap();
        let out = env.step_into(&Action::Discrete(2), &mut obs).unwrap();
        assert_eq!((out.reward, out.terminated), (1.0, true));
        assert_eq!(env.spec().id, "MountainCarSparse-v0");
        // The dense car's dynamics and reward are untouched.
        let mut dense = MountainCar::new();
        dense.set_state(&[0.499, 0.02], &mut obs).unwrap();
        assert_eq!(dense.step_into(&Action::Discrete(2), &mut obs).unwrap().reward, -1.0);
    }
}
