//! MountainCarContinuous: the mountain car with a continuous force and an energy penalty,
//! as Gymnasium 1.4.0's `Continuous_MountainCarEnv`.

use deeprl_core::env::check_state;
use deeprl_core::render::RgbFrame;
use deeprl_core::seeding::DeepRng;
use deeprl_core::snapshot::{SnapshotReader, SnapshotWriter};
use deeprl_core::space::BoxSpace;
use deeprl_core::{Action, Env, EnvSpec, Result, Space, StepOutcome};

use super::mountain_car::render_mountain;
use super::{
    check_obs_len, default_rng, invalid_action, load_physics, maybe_reseed, needs_reset, save_physics, uniform,
};

/// The continuous mountain car: observation `[position, velocity]`, action a force in
/// `[-1, 1]` (clipped inside `step`, as Gymnasium does), reward `-0.1 a²` per step (on the
/// unclipped action) plus `100` on reaching `position >= 0.45` with
/// `velocity >= goal_velocity`, which terminates the episode.
///
/// As in Gymnasium, the state is stored as float32 after every step (the reset state is
/// float64), and a step from a float32 state computes in float32 as NumPy 2 does for a
/// float32 state and a Python-float or float32 force: `3 x`, the velocity and position
/// updates and the comparisons are rounded to float32 (see [`Self::dynamics_f32`]).
#[derive(Clone, Debug)]
pub struct MountainCarContinuous {
    spec: EnvSpec,
    observation_space: Space,
    action_space: Space,
    goal_velocity: f64,
    state: [f64; 2],
    /// Whether `state` holds float32 values (after a step), which selects NumPy's float32
    /// arithmetic for the next step.
    float32_state: bool,
    ready: bool,
    rng: DeepRng,
}

impl Default for MountainCarContinuous {
    fn default() -> Self {
        Self::new()
    }
}

impl MountainCarContinuous {
    /// Smallest force.
    pub const MIN_ACTION: f64 = -1.0;
    /// Largest force.
    pub const MAX_ACTION: f64 = 1.0;
    /// Left end of the track.
    pub const MIN_POSITION: f64 = -1.2;
    /// Right end of the track.
    pub const MAX_POSITION: f64 = 0.6;
    /// Bound on |velocity|.
    pub const MAX_SPEED: f64 = 0.07;
    /// Position of the flag (0.45 here, 0.5 in the discrete version).
    pub const GOAL_POSITION: f64 = 0.45;
    /// Acceleration per unit of force.
    pub const POWER: f64 = 0.0015;
    /// Gravity's coefficient on the slope term `cos(3 x)`.
    pub const GRAVITY: f64 = 0.0025;

    /// `MountainCarContinuous-v0`: 999-step limit, reward threshold 90, goal velocity 0.
    pub fn new() -> Self {
        Self {
            spec: EnvSpec {
                id: "MountainCarContinuous-v0".into(),
                max_episode_steps: Some(999),
                reward_threshold: Some(90.0),
            },
            observation_space: Space::Box(BoxSpace::new(
                vec![Self::MIN_POSITION as f32, -Self::MAX_SPEED as f32],
                vec![Self::MAX_POSITION as f32, Self::MAX_SPEED as f32],
            )),
            action_space: Space::Box(BoxSpace::uniform(Self::MIN_ACTION as f32, Self::MAX_ACTION as f32, &[1])),
            goal_velocity: 0.0,
            state: [0.0; 2],
            float32_state: false,
            ready: false,
            rng: default_rng(),
        }
    }

    /// Gymnasium's `goal_velocity` option: the velocity the car needs at the flag.
    pub fn with_goal_velocity(mut self, goal_velocity: f64) -> Self {
        self.goal_velocity = goal_velocity;
        self
    }

    /// One step from `[position, velocity]` with force `force` (clipped to `[-1, 1]`
    /// first), in f64 without the float32 storage rounding that `step` applies afterwards.
    #[inline]
    pub fn dynamics(state: [f64; 2], force: f64) -> [f64; 2] {
        let [mut position, mut velocity] = state;
        let force = force.clamp(Self::MIN_ACTION, Self::MAX_ACTION);
        velocity += force * Self::POWER - Self::GRAVITY * (3.0 * position).cos();
        velocity = velocity.clamp(-Self::MAX_SPEED, Self::MAX_SPEED);
        position += velocity;
        position = position.clamp(Self::MIN_POSITION, Self::MAX_POSITION);
        if position == Self::MIN_POSITION && velocity < 0.0 {
            velocity = 0.0;
        }
        [position, velocity]
    }

    /// One step from a float32 state, in Gymnasium's arithmetic for that case: NumPy 2
    /// keeps `float32 ± Python float` in float32, so `3 x`, the velocity and position sums
    /// and the clipping comparisons are float32 operations; returns the next state and
    /// whether it reaches the flag with at least `goal_velocity`.
    #[inline]
    pub fn dynamics_f32(state: [f32; 2], force: f64, goal_velocity: f64) -> ([f32; 2], bool) {
        let [position, velocity] = state;
        let force = force.clamp(Self::MIN_ACTION, Self::MAX_ACTION);
        let slope = f64::from(3.0f32 * position).cos();
        let mut velocity = velocity + (force * Self::POWER - Self::GRAVITY * slope) as f32;
        let max_speed = Self::MAX_SPEED as f32;
        velocity = velocity.clamp(-max_speed, max_speed);
        let position = (position + velocity).clamp(Self::MIN_POSITION as f32, Self::MAX_POSITION as f32);
        if position == Self::MIN_POSITION as f32 && velocity < 0.0 {
            velocity = 0.0;
        }
        let terminated = position >= Self::GOAL_POSITION as f32 && velocity >= goal_velocity as f32;
        ([position, velocity], terminated)
    }

    /// Whether the car is at the flag with at least the goal velocity.
    #[inline]
    pub fn is_terminal(&self, state: &[f64; 2]) -> bool {
        state[0] >= Self::GOAL_POSITION && state[1] >= self.goal_velocity
    }

    /// The reward for a transition with (unclipped) force `action` that ends in `terminated`.
    #[inline]
    pub fn reward(action: f64, terminated: bool) -> f64 {
        let bonus = if terminated { 100.0 } else { 0.0 };
        bonus - action * action * 0.1
    }

    /// `step` with the force given in f64 (as Gymnasium receives a float64 array), for
    /// planners and for replaying recordings whose actions are not float32 values; the
    /// force is clipped to `[-1, 1]` (the energy penalty uses it unclipped) and must be finite.
    #[inline]
    pub fn step_force(&mut self, force: f64, obs: &mut [f32]) -> Result<StepOutcome> {
        if !force.is_finite() {
            return Err(invalid_action(&self.spec.id, &self.action_space, &Action::Continuous(vec![force as f32])));
        }
        check_obs_len(&self.spec.id, obs, 2)?;
        if !self.ready {
            return Err(needs_reset(&self.spec.id));
        }
        let (next, terminated) = if self.float32_state {
            Self::dynamics_f32([self.state[0] as f32, self.state[1] as f32], force, self.goal_velocity)
        } else {
            let next = Self::dynamics(self.state, force);
            ([next[0] as f32, next[1] as f32], self.is_terminal(&next))
        };
        // Gymnasium keeps this environment's state as a float32 array.
        self.state = [f64::from(next[0]), f64::from(next[1])];
        self.float32_state = true;
        self.write_obs(obs);
        Ok(StepOutcome { reward: Self::reward(force, terminated), terminated, truncated: false })
    }

    #[inline]
    fn write_obs(&self, obs: &mut [f32]) {
        obs[0] = self.state[0] as f32;
        obs[1] = self.state[1] as f32;
    }
}

impl Env for MountainCarContinuous {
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
        self.float32_state = false;
        self.ready = true;
        self.write_obs(obs);
        Ok(())
    }

    #[inline]
    fn step_into(&mut self, action: &Action, obs: &mut [f32]) -> Result<StepOutcome> {
        match action {
            Action::Continuous(v) if v.len() == 1 && v[0].is_finite() => self.step_force(f64::from(v[0]), obs),
            _ => Err(invalid_action(&self.spec.id, &self.action_space, action)),
        }
    }

    fn step_f64_into(&mut self, action: &[f64], obs: &mut [f32]) -> Result<StepOutcome> {
        match action {
            [u] if u.is_finite() => self.step_force(*u, obs),
            _ => {
                let rounded = Action::Continuous(action.iter().map(|v| *v as f32).collect());
                Err(invalid_action(&self.spec.id, &self.action_space, &rounded))
            }
        }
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
        // A state read back from a stepped env (float32 values) continues in float32.
        self.float32_state = state.iter().all(|v| f64::from(*v as f32) == *v);
        self.ready = true;
        self.write_obs(obs);
        Ok(())
    }

    fn save_snapshot(&self, out: &mut SnapshotWriter) -> Result<()> {
        save_physics(out, &self.spec.id, &self.state, self.ready, &self.rng);
        out.bool(self.float32_state);
        Ok(())
    }

    fn load_snapshot(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        load_physics(input, &self.spec.id, &mut self.state, &mut self.ready, &mut self.rng)?;
        self.float32_state = input.bool()?;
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
    fn force_is_clipped_but_penalty_uses_the_raw_action() {
        let s = [-0.5, 0.0];
        assert_eq!(MountainCarContinuous::dynamics(s, 5.0), MountainCarContinuous::dynamics(s, 1.0));
        assert!((MountainCarContinuous::reward(1.5, false) + 0.225).abs() < 1e-15);
        assert!((MountainCarContinuous::reward(0.5, true) - 99.975).abs() < 1e-12);
    }
}
