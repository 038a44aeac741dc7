//! deeprl-algos' integration tests, one binary (each test binary links the whole crate).
//! The tests that change the process-wide thread count are in `tests/threads/`.

mod a2c;
mod apex;
mod bad_bytes;
mod behaviour;
mod cem_q;
mod common;
mod ddpg;
mod deep_exploration;
mod distributed;
mod divergence;
mod dqn;
mod exploration;
mod fqi;
mod gail;
mod gcl;
mod harness;
mod imitation;
mod imitation_ppo;
mod layering;
mod meta;
mod mujoco_learning;
mod naf;
mod online_ac;
mod pets;
mod planning;
mod ppo;
mod ppo_acrobot;
mod ppo_hopper;
mod r2d2;
mod reinforce;
mod sac;
mod soft_q;
mod tabular;
mod td3;
mod trpo;
