//! `Ant-v5`: a four-legged ant walks forward; reward = forward velocity + healthy reward −
//! control cost − contact cost; the observation includes the clipped contact forces.

use deeprl_core::seeding::DeepRng;
use deeprl_core::{CoreError, Env, Result};
use mujoco_rs::prelude::MjModel;

use super::reacher::body_id;
use super::{
    EXCLUDE_POSITIONS_OPTION, MujocoTask, SimData, View, add_normal_noise, add_uniform_noise, control_cost,
    frame_skip_option, numpy_sum, range_or, reset_noise_option,
};
use crate::registry::{EnvEntry, EnvOption, EnvOptions};

/// `Ant-v5`'s keyword arguments (Gymnasium's defaults in [`Default`]).
#[derive(Clone, Debug, PartialEq)]
pub struct AntTask {
    /// Simulator steps per environment step (5).
    pub frame_skip: usize,
    /// Weight of the forward velocity (1.0).
    pub forward_reward_weight: f64,
    /// Weight of `sum(action²)` (0.5).
    pub ctrl_cost_weight: f64,
    /// Weight of the sum of squared clipped contact forces (5e-4).
    pub contact_cost_weight: f64,
    /// Reward per step while healthy (1.0).
    pub healthy_reward: f64,
    /// The body whose x-y motion is the forward velocity: an id or a name ("1", the torso).
    pub main_body: String,
    /// End the episode when unhealthy (true).
    pub terminate_when_unhealthy: bool,
    /// Closed range of the torso height `qpos[2]` ([0.2, 1.0]).
    pub healthy_z_range: (f64, f64),
    /// Range the contact forces are clipped to ((-1, 1)).
    pub contact_force_range: (f64, f64),
    /// Half-width of the uniform qpos noise and scale of the normal qvel noise (0.1).
    pub reset_noise_scale: f64,
    /// Leave the x and y positions out of the observation (true).
    pub exclude_current_positions_from_observation: bool,
    /// Append the clipped contact forces `cfrc_ext[1..]` to the observation (true).
    pub include_cfrc_ext_in_observation: bool,
    main_body_id: usize,
}

impl Default for AntTask {
    fn default() -> Self {
        Self {
            frame_skip: 5,
            forward_reward_weight: 1.0,
            ctrl_cost_weight: 0.5,
            contact_cost_weight: 5e-4,
            healthy_reward: 1.0,
            main_body: "1".to_string(),
            terminate_when_unhealthy: true,
            healthy_z_range: (0.2, 1.0),
            contact_force_range: (-1.0, 1.0),
            reset_noise_scale: 0.1,
            exclude_current_positions_from_observation: true,
            include_cfrc_ext_in_observation: true,
            main_body_id: 1,
        }
    }
}

impl AntTask {
    /// The task with registry options applied over the defaults.
    pub fn from_options(o: &EnvOptions) -> Result<Self> {
        let d = Self::default();
        Ok(Self {
            frame_skip: o.usize_or("frame_skip", d.frame_skip)?,
            forward_reward_weight: o.f64_or("forward_reward_weight", d.forward_reward_weight)?,
            ctrl_cost_weight: o.f64_or("ctrl_cost_weight", d.ctrl_cost_weight)?,
            contact_cost_weight: o.f64_or("contact_cost_weight", d.contact_cost_weight)?,
            healthy_reward: o.f64_or("healthy_reward", d.healthy_reward)?,
            main_body: o.str_or("main_body", &d.main_body).to_string(),
            terminate_when_unhealthy: o.bool_or("terminate_when_unhealthy", d.terminate_when_unhealthy)?,
            healthy_z_range: range_or(o, "healthy_z_range", d.healthy_z_range)?,
            contact_force_range: range_or(o, "contact_force_range", d.contact_force_range)?,
            reset_noise_scale: o.f64_or("reset_noise_scale", d.reset_noise_scale)?,
            exclude_current_positions_from_observation: o
                .bool_or("exclude_current_positions_from_observation", d.exclude_current_positions_from_observation)?,
            include_cfrc_ext_in_observation: o
                .bool_or("include_cfrc_ext_in_observation", d.include_cfrc_ext_in_observation)?,
            ..d
        })
    }

    /// Gymnasium's `is_healthy`: a finite state and the torso height inside its closed range.
    pub fn is_healthy(&self, data: &SimData) -> bool {
        let finite = data.qpos().iter().chain(data.qvel()).all(|v| v.is_finite());
        let z = data.qpos()[2];
        finite && self.healthy_z_range.0 <= z && z <= self.healthy_z_range.1
    }

    fn clipped_force(&self, v: f64) -> f64 {
        v.clamp(self.contact_force_range.0, self.contact_force_range.1)
    }

    fn skipped(&self) -> usize {
        2 * usize::from(self.exclude_current_positions_from_observation)
    }
}

impl MujocoTask for AntTask {
    const ID: &'static str = "Ant-v5";
    const XML_NAME: &'static str = "ant.xml";
    const XML: &'static str = include_str!("../../assets/mujoco/ant.xml");
    const MAX_EPISODE_STEPS: usize = 1000;
    const REWARD_THRESHOLD: Option<f64> = Some(6000.0);
    const VIEW: View = View::side(5.0, 0.5);
    const READS_CONTACT_FORCES: bool = true;

    fn frame_skip(&self) -> usize {
        self.frame_skip
    }

    fn prepare(&mut self, model: &MjModel) -> Result<()> {
        let nbody = model.nbody() as usize;
        self.main_body_id = match self.main_body.parse::<usize>() {
            Ok(id) if id < nbody => id,
            Ok(id) => {
                return Err(CoreError::InvalidArgument(format!(
                    "{}: main_body {id} is out of range: the model has {nbody} bodies",
                    Self::ID
                )));
            }
            Err(_) => body_id(model, Self::ID, &self.main_body)?,
        };
        Ok(())
    }

    fn observation_dim(&self, model: &MjModel) -> usize {
        let forces = 6 * (model.nbody() as usize - 1) * usize::from(self.include_cfrc_ext_in_observation);
        (model.nq() + model.nv()) as usize - self.skipped() + forces
    }

    fn reset_state(&self, rng: &mut DeepRng, qpos: &mut [f64], qvel: &mut [f64]) {
        add_uniform_noise(rng, qpos, self.reset_noise_scale);
        add_normal_noise(rng, qvel, self.reset_noise_scale);
    }

    fn write_observation(&self, data: &SimData, obs: &mut [f64]) {
        let qpos = &data.qpos()[self.skipped()..];
        let (pos, rest) = obs.split_at_mut(qpos.len());
        pos.copy_from_slice(qpos);
        let (vel, forces) = rest.split_at_mut(data.qvel().len());
        vel.copy_from_slice(data.qvel());
        if self.include_cfrc_ext_in_observation {
            for (o, v) in forces.iter_mut().zip(data.cfrc_ext()[1..].iter().flatten()) {
                *o = self.clipped_force(*v);
            }
        }
    }

    fn tracked_position(&self, data: &SimData) -> [f64; 2] {
        let p = data.xpos()[self.main_body_id];
        [p[0], p[1]]
    }

    fn reward(&self, data: &SimData, before: [f64; 2], after: [f64; 2], dt: f64, action: &[f32]) -> (f64, bool) {
        let x_velocity = (after[0] - before[0]) / dt;
        let healthy = self.is_healthy(data);
        let healthy_reward = if healthy { self.healthy_reward } else { 0.0 };
        let forces = data.cfrc_ext();
        let squares = numpy_sum(forces.len() * 6, &|i| {
            let f = self.clipped_force(forces[i / 6][i % 6]);
            f * f
        });
        let contact_cost = self.contact_cost_weight * squares;
        let costs = control_cost(self.ctrl_cost_weight, action) + contact_cost;
        let reward = (x_velocity * self.forward_reward_weight + healthy_reward) - costs;
        (reward, !healthy && self.terminate_when_unhealthy)
    }
}

const OPTIONS: &[EnvOption] = &[
    frame_skip_option("5"),
    EnvOption::new("forward_reward_weight", "1.0", "weight of the forward velocity in the reward"),
    EnvOption::new("ctrl_cost_weight", "0.5", "weight of sum(action²) in the cost"),
    EnvOption::new("contact_cost_weight", "0.0005", "weight of the squared clipped contact forces in the cost"),
    EnvOption::new("healthy_reward", "1.0", "reward per step while healthy"),
    EnvOption::new("main_body", "1", "body (id or name) whose motion is the forward velocity"),
    EnvOption::new("terminate_when_unhealthy", "true", "end the episode when the ant is unhealthy"),
    EnvOption::new("healthy_z_range", "0.2:1", "closed range (low:high) of the torso height"),
    EnvOption::new("contact_force_range", "-1:1", "range (low:high) the contact forces are clipped to"),
    reset_noise_option("0.1"),
    EXCLUDE_POSITIONS_OPTION,
    EnvOption::new("include_cfrc_ext_in_observation", "true", "append the clipped contact forces to the observation"),
];

fn build(o: &EnvOptions, time_limit: bool) -> Result<Box<dyn Env>> {
    super::finish(AntTask::from_options(o)?, time_limit)
}

/// The registry row of `Ant-v5`.
pub const ANT_ENTRY: EnvEntry = EnvEntry {
    id: AntTask::ID,
    description: "a four-legged ant walks forward without flipping (MuJoCo)",
    options: OPTIONS,
    build,
};
