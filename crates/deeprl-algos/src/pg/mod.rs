//! Policy-gradient algorithms, one file each.

pub mod a2c;
pub mod ppo;
pub mod reinforce;
