//! `InvertedPendulum-v5`: keep a pole upright on a cart; +1 per step while |angle| ≤ 0.2.

use deeprl_core::seeding::DeepRng;
use deeprl_core::{Env, Result};
use mujoco_rs::prelude::MjModel;

use super::{MujocoTask, SimData, View, add_uniform_noise, frame_skip_option, reset_noise_option};
use crate::registry::{EnvEntry, EnvOption, EnvOptions};

/// `InvertedPendulum-v5`'s keyword arguments (Gymnasium's defaults in [`Default`]).
#[derive(Clone, Debug, PartialEq)]
pub struct InvertedPendulumTask {
    /// Simulator steps per environment step (2).
    pub frame_skip: usize,
    /// Half-width of the uniform qpos and qvel noise (0.01).
    pub reset_noise_scale: f64,
}

impl Default for InvertedPendulumTask {
    fn default() -> Self {
        Self { frame_skip: 2, reset_noise_scale: 0.01 }
    }
}

impl InvertedPendulumTask {
    /// The task with registry options applied over the defaults.
    pub fn from_options(o: &EnvOptions) -> Result<Self> {
        let d = Self::default();
        Ok(Self {
            frame_skip: o.usize_or("frame_skip", d.frame_skip)?,
            reset_noise_scale: o.f64_or("reset_noise_scale", d.reset_noise_scale)?,
        })
    }
}

impl MujocoTask for InvertedPendulumTask {
    const ID: &'static str = "InvertedPendulum-v5";
    const XML_NAME: &'static str = "inverted_pendulum.xml";
    const XML: &'static str = include_str!("../../assets/mujoco/inverted_pendulum.xml");
    const MAX_EPISODE_STEPS: usize = 1000;
    const REWARD_THRESHOLD: Option<f64> = Some(950.0);
    const VIEW: View = View::fixed_side(2.6, 0.2);

    fn frame_skip(&self) -> usize {
        self.frame_skip
    }

    fn observation_dim(&self, model: &MjModel) -> usize {
        (model.nq() + model.nv()) as usize
    }

    fn reset_state(&self, rng: &mut DeepRng, qpos: &mut [f64], qvel: &mut [f64]) {
        add_uniform_noise(rng, qpos, self.reset_noise_scale);
        add_uniform_noise(rng, qvel, self.reset_noise_scale);
    }

    fn write_observation(&self, data: &SimData, obs: &mut [f64]) {
        let (pos, vel) = obs.split_at_mut(data.qpos().len());
        pos.copy_from_slice(data.qpos());
        vel.copy_from_slice(data.qvel());
    }

    fn reward(&self, data: &SimData, _: [f64; 2], _: [f64; 2], _: f64, _: &[f32]) -> (f64, bool) {
        let finite = data.qpos().iter().chain(data.qvel()).all(|v| v.is_finite());
        let terminated = !finite || data.qpos()[1].abs() > 0.2;
        (if terminated { 0.0 } else { 1.0 }, terminated)
    }
}

const OPTIONS: &[EnvOption] = &[frame_skip_option("2"), reset_noise_option("0.01")];

fn build(o: &EnvOptions, time_limit: bool) -> Result<Box<dyn Env>> {
    super::finish(InvertedPendulumTask::from_options(o)?, time_limit)
}

/// The registry row of `InvertedPendulum-v5`.
pub const INVERTED_PENDULUM_ENTRY: EnvEntry = EnvEntry {
    id: InvertedPendulumTask::ID,
    description: "balance a pole on a cart with a continuous force; +1 per step (MuJoCo)",
    options: OPTIONS,
    build,
};
