//! Pieces shared by the deep RL algorithms.
//!
//! - [`rollout`]: the on-policy rollout collector (vector env, normalisation, truncation
//!   bootstrapping) used by A2C, PPO and TRPO.
//! - [`checkpoint`]: the state every checkpoint carries beside its weights (generator states,
//!   named weight and optimiser vectors, metadata), written and read by one code path;
//! - [`demonstrations`] and [`expert`]: the demonstration format and the experts that label it
//!   (imitation learning, demonstrations in PPO's and SAC's replay);
//! - [`schedule`]: learning-rate schedules named in configs;
//! - [`skills`]: a DIAYN run's skill discriminator read back as task rewards (§19.4);
//! - [`transfer`]: forward transfer of weights between checkpoints (`--init-from`, §15.1).

pub mod checkpoint;
pub mod demonstrations;
pub mod expert;
pub mod rollout;
pub mod schedule;
pub mod skills;
pub mod transfer;

/// Makes one environment of a run; algorithms call it once per vector-env slot (and the harness
/// once more for evaluation).
pub type EnvFn = std::sync::Arc<dyn Fn() -> deeprl_core::Result<Box<dyn deeprl_core::Env>> + Send + Sync>;
