//! # deeprl-control
//!
//! The methods of the notes that need no neural network, in a crate that builds without
//! candle (`cargo tree -p deeprl-control` holds none; `tests/it/layering.rs` in deeprl-algos
//! checks it):
//!
//! - [`planning`]: planning and optimal control with known or learned dynamics (§9): random
//!   shooting, CEM, MPPI, MCTS, LQR, iLQR and collocation, each also as MPC;
//! - [`tabular`]: dynamic programming and tabular TD on finite MDPs (§6, §13, §14): policy and
//!   value iteration, soft value iteration, Q-learning, SARSA, Dyna-Q, MaxEnt IRL;
//! - [`exploration`]: bandit strategies and their regret (§17.1), information measures and
//!   empowerment (§19.1), and the count-based bonuses of `deeprl-core`.
//!
//! `deeprl-algos` re-exports the three modules under the same names (`deeprl_algos::planning`
//! and so on); its model-based learners plan with these planners on learned models.

pub mod exploration;
pub mod planning;
pub mod tabular;
