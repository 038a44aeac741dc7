//! Continuous-action Q-learning and maximum-entropy RL (notes §7.5, §13): DDPG, TD3, SAC, and
//! MBPO (SAC on rollouts of a learned model, §11.4).
//!
//! - [`ddpg`]: a deterministic actor trained through a learned Q (notes §7.5);
//! - [`td3`]: DDPG with clipped double Q, target policy smoothing and delayed actor updates, its
//!   config in [`td3_config`];
//! - [`sac`]: soft actor-critic, a tanh-squashed Gaussian policy maximising Q − α log π with
//!   automatic temperature tuning (notes §13.7–13.8), its config in [`sac_config`];
//! - [`mbpo`]: model-based policy optimisation, SAC trained on short branches rolled out in a
//!   learned ensemble ([`crate::nets::ensemble`]) from real states (notes §11.4), its config in
//!   [`mbpo_config`];
//! - [`diayn`] (§19.3) and [`skew_fit`] (§19.2, its config in [`skew_fit_config`]): SAC learning
//!   without reward, on skill- or goal-conditioned observations;
//! - [`noise`]: Gaussian and Ornstein–Uhlenbeck exploration noise for DDPG and TD3;
//!
//! What they share lives below them: [`crate::nets::critic`] (action scaling, targets, losses and
//! their gradients) and [`crate::off_policy`] (the replay-buffer loop, counters, generators and
//! checkpoint state).
//!
//! The networks are [`deeprl_nn::fast::FastMlp`]s with hand-written backward passes.

pub mod ddpg;
pub mod diayn;
pub mod mbpo;
pub mod mbpo_config;
pub mod noise;
pub mod sac;
pub mod sac_config;
pub mod skew_fit;
pub mod skew_fit_config;
pub mod td3;
pub mod td3_config;

pub use ddpg::{Ddpg, DdpgConfig};
pub use diayn::{Diayn, DiaynConfig};
pub use mbpo::Mbpo;
pub use mbpo_config::MbpoConfig;
pub use sac::{Sac, SacConfig};
pub use skew_fit::SkewFit;
pub use skew_fit_config::SkewFitConfig;
pub use td3::{Td3, Td3Config};
