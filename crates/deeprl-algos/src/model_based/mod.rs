//! Model-based RL with learned models (notes §10–11).
//!
//! - [`ensemble`]: a probabilistic ensemble of dynamics-and-reward networks (§10.3) and the
//!   particle model that puts it behind the planners' [`DynamicsModel`](crate::planning::DynamicsModel);
//! - [`pets`]: PETS, MPC with the cross-entropy method through the learned ensemble (§10.2–10.3).

pub mod ensemble;
pub mod pets;

pub use ensemble::{EnsembleSettings, FitReport, ModelData, ParticleModel, ProbabilisticEnsemble};
pub use pets::{Pets, PetsConfig};
