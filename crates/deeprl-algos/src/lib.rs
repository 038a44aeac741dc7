//! # deeprl-algos
//!
//! Reinforcement-learning algorithms, one file per algorithm, readable top to bottom,
//! and the training harness they share.
//!
//! - [`planning`]: planning and optimal control with known dynamics (shooting, CEM,
//!   MPPI, MCTS, LQR, iLQR, collocation);
//! - [`tabular`]: dynamic programming, tabular Q-learning and SARSA, soft value iteration;
//! - [`imitation`]: demonstration datasets, behaviour cloning, DAgger, the imitation reward;
//! - [`common`]: the shared policy and value networks;
//! - [`continuous`]: continuous-action Q-learning and maximum entropy: DDPG, TD3, SAC;
//! - [`value`]: DQN and its family, fitted Q-iteration and fitted value iteration;
//! - [`exploration`]: bandit strategies (UCB, Thompson, information-directed) and count-based
//!   exploration bonuses;
//! - [`model_based`]: PETS (probabilistic ensembles and CEM-MPC through them);
//! - [`harness`]: configs, run directories, metrics, TensorBoard events, plots, callbacks.

pub mod bench;
pub mod common;
pub mod continuous;
pub mod exploration;
pub mod harness;
pub mod imitation;
pub mod model_based;
pub mod nets;
pub mod off_policy;
pub mod pg;
pub mod planning;
pub mod registry;
pub mod tabular;
pub mod value;
