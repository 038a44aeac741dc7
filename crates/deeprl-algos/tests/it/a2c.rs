//! A2C: learning CartPole-v1, n-step and GAE advantages, shared trunk, checkpoints.

use crate::common;

use common::{one_thread, quiet_options as quiet};
use deeprl_algos::harness::Result;
use deeprl_algos::harness::callbacks::{TrainContext, train};
use deeprl_algos::harness::config::{load_config, zoo_preset};
use deeprl_algos::harness::evaluate::evaluate_agent;
use deeprl_algos::pg::a2c::{A2c, A2cConfig};

#[test]
fn a2c_solves_cartpole_in_100k_steps_with_the_zoo_preset() -> Result<()> {
    one_thread();
    // zoo/a2c.toml: SB3's A2C with gamma 0.98 and GAE λ 0.95 (with RL-Zoo's 0.99 / 1.0 the
    // policy reaches 500 early, then oscillates: seed 0 ended at 218 after 100k steps).
    let preset = zoo_preset("a2c", "CartPole-v1")?;
    let config: A2cConfig = load_config(preset.as_ref(), None, &[])?;
    assert_eq!((config.gamma, config.gae_lambda, config.n_envs), (0.98, 0.95, 8));
    let env = deeprl_envs::make("CartPole-v1")?;
    let mut agent = A2c::new(config, env, 0)?;
    let mut ctx = TrainContext::in_memory(quiet(100_000));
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
