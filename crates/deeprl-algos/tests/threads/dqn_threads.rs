//! DQN's Q-network with `--threads 2`: each mini-batch is split between the two cores. The
//! thread count is process-wide, so these tests take turns with the binary's other thread tests.

use crate::common;

use common::quiet;
use deeprl_algos::harness::Agent;
use deeprl_algos::harness::config::{load_config, zoo_preset};
use deeprl_algos::harness::evaluate::evaluate_agent;
use deeprl_algos::registry::eval_seed;
use deeprl_algos::value::qnet::EncoderKind;
use deeprl_algos::value::{Dqn, DqnConfig, QNetSpec, QNetwork};
use deeprl_core::seeding::rng_from_seed;
use deeprl_nn::{Activation, AdamConfig};

fn net_spec(dueling: bool) -> QNetSpec {
    QNetSpec {
        obs_shape: vec![3],
        n_actions: 2,
        hidden: vec![8, 8],
        activation: Activation::Relu,
        dueling,
        encoder: EncoderKind::Auto,
    }
}

/// With two threads a batch is split between the cores: Q-values match one thread's to
/// rounding (rows are independent), and a few training steps (gradients summed from two halves, clipped,
/// stepped) track one thread's to float rounding, with and without the dueling head.
#[test]
fn a_batch_split_between_two_threads_trains_like_one_thread() {
    let _one_at_a_time = crate::lock_threads();
    let batch = 40;
    let obs: Vec<f32> = (0..batch * 3).map(|i| ((i * 7 % 23) as f32 - 11.0) * 0.1).collect();
    let grad_q: Vec<f32> = (0..batch * 2).map(|i| ((i * 5 % 13) as f32 - 6.0) * 0.05).collect();
    for dueling in [false, true] {
        let mut runs = Vec::new();
        for threads in [1, 2] {
            // SAFETY: this binary's tests run one at a time (see `THREADS`).
            unsafe { deeprl_nn::set_num_threads(threads) }.unwrap();
            let mut net = QNetwork::new(&net_spec(dueling), batch, &mut rng_from_seed(9)).unwrap();
            net.enable_training(AdamConfig { lr: 1e-2, ..AdamConfig::default() }).unwrap();
            let q0 = net.q_values(&obs, batch).unwrap().to_vec();
            let mut norms = Vec::new();
            for _ in 0..3 {
                net.forward_train(&obs, batch).unwrap();
                // A max norm below the gradient's, so the clip acts.
                norms.push(net.train_step(&grad_q, Some(0.05)).unwrap());
            }
            let q3 = net.q_values(&obs, batch).unwrap().to_vec();
            runs.push((q0, norms, q3));
        }
        // SAFETY: as above.
        unsafe { deeprl_nn::set_num_threads(1) }.unwrap();
        let ((q0_one, norms_one, q3_one), (q0_two, norms_two, q3_two)) = (&runs[0], &runs[1]);
        // Rows are independent, but a product's kernel (and so its rounding) depends on its
        // row count.
        for (a, b) in q0_one.iter().zip(q0_two) {
            assert!((a - b).abs() <= 1e-6 * a.abs().max(1.0), "dueling {dueling}: {a} vs {b}");
        }
        assert!(norms_one[0] > 0.05, "the clip must act: norm {}", norms_one[0]);
        for (a, b) in norms_one.iter().zip(norms_two) {
            assert!((a - b).abs() <= 1e-5 * a, "dueling {dueling}: norms {norms_one:?} vs {norms_two:?}");
        }
        let moved = q3_one.iter().zip(q0_one).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
        assert!(moved > 1e-3, "the steps moved Q by {moved}");
        for (a, b) in q3_one.iter().zip(q3_two) {
            assert!((a - b).abs() <= 1e-4 * moved, "dueling {dueling}: {a} vs {b}");
        }
    }
}

/// Q-values of a trained agent on fixed CartPole states, as bits.
fn probe(agent: &mut Dqn) -> Vec<u32> {
    let states = [0.0f32, 0.0, 0.0, 0.0, 0.1, -0.5, 0.05, 0.3, -1.0, 1.0, -0.1, -0.8];
    agent.q_network().q_values(&states, 3).unwrap().iter().map(|v| v.to_bits()).collect()
}

/// The zoo preset (the `deeprl bench value` row) with two threads: a run is reproduced bit for
/// bit, and it learns CartPole like the one-thread run (which tests/dqn.rs checks).
#[test]
fn two_thread_runs_reproduce_and_solve_cartpole() {
    let _one_at_a_time = crate::lock_threads();
    let preset = zoo_preset("dqn", "CartPole-v1").unwrap().unwrap();
    let config: DqnConfig = load_config(Some(&preset), None, &[]).unwrap();
    let run = |steps: u64| {
        let mut agent = Dqn::new(config.clone(), deeprl_envs::make("CartPole-v1").unwrap(), 0).unwrap();
        agent.learn(steps, &mut quiet(steps)).unwrap();
        agent
    };
    // SAFETY: this binary's tests take turns (THREADS).
    unsafe { deeprl_nn::set_num_threads(2) }.unwrap();
    let (mut short_a, mut short_b) = (run(3_000), run(3_000));
    assert_eq!(probe(&mut short_a), probe(&mut short_b), "two 2-thread runs differ");
    let mut agent = run(50_000);
    let mut env = deeprl_envs::make("CartPole-v1").unwrap();
    let report = evaluate_agent(env.as_mut(), &mut agent, 20, eval_seed(0)).unwrap();
    // SAFETY: as above.
    unsafe { deeprl_nn::set_num_threads(1) }.unwrap();
    assert!(report.mean >= 475.0, "2-thread DQN: evaluation return {}", report.mean);
}
