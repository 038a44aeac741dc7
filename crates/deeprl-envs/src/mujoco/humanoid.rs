//! `Humanoid-v5`: a 3-D humanoid walks forward; reward = forward velocity of the centre of
//! mass + healthy reward − control cost − contact cost; the episode ends when it falls.

use deeprl_core::seeding::DeepRng;
use deeprl_core::{Env, Result};
use mujoco_rs::prelude::MjModel;

use super::{
    EXCLUDE_POSITIONS_OPTION, MujocoTask, SimData, View, add_uniform_noise, frame_skip_option, numpy_sum, range_or,
    reset_noise_option, strictly_inside,
};
use crate::registry::{EnvEntry, EnvOption, EnvOptions};

/// `Humanoid-v5`'s keyword arguments (Gymnasium's defaults in [`Default`]).
#[derive(Clone, Debug, PartialEq)]
pub struct HumanoidTask {
    /// Simulator steps per environment step (5).
    pub frame_skip: usize,
    /// Weight of the centre of mass's forward velocity (1.25).
    pub forward_reward_weight: f64,
    /// Weight of `sum(ctrl²)` (0.1).
    pub ctrl_cost_weight: f64,
    /// Weight of the sum of squared contact forces (5e-7).
    pub contact_cost_weight: f64,
    /// Range the contact cost is clipped to ((-inf, 10)).
    pub contact_cost_range: (f64, f64),
    /// Reward per step while healthy (5.0).
    pub healthy_reward: f64,
    /// End the episode when unhealthy (true).
    pub terminate_when_unhealthy: bool,
    /// Open range of the torso height `qpos[2]` ((1, 2)).
    pub healthy_z_range: (f64, f64),
    /// Half-width of the uniform qpos and qvel noise (0.01).
    pub reset_noise_scale: f64,
    /// Leave the x and y positions out of the observation (true).
    pub exclude_current_positions_from_observation: bool,
    /// Append `cinert[1..]` (true).
    pub include_cinert_in_observation: bool,
    /// Append `cvel[1..]` (true).
    pub include_cvel_in_observation: bool,
    /// Append `qfrc_actuator[6..]` (true).
    pub include_qfrc_actuator_in_observation: bool,
    /// Append `cfrc_ext[1..]` (true).
    pub include_cfrc_ext_in_observation: bool,
}

impl Default for HumanoidTask {
    fn default() -> Self {
        Self {
            frame_skip: 5,
            forward_reward_weight: 1.25,
            ctrl_cost_weight: 0.1,
            contact_cost_weight: 5e-7,
            contact_cost_range: (f64::NEG_INFINITY, 10.0),
            healthy_reward: 5.0,
            terminate_when_unhealthy: true,
            healthy_z_range: (1.0, 2.0),
            reset_noise_scale: 1e-2,
            exclude_current_positions_from_observation: true,
            include_cinert_in_observation: true,
            include_cvel_in_observation: true,
            include_qfrc_actuator_in_observation: true,
            include_cfrc_ext_in_observation: true,
        }
    }
}

impl HumanoidTask {
    /// The task with registry options applied over the defaults.
    pub fn from_options(o: &EnvOptions) -> Result<Self> {
        let d = Self::default();
        Ok(Self {
            frame_skip: o.usize_or("frame_skip", d.frame_skip)?,
            forward_reward_weight: o.f64_or("forward_reward_weight", d.forward_reward_weight)?,
            ctrl_cost_weight: o.f64_or("ctrl_cost_weight", d.ctrl_cost_weight)?,
            contact_cost_weight: o.f64_or("contact_cost_weight", d.contact_cost_weight)?,
            contact_cost_range: range_or(o, "contact_cost_range", d.contact_cost_range)?,
            healthy_reward: o.f64_or("healthy_reward", d.healthy_reward)?,
            terminate_when_unhealthy: o.bool_or("terminate_when_unhealthy", d.terminate_when_unhealthy)?,
            healthy_z_range: range_or(o, "healthy_z_range", d.healthy_z_range)?,
            reset_noise_scale: o.f64_or("reset_noise_scale", d.reset_noise_scale)?,
            exclude_current_positions_from_observation: o
                .bool_or("exclude_current_positions_from_observation", d.exclude_current_positions_from_observation)?,
            include_cinert_in_observation: o
                .bool_or("include_cinert_in_observation", d.include_cinert_in_observation)?,
            include_cvel_in_observation: o.bool_or("include_cvel_in_observation", d.include_cvel_in_observation)?,
            include_qfrc_actuator_in_observation: o
                .bool_or("include_qfrc_actuator_in_observation", d.include_qfrc_actuator_in_observation)?,
            include_cfrc_ext_in_observation: o
                .bool_or("include_cfrc_ext_in_observation", d.include_cfrc_ext_in_observation)?,
        })
    }

    /// Gymnasium's `is_healthy`: the torso height strictly inside its range.
    pub fn is_healthy(&self, data: &SimData) -> bool {
        strictly_inside(data.qpos()[2], self.healthy_z_range)
    }

    fn skipped(&self) -> usize {
        2 * usize::from(self.exclude_current_positions_from_observation)
    }
}

impl MujocoTask for HumanoidTask {
    const ID: &'static str = "Humanoid-v5";
    const XML_NAME: &'static str = "humanoid.xml";
    const XML: &'static str = include_str!("../../assets/mujoco/humanoid.xml");
    const MAX_EPISODE_STEPS: usize = 1000;
    const REWARD_THRESHOLD: Option<f64> = None;
    const VIEW: View = View::side(4.0, 1.0);
    const READS_CONTACT_FORCES: bool = true;

    fn frame_skip(&self) -> usize {
        self.frame_skip
    }

    fn observation_dim(&self, model: &MjModel) -> usize {
        let (nq, nv, bodies) = (model.nq() as usize, model.nv() as usize, model.nbody() as usize - 1);
        let flag = usize::from;
        nq + nv - self.skipped()
            + 10 * bodies * flag(self.include_cinert_in_observation)
            + 6 * bodies * flag(self.include_cvel_in_observation)
            + (nv - 6) * flag(self.include_qfrc_actuator_in_observation)
            + 6 * bodies * flag(self.include_cfrc_ext_in_observation)
    }

    fn reset_state(&self, rng: &mut DeepRng, qpos: &mut [f64], qvel: &mut [f64]) {
        add_uniform_noise(rng, qpos, self.reset_noise_scale);
        add_uniform_noise(rng, qvel, self.reset_noise_scale);
    }

    fn write_observation(&self, data: &SimData, obs: &mut [f64]) {
        let empty: &[f64] = &[];
        let cinert = if self.include_cinert_in_observation { data.cinert()[1..].as_flattened() } else { empty };
        let cvel = if self.include_cvel_in_observation { data.cvel()[1..].as_flattened() } else { empty };
        let actuator = if self.include_qfrc_actuator_in_observation { &data.qfrc_actuator()[6..] } else { empty };
        let cfrc = if self.include_cfrc_ext_in_observation { data.cfrc_ext()[1..].as_flattened() } else { empty };
        let values = data.qpos()[self.skipped()..]
            .iter()
            .chain(data.qvel())
            .chain(cinert)
            .chain(cvel)
            .chain(actuator)
            .chain(cfrc);
        for (o, v) in obs.iter_mut().zip(values) {
            *o = *v;
        }
    }

    /// Gymnasium's `mass_center`: the mass-weighted mean of the bodies' centres of mass.
    fn tracked_position(&self, data: &SimData) -> [f64; 2] {
        let mass = data.model().body_mass();
        let xipos = data.xipos();
        let mut num = [0.0; 2];
        for (m, p) in mass.iter().zip(xipos) {
            num[0] += m * p[0];
            num[1] += m * p[1];
        }
        let total = numpy_sum(mass.len(), &|i| mass[i]);
        [num[0] / total, num[1] / total]
    }

    fn reward(&self, data: &SimData, before: [f64; 2], after: [f64; 2], dt: f64, _action: &[f32]) -> (f64, bool) {
        let x_velocity = (after[0] - before[0]) / dt;
        let healthy = self.is_healthy(data);
        let healthy_reward = if healthy { self.healthy_reward } else { 0.0 };
        // Humanoid's control cost reads the f64 controls, not the float32 action.
        let ctrl = data.ctrl();
        let ctrl_cost = self.ctrl_cost_weight * numpy_sum(ctrl.len(), &|i| ctrl[i] * ctrl[i]);
        let forces = data.cfrc_ext();
        let squares = numpy_sum(forces.len() * 6, &|i| forces[i / 6][i % 6] * forces[i / 6][i % 6]);
        let contact_cost =
            (self.contact_cost_weight * squares).clamp(self.contact_cost_range.0, self.contact_cost_range.1);
        let reward = (self.forward_reward_weight * x_velocity + healthy_reward) - (ctrl_cost + contact_cost);
        (reward, !healthy && self.terminate_when_unhealthy)
    }
}

const OPTIONS: &[EnvOption] = &[
    frame_skip_option("5"),
    EnvOption::new("forward_reward_weight", "1.25", "weight of the forward velocity in the reward"),
    EnvOption::new("ctrl_cost_weight", "0.1", "weight of sum(ctrl²) in the cost"),
    EnvOption::new("contact_cost_weight", "5e-7", "weight of the squared contact forces in the cost"),
    EnvOption::new("contact_cost_range", "-inf:10", "range (low:high) the contact cost is clipped to"),
    EnvOption::new("healthy_reward", "5.0", "reward per step while healthy"),
    EnvOption::new("terminate_when_unhealthy", "true", "end the episode when the humanoid is unhealthy"),
    EnvOption::new("healthy_z_range", "1:2", "open range (low:high) of the torso height"),
    reset_noise_option("0.01"),
    EXCLUDE_POSITIONS_OPTION,
    EnvOption::new("include_cinert_in_observation", "true", "append the bodies' com-based inertia"),
    EnvOption::new("include_cvel_in_observation", "true", "append the bodies' com-based velocities"),
    EnvOption::new("include_qfrc_actuator_in_observation", "true", "append the actuator forces in joint space"),
    EnvOption::new("include_cfrc_ext_in_observation", "true", "append the bodies' external contact forces"),
];

fn build(o: &EnvOptions, time_limit: bool) -> Result<Box<dyn Env>> {
    super::finish(HumanoidTask::from_options(o)?, time_limit)
}

/// The registry row of `Humanoid-v5`.
pub const HUMANOID_ENTRY: EnvEntry = EnvEntry {
    id: HumanoidTask::ID,
    description: "a 3-D humanoid walks forward without falling (MuJoCo)",
    options: OPTIONS,
    build,
};
