//! Value-based deep RL: DQN and its family (notes §7) and fitted Q- / value iteration on a fixed
//! dataset (notes §6.3).
//!
//! - [`qnet`]: the Q-network shared by both (MLP or CNN encoder, optional dueling head);
//! - [`dqn`]: DQN with target network, double Q-learning, n-step returns, prioritized replay;
//! - [`fqi`]: fitted Q-iteration and fitted value iteration with a neural function.

pub mod dqn;
pub mod fqi;
pub mod qnet;

pub use dqn::{Dqn, DqnConfig};
pub use qnet::{QNetSpec, QNetwork};
