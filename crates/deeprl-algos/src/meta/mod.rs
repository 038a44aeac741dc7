//! Meta-learning (notes §15 item 3, §18): learning to adapt quickly to a new task from a
//! distribution of tasks.
//!
//! - [`sinusoid`]: regression task families (the sinusoids of the MAML paper);
//! - [`maml`]: MAML with the exact second-order meta-gradient, first-order MAML, Reptile and
//!   the joint-training baseline, with adaptation curves (`deeprl meta sinusoid`);
//! - [`maml_rl`]: MAML for policy gradients on the 2-D navigation goals (`deeprl meta navigation`);
//! - [`pearl`]: PEARL, a context encoder's posterior over the task and SAC conditioned on it,
//!   on the 2-D navigation goals (`deeprl meta navigation --method pearl`);
//! - [`job`]: one run of any of them by name, as a JSON record (the Python package's `deeprl.meta`);
//! - [`rl2`]: RL², a GRU policy trained with PPO across whole trials of random bandits or random
//!   tabular MDPs, against Thompson sampling, UCB1 and PSRL (`deeprl meta bandit|mdp`).

pub mod job;
pub mod maml;
pub mod maml_rl;
pub mod pearl;
pub mod pearl_config;
pub mod rl2;
pub mod rl2_config;
mod rl2_tasks;
pub mod sinusoid;
