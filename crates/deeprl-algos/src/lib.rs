//! # deeprl-algos
//!
//! Reinforcement-learning algorithms, one file per algorithm, readable top to bottom,
//! and the training harness they share. Most users need only the [`prelude`]:
//!
//! ```no_run
//! use deeprl_algos::prelude::*;
//!
//! let mut request = TrainRequest::new("ppo", "CartPole-v1");
//! request.steps = Some(100_000);
//! let outcome = train_request(&request)?; // zoo preset, run directory, checkpoints, eval.json
//! let mut loaded = load_agent(&outcome.run_dir, CheckpointKind::Best, None)?;
//! let mut env = make("CartPole-v1")?;
//! let report = evaluate_agent(env.as_mut(), loaded.agent.as_mut(), 10, 0)?;
//! println!("mean return {} ± {}", report.mean, report.std);
//! # Ok::<(), HarnessError>(())
//! ```
//!
//! The layers, bottom up (each imports only those below it; `tests/it/layering.rs`):
//!
//! - [`harness`]: the [`Agent`](harness::Agent) trait, the training context and callbacks,
//!   configs, run directories, metrics, TensorBoard events, plots, errors;
//! - [`common`]: rollout collection, checkpoint state, demonstrations, schedules;
//! - [`nets`]: the shared networks with their losses and gradients (actor-critic, critics,
//!   candle policy and value nets);
//! - [`planning`], [`tabular`], [`exploration`]: planning and optimal control (shooting, CEM,
//!   MPPI, MCTS, LQR, iLQR, collocation), dynamic programming and tabular TD, bandits and
//!   count-based bonuses — the `deeprl-control` crate, which builds without candle, re-exported;
//! - [`off_policy`]: the replay driver of DDPG, TD3, SAC, NAF and CEM-Q;
//! - the families: [`pg`] (REINFORCE, A2C, PPO, TRPO/NPG, online actor-critic), [`value`]
//!   (DQN and its relatives, soft Q, NAF, CEM-Q, fitted Q/value iteration), [`continuous`]
//!   (DDPG, TD3, SAC), [`imitation`] (BC, DAgger, GAIL, GCL), [`model_based`] (PETS),
//!   [`distributed`] (IMPALA with V-trace over in-process channels or Redis), [`meta`] (MAML,
//!   first-order MAML, Reptile);
//! - [`registry`]: the table of trainable algorithms, training and loading by name;
//!   [`bench`](mod@bench): the benchmark suites.

pub mod bench;
pub mod common;
pub mod continuous;
pub mod distributed;
pub mod harness;
pub mod imitation;
pub mod meta;
pub mod model_based;
pub mod nets;
pub mod off_policy;
pub mod pg;
pub mod registry;
pub mod value;

/// Planning and optimal control, tabular methods, bandits and exploration: the candle-free
/// `deeprl-control` crate, under the paths they had here.
pub use deeprl_control::{exploration, planning, tabular};

/// What a user of the library needs most: make an environment, train an algorithm by name,
/// load a run, evaluate, and the types around them.
pub mod prelude {
    pub use crate::common::EnvFn;
    pub use crate::harness::{
        Agent, AlgoConfig, CheckpointKind, EvalReport, HarnessError, ProgressMode, Result, RunDir, TrainContext,
        TrainOptions, TrainSummary, evaluate_agent, train,
    };
    pub use crate::registry::{
        AlgoEntry, LoadedAgent, TrainOutcome, TrainRequest, algorithms, load_agent, train_request,
    };
    pub use deeprl_core::{Action, BoxSpace, Env, Space, Step};
    pub use deeprl_envs::registry::{make, make_with};
}
