//! Planning and optimal control with known (or learned) dynamics (notes §9).
//!
//! - [`dynamics`]: the [`DynamicsModel`] trait planners take, [`SimulatorModel`] over a
//!   clonable environment, [`DifferentiableDynamics`] and the [`FiniteDifference`] adapter;
//! - [`models`]: analytic Pendulum-v1 and a cart-pole swing-up model;
//! - [`lqr`]: finite- and infinite-horizon LQR with linear terms and Gaussian noise (§9.4);
//! - [`linalg`]: the small dense matrix helper they share.

pub mod dynamics;
pub mod ilqr;
pub mod linalg;
pub mod mcts;
pub mod mppi;
pub mod lqr;
pub mod models;
pub mod shooting;

pub use dynamics::{CostDerivatives, DifferentiableDynamics, DynamicsModel, FiniteDifference, SimulatorModel, Transition};
pub use linalg::Mat;
