//! DQN's unit tests: the loss pieces against hand values, targets, grouped sampling.

use super::*;
use deeprl_core::buffers::{NStepConfig, NStepReplayBuffer};

#[test]
fn huber_matches_hand_values_and_its_gradient_matches_finite_differences() {
    assert_eq!(huber(0.5, 1.0), 0.125);
    assert_eq!(huber(-3.0, 1.0), 2.5);
    assert_eq!(huber(3.0, 2.0), 4.0);
    assert_eq!(huber_grad(0.5, 1.0), 0.5);
    assert_eq!(huber_grad(-3.0, 1.0), -1.0);
    for x in [-4.0f32, -1.5, -0.3, 0.2, 0.9, 2.5] {
        let h = 1e-3;
        let numeric = (huber(x + h, 1.0) - huber(x - h, 1.0)) / (2.0 * h);
        assert!((numeric - huber_grad(x, 1.0)).abs() < 1e-3, "x = {x}: {numeric} vs {}", huber_grad(x, 1.0));
    }
}

#[test]
fn double_q_selects_with_one_network_and_evaluates_with_the_other() {
    // Two next states, three actions.
    let online = [1.0, 5.0, 2.0, /* */ 0.0, -1.0, 3.0];
    let target = [4.0, 0.5, 9.0, /* */ 7.0, 2.0, 1.0];
    let mut v = [0.0; 2];
    greedy_next_values(&online, &target, 3, &mut v);
    // argmax online = (1, 2) → target values (0.5, 1.0).
    assert_eq!(v, [0.5, 1.0]);
    greedy_next_values(&target, &target, 3, &mut v);
    assert_eq!(v, [9.0, 7.0]);
    // y = r + γ (1 − d) v with rewards (1, 2), second transition terminal.
    let batch =
        Batch { rewards: vec![1.0, 2.0], terminated: vec![0.0, 1.0], truncated: vec![0.0, 0.0], ..Batch::default() };
    let mut y = [0.0; 2];
    greedy_next_values(&online, &target, 3, &mut v);
    td_targets(&batch, 0.9, &v, &mut y);
    assert_eq!(y, [1.0 + 0.9 * 0.5, 2.0]);
}

#[test]
fn n_step_targets_use_the_stored_discount_and_truncation_bootstraps() {
    let gamma = 0.5f32;
    let mut buffer = NStepReplayBuffer::new(8, 1, 1, NStepConfig { n: 3, gamma, num_envs: 1 }).expect("n-step buffer");
    // Rewards 1, 2, 4, 8 then truncation: the first stored transition sums 1 + 0.5·2 + 0.25·4.
    for (t, r) in [1.0f32, 2.0, 4.0, 8.0].into_iter().enumerate() {
        let obs = [t as f32];
        let next = [t as f32 + 1.0];
        let tr =
            Transition { obs: &obs, action: &[0.0], reward: r, next_obs: &next, terminated: false, truncated: t == 3 };
        buffer.add(0, &tr).expect("add");
    }
    let first = buffer.storage().get(0).expect("slot 0");
    assert_eq!(first.obs, &[0.0]);
    assert_eq!(first.reward, 1.0 + 0.5 * 2.0 + 0.25 * 4.0);
    assert_eq!(first.next_obs, &[3.0]);
    let mut rng = deeprl_core::seeding::rng_from_seed(0);
    let mut batch = Batch::new();
    buffer.sample_into(16, &mut rng, &mut batch).expect("sample");
    let next_values = vec![10.0f32; 16];
    let mut y = vec![0.0f32; 16];
    td_targets(&batch, gamma, &next_values, &mut y);
    for (i, &yi) in y.iter().enumerate() {
        // Every stored window is cut by the truncation at the fourth step or has length 3;
        // either way the target bootstraps with γ^m · 10, m the window length.
        let m = (batch.discounts[i].ln() / gamma.ln()).round();
        assert!((1.0..=3.0).contains(&m), "window length {m}");
        assert_eq!(batch.terminated[i], 0.0);
        assert!((yi - (batch.rewards[i] + gamma.powf(m) * 10.0)).abs() < 1e-5);
    }
}

#[test]
fn loss_gradient_is_nonzero_only_at_taken_actions_and_weighted() {
    let q = [1.0, 2.0, /* */ 0.0, 5.0];
    let mut grad = [9.0; 4];
    let mut td = [0.0; 2];
    let loss = q_loss_and_gradient(&q, &[1, 0], &[1.5, 3.0], &[1.0, 0.5], QLoss::Huber, 1.0, &mut grad, &mut td);
    // δ = (0.5, −3): huber = (0.125, 2.5), weighted mean = (0.125 + 1.25) / 2.
    assert_eq!(td, [0.5, -3.0]);
    assert!((loss - 0.6875).abs() < 1e-9);
    assert_eq!(grad, [0.0, 0.25, -0.25, 0.0]);
}

/// A group of mini-batches drawn at once holds the same transitions, in the same order, as
/// one batch at a time from the same generator, and its TD targets (target network run in
/// chunks, n-step discounts) match the per-batch ones.
#[test]
fn grouped_sampling_matches_one_batch_at_a_time() {
    use crate::harness::ProgressMode;
    use crate::harness::callbacks::{TrainOptions, train};
    let sets = ["learning_starts=100000", "batch_size=8", "hidden_sizes=[16]", "n_steps=3"];
    let sets: Vec<String> = sets.iter().map(|s| s.to_string()).collect();
    let config: DqnConfig = crate::harness::config::load_config(None, None, &sets).expect("config");
    let collect = || {
        let env = deeprl_envs::make("CartPole-v1").expect("CartPole");
        let mut agent = Dqn::new(config.clone(), env, 11).expect("agent");
        let mut options = TrainOptions::new(300);
        options.progress = ProgressMode::Silent;
        options.stop_on_ctrl_c = false;
        options.save_final = false;
        train(&mut agent, &mut TrainContext::in_memory(options)).expect("collection");
        agent
    };
    let (mut grouped, mut single) = (collect(), collect());
    assert!(grouped.batched_targets());
    // 70 batches of 8 rows: two target chunks (512 and 48 rows).
    assert_eq!(grouped.q_target.as_ref().map(QNetwork::max_batch), Some(512));
    grouped.sample_group(70).expect("group");
    let g = &grouped.scratch;
    let mut batch = Batch::new();
    let mut next_values = vec![0.0f32; 8];
    let mut targets = vec![0.0f32; 8];
    for k in 0..70 {
        single.replay.sample_into(8, &mut single.rng, &mut batch).expect("sample");
        assert_eq!(&g.batch.obs[k * 32..(k + 1) * 32], &batch.obs[..], "batch {k}");
        assert_eq!(&g.batch.discounts[k * 8..(k + 1) * 8], &batch.discounts[..], "batch {k}");
        let target = single.q_target.as_mut().expect("target");
        let q = target.q_values(&batch.next_obs, 8).expect("target forward");
        greedy_next_values(q, q, 2, &mut next_values);
        td_targets(&batch, 0.99, &next_values, &mut targets);
        for (a, b) in g.targets[k * 8..(k + 1) * 8].iter().zip(&targets) {
            assert!((a - b).abs() <= 1e-5 * b.abs().max(1.0), "batch {k}: {a} vs {b}");
        }
    }
}
