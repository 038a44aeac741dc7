//! A task built to show compounding error (notes §2.1): a walker on a tightrope in a gusty
//! wind, with a scripted expert that keeps it on the rope.
//!
//! The lateral offset `y` is unstable (like an inverted pendulum): without correction any
//! offset grows by the factor `1 + dt·λ` per step. The wind follows a known periodic profile
//! w(φ) = sin φ + ½ sin(2φ + 1) of the phase φ = 2π t / period. The expert cancels the wind and
//! pulls back to the centre, a* = −w(φ) − (λ + k)·y, so its demonstrations stay within a hair of
//! `y = 0`: they say almost nothing about what to do *off* the centre. A cloned policy that errs
//! slightly drifts off-centre into states the data never showed, where its errors grow — the
//! distribution drift p_πθ(o) ≠ p_data(o) of §2.1. DAgger labels exactly those states (§2.2).
//!
//! - Observation `[y, sin φ, cos φ]` (Box, y in [−1, 1] while alive).
//! - Action `[a]` in Box([−3, 3]) (clipped).
//! - Dynamics y ← y + dt·(λy + a + w(φ)) + σε, ε ~ N(0, 1), σ = 0.001; start y₀ = 0 at a
//!   random wind phase φ₀ ~ U(0, 2π).
//! - Reward 1 per step; terminated when |y| > 1; truncated after 200 steps.

use deeprl_core::seeding::{DeepRng, rng_from_seed};
use deeprl_core::{Action, BoxSpace, CoreError, Env, EnvSpec, Space, StepOutcome};
use rand::RngExt;

use crate::common::expert::ExpertPolicy;
use crate::harness::{HarnessError, Result};

/// Environment id of [`Tightrope`].
pub const TIGHTROPE_ID: &str = "Tightrope-v0";
/// Episode length of [`Tightrope`].
pub const TIGHTROPE_STEPS: usize = 200;
const DT: f64 = 0.1;
/// Instability rate λ of the lateral offset.
pub const TIGHTROPE_LAMBDA: f64 = 1.0;
const PERIOD: f64 = 50.0;
const NOISE: f64 = 0.001;
const ACTION_LIMIT: f32 = 3.0;

/// The wind at phase φ, from the observation's (sin φ, cos φ).
pub fn tightrope_wind(sin: f64, cos: f64) -> f64 {
    // sin(2φ + 1) = sin 2φ cos 1 + cos 2φ sin 1, with sin 2φ = 2 s c and cos 2φ = c² − s².
    let (s2, c2) = (2.0 * sin * cos, cos * cos - sin * sin);
    sin + 0.5 * (s2 * 1f64.cos() + c2 * 1f64.sin())
}

/// The tightrope walker (see the module docs).
#[derive(Clone, Debug)]
pub struct Tightrope {
    spec: EnvSpec,
    observation_space: Space,
    action_space: Space,
    noise: f64,
    y: f64,
    t: usize,
    phase0: f64,
    ready: bool,
    rng: DeepRng,
}

impl Default for Tightrope {
    fn default() -> Self {
        Self::new()
    }
}

impl Tightrope {
    /// The walker with process noise σ = 0.001.
    pub fn new() -> Self {
        let mut spec = EnvSpec::new(TIGHTROPE_ID);
        spec.max_episode_steps = Some(TIGHTROPE_STEPS);
        spec.reward_threshold = Some(TIGHTROPE_STEPS as f64);
        Self {
            spec,
            observation_space: Space::Box(BoxSpace::new(
                vec![-f32::INFINITY, -1.0, -1.0],
                vec![f32::INFINITY, 1.0, 1.0],
            )),
            action_space: Space::Box(BoxSpace::uniform(-ACTION_LIMIT, ACTION_LIMIT, &[1])),
            noise: NOISE,
            y: 0.0,
            t: 0,
            phase0: 0.0,
            ready: false,
            rng: rng_from_seed(0),
        }
    }

    /// Sets the process-noise standard deviation σ (≥ 0).
    pub fn with_noise(mut self, noise: f64) -> Result<Self> {
        if !(noise.is_finite() && noise >= 0.0) {
            return Err(HarnessError::InvalidArgument(format!("Tightrope: noise {noise} must be finite and >= 0")));
        }
        self.noise = noise;
        Ok(self)
    }

    /// The wind phase φ at the current step.
    fn phase(&self) -> f64 {
        self.phase0 + std::f64::consts::TAU * self.t as f64 / PERIOD
    }

    fn write_obs(&self, obs: &mut [f32]) {
        let phi = self.phase();
        obs[0] = self.y as f32;
        obs[1] = phi.sin() as f32;
        obs[2] = phi.cos() as f32;
    }

    fn check_obs(&self, obs: &[f32]) -> deeprl_core::Result<()> {
        if obs.len() != 3 {
            return Err(CoreError::Shape(format!(
                "{TIGHTROPE_ID}: observation buffer of {} values, expected 3",
                obs.len()
            )));
        }
        Ok(())
    }
}

impl Env for Tightrope {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn observation_space(&self) -> &Space {
        &self.observation_space
    }

    fn action_space(&self) -> &Space {
        &self.action_space
    }

    fn reset_into(&mut self, seed: Option<u64>, obs: &mut [f32]) -> deeprl_core::Result<()> {
        self.check_obs(obs)?;
        if let Some(seed) = seed {
            self.rng = rng_from_seed(seed);
        }
        self.y = 0.0;
        self.phase0 = std::f64::consts::TAU * self.rng.random::<f64>();
        self.t = 0;
        self.ready = true;
        self.write_obs(obs);
        Ok(())
    }

    fn step_into(&mut self, action: &Action, obs: &mut [f32]) -> deeprl_core::Result<StepOutcome> {
        self.check_obs(obs)?;
        deeprl_core::env::check_action(TIGHTROPE_ID, &self.action_space, action)?;
        if !self.ready {
            return Err(CoreError::NeedsReset {
                env: TIGHTROPE_ID.into(),
                reason: "step called before reset or after the episode ended".into(),
            });
        }
        let a = f64::from(action.as_continuous().map_or(0.0, |v| v[0]).clamp(-ACTION_LIMIT, ACTION_LIMIT));
        let phi = self.phase();
        let wind = tightrope_wind(phi.sin(), phi.cos());
        // Box–Muller: one standard normal draw.
        let (u1, u2) = (1.0 - self.rng.random::<f64>(), self.rng.random::<f64>());
        let eps = (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos();
        self.y += DT * (TIGHTROPE_LAMBDA * self.y + a + wind) + self.noise * eps;
        self.t += 1;
        let terminated = self.y.abs() > 1.0;
        let truncated = !terminated && self.t >= TIGHTROPE_STEPS;
        self.ready = !(terminated || truncated);
        self.write_obs(obs);
        Ok(StepOutcome { reward: 1.0, terminated, truncated })
    }

    fn state(&self) -> Option<Vec<f64>> {
        Some(vec![self.y, self.t as f64, self.phase0])
    }

    fn boxed_clone(&self) -> Option<Box<dyn Env>> {
        Some(Box::new(self.clone()))
    }
}

/// The tightrope expert a* = −w(φ) − (λ + gain)·y (closed loop y ← (1 − dt·gain)·y + noise).
#[derive(Clone, Debug, PartialEq)]
pub struct TightropeExpert {
    /// Extra feedback gain beyond cancelling the instability.
    pub gain: f64,
}

impl Default for TightropeExpert {
    fn default() -> Self {
        Self { gain: 2.0 }
    }
}

impl ExpertPolicy for TightropeExpert {
    fn label(&mut self, obs: &[f32]) -> Result<Action> {
        if obs.len() != 3 {
            return Err(HarnessError::InvalidArgument(format!(
                "TightropeExpert: expected a 3-value observation, got {}",
                obs.len()
            )));
        }
        let (y, s, c) = (f64::from(obs[0]), f64::from(obs[1]), f64::from(obs[2]));
        let a = -tightrope_wind(s, c) - (TIGHTROPE_LAMBDA + self.gain) * y;
        Ok(Action::Continuous(vec![a.clamp(-f64::from(ACTION_LIMIT), f64::from(ACTION_LIMIT)) as f32]))
    }
}
