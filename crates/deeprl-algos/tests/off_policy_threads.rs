//! SAC and TD3 with `--threads 2` run their two critics on two threads: each run must be
//! bit-identical to the one-thread run (its own binary, because the thread count is
//! process-wide).

mod common;

use common::quiet;
use deeprl_algos::continuous::sac::{Sac, SacConfig};
use deeprl_algos::continuous::td3::{Td3, Td3Config};
use deeprl_algos::harness::Agent;
use deeprl_core::Action;

/// Deterministic actions of `agent` on fixed Pendulum observations, as bits.
fn probe(agent: &mut dyn Agent) -> Vec<u32> {
    let mut bits = Vec::new();
    for obs in [[1.0f32, 0.0, 0.0], [0.0, 1.0, -3.0], [-0.7, -0.7, 5.0], [0.3, -0.95, 1.0]] {
        match agent.act(&obs, true).unwrap() {
            Action::Continuous(a) => bits.extend(a.iter().map(|v| v.to_bits())),
            other => panic!("acted {other:?}"),
        }
    }
    bits
}

/// Trains a small TD3 (twin critics, delayed actor) for `steps`; its probed actions.
fn train_td3(steps: u64) -> Vec<u32> {
    let config = Td3Config {
        learning_starts: 200,
        batch_size: 64,
        buffer_size: 5_000,
        actor_hidden: vec![32, 32],
        critic_hidden: vec![48, 48],
        ..Td3Config::default()
    };
    let mut agent = Td3::new(config, deeprl_envs::make("Pendulum-v1").unwrap(), 5).unwrap();
    agent.learn(steps, &mut quiet(steps)).unwrap();
    probe(&mut agent)
}

/// Trains a small SAC for `steps`; its probed actions and its temperature.
fn train_sac(steps: u64) -> (Vec<u32>, f64) {
    let config = SacConfig {
        learning_starts: 200,
        batch_size: 64,
        buffer_size: 5_000,
        actor_hidden: vec![32, 32],
        critic_hidden: vec![48, 48],
        ..SacConfig::default()
    };
    let mut agent = Sac::new(config, deeprl_envs::make("Pendulum-v1").unwrap(), 11).unwrap();
    agent.learn(steps, &mut quiet(steps)).unwrap();
    (probe(&mut agent), agent.alpha())
}

#[test]
fn two_threads_give_the_one_thread_run_bit_for_bit() {
    // SAFETY: the only test of this binary; nothing else runs yet.
    unsafe { deeprl_nn::set_num_threads(1) }.unwrap();
    let (one, alpha_one) = train_sac(600);
    let td3_one = train_td3(600);
    unsafe { deeprl_nn::set_num_threads(2) }.unwrap();
    assert_eq!(deeprl_nn::fast::gemm::allowed_threads(), 2);
    let (two, alpha_two) = train_sac(600);
    let td3_two = train_td3(600);
    unsafe { deeprl_nn::set_num_threads(1) }.unwrap();
    assert_eq!(one, two);
    assert_eq!(alpha_one.to_bits(), alpha_two.to_bits());
    assert_eq!(td3_one, td3_two);
    // TD3 trained: its actions moved away from the untrained actor's.
    assert_ne!(td3_one, train_td3(0));
    // The run learned something: the temperature moved from its start.
    assert!((alpha_one - 1.0).abs() > 1e-3, "alpha {alpha_one}");
}
