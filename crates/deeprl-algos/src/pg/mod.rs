//! Policy-gradient algorithms, one file each.

pub mod a2c;
pub mod a2c_config;
pub mod online_ac;
pub mod online_ac_config;
pub mod policy_gradient;
pub mod ppo;
pub mod ppo_config;
pub mod reinforce;
pub mod reinforce_batch;
pub mod reinforce_config;
pub mod reinforce_optim;
pub mod trpo;
pub mod trpo_config;
