//! The ANCHORS.md DQN job: CartPole-v1, 50k steps, RL-Zoo hyperparameters, 1 thread; prints the
//! wall-clock and the final deterministic evaluation (20 episodes) per seed, then where the time
//! goes (environment stepping, batch-1 inference, gradient steps), each measured alone.
//!
//! `cargo bench -p deeprl-algos --bench dqn` (seeds 0..3). Environment variables:
//! `DQN_SEEDS=0,1,2`, `DQN_STEPS=50000`, `DQN_SET="hidden_sizes=[64,64];learning_rate=1e-3"`
//! (`;`-separated config overrides on top of the zoo preset), `DQN_THREADS=2` (threads of the
//! matrix products), `DQN_BREAKDOWN_ONLY=1` (skip the training runs).

use std::time::Instant;

use deeprl_algos::harness::callbacks::{TrainContext, TrainOptions, train};
use deeprl_algos::harness::config::{load_config, zoo_preset_from};
use deeprl_algos::harness::evaluate::evaluate_agent;
use deeprl_algos::harness::{ProgressMode, Result};
use deeprl_algos::value::dqn::{Dqn, DqnConfig, QLoss, q_loss_and_gradient};
use deeprl_algos::value::qnet::{EncoderKind, QNetSpec, QNetwork};
use deeprl_core::buffers::{Batch, ReplayBuffer, Transition};
use deeprl_core::seeding::rng_from_seed;
use deeprl_core::{Action, Env};
use deeprl_nn::fast::{self, FastMlp};
use deeprl_nn::{Activation, AdamConfig, MlpConfig};
use rand::RngExt;

const ZOO: &str = include_str!("../../../zoo/dqn.toml");

fn main() -> Result<()> {
    // SAFETY: called first, before any other thread exists.
    let threads: usize = std::env::var("DQN_THREADS").ok().and_then(|s| s.parse().ok()).unwrap_or(1);
    unsafe { deeprl_nn::set_num_threads(threads) }
        .map_err(|e| deeprl_algos::harness::HarnessError::algorithm("threads", e))?;
    let breakdown_only = std::env::var("DQN_BREAKDOWN_ONLY").is_ok_and(|v| v == "1");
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
    println!("DQN CartPole-v1, {steps} steps, {threads} thread(s), overrides {overrides:?}");
    let mut walls = Vec::new();
    for &seed in seeds.iter().filter(|_| !breakdown_only) {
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
        let report = evaluate_agent(eval_env.as_mut(), &mut agent, 20, deeprl_algos::registry::eval_seed(seed))?;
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

/// Median of `reps` timings of `f`, in µs per call, each timing `calls` calls.
fn time_us(reps: usize, calls: usize, mut f: impl FnMut() -> Result<()>) -> Result<f64> {
    let mut samples = Vec::with_capacity(reps);
    for _ in 0..reps {
        let start = Instant::now();
        for _ in 0..calls {
            f()?;
        }
        samples.push(start.elapsed().as_secs_f64() * 1e6 / calls as f64);
    }
    samples.sort_by(f64::total_cmp);
    Ok(samples[samples.len() / 2])
}

/// Times the parts of a run alone: environment stepping, batch-1 inference, and each phase of
/// a gradient step (sampling, target forward one batch at a time and in 512-row chunks, online
/// forward, loss, backward, gradient norm, Adam, the whole `train_step`, a hard target copy).
fn breakdown(config: &DqnConfig, steps: u64) -> Result<()> {
    let nn = |e| deeprl_algos::harness::HarnessError::algorithm("breakdown", e);
    let _flush = deeprl_algos::value::qnet::FlushSubnormals::new();
    // Environment stepping with uniform actions.
    let mut env = deeprl_envs::make("CartPole-v1")?;
    let mut obs = vec![0.0f32; 4];
    env.reset_into(Some(0), &mut obs)?;
    let mut i = 0usize;
    let env_us = time_us(5, 20_000, || {
        i += 1;
        let out = env.step_into(&Action::Discrete(i % 2), &mut obs)?;
        if out.done() {
            env.reset_into(None, &mut obs)?;
        }
        Ok(())
    })?;
    let spec = QNetSpec {
        obs_shape: vec![4],
        n_actions: 2,
        hidden: config.hidden_sizes.clone(),
        activation: Activation::Relu,
        dueling: config.dueling,
        encoder: EncoderKind::Mlp,
    };
    let b = config.batch_size;
    let chunk = (512 / b).max(1) * b;
    let mut rng = rng_from_seed(0);
    let mut q = QNetwork::new(&spec, b, &mut rng).map_err(nn)?;
    let mut target = QNetwork::new(&spec, chunk, &mut rng).map_err(nn)?;
    q.enable_training(AdamConfig { lr: config.learning_rate, ..AdamConfig::default() }).map_err(nn)?;
    let mut sink = 0.0f32;
    let infer_us = time_us(5, 5_000, || {
        sink += q.q_values(&obs, 1).map_err(nn)?[0];
        Ok(())
    })?;
    // A full replay buffer of plausible CartPole states.
    let mut replay = ReplayBuffer::new(50_000, 4, 1)?;
    for t in 0..50_000usize {
        let o: Vec<f32> = (0..4).map(|_| rng.random_range(-0.2f32..0.2)).collect();
        let n: Vec<f32> = o.iter().map(|x| x * 1.01).collect();
        let a = [(t % 2) as f32];
        replay.add(&Transition {
            obs: &o,
            action: &a,
            reward: 1.0,
            next_obs: &n,
            terminated: t % 97 == 0,
            truncated: false,
        })?;
    }
    let mut batch = Batch::new();
    let sample_us = time_us(5, 2_000, || Ok(replay.sample_into(b, &mut rng, &mut batch)?))?;
    let mut group = Batch::new();
    replay.sample_into(chunk, &mut rng, &mut group)?;
    let target_us = time_us(5, 500, || {
        sink += target.q_values(&batch.next_obs, b).map_err(nn)?[0];
        Ok(())
    })?;
    let target_chunk_us = time_us(5, 100, || {
        sink += target.q_values(&group.next_obs, chunk).map_err(nn)?[0];
        Ok(())
    })? * b as f64
        / chunk as f64;
    let actions: Vec<usize> = batch.actions.iter().map(|&a| a as usize).collect();
    let targets: Vec<f32> = batch.rewards.iter().map(|r| r * 50.0).collect();
    let (mut grad_q, mut td) = (vec![0.0f32; b * 2], vec![0.0f32; b]);
    let online_us = time_us(5, 500, || {
        sink += q.forward_train(&batch.obs, b).map_err(nn)?[0];
        Ok(())
    })?;
    let qv = q.forward_train(&batch.obs, b).map_err(nn)?.to_vec();
    let loss_us = time_us(5, 2_000, || {
        q_loss_and_gradient(&qv, &actions, &targets, &[], QLoss::Huber, 1.0, &mut grad_q, &mut td);
        Ok(())
    })?;
    let train_step_us = time_us(5, 300, || {
        q.forward_train(&batch.obs, b).map_err(nn)?;
        q.train_step(&grad_q, Some(10.0)).map_err(nn)?;
        Ok(())
    })? - online_us;
    // The same network as a bare FastMlp, to split train_step into its parts.
    let mlp_config = MlpConfig::new(4, &config.hidden_sizes, 2).torch_default_init();
    let mut mlp = FastMlp::new(&mlp_config, &mut rng).map_err(nn)?;
    let mut ws = mlp.workspace(b).map_err(nn)?;
    let mut grads = mlp.zero_grads();
    let mut adam = fast::Adam::new(mlp.num_params(), AdamConfig::default()).map_err(nn)?;
    mlp.forward_ws(&batch.obs, b, &mut ws).map_err(nn)?;
    let backward_us = time_us(5, 300, || mlp.backward(&mut ws, &grad_q, &mut grads, None).map_err(nn))?;
    let norm_us = time_us(5, 2_000, || {
        sink += fast::grad_norm(&grads) as f32;
        Ok(())
    })?;
    let adam_us = time_us(5, 500, || adam.step(mlp.params_mut(), &grads).map_err(nn))?;
    let copy_us = time_us(5, 500, || target.copy_from(&q).map_err(nn))?;
    println!("breakdown (µs; per gradient step of batch {b} unless said), sink {sink:.1}:");
    println!("  env step {env_us:.2} per env step, batch-1 inference {infer_us:.2} per env step (at most)");
    println!("  sample {sample_us:.1}, target forward {target_us:.1} (in {chunk}-row chunks: {target_chunk_us:.1})");
    println!("  online forward {online_us:.1}, loss {loss_us:.1}, train_step {train_step_us:.1}");
    println!("    = backward {backward_us:.1} + grad norm (f64) {norm_us:.1} + Adam {adam_us:.1} + clip");
    println!("  hard target copy {copy_us:.1} per copy");
    let updates =
        (steps.saturating_sub(config.learning_starts) / config.train_freq) * config.gradient_steps.max(1) as u64;
    let per_step = sample_us + target_us + online_us + loss_us + train_step_us;
    let per_step_grouped = sample_us + target_chunk_us + online_us + loss_us + train_step_us;
    println!(
        "  sum {per_step:.0} per gradient step ({per_step_grouped:.0} with chunked targets); {updates} steps: {:.2} s",
        per_step_grouped * updates as f64 * 1e-6
    );
    Ok(())
}
