//! The ANCHORS.md continuous-control jobs (shared/reference/ANCHORS.md): RL-Zoo TD3, SAC and DDPG
//! on Pendulum-v1 for 20k steps on one thread, with wall-clock, the time in gradient steps, the
//! update arithmetic and the GFLOP/s it reached (against the ~207 GFLOP/s one-core fp32
//! ceiling), and the final return over 20 deterministic episodes.
//!
//! `cargo bench -p deeprl-algos --bench continuous`; `BENCH_ALGOS=td3,sac` and
//! `BENCH_SEEDS=0,1,2` choose the jobs (default: td3, sac, ddpg with seed 0); `BENCH_STEPS`
//! overrides the zoo's step budget (for profiling); `BENCH_THREADS=2` sets the matrix products'
//! thread count and `BENCH_KERNEL=blocked` picks our AVX-512 kernel over the `gemm` crate's.
//! Each job also prints µs per gradient step in each phase (sample, target, critic forward and
//! backward, critic Adam, actor, actor Adam, Polyak).

use std::time::Instant;

use deeprl_algos::continuous::{Ddpg, DdpgConfig, Sac, SacConfig, Td3, Td3Config};
use deeprl_algos::harness::callbacks::{TrainContext, TrainOptions};
use deeprl_algos::harness::config::{load_config, zoo_preset};
use deeprl_algos::harness::evaluate::evaluate_agent;
use deeprl_algos::harness::progress::ProgressMode;
use deeprl_algos::harness::{Agent, Result};
use deeprl_algos::off_policy::{Phase, PhaseTimes};

const ENV: &str = "Pendulum-v1";
const CEILING_GFLOPS: f64 = 207.0;

/// Multiply-add FLOPs of one forward pass of an MLP with `widths` over `batch` rows.
fn forward_flops(widths: &[usize], batch: usize) -> f64 {
    widths.windows(2).map(|w| 2.0 * (w[0] * w[1]) as f64).sum::<f64>() * batch as f64
}

/// FLOPs of one TD3 (or DDPG) gradient step: target actor and critics forward, each critic
/// forward + full backward (2× forward), and every `delay` steps the actor through critic 1
/// (actor forward, critic forward, critic input-only backward ≈ 1× forward, actor backward).
fn td3_step_flops(c: &Td3Config, obs: usize, act: usize) -> f64 {
    let b = c.batch_size;
    let actor: Vec<usize> = [obs].into_iter().chain(c.actor_hidden.iter().copied()).chain([act]).collect();
    let critic: Vec<usize> = [obs + act].into_iter().chain(c.critic_hidden.iter().copied()).chain([1]).collect();
    let (fa, fc) = (forward_flops(&actor, b), forward_flops(&critic, b));
    let n = c.n_critics as f64;
    fa + n * fc + n * 3.0 * fc + (fa + fc + fc + 2.0 * fa) / c.policy_delay as f64
}

/// FLOPs of one SAC gradient step: actor forward on s and s', two target critics forward, two
/// critics forward + backward, two critics forward + input-only backward, actor backward.
fn sac_step_flops(c: &SacConfig, obs: usize, act: usize) -> f64 {
    let b = c.batch_size;
    let actor: Vec<usize> = [obs].into_iter().chain(c.actor_hidden.iter().copied()).chain([2 * act]).collect();
    let critic: Vec<usize> = [obs + act].into_iter().chain(c.critic_hidden.iter().copied()).chain([1]).collect();
    let (fa, fc) = (forward_flops(&actor, b), forward_flops(&critic, b));
    2.0 * fa + 2.0 * fc + 2.0 * 3.0 * fc + 2.0 * 2.0 * fc + 2.0 * fa
}

/// A trained-agent job of one of the three algorithms.
enum Agents {
    Td3(Box<Td3>),
    Ddpg(Box<Ddpg>),
    Sac(Box<Sac>),
}

impl Agents {
    fn agent(&mut self) -> &mut dyn Agent {
        match self {
            Agents::Td3(a) => a.as_mut(),
            Agents::Ddpg(a) => a.as_mut(),
            Agents::Sac(a) => a.as_mut(),
        }
    }

    /// (gradient steps, seconds spent in them, seconds by phase).
    fn update_stats(&self) -> (u64, f64, PhaseTimes) {
        match self {
            Agents::Td3(a) => (a.updates(), a.update_seconds(), a.phase_seconds().clone()),
            Agents::Ddpg(a) => (a.inner().updates(), a.inner().update_seconds(), a.inner().phase_seconds().clone()),
            Agents::Sac(a) => (a.updates(), a.update_seconds(), a.phase_seconds().clone()),
        }
    }
}

struct Job {
    agents: Agents,
    total_steps: u64,
    flops_per_update: f64,
}

fn build(algo: &str, seed: u64) -> Result<Job> {
    let preset = zoo_preset(algo, ENV)?;
    let env = deeprl_envs::make(ENV)?;
    let (obs, act) = (env.observation_space().flat_dim(), env.action_space().flat_dim());
    Ok(match algo {
        "td3" => {
            let c: Td3Config = load_config(preset.as_ref(), None, &[])?;
            let flops = td3_step_flops(&c, obs, act);
            Job {
                total_steps: c.total_steps,
                agents: Agents::Td3(Box::new(Td3::new(c, env, seed)?)),
                flops_per_update: flops,
            }
        }
        "ddpg" => {
            let c: DdpgConfig = load_config(preset.as_ref(), None, &[])?;
            let flops = td3_step_flops(&c.to_td3(), obs, act);
            Job {
                total_steps: c.total_steps,
                agents: Agents::Ddpg(Box::new(Ddpg::new(c, env, seed)?)),
                flops_per_update: flops,
            }
        }
        "sac" => {
            let c: SacConfig = load_config(preset.as_ref(), None, &[])?;
            let flops = sac_step_flops(&c, obs, act);
            Job {
                total_steps: c.total_steps,
                agents: Agents::Sac(Box::new(Sac::new(c, env, seed)?)),
                flops_per_update: flops,
            }
        }
        other => {
            return Err(deeprl_algos::harness::HarnessError::InvalidArgument(format!(
                "unknown algorithm {other} in BENCH_ALGOS (td3, sac, ddpg)"
            )));
        }
    })
}

/// GFLOP/s of the three GEMM orientations of one 400→300 layer at batch 256 (forward
/// `X·Wᵀ`, weight gradient `dZᵀ·X`, input gradient `dZ·W`), to see how far the kernels are
/// from the ceiling on this machine right now.
fn gemm_probe() -> Result<()> {
    use deeprl_nn::fast::gemm::{Mat, matmul};
    let nn = |e| deeprl_algos::harness::HarnessError::algorithm("gemm probe", e);
    let (b, i, o) = (256usize, 400usize, 300usize);
    let x = vec![0.5f32; b * i];
    let w = vec![0.25f32; o * i];
    let dz = vec![0.125f32; b * o];
    let (mut y, mut dw, mut dx) = (vec![0.0f32; b * o], vec![0.0f32; o * i], vec![0.0f32; b * i]);
    let flops = 2.0 * (b * i * o) as f64;
    let reps = 300;
    let time = |f: &mut dyn FnMut() -> Result<()>| -> Result<f64> {
        f()?;
        let start = Instant::now();
        for _ in 0..reps {
            f()?;
        }
        Ok(flops * reps as f64 / start.elapsed().as_secs_f64() / 1e9)
    };
    let fwd = time(&mut || {
        matmul(1.0, Mat::new(&x, b, i).map_err(nn)?, Mat::new(&w, o, i).map_err(nn)?.t(), 0.0, &mut y).map_err(nn)
    })?;
    let grad_w = time(&mut || {
        matmul(1.0, Mat::new(&dz, b, o).map_err(nn)?.t(), Mat::new(&x, b, i).map_err(nn)?, 0.0, &mut dw).map_err(nn)
    })?;
    let grad_x = time(&mut || {
        matmul(1.0, Mat::new(&dz, b, o).map_err(nn)?, Mat::new(&w, o, i).map_err(nn)?, 0.0, &mut dx).map_err(nn)
    })?;
    println!(
        "gemm 256x400->300: forward X·Wᵀ {fwd:.0} GFLOP/s, dW = dZᵀ·X {grad_w:.0}, dX = dZ·W {grad_x:.0} (ceiling {CEILING_GFLOPS})"
    );
    Ok(())
}

fn main() -> Result<()> {
    // SAFETY: single-threaded at this point.
    unsafe { deeprl_nn::set_num_threads(1) }
        .map_err(|e| deeprl_algos::harness::HarnessError::algorithm("threads", e))?;
    if std::env::var("BENCH_FTZ").is_ok() {
        #[cfg(target_arch = "x86_64")]
        #[allow(deprecated)]
        // SAFETY: sets flush-to-zero and denormals-are-zero for this thread only.
        unsafe {
            use std::arch::x86_64::{_mm_getcsr, _mm_setcsr};
            _mm_setcsr(_mm_getcsr() | 0x8040);
        }
    }
    if let Some(n) = std::env::var("BENCH_THREADS").ok().and_then(|s| s.parse().ok()) {
        deeprl_nn::fast::gemm::set_threads(n)
            .map_err(|e| deeprl_algos::harness::HarnessError::algorithm("threads", e))?;
    }
    if std::env::var("BENCH_KERNEL").is_ok_and(|k| k == "blocked") {
        deeprl_nn::fast::gemm::set_kernel(deeprl_nn::fast::gemm::Kernel::Blocked);
    }
    println!("gemm threads {}, kernel {:?}", deeprl_nn::fast::gemm::threads(), deeprl_nn::fast::gemm::kernel());
    gemm_probe()?;
    let algos = std::env::var("BENCH_ALGOS").unwrap_or_else(|_| "td3,sac,ddpg".into());
    let seeds = std::env::var("BENCH_SEEDS").unwrap_or_else(|_| "0".into());
    println!(
        "job | seed | wall s | updates | update s | env+act s | GFLOP | GFLOP/s (of {CEILING_GFLOPS}) | eval (20 ep)"
    );
    for algo in algos.split(',').map(str::trim).filter(|s| !s.is_empty()) {
        for seed in seeds.split(',').filter_map(|s| s.trim().parse::<u64>().ok()) {
            let mut job = build(algo, seed)?;
            if let Some(steps) = std::env::var("BENCH_STEPS").ok().and_then(|s| s.parse().ok()) {
                job.total_steps = steps;
            }
            let mut options = TrainOptions::new(job.total_steps);
            options.progress = ProgressMode::Silent;
            options.stop_on_ctrl_c = false;
            options.save_final = false;
            let mut ctx = TrainContext::in_memory(options);
            let start = Instant::now();
            job.agents.agent().learn(job.total_steps, &mut ctx)?;
            let wall = start.elapsed().as_secs_f64();
            let (updates, update_s, phases) = job.agents.update_stats();
            let gflop = job.flops_per_update * updates as f64 / 1e9;
            let mut eval_env = deeprl_envs::make(ENV)?;
            let report =
                evaluate_agent(eval_env.as_mut(), job.agents.agent(), 20, deeprl_algos::registry::eval_seed(seed))?;
            println!(
                "{algo} {ENV} {} | {seed} | {wall:.1} | {updates} | {update_s:.1} | {:.1} | {gflop:.0} | {:.0} | {:.1} ± {:.1}",
                job.total_steps,
                wall - update_s,
                gflop / update_s,
                report.mean,
                report.std
            );
            let first: Vec<String> = report.returns.iter().take(5).map(|r| format!("{r:.3}")).collect();
            println!("  first returns: {}", first.join(", "));
            let per_step = |secs: f64| secs * 1e6 / updates.max(1) as f64;
            let table: Vec<String> =
                Phase::ALL.iter().map(|&p| format!("{} {:.0}", p.name(), per_step(phases.seconds(p)))).collect();
            println!(
                "  µs per gradient step: {} | total {:.0}; env+act per env step {:.1} µs",
                table.join(", "),
                per_step(update_s),
                (wall - update_s) * 1e6 / job.total_steps.max(1) as f64
            );
        }
    }
    Ok(())
}
