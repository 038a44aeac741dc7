//! Imitation learning (notes §2): demonstration datasets, behaviour cloning, DAgger and the
//! imitation reward.
//!
//! - [`expert`](crate::common::expert): the [`ExpertPolicy`] oracle that labels observations (a trained agent or a
//!   scripted controller such as [`CartPoleExpert`]) and [`ExpertLogProb`] for experts with
//!   log-probabilities;
//! - [`demonstrations`](crate::common::demonstrations): [`Demonstrations`], the safetensors demonstration format, recording from an
//!   expert or an agent;
//! - [`bc`]: behaviour cloning [`Bc`] (Categorical, Gaussian, MSE or mixture-of-Gaussians policies, on
//!   an MLP or a GRU over the episode for non-Markovian experts);
//! - [`dagger`]: DAgger with a budget of expert labels ([`run_dagger`], and the [`Dagger`] agent
//!   that `deeprl train dagger` runs);
//! - [`imitation_reward`]: the reward r = log π*(a|s) as an env wrapper ([`ImitationReward`]);
//! - [`tightrope`]: an unstable task with a scripted expert, built to show compounding error;
//! - [`cue_memory`]: a memory task whose expert is non-Markovian, built to show recurrent BC.
//!
//! A typical session:
//!
//! ```no_run
//! use deeprl_algos::imitation::{Bc, BcConfig, CartPoleExpert, record_from_expert};
//! use deeprl_algos::harness::{Agent, evaluate_agent};
//!
//! let mut env = deeprl_envs::make("CartPole-v1")?;
//! let mut expert = CartPoleExpert::new();
//! let demos = record_from_expert(&mut expert, "CartPoleExpert", env.as_mut(), 10, 0)?;
//! demos.save("cartpole_expert.safetensors".as_ref())?;
//! let mut bc = Bc::for_env(BcConfig::default(), env.as_ref(), 0)?;
//! bc.fit_config(&demos)?;
//! let report = evaluate_agent(env.as_mut(), &mut bc, 10, 1000)?;
//! println!("BC return {}", report.mean);
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

pub mod bc;
pub mod bc_config;
pub mod cue_memory;
pub mod dagger;
pub mod discriminator;
pub mod gail;
pub mod gcl;
pub mod imitation_reward;
pub mod policy_learner;
pub mod tightrope;

pub use crate::common::demonstrations::{
    DemoStep, Demonstrations, record_episodes, record_episodes_with_start, record_from_agent, record_from_expert,
};
pub use crate::common::expert::{AgentExpert, CartPoleExpert, CountingExpert, ExpertLogProb, ExpertPolicy, FnExpert};
pub use bc::{Bc, BcConfig, BcLoss, BcPolicy};
pub use cue_memory::{CueMemory, CueMemoryExpert};
pub use dagger::{Dagger, DaggerConfig, DaggerIteration, DaggerReport, DaggerRounds, record_expert_labels, run_dagger};
pub use imitation_reward::ImitationReward;
pub use tightrope::{Tightrope, TightropeExpert};
