//! Environment steps per second of each MuJoCo task through `make(id)` (`Box<dyn Env>`
//! with its `TimeLimit`, resetting on episode end), with uniform random actions drawn in
//! advance: on one thread, and as a vector of `VEC_ENVS` environments stepped by a
//! `ThreadedVecEnv` on two worker threads (all environments' steps counted together).
//! Gymnasium's HalfCheetah-v5 runs about 12.9k steps/s on the development machine.
//!
//! Then HalfCheetah side by side with the ceilings under it, interleaved in rounds so that
//! a changing load on the machine hits every row alike (best round of each, in wall-clock
//! and in the thread's CPU time):
//! - bare `mj_step` calls from the model's initial state with zero controls;
//! - the physics of an env step without the environment: `frame_skip` `mj_step` calls per
//!   step, `mj_resetData` + `mj_forward` every 1000 steps, with zero controls, with the
//!   random controls, and with Gymnasium's extra per-step `mj_rnePostConstraint`;
//! - `MujocoEnv<HalfCheetahTask>` itself and through `make`, on the same random actions.
//!
//! `benches/mujoco_raw_step.py` times the same physics rows through MuJoCo's Python
//! bindings.
//!
//! Run with `cargo bench -p deeprl-envs --features mujoco --bench mujoco`
//! (`MUJOCO_BENCH_STEPS` sets the steps per task, default 50,000; `MUJOCO_BENCH_ONLY=TEXT`
//! keeps the first table's tasks whose id contains TEXT).

use std::hint::black_box;
use std::time::{Duration, Instant};

use deeprl_core::seeding::rng_from_seed;
use deeprl_core::vec_env::{ThreadedVecEnv, VecEnv};
use deeprl_core::{Action, Env};
use deeprl_envs::make;
use deeprl_envs::mujoco::{HalfCheetah, HalfCheetahTask, MjData, MjModel, MujocoTask};

const ACTION_POOL: usize = 4096;
/// Environments in the two-worker vector.
const VEC_ENVS: usize = 8;
/// Worker threads of the vector (the machine's two cores).
const WORKERS: usize = 2;
const IDS: [&str; 9] = [
    "InvertedPendulum-v5",
    "InvertedDoublePendulum-v5",
    "Reacher-v5",
    "Swimmer-v5",
    "HalfCheetah-v5",
    "Hopper-v5",
    "Walker2d-v5",
    "Ant-v5",
    "Humanoid-v5",
];

fn random_actions(env: &dyn Env, count: usize) -> Vec<Action> {
    let mut rng = rng_from_seed(7);
    (0..count).map(|_| env.action_space().sample(&mut rng)).collect()
}

/// Steps per second over `steps` steps, best of three runs.
fn steps_per_second(env: &mut dyn Env, actions: &[Action], steps: usize) -> f64 {
    let mut obs = vec![0.0f32; env.observation_space().flat_dim()];
    let mut best = 0.0f64;
    for run in 0..3 {
        env.reset_into(Some(run), &mut obs).unwrap_or_else(|e| panic!("{e}"));
        let start = Instant::now();
        let mut total = 0.0;
        for t in 0..steps {
            let outcome = env.step_into(&actions[t % ACTION_POOL], &mut obs).unwrap_or_else(|e| panic!("{e}"));
            total += outcome.reward;
            if outcome.done() {
                env.reset_into(None, &mut obs).unwrap_or_else(|e| panic!("{e}"));
            }
        }
        black_box(total);
        black_box(&obs);
        best = best.max(steps as f64 / start.elapsed().as_secs_f64());
    }
    best
}

/// Total env steps per second of `VEC_ENVS` copies of `id` on `WORKERS` threads over
/// `steps` steps in all, best of three runs.
fn threaded_steps_per_second(id: &str, actions: &[Action], steps: usize) -> f64 {
    let mut venv = ThreadedVecEnv::from_fn(VEC_ENVS, WORKERS, |_| make(id)).unwrap_or_else(|e| panic!("{e}"));
    let batches: Vec<&[Action]> = actions.chunks_exact(VEC_ENVS).collect();
    let vector_steps = (steps / VEC_ENVS).max(1);
    let mut best = 0.0f64;
    for run in 0..3 {
        venv.reset(Some(run)).unwrap_or_else(|e| panic!("{e}"));
        let start = Instant::now();
        let mut total = 0.0;
        for t in 0..vector_steps {
            total += venv.step(batches[t % batches.len()]).unwrap_or_else(|e| panic!("{e}")).rewards()[0];
        }
        black_box(total);
        best = best.max((vector_steps * VEC_ENVS) as f64 / start.elapsed().as_secs_f64());
    }
    best
}

/// CPU time this thread has run so far (`/proc/thread-self/schedstat`), zero where the
/// file cannot be read.
fn thread_cpu_time() -> Duration {
    std::fs::read_to_string("/proc/thread-self/schedstat")
        .ok()
        .and_then(|s| s.split_whitespace().next().and_then(|ns| ns.parse().ok()))
        .map_or(Duration::ZERO, Duration::from_nanos)
}

/// One row of the side-by-side table: a loop that runs `n` env steps (or `mj_step` calls)
/// from where it left off.
struct Ceiling<'a> {
    name: &'static str,
    unit: &'static str,
    run: Box<dyn FnMut(usize) + 'a>,
    best_wall: f64,
    best_cpu: f64,
}

/// `frame_skip` bare `mj_step` calls per env step with `controls(t)` as the controls,
/// `mj_resetData` + `mj_forward` every `MAX_EPISODE_STEPS` steps and, if `rne`,
/// Gymnasium's `mj_rnePostConstraint` after each env step.
fn physics_loop<'a>(model: &'a MjModel, actions: &'a [Action], random: bool, rne: bool) -> Box<dyn FnMut(usize) + 'a> {
    let frame_skip = HalfCheetahTask::default().frame_skip;
    let mut data = MjData::new(model);
    data.forward();
    let mut t = 0usize;
    Box::new(move |n| {
        for _ in 0..n {
            if random && let Action::Continuous(a) = &actions[t % ACTION_POOL] {
                for (c, v) in data.ctrl_mut().iter_mut().zip(a) {
                    *c = f64::from(*v);
                }
            }
            for _ in 0..frame_skip {
                data.step();
            }
            if rne {
                data.rne_post_constraint();
            }
            t += 1;
            if t.is_multiple_of(HalfCheetahTask::MAX_EPISODE_STEPS) {
                data.reset();
                data.forward();
            }
        }
        black_box(data.qpos());
    })
}

/// `env` stepped on `actions`, resetting on episode end (every 1000 steps for the bare
/// environment, which has no time limit).
fn env_loop<'a, E: Env + ?Sized + 'a>(mut env: Box<E>, actions: &'a [Action]) -> Box<dyn FnMut(usize) + 'a> {
    let mut obs = vec![0.0f32; env.observation_space().flat_dim()];
    env.reset_into(Some(0), &mut obs).unwrap_or_else(|e| panic!("{e}"));
    let mut t = 0usize;
    Box::new(move |n| {
        for _ in 0..n {
            let outcome = env.step_into(&actions[t % ACTION_POOL], &mut obs).unwrap_or_else(|e| panic!("{e}"));
            t += 1;
            if outcome.done() || t.is_multiple_of(HalfCheetahTask::MAX_EPISODE_STEPS) {
                env.reset_into(None, &mut obs).unwrap_or_else(|e| panic!("{e}"));
            }
        }
        black_box(&obs);
    })
}

fn side_by_side(actions: &[Action], steps: usize) {
    let model = MjModel::from_xml_string(HalfCheetahTask::XML).unwrap_or_else(|e| panic!("{e}"));
    let opt = model.opt();
    println!(
        "HalfCheetah-v5 model options: timestep {} integrator {} solver {} iterations {} ls_iterations {} \
         tolerance {:e} disableflags {:#x} enableflags {:#x}; frame_skip {}",
        opt.timestep,
        opt.integrator,
        opt.solver,
        opt.iterations,
        opt.ls_iterations,
        opt.tolerance,
        opt.disableflags,
        opt.enableflags,
        HalfCheetahTask::default().frame_skip,
    );
    let bare = {
        let mut data = MjData::new(&model);
        Box::new(move |n: usize| {
            for _ in 0..5 * n {
                data.step();
            }
            black_box(data.qpos());
        })
    };
    let env = HalfCheetah::new(HalfCheetahTask::default()).unwrap_or_else(|e| panic!("{e}"));
    let made = make("HalfCheetah-v5").unwrap_or_else(|e| panic!("{e}"));
    let mut rows = [
        ("bare mj_step, initial state, zero controls", "mj_step/s", bare as Box<dyn FnMut(usize)>),
        ("5 x mj_step, zero controls", "env steps/s", physics_loop(&model, actions, false, false)),
        ("5 x mj_step, random controls", "env steps/s", physics_loop(&model, actions, true, false)),
        ("5 x mj_step + mj_rnePostConstraint (Gymnasium)", "env steps/s", physics_loop(&model, actions, true, true)),
        ("MujocoEnv<HalfCheetahTask>::step_into", "env steps/s", env_loop(Box::new(env), actions)),
        ("make(\"HalfCheetah-v5\") step_into", "env steps/s", env_loop(made, actions)),
    ]
    .map(|(name, unit, run)| Ceiling { name, unit, run, best_wall: 0.0, best_cpu: 0.0 });
    let rounds = 5;
    let chunk = (steps / rounds).max(1);
    for _ in 0..rounds {
        for row in &mut rows {
            let (wall, cpu) = (Instant::now(), thread_cpu_time());
            (row.run)(chunk);
            let scale = if row.unit == "mj_step/s" { 5.0 } else { 1.0 };
            let count = chunk as f64 * scale;
            row.best_wall = row.best_wall.max(count / wall.elapsed().as_secs_f64());
            let cpu = (thread_cpu_time() - cpu).as_secs_f64();
            if cpu > 0.0 {
                row.best_cpu = row.best_cpu.max(count / cpu);
            }
        }
    }
    println!("| HalfCheetah-v5, one thread ({rounds} interleaved rounds of {chunk}) | wall | CPU time | unit |");
    println!("|---|---|---|---|");
    for row in &rows {
        println!("| {} | {:.0} | {:.0} | {} |", row.name, row.best_wall, row.best_cpu, row.unit);
    }
}

fn main() {
    let steps: usize = std::env::var("MUJOCO_BENCH_STEPS").ok().and_then(|s| s.parse().ok()).unwrap_or(50_000);
    println!("| task | env steps/s, 1 thread | {VEC_ENVS} envs on {WORKERS} workers (all envs) |");
    println!("|---|---|---|");
    let only = std::env::var("MUJOCO_BENCH_ONLY").unwrap_or_default();
    for id in IDS.into_iter().filter(|id| id.contains(only.as_str())) {
        let mut env = make(id).unwrap_or_else(|e| panic!("{e}"));
        let actions = random_actions(env.as_ref(), ACTION_POOL);
        let one = steps_per_second(env.as_mut(), &actions, steps);
        let two = threaded_steps_per_second(id, &actions, steps);
        println!("| {id} | {one:.0} | {two:.0} |");
    }
    let env = make("HalfCheetah-v5").unwrap_or_else(|e| panic!("{e}"));
    side_by_side(&random_actions(env.as_ref(), ACTION_POOL), steps);
}
