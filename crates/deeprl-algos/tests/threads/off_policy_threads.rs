//! SAC and TD3 with `--threads 2` (its own binary, because the thread count is process-wide:
//! every test here holds [`THREAD_COUNT`] while it sets and uses it).
//!
//! SAC runs its two critics on two threads with each critic's arithmetic unchanged: bit-identical
//! to the one-thread run. TD3 (and DDPG) split each minibatch's rows between the two cores, so
//! the sums over rows are taken in two parts: two-thread runs repeat bit for bit, and one split
//! gradient step matches the unsplit one to float rounding.

use crate::common;

use common::quiet;
use deeprl_algos::continuous::sac::{Sac, SacConfig};
use deeprl_algos::continuous::td3::{Td3, Td3Config};
use deeprl_algos::harness::Agent;
use deeprl_core::Action;
use deeprl_nn::fast::FastMlp;

/// Sets how many threads the fast networks may use (what `--threads` sets for them).
fn set_threads(n: usize) {
    deeprl_nn::fast::gemm::set_threads(n).unwrap();
    assert_eq!(deeprl_nn::fast::parallel::two_threads(), n >= 2);
}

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

/// A small TD3 (twin critics, smoothing, delayed actor) on Pendulum; a batch of 64 rows is
/// split 32 + 32 on two threads.
fn small_td3() -> Td3Config {
    Td3Config {
        learning_starts: 200,
        batch_size: 64,
        buffer_size: 5_000,
        actor_hidden: vec![32, 32],
        critic_hidden: vec![48, 48],
        ..Td3Config::default()
    }
}

/// [`small_td3`] as DDPG: one critic, no smoothing, no delay.
fn small_ddpg() -> Td3Config {
    Td3Config { n_critics: 1, target_policy_noise: 0.0, policy_delay: 1, ..small_td3() }
}

/// A TD3 agent of `config` (seed 5) trained for `steps`.
fn trained_td3(config: Td3Config, steps: u64) -> Td3 {
    let mut agent = Td3::new(config, deeprl_envs::make("Pendulum-v1").unwrap(), 5).unwrap();
    agent.learn(steps, &mut quiet(steps)).unwrap();
    agent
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

/// The actor's and each critic's parameters.
fn nets(agent: &Td3) -> Vec<FastMlp> {
    std::iter::once(agent.actor()).chain(agent.critics()).cloned().collect()
}

/// ‖a − b‖₂ over two parameter vectors.
fn distance(a: &[f32], b: &[f32]) -> f64 {
    a.iter().zip(b).map(|(&x, &y)| (f64::from(x) - f64::from(y)).powi(2)).sum::<f64>().sqrt()
}

#[test]
fn sac_two_threads_give_the_one_thread_run_bit_for_bit() {
    let _threads = crate::lock_threads();
    set_threads(1);
    let (one, alpha_one) = train_sac(600);
    set_threads(2);
    let (two, alpha_two) = train_sac(600);
    set_threads(1);
    assert_eq!(one, two);
    assert_eq!(alpha_one.to_bits(), alpha_two.to_bits());
    // The run learned something: the temperature moved from its start.
    assert!((alpha_one - 1.0).abs() > 1e-3, "alpha {alpha_one}");
}

#[test]
fn td3_two_thread_runs_repeat_bit_for_bit_and_train() {
    let _threads = crate::lock_threads();
    set_threads(2);
    let mut first = trained_td3(small_td3(), 600);
    let mut again = trained_td3(small_td3(), 600);
    let untrained = probe(&mut trained_td3(small_td3(), 0));
    set_threads(1);
    let (first, again) = (probe(&mut first), probe(&mut again));
    assert_eq!(first, again);
    // It trained: its actions moved away from the untrained actor's.
    assert_ne!(first, untrained);
}

#[test]
fn td3_split_gradient_steps_match_the_unsplit_ones_to_rounding() {
    let _threads = crate::lock_threads();
    // Six gradient steps past learning_starts (TD3: three actor updates; DDPG: six).
    for (what, config) in [("td3", small_td3()), ("ddpg", small_ddpg())] {
        set_threads(1);
        let start = nets(&trained_td3(config.clone(), 0));
        let one = nets(&trained_td3(config.clone(), 206));
        set_threads(2);
        let two = nets(&trained_td3(config, 206));
        set_threads(1);
        for (i, ((s, a), b)) in start.iter().zip(&one).zip(&two).enumerate() {
            let moved = distance(a.params(), s.params());
            let apart = distance(a.params(), b.params());
            assert!(moved > 1e-3, "{what} net {i} (0: actor) barely trained: moved {moved}");
            assert!(
                apart <= 1e-4 * moved,
                "{what} net {i} (0: actor): split run {apart} from the unsplit one, which moved {moved}"
            );
            // The split path ran: its sums over rows in two parts changed some last bits.
            assert_ne!(a.params(), b.params(), "{what} net {i} (0: actor): no split happened");
        }
    }
}
