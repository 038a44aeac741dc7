//! Model-based RL with learned models (notes §10–11).
//!
//! - [`particles`]: the particle model that puts the learned probabilistic ensemble
//!   ([`crate::nets::ensemble`], §10.3) behind the planners' [`DynamicsModel`](crate::planning::DynamicsModel);
//! - [`backprop`]: model-based RL version 2.0, a policy trained by backpropagating the return
//!   through the learned model (§11.2);
//! - [`generative`]: `deeprl vae`, a VAE of an environment's observations or frames, or a
//!   conditional VAE of its dynamics `p(s'|s, a)` (§12, on [`deeprl_nn::vae`]);
//! - [`guided`]: what guided policy search and PLATO share (the known model, `o(x)`, the
//!   policy-closeness cost iLQR pays, the distilled policy);
//! - [`gps`]: guided policy search, iLQR and a neural policy tied by dual descent (§11.3;
//!   settings in [`gps_config`]);
//! - [`plato`]: PLATO, DAgger with an adaptive MPC teacher that stays near the learner
//!   (§11.3.1; settings in [`plato_config`]);
//! - [`pets`]: PETS, MPC with the cross-entropy method through the learned ensemble (§10.2–10.3);
//! - [`planet`]: PlaNet, CEM-MPC in the latent space of a recurrent state-space model learned
//!   from pixels (§10.4; settings in [`planet_config`], its data and planning model in [`latent`]).

pub mod backprop;
pub mod generative;
pub mod gps;
pub mod gps_config;
pub mod guided;
pub mod latent;
pub mod particles;
pub mod pets;
pub mod planet;
pub mod planet_config;
pub mod plato;
pub mod plato_config;

pub use crate::nets::ensemble::{EnsembleSettings, FitReport, ModelData, ProbabilisticEnsemble};
pub use backprop::{ModelBackprop, ModelBackpropConfig};
pub use gps::{Gps, GpsConfig};
pub use particles::ParticleModel;
pub use pets::{Pets, PetsConfig};
pub use planet::{Planet, PlanetConfig};
pub use plato::{Plato, PlatoConfig};
