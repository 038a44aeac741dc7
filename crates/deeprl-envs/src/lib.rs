//! # deeprl-envs
//!
//! Built-in environments, registered by their Gymnasium ids so `make("CartPole-v1")`
//! works as a Gymnasium user expects:
//!
//! - [`classic`]: CartPole-v1, Acrobot-v1, MountainCar-v0, MountainCarContinuous-v0,
//!   Pendulum-v1, exactly as Gymnasium 1.4.0;
//! - [`toy_text`]: FrozenLake-v1, CliffWalking-v1, Taxi-v4, with their transition tables;
//! - [`deep_sea`]: bsuite's DeepSea-N deep-exploration chain;
//! - [`navigation`]: the 2-D point-robot goal tasks of MAML and PEARL (a goal per task);
//! - [`point_maze`]: a 2-D point maze with continuous moves and a sparse goal reward;
//! - [`gridworld`]: a configurable tabular MDP for inverse RL and exploration;
//! - [`bandit`]: Bernoulli and Gaussian k-armed bandits;
//! - [`linear_gaussian`]: a linear-Gaussian system with quadratic cost (for LQR);
//! - [`registry`]: `make`, the list of ids, and suggestions for unknown ids.

pub mod bandit;
pub mod classic;
pub mod deep_sea;
pub mod golden;
pub mod gridworld;
pub mod linear_gaussian;
#[cfg(feature = "mujoco")]
pub mod mujoco;
pub mod navigation;
pub mod options;
pub mod point_maze;
pub mod registry;
pub mod toy_text;

pub use registry::{EnvInfo, list_envs, make};
