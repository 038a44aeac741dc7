//! Meta-learning (notes §15 item 3, §18): learning to adapt quickly to a new task from a
//! distribution of tasks.
//!
//! - [`sinusoid`]: regression task families (the sinusoids of the MAML paper);
//! - [`maml`]: MAML with the exact second-order meta-gradient, first-order MAML, Reptile and
//!   the joint-training baseline, with adaptation curves (`deeprl meta sinusoid`).

pub mod maml;
pub mod sinusoid;
