//! Exploration (notes §17).
//!
//! - [`bandit`]: the bandit strategies of §17.1 — ε-greedy, UCB (optimism), Thompson
//!   sampling (posterior sampling) and information-directed sampling — and their regret;
//! - [`psrl`]: posterior sampling for finite-horizon tabular MDPs (§17.2.5), and random finite
//!   MDPs solved by backward induction (RL²'s task family and its baseline);
//! - [`information`]: entropy and mutual-information estimators, and empowerment exactly
//!   (Blahut–Arimoto) and by its variational bound (§19.1);
//! - count-based bonuses for RL (§17.2–17.3) are an environment wrapper of `deeprl-core`,
//!   [`CountBonus`], re-exported here with its [`SimHash`] state hashing and the
//!   [`pseudo_count`] of a density model, so any algorithm can train on `r + β B(N(s'))`.

pub mod bandit;
pub mod information;
pub mod psrl;
mod special;

use thiserror::Error;

pub use bandit::{BanditAgent, BanditReport, BanditStrategy, RewardModel, arm_means, run_bandit};
pub use deeprl_core::wrappers::{
    BonusFunction, CountBasedBonus, CountBonus, SimHash, StateKey, VisitCounts, pseudo_count,
};
pub use psrl::{FiniteMdp, PsrlAgent};
pub use special::{beta_entropy, digamma, ln_gamma, normal_entropy};

/// Everything that can go wrong in the exploration methods.
#[derive(Debug, Error)]
pub enum ExplorationError {
    /// An option out of its valid range.
    #[error("invalid option `{name}`: {reason}")]
    InvalidOption {
        /// Option name.
        name: String,
        /// What is wrong with its value.
        reason: String,
    },
    /// An environment that is not a bandit with known arm means.
    #[error("{env} is not a bandit with known arm means: {reason}")]
    NotABandit {
        /// Environment id.
        env: String,
        /// What is missing.
        reason: String,
    },
    /// An error from the environment layer.
    #[error(transparent)]
    Core(#[from] deeprl_core::CoreError),
}

/// `Result` with [`ExplorationError`].
pub type Result<T, E = ExplorationError> = std::result::Result<T, E>;

pub(crate) fn invalid_option(name: &str, reason: impl Into<String>) -> ExplorationError {
    ExplorationError::InvalidOption { name: name.to_string(), reason: reason.into() }
}
