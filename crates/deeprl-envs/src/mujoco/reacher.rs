//! `Reacher-v5`: move a two-joint arm's fingertip to a random target in the plane; reward =
//! −distance − control cost, 50 steps an episode.

use deeprl_core::seeding::DeepRng;
use deeprl_core::{CoreError, Env, Result};
use mujoco_rs::prelude::{MjModel, MjtObjBase};

use super::{MujocoTask, SimData, View, frame_skip_option, sum_of_squares_f32, uniform};
use crate::registry::{EnvEntry, EnvOption, EnvOptions};

/// `Reacher-v5`'s keyword arguments (Gymnasium's defaults in [`Default`]).
#[derive(Clone, Debug, PartialEq)]
pub struct ReacherTask {
    /// Simulator steps per environment step (2).
    pub frame_skip: usize,
    /// Weight of the fingertip-target distance (1.0).
    pub reward_dist_weight: f64,
    /// Weight of `sum(action²)` (1.0).
    pub reward_control_weight: f64,
    fingertip: usize,
    target: usize,
}

impl Default for ReacherTask {
    fn default() -> Self {
        Self { frame_skip: 2, reward_dist_weight: 1.0, reward_control_weight: 1.0, fingertip: 0, target: 0 }
    }
}

impl ReacherTask {
    /// The task with registry options applied over the defaults.
    pub fn from_options(o: &EnvOptions) -> Result<Self> {
        let d = Self::default();
        Ok(Self {
            frame_skip: o.usize_or("frame_skip", d.frame_skip)?,
            reward_dist_weight: o.f64_or("reward_dist_weight", d.reward_dist_weight)?,
            reward_control_weight: o.f64_or("reward_control_weight", d.reward_control_weight)?,
            ..d
        })
    }

    /// `fingertip - target` (Gymnasium's `get_body_com` is the body frame's position).
    fn to_target(&self, data: &SimData) -> [f64; 3] {
        let (f, t) = (data.xpos()[self.fingertip], data.xpos()[self.target]);
        [f[0] - t[0], f[1] - t[1], f[2] - t[2]]
    }
}

/// The id of the body called `name`, or an error naming it.
pub(super) fn body_id(model: &MjModel, env: &str, name: &str) -> Result<usize> {
    model
        .name_to_id(MjtObjBase::mjOBJ_BODY, name)
        .ok_or_else(|| CoreError::InvalidArgument(format!("{env}: the model has no body named `{name}`")))
}

impl MujocoTask for ReacherTask {
    const ID: &'static str = "Reacher-v5";
    const XML_NAME: &'static str = "reacher.xml";
    const XML: &'static str = include_str!("../../assets/mujoco/reacher.xml");
    const MAX_EPISODE_STEPS: usize = 50;
    const REWARD_THRESHOLD: Option<f64> = Some(-3.75);
    const VIEW: View = View::top(0.6, false);

    fn frame_skip(&self) -> usize {
        self.frame_skip
    }

    fn prepare(&mut self, model: &MjModel) -> Result<()> {
        self.fingertip = body_id(model, Self::ID, "fingertip")?;
        self.target = body_id(model, Self::ID, "target")?;
        Ok(())
    }

    fn observation_dim(&self, model: &MjModel) -> usize {
        // cos and sin of the two arm angles, the target's qpos, the arm's velocities, and
        // the fingertip-to-target vector in the plane.
        4 + (model.nq() as usize - 2) + 2 + 2
    }

    fn reset_state(&self, rng: &mut DeepRng, qpos: &mut [f64], qvel: &mut [f64]) {
        for q in qpos.iter_mut() {
            *q += uniform(rng, -0.1, 0.1);
        }
        let goal = loop {
            let goal = [uniform(rng, -0.2, 0.2), uniform(rng, -0.2, 0.2)];
            if goal[0].hypot(goal[1]) < 0.2 {
                break goal;
            }
        };
        let n = qpos.len();
        qpos[n - 2..].copy_from_slice(&goal);
        for v in qvel.iter_mut() {
            *v += uniform(rng, -0.005, 0.005);
        }
        let n = qvel.len();
        qvel[n - 2..].fill(0.0);
    }

    fn write_observation(&self, data: &SimData, obs: &mut [f64]) {
        let qpos = data.qpos();
        let d = self.to_target(data);
        let values = qpos[..2]
            .iter()
            .map(|q| q.cos())
            .chain(qpos[..2].iter().map(|q| q.sin()))
            .chain(qpos[2..].iter().copied())
            .chain(data.qvel()[..2].iter().copied())
            .chain(d[..2].iter().copied());
        for (o, v) in obs.iter_mut().zip(values) {
            *o = v;
        }
    }

    fn reward(&self, data: &SimData, _: [f64; 2], _: [f64; 2], _: f64, action: &[f32]) -> (f64, bool) {
        let d = self.to_target(data);
        let reward_dist = -(d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt() * self.reward_dist_weight;
        // NumPy keeps `-sum(action²) * weight` in float32.
        let reward_ctrl = -sum_of_squares_f32(action) * self.reward_control_weight as f32;
        (reward_dist + f64::from(reward_ctrl), false)
    }
}

const OPTIONS: &[EnvOption] = &[
    frame_skip_option("2"),
    EnvOption::new("reward_dist_weight", "1.0", "weight of the fingertip-target distance"),
    EnvOption::new("reward_control_weight", "1.0", "weight of sum(action²)"),
];

fn build(o: &EnvOptions, time_limit: bool) -> Result<Box<dyn Env>> {
    super::finish(ReacherTask::from_options(o)?, time_limit)
}

/// The registry row of `Reacher-v5`.
pub const REACHER_ENTRY: EnvEntry = EnvEntry {
    id: ReacherTask::ID,
    description: "reach a random target with a two-joint arm; reward = -distance - control cost (MuJoCo)",
    options: OPTIONS,
    build,
};
