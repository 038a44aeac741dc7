//! MBPO: the branch-length schedule, the model buffer's size, config checks, determinism,
//! the checkpoint round trip (SAC, the ensemble and the model's generator) and learning
//! Pendulum-v1 from a few thousand real steps with a fixed seed.

use crate::common;

use std::time::Instant;

use common::{Inspect, check_pendulum_round_trip, check_rejects_discrete_actions, one_thread, quiet};
use deeprl_algos::continuous::{Mbpo, MbpoConfig, Sac};
use deeprl_algos::harness::Agent;
use deeprl_algos::harness::evaluate::evaluate_agent;
use deeprl_core::Env;

fn pendulum() -> Box<dyn Env> {
    deeprl_envs::make("Pendulum-v1").unwrap()
}

/// A small MBPO: narrow networks, two updates per step, short rounds.
fn small_config() -> MbpoConfig {
    MbpoConfig {
        learning_starts: 200,
        batch_size: 64,
        gradient_steps: 2,
        actor_hidden: vec![32, 32],
        critic_hidden: vec![32, 32],
        ensemble_size: 3,
        model_hidden: vec![32, 32],
        model_train_freq: 100,
        rollouts_per_step: 10,
        ..MbpoConfig::default()
    }
}

impl Inspect for Mbpo {
    fn steps(&self) -> u64 {
        Mbpo::steps(self)
    }
    fn updates(&self) -> u64 {
        Mbpo::updates(self)
    }
    fn params(&self) -> Vec<f32> {
        self.actor_params().to_vec()
    }
}

#[test]
fn rollout_length_follows_its_linear_schedule_and_sizes_the_model_buffer() {
    one_thread();
    let config = MbpoConfig {
        rollout_length_start: 1,
        rollout_length_end: 5,
        rollout_schedule_start: 1_000,
        rollout_schedule_end: 3_000,
        rollouts_per_step: 10,
        model_train_freq: 100,
        model_retain_rounds: 2,
        ..small_config()
    };
    // 10 × 100 starts per round, up to 5 steps each, 2 rounds kept.
    assert_eq!(config.model_buffer_capacity(), 10_000);
    let agent = Mbpo::new(config, pendulum(), 0).unwrap();
    let k: Vec<usize> =
        [0, 1_000, 1_500, 2_000, 2_500, 3_000, 9_000].iter().map(|&s| agent.rollout_length(s)).collect();
    assert_eq!(k, vec![1, 1, 2, 3, 4, 5, 5]);
}

#[test]
fn rejects_discrete_actions_and_bad_configs() {
    one_thread();
    check_rejects_discrete_actions("mbpo", |env| Mbpo::new(small_config(), env, 0));
    for (config, key) in [
        (MbpoConfig { rollouts_per_step: 0, ..small_config() }, "rollouts_per_step"),
        (MbpoConfig { real_ratio: 1.5, ..small_config() }, "real_ratio"),
        (MbpoConfig { rollout_schedule_start: 10, rollout_schedule_end: 5, ..small_config() }, "rollout_schedule"),
        (MbpoConfig { min_logvar: 1.0, ..small_config() }, "min_logvar"),
        (MbpoConfig { learning_rate: -1.0, ..small_config() }, "learning_rate"),
    ] {
        let err = Mbpo::new(config, pendulum(), 0).err().expect("a bad config is refused").to_string();
        assert!(err.contains(key), "{key}: {err}");
    }
}

#[test]
fn same_seed_gives_identical_runs_and_checkpoints_round_trip() {
    one_thread();
    // 200 uniform steps, then 2 updates per step: 400 updates by step 400.
    common::check_same_seed_gives_identical_training(|| Mbpo::new(small_config(), pendulum(), 7).unwrap(), 400, 400);
    let mut agent = Mbpo::new(small_config(), pendulum(), 7).unwrap();
    agent.learn(400, &mut quiet(400)).unwrap();
    // Rounds at steps 201 and 301, 10 × 100 one-step branches each (none terminates).
    assert_eq!(agent.model_transitions(), 2_000);
    let loaded = check_pendulum_round_trip(
        "mbpo",
        &mut agent,
        |dir| Mbpo::load(dir, pendulum()),
        |dir| Sac::load(dir, pendulum()).err().map(|e| e.to_string()),
    );
    // A plain load (no resume state) starts both buffers empty: 50 new steps are less than a
    // minibatch, so no round has refitted or branched yet.
    assert_eq!((loaded.model_transitions(), Mbpo::updates(&loaded)), (0, 400));
}

#[test]
fn mbpo_learns_pendulum_from_few_real_steps() {
    one_thread();
    let steps: u64 = std::env::var("MBPO_STEPS").ok().and_then(|s| s.parse().ok()).unwrap_or(3_000);
    let seed: u64 = std::env::var("MBPO_SEED").ok().and_then(|s| s.parse().ok()).unwrap_or(0);
    let config = MbpoConfig {
        actor_hidden: vec![64, 64],
        critic_hidden: vec![64, 64],
        gradient_steps: 10,
        learning_rate: 1e-3,
        ..MbpoConfig::default()
    };
    let mut agent = Mbpo::new(config, pendulum(), seed).unwrap();
    let start = Instant::now();
    agent.learn(steps, &mut quiet(steps)).unwrap();
    let train_secs = start.elapsed().as_secs_f64();
    let mut env = pendulum();
    let report = evaluate_agent(env.as_mut(), &mut agent, 10, 10_001).unwrap();
    eprintln!(
        "mbpo Pendulum-v1 {steps} steps seed {seed}: train {train_secs:.1} s, eval {:.1} ± {:.1}",
        report.mean, report.std
    );
    // A random policy scores about −1200 (−434 measured here at 3,000 steps; the [128, 128]
    // defaults reach −195 by then, BENCHMARKS.md).
    assert!(report.mean >= -700.0, "MBPO Pendulum-v1 evaluation {} after {steps} steps", report.mean);
}
