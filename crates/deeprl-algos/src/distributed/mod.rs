//! Distributed RL (notes §16): actors that generate experience in parallel and learners that
//! consume it, in one process or across machines.
//!
//! - [`message`]: the versioned, checksummed messages (unrolls, parameters);
//! - [`transport`]: the learner/actor traits and the in-process backend (channels);
//! - [`broker`]: the Redis backend (streams with a consumer group, versioned parameters): the
//!   learner's end, and in [`redis_actor`] the actors' (pipelined sends);
//! - [`unroll`]: an actor's experience collection;
//! - [`impala`]: IMPALA's learner with V-trace; [`impala_actor`]: its config and actors' loop;
//! - [`a3c`]: A3C, workers sending gradients;
//! - [`apex`]: Ape-X's learner, a central prioritized replay fed by the ε-greedy actors of
//!   [`apex_actor`] with their [`transitions`] and initial priorities;
//! - [`r2d2`]: R2D2's learner, a recurrent Q-network trained on stored [`sequences`] (burn-in,
//!   stored state, value rescaling) that the actors of [`r2d2_actor`] cut from their streams;
//! - [`replay_learner`]: the learner loop Ape-X and R2D2 share (store, acknowledge, train,
//!   publish);
//! - [`remote`]: a `deeprl actor` process, for any of them.

pub mod a3c;
pub mod apex;
pub mod apex_actor;
pub mod broker;
pub mod impala;
pub mod impala_actor;
pub mod message;
pub mod r2d2;
pub mod r2d2_actor;
pub mod redis_actor;
pub mod remote;
pub mod replay_learner;
pub mod sequences;
pub mod transitions;
pub mod transport;
pub mod unroll;

pub use a3c::{A3c, A3cConfig};
pub use apex::{Apex, ApexConfig};
pub use broker::{BrokerSettings, RedisLearner, RunSpec};
pub use impala::{Impala, ImpalaConfig, UpdateStats};
pub use impala_actor::{ActorSetup, run_actor};
pub use r2d2::{R2d2, R2d2Config};
pub use redis_actor::RedisActor;
pub use remote::run_remote_actor;
