//! # deeprl-algos
//!
//! Reinforcement-learning algorithms, one file per algorithm, readable top to bottom,
//! and the training harness they share.
//!
//! - [`planning`]: planning and optimal control with known dynamics (shooting, CEM,
//!   MPPI, MCTS, LQR, iLQR, collocation);
//! - [`tabular`]: dynamic programming, tabular Q-learning and SARSA, soft value iteration;
//! - [`harness`]: configs, run directories, metrics, TensorBoard events, plots, callbacks.

pub mod harness;
pub mod planning;
pub mod tabular;
