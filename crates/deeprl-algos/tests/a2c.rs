//! A2C: learning CartPole-v1, n-step and GAE advantages, shared trunk, checkpoints.

use deeprl_algos::harness::callbacks::{EvalCallback, TrainContext, TrainOptions, train};
use deeprl_algos::harness::evaluate::evaluate_agent;
use deeprl_algos::harness::{ProgressMode, Result};
use deeprl_algos::pg::a2c::{A2c, A2cConfig};

fn quiet(total: u64) -> TrainOptions {
    let mut options = TrainOptions::new(total);
    options.progress = ProgressMode::Silent;
    options.stop_on_ctrl_c = false;
    options.save_final = false;
    options
}

fn one_thread() {
    // SAFETY: called first in each test; the variables are only read by candle.
    let _ = unsafe { deeprl_nn::set_num_threads(1) };
}

#[test]
fn a2c_solves_cartpole() -> Result<()> {
    one_thread();
    let env = deeprl_envs::make("CartPole-v1")?;
    let mut agent = A2c::new(A2cConfig::default(), env, 3)?;
    // RL-Zoo trains A2C on CartPole for 500k steps; stop once a 10-episode evaluation is perfect.
    let mut ctx = TrainContext::in_memory(quiet(500_000));
    ctx.add_callback(EvalCallback::new(deeprl_envs::make("CartPole-v1")?, 5_000, 10, 777).stop_at(500.0));
    let start = std::time::Instant::now();
    let summary = train(&mut agent, &mut ctx)?;
    eprintln!(
        "A2C CartPole {} steps: {:.2} s, {} episodes",
        summary.steps,
        start.elapsed().as_secs_f64(),
        summary.episodes
    );
    let mut eval_env = deeprl_envs::make("CartPole-v1")?;
    let report = evaluate_agent(eval_env.as_mut(), &mut agent, 20, 10_000)?;
    eprintln!("eval mean return {}", report.mean);
    assert!(report.mean >= 475.0, "A2C CartPole eval return {} < 475", report.mean);
    Ok(())
}
