//! `Walker2d-v5`: a planar biped walks forward; reward = forward velocity + healthy reward
//! − control cost; the episode ends when the torso leaves its height or angle range.

use deeprl_core::seeding::DeepRng;
use deeprl_core::{Env, Result};
use mujoco_rs::prelude::MjModel;

use super::hopper::write_position_and_clipped_velocity;
use super::{
    EXCLUDE_POSITIONS_OPTION, MujocoTask, SimData, View, add_uniform_noise, control_cost, frame_skip_option, range_or,
    reset_noise_option, strictly_inside,
};
use crate::registry::{EnvEntry, EnvOption, EnvOptions};

/// `Walker2d-v5`'s keyword arguments (Gymnasium's defaults in [`Default`]).
#[derive(Clone, Debug, PartialEq)]
pub struct Walker2dTask {
    /// Simulator steps per environment step (4).
    pub frame_skip: usize,
    /// Weight of the forward velocity (1.0).
    pub forward_reward_weight: f64,
    /// Weight of `sum(action²)` (1e-3).
    pub ctrl_cost_weight: f64,
    /// Reward per step while healthy (1.0).
    pub healthy_reward: f64,
    /// End the episode when unhealthy (true).
    pub terminate_when_unhealthy: bool,
    /// Open range of the torso height `qpos[1]` ((0.8, 2.0)).
    pub healthy_z_range: (f64, f64),
    /// Open range of the torso angle `qpos[2]` ((-1, 1)).
    pub healthy_angle_range: (f64, f64),
    /// Half-width of the uniform qpos and qvel noise (5e-3).
    pub reset_noise_scale: f64,
    /// Leave the x position out of the observation (true).
    pub exclude_current_positions_from_observation: bool,
}

impl Default for Walker2dTask {
    fn default() -> Self {
        Self {
            frame_skip: 4,
            forward_reward_weight: 1.0,
            ctrl_cost_weight: 1e-3,
            healthy_reward: 1.0,
            terminate_when_unhealthy: true,
            healthy_z_range: (0.8, 2.0),
            healthy_angle_range: (-1.0, 1.0),
            reset_noise_scale: 5e-3,
            exclude_current_positions_from_observation: true,
        }
    }
}

impl Walker2dTask {
    /// The task with registry options applied over the defaults.
    pub fn from_options(o: &EnvOptions) -> Result<Self> {
        let d = Self::default();
        Ok(Self {
            frame_skip: o.usize_or("frame_skip", d.frame_skip)?,
            forward_reward_weight: o.f64_or("forward_reward_weight", d.forward_reward_weight)?,
            ctrl_cost_weight: o.f64_or("ctrl_cost_weight", d.ctrl_cost_weight)?,
            healthy_reward: o.f64_or("healthy_reward", d.healthy_reward)?,
            terminate_when_unhealthy: o.bool_or("terminate_when_unhealthy", d.terminate_when_unhealthy)?,
            healthy_z_range: range_or(o, "healthy_z_range", d.healthy_z_range)?,
            healthy_angle_range: range_or(o, "healthy_angle_range", d.healthy_angle_range)?,
            reset_noise_scale: o.f64_or("reset_noise_scale", d.reset_noise_scale)?,
            exclude_current_positions_from_observation: o
                .bool_or("exclude_current_positions_from_observation", d.exclude_current_positions_from_observation)?,
        })
    }

    /// Gymnasium's `is_healthy`: torso height and angle strictly inside their ranges.
    pub fn is_healthy(&self, data: &SimData) -> bool {
        let qpos = data.qpos();
        strictly_inside(qpos[1], self.healthy_z_range) && strictly_inside(qpos[2], self.healthy_angle_range)
    }

    fn skipped(&self) -> usize {
        usize::from(self.exclude_current_positions_from_observation)
    }
}

impl MujocoTask for Walker2dTask {
    const ID: &'static str = "Walker2d-v5";
    const XML_NAME: &'static str = "walker2d_v5.xml";
    const XML: &'static str = include_str!("../../assets/mujoco/walker2d_v5.xml");
    const MAX_EPISODE_STEPS: usize = 1000;
    const REWARD_THRESHOLD: Option<f64> = None;
    const VIEW: View = View::side(4.0, 0.9);

    fn frame_skip(&self) -> usize {
        self.frame_skip
    }

    fn observation_dim(&self, model: &MjModel) -> usize {
        (model.nq() + model.nv()) as usize - self.skipped()
    }

    fn reset_state(&self, rng: &mut DeepRng, qpos: &mut [f64], qvel: &mut [f64]) {
        add_uniform_noise(rng, qpos, self.reset_noise_scale);
        add_uniform_noise(rng, qvel, self.reset_noise_scale);
    }

    fn write_observation(&self, data: &SimData, obs: &mut [f64]) {
        write_position_and_clipped_velocity(data, self.skipped(), obs);
    }

    fn tracked_position(&self, data: &SimData) -> [f64; 2] {
        [data.qpos()[0], 0.0]
    }

    fn reward(&self, data: &SimData, before: [f64; 2], after: [f64; 2], dt: f64, action: &[f32]) -> (f64, bool) {
        let x_velocity = (after[0] - before[0]) / dt;
        let healthy = self.is_healthy(data);
        let healthy_reward = if healthy { self.healthy_reward } else { 0.0 };
        let reward =
            (self.forward_reward_weight * x_velocity + healthy_reward) - control_cost(self.ctrl_cost_weight, action);
        (reward, !healthy && self.terminate_when_unhealthy)
    }
}

const OPTIONS: &[EnvOption] = &[
    frame_skip_option("4"),
    EnvOption::new("forward_reward_weight", "1.0", "weight of the forward velocity in the reward"),
    EnvOption::new("ctrl_cost_weight", "0.001", "weight of sum(action²) in the cost"),
    EnvOption::new("healthy_reward", "1.0", "reward per step while healthy"),
    EnvOption::new("terminate_when_unhealthy", "true", "end the episode when the walker is unhealthy"),
    EnvOption::new("healthy_z_range", "0.8:2", "open range (low:high) of the torso height"),
    EnvOption::new("healthy_angle_range", "-1:1", "open range (low:high) of the torso angle"),
    reset_noise_option("0.005"),
    EXCLUDE_POSITIONS_OPTION,
];

fn build(o: &EnvOptions, time_limit: bool) -> Result<Box<dyn Env>> {
    super::finish(Walker2dTask::from_options(o)?, time_limit)
}

/// The registry row of `Walker2d-v5`.
pub const WALKER2D_ENTRY: EnvEntry = EnvEntry {
    id: Walker2dTask::ID,
    description: "a planar biped walks forward without falling (MuJoCo)",
    options: OPTIONS,
    build,
};
