//! `Swimmer-v5`: a three-link swimmer in a viscous fluid moves forward; reward = forward
//! velocity − control cost.

use deeprl_core::seeding::DeepRng;
use deeprl_core::{Env, Result};
use mujoco_rs::prelude::MjModel;

use super::{
    EXCLUDE_POSITIONS_OPTION, MujocoTask, SimData, View, add_uniform_noise, control_cost, frame_skip_option,
    reset_noise_option,
};
use crate::registry::{EnvEntry, EnvOption, EnvOptions};

/// `Swimmer-v5`'s keyword arguments (Gymnasium's defaults in [`Default`]).
#[derive(Clone, Debug, PartialEq)]
pub struct SwimmerTask {
    /// Simulator steps per environment step (4).
    pub frame_skip: usize,
    /// Weight of the forward velocity (1.0).
    pub forward_reward_weight: f64,
    /// Weight of `sum(action²)` (1e-4).
    pub ctrl_cost_weight: f64,
    /// Half-width of the uniform qpos and qvel noise (0.1).
    pub reset_noise_scale: f64,
    /// Leave the x and y positions out of the observation (true).
    pub exclude_current_positions_from_observation: bool,
}

impl Default for SwimmerTask {
    fn default() -> Self {
        Self {
            frame_skip: 4,
            forward_reward_weight: 1.0,
            ctrl_cost_weight: 1e-4,
            reset_noise_scale: 0.1,
            exclude_current_positions_from_observation: true,
        }
    }
}

impl SwimmerTask {
    /// The task with registry options applied over the defaults.
    pub fn from_options(o: &EnvOptions) -> Result<Self> {
        let d = Self::default();
        Ok(Self {
            frame_skip: o.usize_or("frame_skip", d.frame_skip)?,
            forward_reward_weight: o.f64_or("forward_reward_weight", d.forward_reward_weight)?,
            ctrl_cost_weight: o.f64_or("ctrl_cost_weight", d.ctrl_cost_weight)?,
            reset_noise_scale: o.f64_or("reset_noise_scale", d.reset_noise_scale)?,
            exclude_current_positions_from_observation: o
                .bool_or("exclude_current_positions_from_observation", d.exclude_current_positions_from_observation)?,
        })
    }

    fn skipped(&self) -> usize {
        2 * usize::from(self.exclude_current_positions_from_observation)
    }
}

impl MujocoTask for SwimmerTask {
    const ID: &'static str = "Swimmer-v5";
    const XML_NAME: &'static str = "swimmer.xml";
    const XML: &'static str = include_str!("../../assets/mujoco/swimmer.xml");
    const MAX_EPISODE_STEPS: usize = 1000;
    const REWARD_THRESHOLD: Option<f64> = Some(360.0);
    const VIEW: View = View::top(6.0, true);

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
        let qpos = &data.qpos()[self.skipped()..];
        let (pos, vel) = obs.split_at_mut(qpos.len());
        pos.copy_from_slice(qpos);
        vel.copy_from_slice(data.qvel());
    }

    fn tracked_position(&self, data: &SimData) -> [f64; 2] {
        [data.qpos()[0], data.qpos()[1]]
    }

    fn reward(&self, _data: &SimData, before: [f64; 2], after: [f64; 2], dt: f64, action: &[f32]) -> (f64, bool) {
        let x_velocity = (after[0] - before[0]) / dt;
        (self.forward_reward_weight * x_velocity - control_cost(self.ctrl_cost_weight, action), false)
    }
}

const OPTIONS: &[EnvOption] = &[
    frame_skip_option("4"),
    EnvOption::new("forward_reward_weight", "1.0", "weight of the forward velocity in the reward"),
    EnvOption::new("ctrl_cost_weight", "0.0001", "weight of sum(action²) in the cost"),
    reset_noise_option("0.1"),
    EXCLUDE_POSITIONS_OPTION,
];

fn build(o: &EnvOptions, time_limit: bool) -> Result<Box<dyn Env>> {
    super::finish(SwimmerTask::from_options(o)?, time_limit)
}

/// The registry row of `Swimmer-v5`.
pub const SWIMMER_ENTRY: EnvEntry = EnvEntry {
    id: SwimmerTask::ID,
    description: "a three-link swimmer in a viscous fluid swims forward (MuJoCo)",
    options: OPTIONS,
    build,
};
