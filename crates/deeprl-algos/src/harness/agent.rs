//! The interface every trainable algorithm implements.
//!
//! An algorithm is a struct holding its config, networks, optimiser state, environments and
//! random generators. It implements [`Agent`] and, besides, an inherent constructor and loader:
//!
//! ```text
//! impl Reinforce {
//!     pub fn new(config: ReinforceConfig, env: Box<dyn Env>, seed: u64) -> Result<Self>;
//!     pub fn load(dir: &Path, env: Box<dyn Env>) -> Result<Self>;   // reads what `save` wrote
//! }
//! ```
//!
//! Training goes through [`train`](super::callbacks::train):
//!
//! ```text
//! let run = RunDir::create("runs".as_ref(), "reinforce", "CartPole-v1", seed)?;
//! run.write_config(&config)?;
//! let mut ctx = TrainContext::for_run(run, TrainOptions::new(total_steps))?;
//! ctx.add_callback(EvalCallback::new(eval_env, 10_000, 10, eval_seed));
//! let summary = train(&mut agent, &mut ctx)?;   // learn, then `final` checkpoint, plot
//! ```
//!
//! # The contract of [`Agent::learn`]
//!
//! - Train until the agent's own step counter reaches `total_steps` (an absolute count, so a
//!   resumed agent continues where it stopped), or until told to stop.
//! - When a training episode ends: `ctx.record_episode(step, return, length)?`.
//! - Log losses and diagnostics with `ctx.log(step, "train/policy_loss", value)?`.
//! - After every update (at least every few thousand steps), call
//!   `if ctx.on_step(self, step)?.is_break() { break; }`: it updates progress, runs the
//!   callbacks (evaluation, checkpoints, reward threshold) and reports Ctrl-C.
//! - Return `Ok(())` when done or stopped; [`train`](super::callbacks::train) then writes the
//!   `final` checkpoint (so an interrupted run can be resumed) and the learning curve.

use std::path::Path;

use deeprl_core::Action;

use super::callbacks::TrainContext;
use super::error::Result;

/// A trainable agent (see the module docs for the contract).
pub trait Agent {
    /// Short lower-case algorithm name, as on the command line and in run folder names
    /// (`reinforce`, `ppo`, ...).
    fn algo_name(&self) -> &'static str;

    /// The action for observation `obs`: the mode of the policy if `deterministic`, else a
    /// sample drawn from the agent's own seeded generator.
    fn act(&mut self, obs: &[f32], deterministic: bool) -> Result<Action>;

    /// Called before the first `act` of every episode that evaluation, recording and rendering
    /// run: a recurrent policy forgets its hidden state here. Markovian agents need nothing.
    fn start_episode(&mut self) {}

    /// Trains until `total_steps` environment steps, reporting to `ctx`.
    fn learn(&mut self, total_steps: u64, ctx: &mut TrainContext) -> Result<()>;

    /// Writes everything `load` needs (weights, config, normalisation statistics, step count)
    /// into the existing, empty folder `dir`.
    fn save(&self, dir: &Path) -> Result<()>;
}
