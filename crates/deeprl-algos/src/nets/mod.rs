//! The networks the deep learners share, with their losses and hand-derived gradients.
//!
//! - [`actor_critic`]: [`ActorCritic`], the policy and value MLPs of the on-policy family (PPO,
//!   A2C, TRPO/NPG, online actor-critic, GAIL, GCL) on the fused fast path;
//! - [`ppo_update`]: [`PpoUpdater`](ppo_update::PpoUpdater), the PPO update of an [`ActorCritic`]
//!   (PPO, GAIL and GCL step through it);
//! - [`natural_gradient`]: Fisher-vector products, conjugate gradient and the trust-region
//!   step of TRPO/NPG on an [`ActorCritic`]'s policy;
//! - [`critic`]: the off-policy pieces (Q-network construction and input layout, Bellman
//!   targets, clipped double Q, losses and their gradients, the input gradient through a
//!   critic, Polyak averaging, twin critics side by side);
//! - [`qnet`]: [`QNetwork`], `Q(s, ·)` for discrete actions (MLP or CNN, optional dueling
//!   head), and [`q_loss`], the TD targets and losses on it (DQN, soft Q, FQI, Ape-X);
//! - [`ensemble`]: [`ProbabilisticEnsemble`](ensemble::ProbabilisticEnsemble), the learned
//!   dynamics-and-reward model with uncertainty (notes §10.3) of PETS and MBPO;
//! - [`rssm`]: [`Rssm`](rssm::Rssm), a recurrent state-space model of observation sequences
//!   (deterministic GRU path, stochastic latent, decoder and reward heads, sequence ELBO) on
//!   candle (PlaNet, notes §10.4);
//! - [`recurrent_q`]: [`RecurrentQNet`], a GRU and an MLP head `Q(h_t, ·)` on candle (R2D2);
//! - [`bonus`]: exploration bonuses (random network distillation, SimHash counts, EX2, density
//!   pseudo-counts) (notes §17.2); [`intrinsic_critic`]: the intrinsic return and value function
//!   they give an on-policy learner;
//! - [`replay_bonus`]: the same bonuses added to the sampled rewards of a replay learner;
//! - [`squashed_gaussian`]: SAC's tanh-squashed Gaussian (and gSDE) sample, log-probability
//!   and gradients on host arrays;
//! - [`product_of_gaussians`]: the normalised product of diagonal Gaussian factors, its
//!   backward pass and its KL to the prior (PEARL's posterior over the task);
//! - [`policy`]: [`PolicyNet`] (MLP + categorical or diagonal-Gaussian head) and [`ValueNet`] on
//!   candle, with their host snapshots for allocation-free rollouts (REINFORCE, behaviour
//!   cloning).

pub mod actor_critic;
pub mod actor_critic_loss;
pub mod bonus;
pub mod critic;
pub mod density;
pub mod ensemble;
pub mod ex2;
pub mod intrinsic_critic;
pub mod natural_gradient;
pub mod on_policy_bonus;
pub mod policy;
pub mod ppo_update;
pub mod product_of_gaussians;
pub mod q_loss;
pub mod qnet;
pub mod recurrent_q;
pub mod replay_bonus;
pub mod rssm;
pub mod squashed_gaussian;

pub use actor_critic::{ActorCritic, NetSpec, PolicyHead};
pub use policy::{PolicyNet, PolicySnapshot, ValueNet, ValueSnapshot};
pub use qnet::{QNetSpec, QNetwork};
pub use recurrent_q::{RecurrentQNet, RecurrentQSpec};
