//! PPO on Acrobot-v1 with the RL-Zoo preset (zoo/ppo.toml), on a short budget.

use deeprl_algos::harness::callbacks::{EvalCallback, TrainContext, TrainOptions, train};
use deeprl_algos::harness::config::{load_config, zoo_preset};
use deeprl_algos::harness::evaluate::evaluate_agent;
use deeprl_algos::harness::{ProgressMode, Result};
use deeprl_algos::pg::ppo::{Ppo, PpoConfig};

fn quiet(total: u64) -> TrainOptions {
    let mut options = TrainOptions::new(total);
    options.progress = ProgressMode::Silent;
    options.stop_on_ctrl_c = false;
    options.save_final = false;
    options
}

#[test]
fn ppo_swings_acrobot_up_with_the_zoo_preset() -> Result<()> {
    // SAFETY: called first; the variables are only read by candle.
    let _ = unsafe { deeprl_nn::set_num_threads(1) };
    let preset = zoo_preset("ppo", "Acrobot-v1")?;
    assert!(preset.is_some(), "zoo/ppo.toml has an Acrobot-v1 table");
    let config: PpoConfig = load_config(preset.as_ref(), None, &[])?;
    assert_eq!((config.n_envs, config.n_steps, config.n_epochs), (16, 256, 4));
    let mut agent = Ppo::new(config, deeprl_envs::make("Acrobot-v1")?, 0)?;
    // RL-Zoo trains 1M steps to about −73; a random policy scores −500. Stop early once a
    // 10-episode evaluation clears −100.
    let mut ctx = TrainContext::in_memory(quiet(200_000));
    ctx.add_callback(EvalCallback::new(deeprl_envs::make("Acrobot-v1")?, 8_192, 10, 777).stop_at(-100.0));
    let start = std::time::Instant::now();
    let summary = train(&mut agent, &mut ctx)?;
    let mut eval_env = deeprl_envs::make("Acrobot-v1")?;
    let report = evaluate_agent(eval_env.as_mut(), &mut agent, 20, 10_000)?;
    eprintln!(
        "PPO Acrobot {} steps: {:.2} s, eval mean return {}",
        summary.steps,
        start.elapsed().as_secs_f64(),
        report.mean
    );
    assert!(report.mean >= -150.0, "PPO Acrobot eval return {} < -150", report.mean);
    Ok(())
}
