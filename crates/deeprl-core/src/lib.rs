//! # deeprl-core
//!
//! The foundation of deeprl, with no neural-network dependency:
//!
//! - [`space`]: action and observation spaces (`Discrete`, `Box`, `MultiDiscrete`, `MultiBinary`);
//! - [`env`](mod@env): the [`Env`] trait with Gymnasium semantics, [`Action`], [`Step`], [`EnvSpec`];
//! - [`wrappers`]: time limits, episode statistics, action clipping/rescaling, normalisation, ...;
//! - [`vec_env`]: synchronous and threaded vectorized environments with auto-reset;
//! - [`seeding`]: deriving independent ChaCha streams from one run seed;
//! - [`returns`]: discounted returns, reward-to-go, GAE(λ), n-step targets, V-trace;
//! - [`buffers`]: uniform, n-step and prioritized replay buffers;
//! - [`render`]: RGB frames and a tiny software rasteriser.

pub mod action;
pub mod buffers;
pub mod env;
pub mod error;
pub mod profile;
pub mod render;
pub mod resources;
pub mod returns;
pub mod seeding;
pub mod snapshot;
pub mod space;
pub mod tabular;
pub mod vec_env;
pub mod wrappers;

pub use env::{Action, Env, EnvSpec, Step, StepOutcome};
pub use error::{CoreError, Result};
pub use render::RgbFrame;
pub use space::{BoxSpace, Space};
