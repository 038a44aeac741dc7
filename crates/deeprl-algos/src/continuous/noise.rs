//! Exploration noise for deterministic actors (DDPG, TD3): independent Gaussian draws or a
//! temporally correlated Ornstein–Uhlenbeck process (as DDPG's paper and RL-Zoo's
//! MountainCarContinuous presets use: a car has to keep pushing one way to climb the hill).

use deeprl_core::seeding::DeepRng;
use serde::{Deserialize, Serialize};

use crate::harness::error::{HarnessError, Result};
use crate::nets::critic::fill_standard_normal;

/// Mean-reversion rate θ of the Ornstein–Uhlenbeck noise (SB3's default).
pub const OU_THETA: f64 = 0.15;
/// Time step dt of the Ornstein–Uhlenbeck noise (SB3's default).
pub const OU_DT: f64 = 1e-2;

/// Which noise a deterministic actor explores with (RL-Zoo's `noise_type`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum NoiseType {
    /// Independent N(0, σ²) per step and action coordinate.
    #[default]
    Normal,
    /// The Ornstein–Uhlenbeck process of [`OrnsteinUhlenbeck`] with σ the noise scale, reset to
    /// zero at each episode's start.
    OrnsteinUhlenbeck,
}

/// A mean-zero Ornstein–Uhlenbeck process per action coordinate, discretised as SB3's
/// `OrnsteinUhlenbeckActionNoise`: x ← x + θ (0 − x) dt + σ √dt ε, ε ~ N(0, 1). Each step keeps
/// a fraction 1 − θ dt of the last value, so the noise wanders slowly around zero.
#[derive(Clone, Debug, PartialEq)]
pub struct OrnsteinUhlenbeck {
    sigma: f32,
    theta: f32,
    dt: f32,
    state: Vec<f32>,
    eps: Vec<f32>,
}

impl OrnsteinUhlenbeck {
    /// Sets the current value (restoring a snapshot); errors on a width mismatch.
    pub fn set_state(&mut self, state: &[f32]) -> Result<()> {
        if state.len() != self.state.len() {
            return Err(HarnessError::InvalidArgument(format!(
                "OU noise of {} values restored into {}",
                state.len(),
                self.state.len()
            )));
        }
        self.state.copy_from_slice(state);
        Ok(())
    }

    /// The process for `dim` coordinates with scale `sigma`, rate `theta` and step `dt`
    /// (finite, σ ≥ 0, θ, dt > 0 and θ dt ≤ 1), starting at zero.
    pub fn new(dim: usize, sigma: f64, theta: f64, dt: f64) -> Result<Self> {
        if !(sigma.is_finite() && sigma >= 0.0) {
            return Err(HarnessError::InvalidArgument(format!("OU noise: sigma must be finite and >= 0, got {sigma}")));
        }
        if !(theta.is_finite() && dt.is_finite() && theta > 0.0 && dt > 0.0 && theta * dt <= 1.0) {
            return Err(HarnessError::InvalidArgument(format!(
                "OU noise: theta {theta} and dt {dt} must be positive with theta * dt <= 1"
            )));
        }
        Ok(Self { sigma: sigma as f32, theta: theta as f32, dt: dt as f32, state: vec![0.0; dim], eps: vec![0.0; dim] })
    }

    /// The current value of each coordinate.
    pub fn state(&self) -> &[f32] {
        &self.state
    }

    /// Back to zero (at an episode's start).
    pub fn reset(&mut self) {
        self.state.fill(0.0);
    }

    /// Advances one step with N(0, 1) draws from `rng` and returns the new value.
    pub fn sample(&mut self, rng: &mut DeepRng) -> &[f32] {
        fill_standard_normal(rng, &mut self.eps);
        let diffusion = self.sigma * self.dt.sqrt();
        for (x, &e) in self.state.iter_mut().zip(&self.eps) {
            *x += -self.theta * *x * self.dt + diffusion * e;
        }
        &self.state
    }
}
