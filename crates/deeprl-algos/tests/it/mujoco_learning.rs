//! Learning on MuJoCo (issue #8): PPO balances InvertedPendulum-v5 with a fixed seed; PETS
//! learns to keep it up far longer than chance.
#![cfg(feature = "mujoco")]

use deeprl_algos::harness::callbacks::{TrainContext, TrainOptions, train};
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

fn one_thread() {
    // SAFETY: called at the start of the test, before any candle operation; the variables it
    // sets are only read by candle.
    let _ = unsafe { deeprl_nn::set_num_threads(1) };
}

/// Environment steps of the run (≈3 s of training measured on the loaded 2-core machine).
const ENV_STEPS: u64 = 60_000;

#[test]
fn ppo_balances_inverted_pendulum() -> Result<()> {
    one_thread();
    let config = PpoConfig {
        n_envs: 4,
        n_steps: 256,
        batch_size: 128,
        n_epochs: 10,
        gamma: 0.99,
        gae_lambda: 0.95,
        learning_rate: 1e-3,
        normalize_obs: true,
        ..PpoConfig::default()
    };
    let mut agent = Ppo::new(config, deeprl_envs::make("InvertedPendulum-v5")?, 0)?;
    let mut ctx = TrainContext::in_memory(quiet(ENV_STEPS));
    let start = std::time::Instant::now();
    let summary = train(&mut agent, &mut ctx)?;
    let train_s = start.elapsed().as_secs_f64();
    let mut eval_env = deeprl_envs::make("InvertedPendulum-v5")?;
    let report = evaluate_agent(eval_env.as_mut(), &mut agent, 10, 10_000)?;
    eprintln!(
        "PPO InvertedPendulum-v5 {} steps: train {train_s:.2} s, total {:.2} s, {} episodes, eval {}",
        ENV_STEPS,
        start.elapsed().as_secs_f64(),
        summary.episodes,
        report.mean
    );
    assert!(report.mean >= 950.0, "PPO InvertedPendulum-v5 eval return {} < 950", report.mean);
    Ok(())
}

#[test]
fn pets_learns_to_keep_inverted_pendulum_up() -> Result<()> {
    use deeprl_algos::harness::Agent;
    use deeprl_algos::model_based::{Pets, PetsConfig};
    one_thread();
    // Survival is the whole reward here, so only the model's termination head tells a
    // balancing plan from a falling one. Random actions last about 6 steps; measured: 204.5
    // (239 and 170) after 3,000 steps with the defaults.
    let steps: u64 = std::env::var("PETS_STEPS").ok().and_then(|s| s.parse().ok()).unwrap_or(3_000);
    let mut agent = Pets::new(PetsConfig::default(), deeprl_envs::make("InvertedPendulum-v5")?, 0)?;
    let mut ctx = TrainContext::in_memory(quiet(steps));
    agent.learn(steps, &mut ctx)?;
    let mut env = deeprl_envs::make("InvertedPendulum-v5")?;
    let report = evaluate_agent(env.as_mut(), &mut agent, 2, 10_001)?;
    eprintln!("pets InvertedPendulum-v5 after {steps} steps: {:?}", report.returns);
    assert!(report.mean >= 150.0, "PETS InvertedPendulum-v5 evaluation {} after {steps} steps", report.mean);
    Ok(())
}

#[test]
fn ppo_trained_with_weak_motors_balances_where_the_nominal_policy_drops_the_pole() -> Result<()> {
    use deeprl_algos::bench::robustness::{RobustnessSetup, run};
    one_thread();
    // `deeprl bench robustness --env InvertedPendulum-v5` on seed 0 (about 5 s): PPO trained with
    // the cart motor's force scaled by gain_scale ∈ [0.1, 1] against PPO trained at 1, scored at
    // 0.1 and at 1. Measured: nominal 27.6 at a tenth of the force, randomised 1000 at both
    // (seeds 1 and 2 in BENCHMARKS.md).
    let setup = RobustnessSetup { grid: vec![0.1, 1.0], ..RobustnessSetup::for_env("InvertedPendulum-v5")? };
    let dir = std::env::temp_dir().join(format!("deeprl-robustness-{}", std::process::id()));
    let report = run(&setup, 1, 5, &dir);
    let _ = std::fs::remove_dir_all(&dir);
    let report = report?;
    let (nominal, randomized) = (&report.nominal, &report.randomized);
    eprintln!("InvertedPendulum-v5 gain 0.1 / 1: nominal {nominal:?}, randomised {randomized:?}");
    assert!(nominal[0][0] < 200.0, "the nominal policy at a tenth of the force: {}", nominal[0][0]);
    assert!(nominal[1][0] >= 950.0, "the nominal policy on the nominal model: {}", nominal[1][0]);
    assert!(randomized[0][0] >= 950.0, "the randomised policy at a tenth of the force: {}", randomized[0][0]);
    assert!(randomized[1][0] >= 950.0, "the randomised policy on the nominal model: {}", randomized[1][0]);
    assert!(RobustnessSetup::for_env("Hopper-v5").is_err(), "no setup for Hopper");
    Ok(())
}
