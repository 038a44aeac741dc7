//! `InvertedDoublePendulum-v5`: keep a two-link pole upright on a cart; the episode ends
//! when the tip falls to a height of 1.

use deeprl_core::seeding::DeepRng;
use deeprl_core::{Env, Result};
use mujoco_rs::prelude::MjModel;

use super::{MujocoTask, SimData, View, add_normal_noise, add_uniform_noise, frame_skip_option, reset_noise_option};
use crate::registry::{EnvEntry, EnvOption, EnvOptions};

/// `InvertedDoublePendulum-v5`'s keyword arguments (Gymnasium's defaults in [`Default`]).
#[derive(Clone, Debug, PartialEq)]
pub struct InvertedDoublePendulumTask {
    /// Simulator steps per environment step (5).
    pub frame_skip: usize,
    /// Reward per step while the tip is above height 1 (10).
    pub healthy_reward: f64,
    /// Half-width of the uniform qpos noise and scale of the normal qvel noise (0.1).
    pub reset_noise_scale: f64,
}

impl Default for InvertedDoublePendulumTask {
    fn default() -> Self {
        Self { frame_skip: 5, healthy_reward: 10.0, reset_noise_scale: 0.1 }
    }
}

impl InvertedDoublePendulumTask {
    /// The task with registry options applied over the defaults.
    pub fn from_options(o: &EnvOptions) -> Result<Self> {
        let d = Self::default();
        Ok(Self {
            frame_skip: o.usize_or("frame_skip", d.frame_skip)?,
            healthy_reward: o.f64_or("healthy_reward", d.healthy_reward)?,
            reset_noise_scale: o.f64_or("reset_noise_scale", d.reset_noise_scale)?,
        })
    }
}

impl MujocoTask for InvertedDoublePendulumTask {
    const ID: &'static str = "InvertedDoublePendulum-v5";
    const XML_NAME: &'static str = "inverted_double_pendulum.xml";
    const XML: &'static str = include_str!("../../assets/mujoco/inverted_double_pendulum.xml");
    const MAX_EPISODE_STEPS: usize = 1000;
    const REWARD_THRESHOLD: Option<f64> = Some(9100.0);
    const VIEW: View = View::fixed_side(3.0, 0.5);

    fn frame_skip(&self) -> usize {
        self.frame_skip
    }

    fn observation_dim(&self, model: &MjModel) -> usize {
        // x, sin and cos of the hinge angles, velocities, one constraint force.
        1 + 2 * (model.nq() as usize - 1) + model.nv() as usize + 1
    }

    fn reset_state(&self, rng: &mut DeepRng, qpos: &mut [f64], qvel: &mut [f64]) {
        add_uniform_noise(rng, qpos, self.reset_noise_scale);
        add_normal_noise(rng, qvel, self.reset_noise_scale);
    }

    fn write_observation(&self, data: &SimData, obs: &mut [f64]) {
        let qpos = data.qpos();
        let hinges = &qpos[1..];
        let values = std::iter::once(qpos[0])
            .chain(hinges.iter().map(|q| q.sin()))
            .chain(hinges.iter().map(|q| q.cos()))
            .chain(data.qvel().iter().map(|v| v.clamp(-10.0, 10.0)))
            .chain(std::iter::once(data.qfrc_constraint()[0].clamp(-10.0, 10.0)));
        for (o, v) in obs.iter_mut().zip(values) {
            *o = v;
        }
    }

    fn reward(&self, data: &SimData, _: [f64; 2], _: [f64; 2], _: f64, _: &[f32]) -> (f64, bool) {
        let [x, _, y] = data.site_xpos()[0];
        let terminated = y <= 1.0;
        let (v1, v2) = (data.qvel()[1], data.qvel()[2]);
        let dist_penalty = 0.01 * x * x + (y - 2.0) * (y - 2.0);
        let vel_penalty = 0.001 * v1 * v1 + 0.005 * v2 * v2;
        let alive_bonus = if terminated { 0.0 } else { self.healthy_reward };
        (alive_bonus - dist_penalty - vel_penalty, terminated)
    }
}

const OPTIONS: &[EnvOption] = &[
    frame_skip_option("5"),
    EnvOption::new("healthy_reward", "10.0", "reward per step while the tip is above height 1"),
    reset_noise_option("0.1"),
];

fn build(o: &EnvOptions, time_limit: bool) -> Result<Box<dyn Env>> {
    super::finish(InvertedDoublePendulumTask::from_options(o)?, time_limit)
}

/// The registry row of `InvertedDoublePendulum-v5`.
pub const INVERTED_DOUBLE_PENDULUM_ENTRY: EnvEntry = EnvEntry {
    id: InvertedDoublePendulumTask::ID,
    description: "balance a two-link pole on a cart; reward for keeping the tip high (MuJoCo)",
    options: OPTIONS,
    build,
};
