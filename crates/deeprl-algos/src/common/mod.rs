//! Pieces shared by the deep RL algorithms.
//!
//! - [`policy`]: [`PolicyNet`] (MLP + Categorical or diagonal-Gaussian head), [`ValueNet`], and
//!   their host snapshots for allocation-free rollouts.
//! - [`rollout`]: the on-policy rollout collector (vector env, normalisation, truncation
//!   bootstrapping) used by A2C, PPO and TRPO.
//! - `checkpoint` (crate-internal): optimiser vectors and metadata of the actor-critic
//!   checkpoints of A2C and the online actor-critic.

pub mod checkpoint;
pub mod demonstrations;
pub mod expert;
pub mod rollout;
pub mod schedule;

/// Makes one environment of a run; algorithms call it once per vector-env slot (and the harness
/// once more for evaluation).
pub type EnvFn = std::sync::Arc<dyn Fn() -> deeprl_core::Result<Box<dyn deeprl_core::Env>> + Send + Sync>;
