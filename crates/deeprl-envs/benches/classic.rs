//! Steps per second of each classic-control environment on one thread, with random
//! actions drawn in advance: the concrete type (static dispatch, no time limit) and
//! `make(id)` (`Box<dyn Env>` with the `TimeLimit` wrapper), resetting on episode end.
//!
//! Run with `cargo bench -p deeprl-envs --bench classic`.

use std::hint::black_box;
use std::time::Instant;

use deeprl_core::seeding::rng_from_seed;
use deeprl_core::vec_env::{SyncVecEnv, VecEnv};
use deeprl_core::{Action, Env};
use deeprl_envs::classic::{Acrobot, CartPole, MountainCar, MountainCarContinuous, Pendulum};
use deeprl_envs::make;

/// Pre-drawn actions, cycled through during the run.
const ACTION_POOL: usize = 4096;

fn actions(env: &dyn Env) -> Vec<Action> {
    let mut rng = rng_from_seed(7);
    (0..ACTION_POOL).map(|_| env.action_space().sample(&mut rng)).collect()
}

/// Runs `steps` steps and returns steps per second (best of three runs).
fn steps_per_second<E: Env + ?Sized>(env: &mut E, actions: &[Action], steps: usize) -> f64 {
    let mut obs = vec![0.0f32; env.observation_space().flat_dim()];
    let mut best = 0.0f64;
    for run in 0..3 {
        env.reset_into(Some(run), &mut obs).unwrap_or_else(|e| panic!("{e}"));
        let start = Instant::now();
        let mut total = 0.0;
        for t in 0..steps {
            let outcome = env.step_into(&actions[t % ACTION_POOL], &mut obs).unwrap_or_else(|e| panic!("{e}"));
            total += outcome.reward;
            if outcome.terminated || outcome.truncated {
                env.reset_into(None, &mut obs).unwrap_or_else(|e| panic!("{e}"));
            }
        }
        black_box(total);
        black_box(&obs);
        best = best.max(steps as f64 / start.elapsed().as_secs_f64());
    }
    best
}

fn row<E: Env + 'static>(id: &str, mut concrete: E, steps: usize) {
    let acts = actions(&concrete);
    let direct = steps_per_second(&mut concrete, &acts, steps);
    let mut made = make(id).unwrap_or_else(|e| panic!("{e}"));
    let via_make = steps_per_second(made.as_mut(), &acts, steps);
    println!("| {id:<26} | {:>14.2} | {:>18.2} |", direct / 1e6, via_make / 1e6);
}

/// CartPole-v1 in an 8-env `SyncVecEnv` (auto-reset, one contiguous observation buffer):
/// total env steps per second across the 8 envs, best of three runs.
fn vec_row(num_envs: usize, steps_per_env: usize) {
    let mut venv = SyncVecEnv::from_fn(num_envs, |_| make("CartPole-v1")).unwrap_or_else(|e| panic!("{e}"));
    let mut rng = rng_from_seed(7);
    let pool: Vec<Vec<Action>> = (0..ACTION_POOL / num_envs)
        .map(|_| (0..num_envs).map(|_| venv.action_space().sample(&mut rng)).collect())
        .collect();
    let mut best = 0.0f64;
    for run in 0..3 {
        venv.reset(Some(run)).unwrap_or_else(|e| panic!("{e}"));
        let start = Instant::now();
        for t in 0..steps_per_env {
            let batch = venv.step(&pool[t % pool.len()]).unwrap_or_else(|e| panic!("{e}"));
            black_box(batch.obs());
        }
        best = best.max((steps_per_env * num_envs) as f64 / start.elapsed().as_secs_f64());
    }
    println!("| {:<26} | {:>14} | {:>18.2} |", format!("CartPole-v1 x{num_envs} SyncVecEnv"), "-", best / 1e6);
}

fn main() {
    println!("| {:<26} | {:>14} | {:>18} |", "env", "direct (M/s)", "make(id) (M/s)");
    println!("|{}|{}|{}|", "-".repeat(28), "-".repeat(16), "-".repeat(20));
    row("CartPole-v1", CartPole::new(), 20_000_000);
    row("Acrobot-v1", Acrobot::new(), 2_000_000);
    row("MountainCar-v0", MountainCar::new(), 20_000_000);
    row("MountainCarContinuous-v0", MountainCarContinuous::new(), 20_000_000);
    row("Pendulum-v1", Pendulum::new(), 20_000_000);
    vec_row(8, 2_500_000);
}
