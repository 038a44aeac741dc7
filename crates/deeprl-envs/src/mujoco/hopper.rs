//! `Hopper-v5`: a one-legged planar hopper hops forward; reward = forward velocity +
//! healthy reward − control cost; the episode ends when it leaves the healthy ranges.

use deeprl_core::seeding::DeepRng;
use deeprl_core::{Env, Result};
use mujoco_rs::prelude::MjModel;

use super::{
    EXCLUDE_POSITIONS_OPTION, MujocoTask, SimData, View, add_uniform_noise, control_cost, frame_skip_option, range_or,
    reset_noise_option, strictly_inside,
};
use crate::registry::{EnvEntry, EnvOption, EnvOptions};

/// `Hopper-v5`'s keyword arguments (Gymnasium's defaults in [`Default`]).
#[derive(Clone, Debug, PartialEq)]
pub struct HopperTask {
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
    /// Open range for every value of `(qpos ++ qvel)[2..]` ((-100, 100)).
    pub healthy_state_range: (f64, f64),
    /// Open range of the torso height `qpos[1]` ((0.7, inf)).
    pub healthy_z_range: (f64, f64),
    /// Open range of the torso angle `qpos[2]` ((-0.2, 0.2)).
    pub healthy_angle_range: (f64, f64),
    /// Half-width of the uniform qpos and qvel noise (5e-3).
    pub reset_noise_scale: f64,
    /// Leave the x position out of the observation (true).
    pub exclude_current_positions_from_observation: bool,
}

impl Default for HopperTask {
    fn default() -> Self {
        Self {
            frame_skip: 4,
            forward_reward_weight: 1.0,
            ctrl_cost_weight: 1e-3,
            healthy_reward: 1.0,
            terminate_when_unhealthy: true,
            healthy_state_range: (-100.0, 100.0),
            healthy_z_range: (0.7, f64::INFINITY),
            healthy_angle_range: (-0.2, 0.2),
            reset_noise_scale: 5e-3,
            exclude_current_positions_from_observation: true,
        }
    }
}

impl HopperTask {
    /// The task with registry options applied over the defaults.
    pub fn from_options(o: &EnvOptions) -> Result<Self> {
        let d = Self::default();
        Ok(Self {
            frame_skip: o.usize_or("frame_skip", d.frame_skip)?,
            forward_reward_weight: o.f64_or("forward_reward_weight", d.forward_reward_weight)?,
            ctrl_cost_weight: o.f64_or("ctrl_cost_weight", d.ctrl_cost_weight)?,
            healthy_reward: o.f64_or("healthy_reward", d.healthy_reward)?,
            terminate_when_unhealthy: o.bool_or("terminate_when_unhealthy", d.terminate_when_unhealthy)?,
            healthy_state_range: range_or(o, "healthy_state_range", d.healthy_state_range)?,
            healthy_z_range: range_or(o, "healthy_z_range", d.healthy_z_range)?,
            healthy_angle_range: range_or(o, "healthy_angle_range", d.healthy_angle_range)?,
            reset_noise_scale: o.f64_or("reset_noise_scale", d.reset_noise_scale)?,
            exclude_current_positions_from_observation: o
                .bool_or("exclude_current_positions_from_observation", d.exclude_current_positions_from_observation)?,
        })
    }

    /// Gymnasium's `is_healthy`: every state value past the x position and height, the
    /// height and the angle strictly inside their ranges.
    pub fn is_healthy(&self, data: &SimData) -> bool {
        let qpos = data.qpos();
        let state_ok = qpos[2..].iter().chain(data.qvel()).all(|v| strictly_inside(*v, self.healthy_state_range));
        state_ok && strictly_inside(qpos[1], self.healthy_z_range) && strictly_inside(qpos[2], self.healthy_angle_range)
    }

    fn skipped(&self) -> usize {
        usize::from(self.exclude_current_positions_from_observation)
    }
}

impl MujocoTask for HopperTask {
    const ID: &'static str = "Hopper-v5";
    const XML_NAME: &'static str = "hopper.xml";
    const XML: &'static str = include_str!("../../assets/mujoco/hopper.xml");
    const MAX_EPISODE_STEPS: usize = 1000;
    const REWARD_THRESHOLD: Option<f64> = Some(3800.0);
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

/// `qpos[skipped..] ++ clip(qvel, -10, 10)`, the observation of Hopper and Walker2d.
pub(super) fn write_position_and_clipped_velocity(data: &SimData, skipped: usize, obs: &mut [f64]) {
    let qpos = &data.qpos()[skipped..];
    let (pos, vel) = obs.split_at_mut(qpos.len());
    pos.copy_from_slice(qpos);
    for (o, v) in vel.iter_mut().zip(data.qvel()) {
        *o = v.clamp(-10.0, 10.0);
    }
}

const OPTIONS: &[EnvOption] = &[
    frame_skip_option("4"),
    EnvOption::new("forward_reward_weight", "1.0", "weight of the forward velocity in the reward"),
    EnvOption::new("ctrl_cost_weight", "0.001", "weight of sum(action²) in the cost"),
    EnvOption::new("healthy_reward", "1.0", "reward per step while healthy"),
    EnvOption::new("terminate_when_unhealthy", "true", "end the episode when the hopper is unhealthy"),
    EnvOption::new("healthy_state_range", "-100:100", "open range (low:high) for every state value past x and z"),
    EnvOption::new("healthy_z_range", "0.7:inf", "open range (low:high) of the torso height"),
    EnvOption::new("healthy_angle_range", "-0.2:0.2", "open range (low:high) of the torso angle"),
    reset_noise_option("0.005"),
    EXCLUDE_POSITIONS_OPTION,
];

fn build(o: &EnvOptions, time_limit: bool) -> Result<Box<dyn Env>> {
    super::finish(HopperTask::from_options(o)?, time_limit)
}

/// The registry row of `Hopper-v5`.
pub const HOPPER_ENTRY: EnvEntry = EnvEntry {
    id: HopperTask::ID,
    description: "a one-legged planar robot hops forward without falling (MuJoCo)",
    options: OPTIONS,
    build,
};
