//! The divergence guard: a learner whose losses become NaN stops with
//! `HarnessError::Diverged` (naming the step, what diverged and the knob to lower), writes no
//! `final` checkpoint of the broken weights, and keeps the checkpoints written before. Forced
//! in every family: NaN rewards for the RL learners, a learning rate of 1e37 for the imitation
//! learners (which do not learn from the environment's reward) and for PETS (which refuses NaN
//! transitions as bad data).

use std::path::Path;
use std::sync::Arc;

use deeprl_algos::common::EnvFn;
use deeprl_algos::harness::{HarnessError, ProgressMode};
use deeprl_algos::imitation::{CartPoleExpert, record_from_expert};
use deeprl_algos::registry::{TrainRequest, train_request};
use deeprl_core::wrappers::TransformReward;

/// `id` whose rewards are all NaN.
fn nan_rewards(id: &'static str) -> EnvFn {
    Arc::new(move || {
        let env = deeprl_envs::make(id)?;
        Ok(Box::new(TransformReward::new(env, |_| f64::NAN)) as Box<dyn deeprl_core::Env>)
    })
}

fn scratch(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("deeprl-divergence-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn check_diverges(algo: &str, env: &'static str, steps: u64, env_fn: Option<EnvFn>, sets: &[String], runs: &Path) {
    let mut request = TrainRequest::new(algo, env);
    request.env_fn = env_fn;
    request.steps = Some(steps);
    request.runs_dir = runs.join(algo);
    request.progress = ProgressMode::Silent;
    request.eval_every = 0;
    request.checkpoint_every = 0;
    request.overrides = sets.to_vec();
    match train_request(&request) {
        Err(err @ HarnessError::Diverged { .. }) => {
            let text = err.to_string();
            assert!(text.contains("not finite") && text.contains("learning rate"), "{algo}: {text}");
        }
        Err(other) => panic!("{algo}: expected Diverged, got: {other}"),
        Ok(outcome) => panic!("{algo}: trained to the end ({} steps) on a diverging problem", outcome.summary.steps),
    }
    let run = std::fs::read_dir(runs.join(algo)).unwrap().next().expect("a run directory").unwrap().path();
    assert!(!run.join("checkpoints/final").exists(), "{algo}: a final checkpoint of diverged weights was written");
}

#[test]
fn every_family_stops_with_a_named_divergence_error() {
    // SAFETY: set before this test's network work; every test here uses one thread.
    unsafe { deeprl_nn::set_num_threads(1) }.unwrap();
    let runs = scratch("all");
    let set = |items: &[&str]| items.iter().map(|s| s.to_string()).collect::<Vec<_>>();
    let rl: &[(&str, &'static str, u64, &[&str])] = &[
        ("reinforce", "CartPole-v1", 3000, &[]),
        ("ppo", "CartPole-v1", 1024, &[]),
        ("a2c", "CartPole-v1", 500, &[]),
        ("trpo", "CartPole-v1", 2048, &[]),
        ("online_ac", "CartPole-v1", 300, &[]),
        ("dqn", "CartPole-v1", 1500, &["learning_starts=200"]),
        ("soft_q", "CartPole-v1", 1500, &["learning_starts=200"]),
        ("boot_dqn", "CartPole-v1", 400, &["learning_starts=200", "n_heads=2"]),
        ("naf", "Pendulum-v1", 600, &["learning_starts=200"]),
        ("cem_q", "Pendulum-v1", 400, &["learning_starts=200"]),
        ("ddpg", "Pendulum-v1", 600, &["learning_starts=200"]),
        ("td3", "Pendulum-v1", 600, &["learning_starts=200"]),
        ("sac", "Pendulum-v1", 400, &["learning_starts=200"]),
    ];
    for (algo, env, steps, sets) in rl {
        check_diverges(algo, env, *steps, Some(nan_rewards(env)), &set(sets), &runs);
    }
    // PETS refuses NaN transitions as bad data before fitting; its model diverges by step size.
    let pets = ["initial_random_steps=200", "train_freq=100", "model_epochs=1", "learning_rate=1e37"];
    check_diverges("pets", "Pendulum-v1", 400, None, &set(&pets), &runs);
    let mut cartpole = deeprl_envs::make("CartPole-v1").unwrap();
    let demos = record_from_expert(&mut CartPoleExpert::new(), "CartPoleExpert", cartpole.as_mut(), 5, 3).unwrap();
    let demo_path = runs.join("demos.safetensors");
    demos.save(&demo_path).unwrap();
    let demo = demo_path.display();
    check_diverges("bc", "CartPole-v1", 300, None, &set(&[&format!("dataset={demo}"), "learning_rate=1e37"]), &runs);
    for algo in ["gail", "gcl"] {
        let sets = set(&[&format!("demo_path={demo}"), "learning_rate=1e37"]);
        check_diverges(algo, "CartPole-v1", 4096, None, &sets, &runs);
    }
    let _ = std::fs::remove_dir_all(&runs);
}
