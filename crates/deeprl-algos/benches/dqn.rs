//! The ANCHORS.md DQN job: CartPole-v1, 50k steps, RL-Zoo hyperparameters, 1 thread; prints the
//! wall-clock and the final deterministic evaluation (20 episodes) per seed, then where the time
//! goes (environment stepping, batch-1 inference, gradient steps), each measured alone.
//!
//! `cargo bench -p deeprl-algos --bench dqn` (seeds 0..3). Environment variables:
//! `DQN_SEEDS=0,1,2`, `DQN_STEPS=50000`, `DQN_SET="hidden_sizes=[64,64];learning_rate=1e-3"`
//! (`;`-separated config overrides on top of the zoo preset).

use std::time::Instant;

use deeprl_algos::harness::callbacks::{TrainContext, TrainOptions, train};
use deeprl_algos::harness::config::{load_config, zoo_preset_from};
use deeprl_algos::harness::evaluate::evaluate_agent;
use deeprl_algos::harness::{ProgressMode, Result};
use deeprl_algos::value::dqn::{Dqn, DqnConfig};
use deeprl_algos::value::qnet::{EncoderKind, QNetSpec, QNetwork};
use deeprl_core::seeding::rng_from_seed;
use deeprl_core::{Action, Env};
use deeprl_nn::{Activation, AdamConfig};

const ZOO: &str = include_str!("../../../zoo/dqn.toml");

fn main() -> Result<()> {
    // SAFETY: called first, before any other thread exists.
    unsafe { deeprl_nn::set_num_threads(1) }
        .map_err(|e| deeprl_algos::harness::HarnessError::algorithm("threads", e))?;
    let seeds: Vec<u64> = std::env::var("DQN_SEEDS")
        .unwrap_or_else(|_| "0,1,2".into())
        .split(',')
        .filter_map(|s| s.trim().parse().ok())
        .collect();
    let steps: u64 = std::env::var("DQN_STEPS").ok().and_then(|s| s.parse().ok()).unwrap_or(50_000);
    let overrides: Vec<String> = std::env::var("DQN_SET")
        .unwrap_or_default()
        .split(';')
        .filter(|s| !s.trim().is_empty())
        .map(str::to_string)
        .collect();
    let preset = zoo_preset_from(ZOO, "zoo/dqn.toml", "CartPole-v1")?;
    let config: DqnConfig = load_config(preset.as_ref(), None, &overrides)?;
    println!("DQN CartPole-v1, {steps} steps, overrides {overrides:?}");
    let mut walls = Vec::new();
    for &seed in &seeds {
        let env = deeprl_envs::make("CartPole-v1")?;
        let mut agent = Dqn::new(config.clone(), env, seed)?;
        let mut options = TrainOptions::new(steps);
        options.progress = ProgressMode::Silent;
        options.stop_on_ctrl_c = false;
        options.save_final = false;
        let mut ctx = TrainContext::in_memory(options);
        let start = Instant::now();
        train(&mut agent, &mut ctx)?;
        let wall = start.elapsed().as_secs_f64();
        let mut eval_env = deeprl_envs::make("CartPole-v1")?;
        let report = evaluate_agent(eval_env.as_mut(), &mut agent, 20, 1_000_000 + seed)?;
        println!(
            "seed {seed}: {wall:.2} s, {} updates, train return (last 100) {:.1}, eval {:.1} ± {:.1}",
            agent.updates(),
            ctx.episodes().mean_return().unwrap_or(f64::NAN),
            report.mean,
            report.std
        );
        walls.push(wall);
    }
    if !walls.is_empty() {
        println!("mean wall-clock {:.2} s", walls.iter().sum::<f64>() / walls.len() as f64);
    }
    breakdown(&config, steps)
}

/// Times the three parts of a run alone.
fn breakdown(config: &DqnConfig, steps: u64) -> Result<()> {
    let nn = |e| deeprl_algos::harness::HarnessError::algorithm("breakdown", e);
    // Environment stepping with uniform actions.
    let mut env = deeprl_envs::make("CartPole-v1")?;
    let mut obs = vec![0.0f32; 4];
    env.reset_into(Some(0), &mut obs)?;
    let start = Instant::now();
    for i in 0..steps {
        let out = env.step_into(&Action::Discrete((i % 2) as usize), &mut obs)?;
        if out.done() {
            env.reset_into(None, &mut obs)?;
        }
    }
    let env_s = start.elapsed().as_secs_f64();
    // Batch-1 inference, once per step (an upper bound: ε-greedy skips it when exploring).
    let spec = QNetSpec {
        obs_shape: vec![4],
        n_actions: 2,
        hidden: config.hidden_sizes.clone(),
        activation: Activation::Relu,
        dueling: config.dueling,
        encoder: EncoderKind::Mlp,
    };
    let b = config.batch_size;
    let mut rng = rng_from_seed(0);
    let mut q = QNetwork::new(&spec, b, &mut rng).map_err(nn)?;
    let mut target = QNetwork::new(&spec, b, &mut rng).map_err(nn)?;
    q.enable_training(AdamConfig { lr: config.learning_rate, ..AdamConfig::default() }).map_err(nn)?;
    let _flush = deeprl_algos::value::qnet::FlushSubnormals::new();
    let start = Instant::now();
    let mut sink = 0.0f32;
    for _ in 0..steps {
        sink += q.q_values(&obs, 1).map_err(nn)?[0];
    }
    let infer_s = start.elapsed().as_secs_f64();
    // Gradient steps: target forward on s', online forward + backward + Adam on s.
    let updates =
        (steps.saturating_sub(config.learning_starts) / config.train_freq) * config.gradient_steps.max(1) as u64;
    let x: Vec<f32> = (0..b * 4).map(|i| ((i * 37 % 101) as f32 / 50.0) - 1.0).collect();
    let mut grad = vec![0.0f32; b * 2];
    let start = Instant::now();
    for _ in 0..updates {
        sink += target.q_values(&x, b).map_err(nn)?[0];
        let out = q.forward_train(&x, b).map_err(nn)?;
        for (g, v) in grad.iter_mut().zip(out) {
            *g = v * 1e-3;
        }
        q.train_step(&grad, Some(10.0)).map_err(nn)?;
    }
    let update_s = start.elapsed().as_secs_f64();
    println!(
        "breakdown for {steps} steps: env stepping {env_s:.3} s, batch-1 inference {infer_s:.3} s (at most), \
         {updates} gradient steps {update_s:.2} s ({:.0} µs each) [{sink:.1}]",
        update_s / updates.max(1) as f64 * 1e6
    );
    Ok(())
}
