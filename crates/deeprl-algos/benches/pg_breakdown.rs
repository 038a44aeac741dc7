//! Where the time of the RL-Zoo PPO CartPole-v1 job goes (8 envs, n_steps 32, batch 256,
//! 20 epochs, 100k steps: 391 rollouts of 256 transitions, 7,820 minibatch steps of two
//! 4-64-64-{2,1} tanh MLPs), each part measured alone on one thread through public APIs:
//! environment stepping, batch-8 policy inference, batch-256 gradient computation, optimiser
//! steps (global-norm clipping at 0.5 applied inside Adam, as PPO does), and the per-minibatch
//! loss glue (advantage normalisation plus [`actor_critic_gradients`]: log-probabilities,
//! entropy, ratios, clipped surrogate and value loss). Prints each part's time and the GFLOP/s
//! of the gradient computation, for BENCHMARKS.md.
//!
//! `cargo bench -p deeprl-algos --bench pg_breakdown`. `PG_STEPS=100000` changes the budget;
//! `PG_KERNEL=blocked` runs the products on `fast::gemm::Kernel::Blocked`.

use std::time::Instant;

use deeprl_algos::harness::{HarnessError, Result};
use deeprl_algos::nets::actor_critic::{
    LossCoefs, LossGrads, MinibatchView, NetOutputs, PolicyHead, PolicyObjective, actor_critic_gradients,
};
use deeprl_core::returns::normalize_advantages;
use deeprl_core::seeding::rng_from_seed;
use deeprl_core::vec_env::{SyncVecEnv, VecEnv};
use deeprl_core::{Action, Env};
use deeprl_nn::fast::{self, FastMlp};
use deeprl_nn::{Activation, MlpConfig};

const N_ENVS: usize = 8;
const N_STEPS: usize = 32;
const BATCH: usize = 256;
const EPOCHS: usize = 20;
const OBS_DIM: usize = 4;

fn nn(what: &'static str) -> impl Fn(deeprl_nn::NnError) -> HarnessError {
    move |e| HarnessError::algorithm(what, e)
}

/// Multiply–accumulates of one forward pass per row.
fn macs(net: &FastMlp) -> usize {
    net.widths().windows(2).map(|w| w[0] * w[1]).sum()
}

fn main() -> Result<()> {
    // SAFETY: first statement of main, before any other thread exists.
    unsafe { deeprl_nn::set_num_threads(1) }.map_err(nn("threads"))?;
    if std::env::var("PG_KERNEL").is_ok_and(|k| k == "blocked") {
        fast::gemm::set_kernel(fast::gemm::Kernel::Blocked);
    }
    let total: usize = std::env::var("PG_STEPS").ok().and_then(|s| s.parse().ok()).unwrap_or(100_000);
    let rollouts = total.div_ceil(N_ENVS * N_STEPS);
    let vec_steps = rollouts * N_STEPS;
    let minibatch_steps = rollouts * EPOCHS * (N_ENVS * N_STEPS / BATCH);
    println!(
        "PPO CartPole-v1 breakdown: {} env steps ({rollouts} rollouts x {N_STEPS} steps x {N_ENVS} envs), \
         {minibatch_steps} minibatch steps of batch {BATCH}; gemm kernel {:?}",
        vec_steps * N_ENVS,
        fast::gemm::kernel()
    );

    // 1. Environment stepping: 8 CartPoles with auto-reset, actions from a cheap counter.
    let envs: Vec<Box<dyn Env>> =
        (0..N_ENVS).map(|_| deeprl_envs::make("CartPole-v1")).collect::<std::result::Result<_, _>>()?;
    let mut venv = SyncVecEnv::new(envs)?;
    venv.reset(Some(0))?;
    let mut actions = vec![Action::Discrete(0); N_ENVS];
    let start = Instant::now();
    let mut obs_sink = 0.0f32;
    for t in 0..vec_steps {
        for (i, a) in actions.iter_mut().enumerate() {
            *a = Action::Discrete((t * 7 + i * 3) % 5 % 2);
        }
        obs_sink += venv.step(&actions)?.obs()[0];
    }
    let env_s = start.elapsed().as_secs_f64();

    // The two networks of the preset (separate actor and critic, orthogonal init, tanh).
    let mut rng = rng_from_seed(0);
    let sqrt2 = std::f64::consts::SQRT_2;
    let pi_cfg = MlpConfig::new(OBS_DIM, &[64, 64], 2).activation(Activation::Tanh).orthogonal(sqrt2, 0.01);
    let vf_cfg = MlpConfig::new(OBS_DIM, &[64, 64], 1).activation(Activation::Tanh).orthogonal(sqrt2, 1.0);
    let mut nets =
        [FastMlp::new(&pi_cfg, &mut rng).map_err(nn("actor"))?, FastMlp::new(&vf_cfg, &mut rng).map_err(nn("critic"))?];

    // 2. Policy inference at batch 8: actor and critic forward once per vector step.
    let mut act_ws = [nets[0].workspace(N_ENVS).map_err(nn("ws"))?, nets[1].workspace(N_ENVS).map_err(nn("ws"))?];
    let obs8: Vec<f32> = (0..N_ENVS * OBS_DIM).map(|i| ((i * 37 % 17) as f32 - 8.0) / 10.0).collect();
    let start = Instant::now();
    for _ in 0..vec_steps {
        for (net, ws) in nets.iter().zip(act_ws.iter_mut()) {
            obs_sink += net.forward_ws(&obs8, N_ENVS, ws).map_err(nn("inference"))?[0];
        }
    }
    let infer_s = start.elapsed().as_secs_f64();

    // 3. Gradient computation at batch 256: forward + backward of both networks.
    let obs: Vec<f32> = (0..BATCH * OBS_DIM).map(|i| ((i * 31 % 23) as f32 - 11.0) / 10.0).collect();
    let mut train_ws = [nets[0].workspace(BATCH).map_err(nn("ws"))?, nets[1].workspace(BATCH).map_err(nn("ws"))?];
    let mut grads = [nets[0].zero_grads(), nets[1].zero_grads()];
    let grad_outs: [Vec<f32>; 2] = [
        (0..BATCH * 2).map(|i| ((i % 7) as f32 - 3.0) * 1e-3).collect(),
        (0..BATCH).map(|i| ((i % 5) as f32 - 2.0) * 1e-3).collect(),
    ];
    let start = Instant::now();
    for _ in 0..minibatch_steps {
        for k in 0..2 {
            nets[k].forward_ws(&obs, BATCH, &mut train_ws[k]).map_err(nn("forward"))?;
            nets[k].backward(&mut train_ws[k], &grad_outs[k], &mut grads[k], None).map_err(nn("backward"))?;
        }
    }
    let grad_s = start.elapsed().as_secs_f64();
    let update_flops = 6.0 * (BATCH * (macs(&nets[0]) + macs(&nets[1]))) as f64 * minibatch_steps as f64;

    // 4. Optimiser steps: the global norm over both networks, then Adam on each, scaling the
    //    gradient by the clipping factor as it reads it.
    let mut adams = [
        fast::Adam::with_lr(nets[0].num_params(), 1e-3).map_err(nn("adam"))?,
        fast::Adam::with_lr(nets[1].num_params(), 1e-3).map_err(nn("adam"))?,
    ];
    let start = Instant::now();
    for _ in 0..minibatch_steps {
        let norm = (fast::adam::sum_of_squares(&grads[0]) + fast::adam::sum_of_squares(&grads[1])).sqrt();
        let scale = if norm > 0.5 { (0.5 / norm) as f32 } else { 1.0 };
        for k in 0..2 {
            adams[k].step_scaled(nets[k].params_mut(), &grads[k], scale).map_err(nn("adam step"))?;
        }
    }
    let opt_s = start.elapsed().as_secs_f64();

    // 5. Loss glue: advantage normalisation and the hand-derived loss gradients of a categorical
    //    head on a batch-256 minibatch (the outputs of one forward pass, re-used).
    let logits: Vec<f32> = (0..BATCH * 2).map(|i| ((i * 13 % 29) as f32 - 14.0) * 0.02).collect();
    let values: Vec<f32> = (0..BATCH).map(|i| ((i * 7 % 31) as f32 - 15.0) * 0.1).collect();
    let actions: Vec<f32> = (0..BATCH).map(|i| (i % 2) as f32).collect();
    let old_log_probs: Vec<f32> = (0..BATCH).map(|i| -0.69 + ((i % 11) as f32 - 5.0) * 0.01).collect();
    let raw_advantages: Vec<f32> = (0..BATCH).map(|i| ((i * 17 % 37) as f32 - 18.0) * 0.1).collect();
    let returns: Vec<f32> = values.iter().map(|v| v + 0.3).collect();
    let (mut advantages, mut d_head, mut d_value) = (vec![0.0f32; BATCH], vec![0.0f32; BATCH * 2], vec![0.0f32; BATCH]);
    let coefs = LossCoefs { vf_coef: 0.5, ent_coef: 0.0, clip_range_vf: None };
    let start = Instant::now();
    for _ in 0..minibatch_steps {
        advantages.copy_from_slice(&raw_advantages);
        normalize_advantages(&mut advantages, 1e-8)?;
        let view = MinibatchView {
            actions: &actions,
            old_log_probs: &old_log_probs,
            advantages: &advantages,
            old_values: &values,
            returns: &returns,
        };
        let stats = actor_critic_gradients(
            PolicyHead::Categorical { n: 2 },
            NetOutputs { head: &logits, log_std: &[], values: &values },
            &view,
            PolicyObjective::Clipped { clip: 0.2 },
            &coefs,
            LossGrads { head: &mut d_head, log_std: &mut [], values: &mut d_value },
        )?;
        obs_sink += stats.total as f32 * 1e-6;
    }
    let glue_s = start.elapsed().as_secs_f64();

    let sum = env_s + infer_s + grad_s + opt_s + glue_s;
    println!(
        "  env stepping (8 CartPoles)     {env_s:>7.3} s  ({:.0} env steps/s)",
        (vec_steps * N_ENVS) as f64 / env_s
    );
    println!(
        "  policy inference, batch 8      {infer_s:>7.3} s  ({:.1} us per vector step)",
        infer_s / vec_steps as f64 * 1e6
    );
    println!(
        "  gradients, batch 256           {grad_s:>7.3} s  ({:.1} us per minibatch, {:.1} GFLOP/s)",
        grad_s / minibatch_steps as f64 * 1e6,
        update_flops / grad_s / 1e9
    );
    println!(
        "  optimiser (clip + Adam)        {opt_s:>7.3} s  ({:.1} us per minibatch)",
        opt_s / minibatch_steps as f64 * 1e6
    );
    println!(
        "  loss glue (adv norm + loss)    {glue_s:>7.3} s  ({:.1} us per minibatch)",
        glue_s / minibatch_steps as f64 * 1e6
    );
    println!(
        "  sum {sum:.3} s; updates (gradients + optimiser) {:.1} GFLOP/s [{obs_sink:.1}]",
        update_flops / (grad_s + opt_s) / 1e9
    );
    Ok(())
}
