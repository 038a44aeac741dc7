//! The physical parameters of a MuJoCo task that domain randomisation varies (notes §15.1c):
//! scales of every body's mass, every geom's sliding friction and every actuator's force, as
//! [`Env::parameters`](deeprl_core::Env::parameters) `mass_scale`, `friction_scale` and
//! `gain_scale` (1 is the vendored model). A scaled model is a copy of the shared compiled one
//! with the scaled constants and `mj_setConst`'s derived ones (subtree masses, inverse weights,
//! mean inertia) recomputed; the nominal scales use the shared model itself, so runs without
//! randomisation are the same as before bit for bit.

use std::sync::Arc;

use deeprl_core::{CoreError, Result};
use mujoco_rs::prelude::{MjData, MjModel};

/// Scales of a model's masses, frictions and actuator forces.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PhysicsScales {
    /// Every body's mass and rotational inertia (a uniformly denser robot).
    pub mass: f64,
    /// Every geom's sliding friction coefficient.
    pub friction: f64,
    /// Every actuator's force per unit of control (the transmission's gear: for the motors of
    /// these models, force = gain · control · gear, so it scales the force as the gain would).
    pub gain: f64,
}

impl Default for PhysicsScales {
    fn default() -> Self {
        Self { mass: 1.0, friction: 1.0, gain: 1.0 }
    }
}

impl PhysicsScales {
    /// The parameters by name, with their current values.
    pub fn parameters(&self) -> Vec<(&'static str, f64)> {
        vec![("mass_scale", self.mass), ("friction_scale", self.friction), ("gain_scale", self.gain)]
    }

    /// Sets `name` (checked by the caller against [`parameters`](Self::parameters)).
    pub fn set(&mut self, name: &str, value: f64) -> Result<()> {
        match name {
            "mass_scale" => self.mass = value,
            "friction_scale" => self.friction = value,
            "gain_scale" => self.gain = value,
            other => return Err(CoreError::InvalidArgument(format!("no MuJoCo physical parameter `{other}`"))),
        }
        Ok(())
    }

    /// Whether these are the vendored model's own values.
    pub fn is_nominal(&self) -> bool {
        *self == Self::default()
    }

    /// The model to simulate with these scales: `nominal` itself when they are all 1, else a
    /// scaled copy with its derived constants recomputed.
    pub fn model(&self, nominal: &Arc<MjModel>) -> Arc<MjModel> {
        if self.is_nominal() {
            return Arc::clone(nominal);
        }
        let mut model = (**nominal).clone();
        for (m, m0) in model.body_mass_mut().iter_mut().zip(nominal.body_mass()) {
            *m = m0 * self.mass;
        }
        for (i, i0) in model.body_inertia_mut().iter_mut().zip(nominal.body_inertia()) {
            *i = i0.map(|v| v * self.mass);
        }
        for (f, f0) in model.geom_friction_mut().iter_mut().zip(nominal.geom_friction()) {
            f[0] = f0[0] * self.friction;
        }
        for (g, g0) in model.actuator_gear_mut().iter_mut().zip(nominal.actuator_gear()) {
            *g = g0.map(|v| v * self.gain);
        }
        // Subtree masses, inverse weights and the mean inertia follow the masses.
        MjData::new(&mut model).set_const();
        Arc::new(model)
    }
}
