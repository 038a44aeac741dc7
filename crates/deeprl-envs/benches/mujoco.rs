//! Environment steps per second of each MuJoCo task on one thread, through `make(id)`
//! (`Box<dyn Env>` with its `TimeLimit`, resetting on episode end), with uniform random
//! actions drawn in advance. Gymnasium's HalfCheetah-v5 runs about 12.9k steps/s on the
//! development machine.
//!
//! Two ceilings follow the table, both on HalfCheetah's model: bare `mj_step` calls with
//! zero controls (the cheetah soon lies still, so the solver has little to do), and the
//! same loop as the environment without it — the same random controls, `frame_skip`
//! `mj_step` calls per step, `mj_resetData` every 1000 steps — which is the physics an
//! env step cannot avoid; the environment's rate over that one is its overhead.
//!
//! Run with `cargo bench -p deeprl-envs --features mujoco --bench mujoco`.

use std::hint::black_box;
use std::time::Instant;

use deeprl_core::seeding::rng_from_seed;
use deeprl_core::{Action, Env};
use deeprl_envs::make;
use deeprl_envs::mujoco::{HalfCheetahTask, MjData, MjModel, MujocoTask};

const ACTION_POOL: usize = 4096;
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

/// Bare `mj_step` calls per second on HalfCheetah's model with zero controls: the
/// simulator's own speed, the ceiling for `frame_skip` of them per env step.
fn raw_mj_steps_per_second(steps: usize) -> f64 {
    let model = MjModel::from_xml_string(HalfCheetahTask::XML).unwrap_or_else(|e| panic!("{e}"));
    let mut data = MjData::new(&model);
    let start = Instant::now();
    for _ in 0..steps {
        data.step();
    }
    black_box(data.qpos());
    steps as f64 / start.elapsed().as_secs_f64()
}

/// Env steps per second of the physics alone under HalfCheetah's environment loop: the
/// controls of `actions` in turn, `frame_skip` bare `mj_step` calls, a fresh
/// `mj_resetData` + `mj_forward` every `MAX_EPISODE_STEPS` steps; best of three runs.
fn raw_cheetah_env_loop_per_second(actions: &[Action], steps: usize) -> f64 {
    let task = HalfCheetahTask::default();
    let model = MjModel::from_xml_string(HalfCheetahTask::XML).unwrap_or_else(|e| panic!("{e}"));
    let mut data = MjData::new(&model);
    let mut best = 0.0f64;
    for _ in 0..3 {
        data.reset();
        data.forward();
        let start = Instant::now();
        for t in 0..steps {
            if let Action::Continuous(a) = &actions[t % ACTION_POOL] {
                for (c, v) in data.ctrl_mut().iter_mut().zip(a) {
                    *c = f64::from(*v);
                }
            }
            for _ in 0..task.frame_skip {
                data.step();
            }
            if (t + 1) % HalfCheetahTask::MAX_EPISODE_STEPS == 0 {
                data.reset();
                data.forward();
            }
        }
        black_box(data.qpos());
        best = best.max(steps as f64 / start.elapsed().as_secs_f64());
    }
    best
}

fn main() {
    let steps: usize = std::env::var("MUJOCO_BENCH_STEPS").ok().and_then(|s| s.parse().ok()).unwrap_or(50_000);
    println!("| task                       | env steps/s |");
    println!("|----------------------------|-------------|");
    for id in IDS {
        let mut env = make(id).unwrap_or_else(|e| panic!("{e}"));
        let mut rng = rng_from_seed(7);
        let actions: Vec<Action> = (0..ACTION_POOL).map(|_| env.action_space().sample(&mut rng)).collect();
        let rate = steps_per_second(env.as_mut(), &actions, steps);
        println!("| {id:<26} | {rate:>11.0} |");
    }
    println!("HalfCheetah bare mj_step calls/s (zero controls): {:.0}", raw_mj_steps_per_second(5 * steps));
    let mut rng = rng_from_seed(7);
    let space = make("HalfCheetah-v5").unwrap_or_else(|e| panic!("{e}")).action_space().clone();
    let actions: Vec<Action> = (0..ACTION_POOL).map(|_| space.sample(&mut rng)).collect();
    println!(
        "HalfCheetah physics-only env loop (random controls, 5 mj_step per step), steps/s: {:.0}",
        raw_cheetah_env_loop_per_second(&actions, steps)
    );
}
