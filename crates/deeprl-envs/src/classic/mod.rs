//! Classic-control environments, exactly as Gymnasium 1.4.0's `classic_control` package:
//! same constants, integrators, clipping order, termination rules, rewards and reset
//! distributions. The physical state is kept in f64 (as NumPy does); observations are f32.
//!
//! Each environment owns a seeded [`deeprl_core::seeding::DeepRng`] (seed 0 until
//! `reset_into(Some(seed), ..)` reseeds it), exposes its state through
//! [`Env::state`](deeprl_core::Env::state) / [`Env::set_state`](deeprl_core::Env::set_state)
//! with the layouts of Gymnasium's `env.unwrapped.state`, and offers its transition function
//! as a pure associated function (`CartPole::dynamics`, `Pendulum::dynamics`, ...) for
//! planners.

mod acrobot;
mod cartpole;
mod continuous_mountain_car;
mod mountain_car;
mod pendulum;

pub use acrobot::Acrobot;
pub use cartpole::CartPole;
pub use continuous_mountain_car::MountainCarContinuous;
pub use mountain_car::MountainCar;
pub use pendulum::Pendulum;

use deeprl_core::env::check_action;
use deeprl_core::render::{Rgb, RgbFrame};
use deeprl_core::seeding::DeepRng;
use deeprl_core::snapshot::{SnapshotReader, SnapshotWriter};
use deeprl_core::{Action, CoreError, Space};
use rand::{RngExt, SeedableRng};

/// Seed of an environment's generator before the first seeded reset.
pub(crate) const DEFAULT_SEED: u64 = 0;

/// A fresh generator with [`DEFAULT_SEED`].
pub(crate) fn default_rng() -> DeepRng {
    DeepRng::seed_from_u64(DEFAULT_SEED)
}

/// Reseeds `rng` when a seed is given, as Gymnasium's `reset(seed=...)`.
pub(crate) fn maybe_reseed(rng: &mut DeepRng, seed: Option<u64>) {
    if let Some(seed) = seed {
        *rng = DeepRng::seed_from_u64(seed);
    }
}

/// A draw from `U[low, high)`, as NumPy's `uniform(low, high)`.
pub(crate) fn uniform(rng: &mut DeepRng, low: f64, high: f64) -> f64 {
    low + (high - low) * rng.random::<f64>()
}

/// The error for an action that failed an environment's fast validity test.
///
/// The fast tests mirror [`Space::check`]; should the two ever disagree, the action is
/// still rejected, with the reason spelled out.
#[cold]
/// Writes what every classic env's snapshot starts with: a section named by its id, the
/// physical state, whether it is ready to step, and its generator.
pub(crate) fn save_physics(out: &mut SnapshotWriter, id: &str, state: &[f64], ready: bool, rng: &DeepRng) {
    out.section(id);
    out.f64s(state);
    out.bool(ready);
    out.rng(rng);
}

/// Reads what [`save_physics`] wrote.
pub(crate) fn load_physics(
    input: &mut SnapshotReader<'_>,
    id: &str,
    state: &mut [f64],
    ready: &mut bool,
    rng: &mut DeepRng,
) -> Result<(), CoreError> {
    input.section(id)?;
    input.f64s_into(state, "state")?;
    *ready = input.bool()?;
    *rng = input.rng()?;
    Ok(())
}

pub(crate) fn invalid_action(env: &str, space: &Space, action: &Action) -> CoreError {
    match check_action(env, space, action) {
        Err(e) => e,
        Ok(()) => CoreError::InvalidAction {
            env: env.to_string(),
            space: space.to_string(),
            action: action.to_string(),
            reason: "the action is not accepted by this environment".to_string(),
        },
    }
}

/// Checks that the caller's observation buffer has the observation's length.
#[inline]
pub(crate) fn check_obs_len(env: &str, obs: &[f32], expected: usize) -> Result<(), CoreError> {
    if obs.len() == expected { Ok(()) } else { Err(obs_len_error(env, obs.len(), expected)) }
}

#[cold]
fn obs_len_error(env: &str, got: usize, expected: usize) -> CoreError {
    CoreError::Shape(format!("{env}: observation buffer has {got} values, the observation has {expected}"))
}

/// The error for `step` before the first `reset`.
#[cold]
pub(crate) fn needs_reset(env: &str) -> CoreError {
    CoreError::NeedsReset { env: env.to_string(), reason: "call reset before step".to_string() }
}

/// Rotates `p` counter-clockwise by `angle` radians (pygame's `Vector2.rotate_rad`).
pub(crate) fn rotate(p: (f64, f64), angle: f64) -> (f64, f64) {
    let (s, c) = angle.sin_cos();
    (p.0 * c - p.1 * s, p.0 * s + p.1 * c)
}

/// Rotates the corners of a shape by `angle` and translates them by `offset`.
pub(crate) fn place(corners: &[(f64, f64)], angle: f64, offset: (f64, f64)) -> Vec<(f64, f64)> {
    corners
        .iter()
        .map(|&p| {
            let q = rotate(p, angle);
            (q.0 + offset.0, q.1 + offset.1)
        })
        .collect()
}

/// White, the background of every classic-control picture.
pub(crate) const WHITE: Rgb = [255, 255, 255];

/// Black, for tracks, carts and hinges.
pub(crate) const BLACK: Rgb = [0, 0, 0];

/// A white canvas; the environments draw on it in y-up coordinates and flip it at the end,
/// as Gymnasium's pygame code does.
pub(crate) fn canvas(width: usize, height: usize) -> RgbFrame {
    RgbFrame::new(width, height, WHITE)
}
