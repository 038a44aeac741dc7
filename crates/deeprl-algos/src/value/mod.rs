//! Value-based deep RL: DQN and its family (notes §7) and fitted Q- / value iteration on a fixed
//! dataset (notes §6.3).
//!
//! - [`qnet`]: the Q-network (re-exported from `nets`, where Ape-X shares it);
//! - [`dqn`]: DQN with target network, double Q-learning, n-step returns, prioritized replay;
//! - [`boot_dqn`]: bootstrapped DQN with randomised prior functions, posterior sampling (§17.2.5);
//! - [`soft_q`]: soft Q-learning, the maximum-entropy backup with a Boltzmann policy (notes §13);
//! - [`naf`]: normalized advantage functions, Q with a closed-form argmax over continuous actions (§7.5);
//! - [`cem_q`]: continuous-action Q-learning with the max over actions by sampling or CEM (§7.5);
//! - [`fqi`]: fitted Q-iteration and fitted value iteration with a neural function.

pub mod boot_dqn;
pub mod boot_dqn_config;
pub mod cem_q;
pub mod cem_q_config;
pub mod dqn;
pub mod dqn_config;
mod dqn_replay;
pub mod fqi;
pub mod naf;
pub use crate::nets::qnet;
pub mod soft_q;
pub mod soft_q_config;

pub use dqn::{Dqn, DqnConfig};
pub use qnet::{QNetSpec, QNetwork};
