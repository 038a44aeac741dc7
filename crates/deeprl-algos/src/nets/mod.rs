//! The networks the deep learners share, with their losses and hand-derived gradients.
//!
//! - [`actor_critic`]: [`ActorCritic`], the policy and value MLPs of the on-policy family (PPO,
//!   A2C, TRPO/NPG, online actor-critic, GAIL, GCL) on the fused fast path;
//! - [`critic`]: the off-policy pieces (Q-network construction and input layout, Bellman
//!   targets, clipped double Q, losses and their gradients, the input gradient through a
//!   critic, Polyak averaging, twin critics side by side);
//! - [`qnet`]: [`QNetwork`], `Q(s, ·)` for discrete actions (MLP or CNN, optional dueling
//!   head), and [`q_loss`], the TD targets and losses on it (DQN, soft Q, FQI, Ape-X);
//! - [`recurrent_q`]: [`RecurrentQNet`], a GRU and an MLP head `Q(h_t, ·)` on candle (R2D2);
//! - [`policy`]: [`PolicyNet`] (MLP + categorical or diagonal-Gaussian head) and [`ValueNet`] on
//!   candle, with their host snapshots for allocation-free rollouts (REINFORCE, behaviour
//!   cloning).

pub mod actor_critic;
pub mod critic;
pub mod policy;
pub mod q_loss;
pub mod qnet;
pub mod recurrent_q;

pub use actor_critic::{ActorCritic, NetSpec, PolicyHead};
pub use policy::{PolicyNet, PolicySnapshot, ValueNet, ValueSnapshot};
pub use qnet::{QNetSpec, QNetwork};
pub use recurrent_q::{RecurrentQNet, RecurrentQSpec};
