//! Replay buffers: ring wrap-around, n-step targets on a hand trajectory, sum-tree
//! queries, and prioritized sampling (transitions and sequences) against its defining
//! probabilities.

use deeprl_core::CoreError;
use deeprl_core::buffers::{
    Batch, MinTree, NStepConfig, NStepReplayBuffer, PrioritizedConfig, PrioritizedReplayBuffer, ReplayBuffer,
    SequenceReplayBuffer, SumTree, Transition, TransitionBatch,
};
use deeprl_core::seeding::rng_from_seed;
use rand::RngExt;

/// A transition whose fields all encode `id`, so any slot can be traced back to it.
fn tagged(id: f32, obs: &mut [f32; 2], next: &mut [f32; 2], action: &mut [f32; 1]) {
    *obs = [id, id + 0.5];
    *next = [id + 1.0, id + 1.5];
    *action = [id * 10.0];
}

fn add_tagged(buffer: &mut ReplayBuffer, id: f32) -> usize {
    let (mut obs, mut next, mut action) = ([0.0; 2], [0.0; 2], [0.0; 1]);
    tagged(id, &mut obs, &mut next, &mut action);
    let t = Transition {
        obs: &obs,
        action: &action,
        reward: id,
        next_obs: &next,
        terminated: id == 3.0,
        truncated: id == 4.0,
    };
    buffer.add(&t).unwrap()
}

#[test]
fn ring_buffer_wraps_and_overwrites_the_oldest() {
    let mut buffer = ReplayBuffer::new(3, 2, 1).unwrap();
    assert!(buffer.is_empty());
    let slots: Vec<usize> = (0..5).map(|i| add_tagged(&mut buffer, i as f32)).collect();
    assert_eq!(slots, [0, 1, 2, 0, 1]);
    assert_eq!((buffer.len(), buffer.capacity(), buffer.next_slot()), (3, 3, 2));
    // Slots now hold transitions 3, 4, 2.
    for (slot, id) in [(0, 3.0), (1, 4.0), (2, 2.0)] {
        let t = buffer.get(slot).unwrap();
        assert_eq!(t.obs, [id, id + 0.5]);
        assert_eq!(t.next_obs, [id + 1.0, id + 1.5]);
        assert_eq!(t.action, [id * 10.0]);
        assert_eq!(t.reward, id);
        assert_eq!((t.terminated, t.truncated), (id == 3.0, id == 4.0));
    }
    assert!(buffer.get(3).is_none());
    assert_eq!(buffer.discount(0), None, "one-step storage has no discount column");
}

#[test]
fn batched_add_equals_row_by_row_add() {
    let mut rows = ReplayBuffer::new(4, 2, 1).unwrap();
    let mut batched = ReplayBuffer::new(4, 2, 1).unwrap();
    for step in 0..3 {
        let (mut obs, mut next, mut actions, mut rewards) = (vec![], vec![], vec![], vec![]);
        for env in 0..2 {
            let id = (step * 2 + env) as f32;
            let (mut o, mut n, mut a) = ([0.0; 2], [0.0; 2], [0.0; 1]);
            tagged(id, &mut o, &mut n, &mut a);
            obs.extend(o);
            next.extend(n);
            actions.extend(a);
            rewards.push(id);
            add_tagged(&mut rows, id);
        }
        let terminated: Vec<bool> = rewards.iter().map(|&r| r == 3.0).collect();
        let truncated: Vec<bool> = rewards.iter().map(|&r| r == 4.0).collect();
        let b = TransitionBatch {
            obs: &obs,
            actions: &actions,
            rewards: &rewards,
            next_obs: &next,
            terminated: &terminated,
            truncated: &truncated,
        };
        batched.add_batch(&b).unwrap();
    }
    assert_eq!((batched.len(), batched.next_slot()), (4, 2));
    for slot in 0..4 {
        assert_eq!(batched.get(slot), rows.get(slot), "slot {slot}");
    }
    // A wrong shape adds nothing.
    let bad = TransitionBatch {
        obs: &[0.0; 4],
        actions: &[0.0; 2],
        rewards: &[0.0; 2],
        next_obs: &[0.0; 3],
        terminated: &[false; 2],
        truncated: &[false; 2],
    };
    assert!(matches!(batched.add_batch(&bad), Err(CoreError::Shape(m)) if m.contains("next_obs")));
    assert_eq!(batched.next_slot(), 2);
}

#[test]
fn uniform_sample_copies_stored_rows_and_reuses_the_batch() {
    let mut buffer = ReplayBuffer::new(10, 2, 1).unwrap();
    let mut batch = Batch::new();
    let mut rng = rng_from_seed(1);
    assert!(matches!(buffer.sample_into(4, &mut rng, &mut batch), Err(CoreError::InvalidArgument(_))));
    for i in 0..7 {
        add_tagged(&mut buffer, i as f32);
    }
    buffer.sample_into(32, &mut rng, &mut batch).unwrap();
    let pointers = (batch.obs.as_ptr(), batch.next_obs.as_ptr(), batch.rewards.as_ptr(), batch.indices.as_ptr());
    buffer.sample_into(32, &mut rng, &mut batch).unwrap();
    assert_eq!(
        pointers,
        (batch.obs.as_ptr(), batch.next_obs.as_ptr(), batch.rewards.as_ptr(), batch.indices.as_ptr()),
        "a reused batch must not reallocate"
    );
    assert_eq!((batch.len(), batch.obs.len(), batch.actions.len()), (32, 64, 32));
    for (k, &index) in batch.indices.iter().enumerate() {
        assert!(index < 7);
        let id = index as f32;
        assert_eq!(&batch.obs[2 * k..2 * k + 2], &[id, id + 0.5]);
        assert_eq!(&batch.next_obs[2 * k..2 * k + 2], &[id + 1.0, id + 1.5]);
        assert_eq!(batch.actions[k], id * 10.0);
        assert_eq!(batch.rewards[k], id);
        assert_eq!(batch.terminated[k], if id == 3.0 { 1.0 } else { 0.0 });
        assert_eq!(batch.truncated[k], if id == 4.0 { 1.0 } else { 0.0 });
    }
    assert!(batch.weights.iter().all(|&w| w == 1.0));
    assert!(batch.discounts.is_empty());
    // Same seed, same batch.
    let a = buffer.sample(16, &mut rng_from_seed(9)).unwrap();
    let b = buffer.sample(16, &mut rng_from_seed(9)).unwrap();
    assert_eq!(a, b);
    // 7 slots each drawn at least once out of 64.
    let mut seen = [false; 7];
    buffer.sample(64, &mut rng).unwrap().indices.iter().for_each(|&i| seen[i] = true);
    assert!(seen.iter().all(|&s| s));
}

#[test]
fn invalid_transitions_and_indices_are_rejected() {
    let mut buffer = ReplayBuffer::new(4, 3, 2).unwrap();
    let t = Transition {
        obs: &[0.0; 3],
        action: &[0.0; 1],
        reward: 0.0,
        next_obs: &[0.0; 3],
        terminated: false,
        truncated: false,
    };
    assert!(matches!(buffer.add(&t), Err(CoreError::Shape(m)) if m.contains("action")));
    assert!(buffer.is_empty());
    assert!(matches!(buffer.gather_into(&[0], &mut Batch::new()), Err(CoreError::Shape(_))));
    assert!(matches!(ReplayBuffer::new(0, 3, 2), Err(CoreError::InvalidArgument(_))));
}

#[test]
fn million_transition_buffer_is_within_ten_percent_of_raw_bytes() {
    let (capacity, obs_dim, action_dim) = (1_000_000, 17, 6);
    let buffer = ReplayBuffer::new(capacity, obs_dim, action_dim).unwrap();
    let raw = ReplayBuffer::raw_bytes(capacity, obs_dim, action_dim);
    // (2·17 + 6 + 1) f32 + 2 flag bytes = 166 bytes per transition.
    assert_eq!(raw, 166_000_000);
    assert!(buffer.memory_bytes() as f64 <= 1.1 * raw as f64, "{} bytes for {raw} raw", buffer.memory_bytes());
}

fn step<'a>(obs: &'a [f32], next: &'a [f32], reward: f32, terminated: bool, truncated: bool) -> Transition<'a> {
    Transition { obs, action: &obs[..1], reward, next_obs: next, terminated, truncated }
}

#[test]
fn n_step_transitions_on_a_hand_trajectory_with_episode_ends() {
    // n = 3, γ = 0.5. Episode A: obs 0..3, rewards 1, 2, 3, 4, terminated after obs 3
    // (terminal obs 100). Episode B: obs 10, 11, rewards 5, 6, truncated after obs 11
    // (final obs 99).
    let config = NStepConfig { n: 3, gamma: 0.5, num_envs: 1 };
    let mut buffer = NStepReplayBuffer::new(16, 1, 1, config).unwrap();
    let trajectory = [
        (0.0, 1.0, 1.0, false, false),
        (1.0, 2.0, 2.0, false, false),
        (2.0, 3.0, 3.0, false, false),
        (3.0, 100.0, 4.0, true, false),
        (10.0, 11.0, 5.0, false, false),
        (11.0, 99.0, 6.0, false, true),
    ];
    let mut stored_after = vec![];
    for &(obs, next, reward, terminated, truncated) in &trajectory {
        buffer.add(0, &step(&[obs], &[next], reward, terminated, truncated)).unwrap();
        stored_after.push(buffer.len());
    }
    // The first transition completes at the third step; the episode ends flush the rest.
    assert_eq!(stored_after, [0, 0, 1, 4, 4, 6]);
    assert_eq!(buffer.pending(0), 0);
    // (obs, reward, next_obs, discount, terminated, truncated), derived:
    // obs 0: 1 + 0.5·2 + 0.25·3 = 2.75, next obs 3, γ³ = 0.125.
    // obs 1: 2 + 0.5·3 + 0.25·4 = 4.5, terminal 100, γ³.   obs 2: 3 + 0.5·4 = 5, γ².   obs 3: 4, γ.
    // obs 10: 5 + 0.5·6 = 8, final 99, γ², truncated.       obs 11: 6, γ, truncated.
    let expected = [
        (0.0, 2.75, 3.0, 0.125, false, false),
        (1.0, 4.5, 100.0, 0.125, true, false),
        (2.0, 5.0, 100.0, 0.25, true, false),
        (3.0, 4.0, 100.0, 0.5, true, false),
        (10.0, 8.0, 99.0, 0.25, false, true),
        (11.0, 6.0, 99.0, 0.5, false, true),
    ];
    for (slot, &(obs, reward, next, discount, terminated, truncated)) in expected.iter().enumerate() {
        let t = buffer.storage().get(slot).unwrap();
        assert_eq!(
            (t.obs[0], t.next_obs[0], t.terminated, t.truncated),
            (obs, next, terminated, truncated),
            "slot {slot}"
        );
        assert!((t.reward - reward).abs() < 1e-6, "slot {slot}: reward {} vs {reward}", t.reward);
        assert_eq!(buffer.storage().discount(slot), Some(discount), "slot {slot}");
    }
    let batch = buffer.sample(8, &mut rng_from_seed(3)).unwrap();
    for (k, &index) in batch.indices.iter().enumerate() {
        assert_eq!(batch.discounts[k], expected[index].3);
    }
}

#[test]
fn n_step_accumulates_each_environment_separately() {
    // n = 2, γ = 0.5, two envs stepping together.
    // env 0: rewards 1, 1 (obs 0, 1): after two steps, obs 0 → 1 + 0.5·1 = 1.5 with γ² = 0.25.
    // env 1: rewards 10, 10, terminated at its second step (obs 20, 21):
    //        obs 20 → 10 + 5 = 15 with γ², obs 21 → 10 with γ, both terminated.
    let config = NStepConfig { n: 2, gamma: 0.5, num_envs: 2 };
    let mut buffer = NStepReplayBuffer::new(8, 1, 1, config).unwrap();
    for (t, obs) in [[0.0, 20.0], [1.0, 21.0]].iter().enumerate() {
        let next = [obs[0] + 1.0, obs[1] + 1.0];
        let b = TransitionBatch {
            obs,
            actions: obs,
            rewards: &[1.0, 10.0],
            next_obs: &next,
            terminated: &[false, t == 1],
            truncated: &[false, false],
        };
        buffer.add_batch(&b).unwrap();
    }
    assert_eq!((buffer.len(), buffer.pending(0), buffer.pending(1)), (3, 1, 0));
    let s = buffer.storage();
    let rows: Vec<(f32, f32, f32, bool, f32)> = (0..3)
        .map(|i| {
            let t = s.get(i).unwrap();
            (t.obs[0], t.reward, t.next_obs[0], t.terminated, s.discount(i).unwrap())
        })
        .collect();
    assert_eq!(rows, [(0.0, 1.5, 2.0, false, 0.25), (20.0, 15.0, 22.0, true, 0.25), (21.0, 10.0, 22.0, true, 0.5)]);
    let wrong_rows = TransitionBatch {
        obs: &[0.0],
        actions: &[0.0],
        rewards: &[0.0],
        next_obs: &[0.0],
        terminated: &[false],
        truncated: &[false],
    };
    assert!(matches!(buffer.add_batch(&wrong_rows), Err(CoreError::Shape(_))));
    assert!(matches!(buffer.add(2, &step(&[0.0], &[0.0], 0.0, false, false)), Err(CoreError::Shape(_))));
}

#[test]
fn sum_tree_prefix_sums_and_search() {
    let mut tree = SumTree::new(5).unwrap();
    for (i, v) in [1.0, 2.0, 3.0, 4.0, 5.0].into_iter().enumerate() {
        tree.set(i, v).unwrap();
    }
    let prefix: Vec<f64> = (0..=5).map(|k| tree.prefix_sum(k)).collect();
    assert_eq!(prefix, [0.0, 1.0, 3.0, 6.0, 10.0, 15.0]);
    assert_eq!(tree.total(), 15.0);
    let found: Vec<usize> =
        [0.0, 0.99, 1.0, 2.99, 3.0, 9.99, 10.0, 14.99, 15.0, 1e9].map(|m| tree.find_prefix(m)).into();
    assert_eq!(found, [0, 0, 1, 1, 2, 3, 4, 4, 4, 4]);
    // Zero-valued entries are never found: values [1, 2, 0, 4, 0].
    tree.set(2, 0.0).unwrap();
    tree.set(4, 0.0).unwrap();
    assert_eq!(tree.prefix_sum(5), 7.0);
    assert_eq!([3.0, 6.99, 7.0, 1e9].map(|m| tree.find_prefix(m)), [3, 3, 3, 3]);
    assert!(matches!(tree.set(5, 1.0), Err(CoreError::Shape(_))));
    assert!(matches!(tree.set(0, -1.0), Err(CoreError::InvalidArgument(_))));
    assert!(matches!(tree.set(0, f64::NAN), Err(CoreError::InvalidArgument(_))));

    // Against brute force on random values, with a non-power-of-two capacity.
    let mut rng = rng_from_seed(5);
    let mut tree = SumTree::new(37).unwrap();
    let mut mins = MinTree::new(37).unwrap();
    assert_eq!(mins.min(), f64::INFINITY);
    let values: Vec<f64> = (0..37).map(|_| rng.random_range(0.0..10.0)).collect();
    for (i, &v) in values.iter().enumerate() {
        tree.set(i, v).unwrap();
        mins.set(i, v).unwrap();
    }
    for k in 0..=37 {
        let naive: f64 = values[..k].iter().sum();
        assert!((tree.prefix_sum(k) - naive).abs() < 1e-9, "prefix {k}");
    }
    for (i, value) in values.iter().enumerate() {
        let mid = tree.prefix_sum(i) + 0.5 * value;
        assert_eq!(tree.find_prefix(mid), i);
    }
    assert_eq!(mins.min(), values.iter().copied().fold(f64::INFINITY, f64::min));
    mins.set(3, 0.001).unwrap();
    assert_eq!(mins.min(), 0.001);
}

const TD_ERRORS: [f32; 8] = [0.1, 0.5, 1.0, 2.0, 3.0, 0.2, 4.0, 0.05];

fn filled_prioritized(alpha: f64, epsilon: f64) -> PrioritizedReplayBuffer {
    let config = PrioritizedConfig { alpha, beta: 0.4, epsilon };
    let mut buffer = PrioritizedReplayBuffer::new(8, 1, 1, config).unwrap();
    for i in 0..8 {
        let obs = [i as f32];
        buffer.add(0, &step(&obs, &obs, 0.0, false, false)).unwrap();
    }
    buffer.update_priorities(&[0, 1, 2, 3, 4, 5, 6, 7], &TD_ERRORS).unwrap();
    buffer
}

fn probabilities(alpha: f64, epsilon: f64) -> Vec<f64> {
    let masses: Vec<f64> = TD_ERRORS.iter().map(|&d| (f64::from(d).abs() + epsilon).powf(alpha)).collect();
    let total: f64 = masses.iter().sum();
    masses.iter().map(|m| m / total).collect()
}

#[test]
fn prioritized_sampling_frequencies_pass_a_chi_square_test() {
    let (alpha, epsilon) = (0.6, 0.01);
    let buffer = filled_prioritized(alpha, epsilon);
    let expected = probabilities(alpha, epsilon);
    let mut counts = [0usize; 8];
    let mut rng = rng_from_seed(2024);
    let mut batch = Batch::new();
    let (batches, batch_size) = (200, 100);
    for _ in 0..batches {
        buffer.sample_into(batch_size, &mut rng, &mut batch).unwrap();
        batch.indices.iter().for_each(|&i| counts[i] += 1);
    }
    let draws = (batches * batch_size) as f64;
    let chi_square: f64 =
        counts.iter().zip(&expected).map(|(&o, &p)| (o as f64 - draws * p).powi(2) / (draws * p)).sum();
    // 99.9% critical value of χ² with 7 degrees of freedom.
    assert!(chi_square < 24.322, "χ² = {chi_square}, counts {counts:?}");
    // The same counts are far from uniform (guards against a test that cannot fail).
    let uniform: f64 = counts.iter().map(|&o| (o as f64 - draws / 8.0).powi(2) / (draws / 8.0)).sum();
    assert!(uniform > 1000.0, "uniform χ² = {uniform}");
}

#[test]
fn importance_weights_are_normalised_by_the_largest() {
    let (alpha, epsilon, beta) = (0.6, 0.01, 0.7);
    let mut buffer = filled_prioritized(alpha, epsilon);
    buffer.set_beta(beta).unwrap();
    assert!(matches!(buffer.set_beta(1.5), Err(CoreError::InvalidArgument(_))));
    let p = probabilities(alpha, epsilon);
    let n = 8.0;
    let w = |i: usize| (n * p[i]).powf(-beta);
    let max_weight = (0..8).map(w).fold(0.0, f64::max);
    let batch = buffer.sample(256, &mut rng_from_seed(11)).unwrap();
    for (k, &i) in batch.indices.iter().enumerate() {
        let expected = w(i) / max_weight;
        assert!((f64::from(batch.weights[k]) - expected).abs() < 1e-5, "row {k} slot {i}");
        assert_eq!(batch.obs[k], i as f32);
    }
    // Slot 7 has the smallest TD error, hence weight 1; it is drawn in 256 rows.
    let row = batch.indices.iter().position(|&i| i == 7).unwrap();
    assert!((batch.weights[row] - 1.0).abs() < 1e-6);
}

#[test]
fn new_transitions_get_the_max_priority_and_updates_are_validated() {
    let (alpha, epsilon) = (0.6, 0.01);
    let mut buffer = filled_prioritized(alpha, epsilon);
    assert!((buffer.max_priority() - 4.01).abs() < 1e-6);
    // The buffer is full, so the next transition replaces slot 0.
    buffer.add(0, &step(&[42.0], &[43.0], 1.0, false, false)).unwrap();
    assert_eq!(buffer.storage().get(0).unwrap().obs, [42.0]);
    assert!((buffer.priority(0).unwrap() - 4.01f64.powf(alpha)).abs() < 1e-9);
    let total: f64 = (0..8).map(|i| buffer.priority(i).unwrap()).sum();
    assert!((buffer.total_priority() - total).abs() < 1e-9);

    let before = buffer.priority(1);
    assert!(matches!(buffer.update_priorities(&[1, 2], &[1.0]), Err(CoreError::Shape(_))));
    assert!(
        matches!(buffer.update_priorities(&[1, 8], &[1.0, 1.0]), Err(CoreError::Shape(m)) if m.contains("index 8"))
    );
    assert!(matches!(buffer.update_priorities(&[1], &[f32::NAN]), Err(CoreError::InvalidArgument(_))));
    assert_eq!(buffer.priority(1), before, "a rejected update changes nothing");
    // |δ| + ε, raised to α.
    buffer.update_priorities(&[1], &[-2.0]).unwrap();
    assert!((buffer.priority(1).unwrap() - 2.01f64.powf(alpha)).abs() < 1e-9);
    assert!(matches!(
        PrioritizedReplayBuffer::new(8, 1, 1, PrioritizedConfig { epsilon: 0.0, ..Default::default() }),
        Err(CoreError::InvalidArgument(_))
    ));
}

#[test]
fn prioritized_n_step_buffer_fills_discounts() {
    let n_step = NStepConfig { n: 2, gamma: 0.9, num_envs: 1 };
    let mut buffer = PrioritizedReplayBuffer::with_n_step(8, 1, 1, PrioritizedConfig::default(), n_step).unwrap();
    buffer.add(0, &step(&[0.0], &[1.0], 1.0, false, false)).unwrap();
    assert!(buffer.is_empty());
    buffer.add(0, &step(&[1.0], &[2.0], 1.0, false, false)).unwrap();
    buffer.add(0, &step(&[2.0], &[3.0], 1.0, true, false)).unwrap();
    // obs 0: 1 + 0.9 = 1.9 (γ² = 0.81); obs 1: 1.9 terminated (γ²); obs 2: 1 terminated (γ).
    assert_eq!(buffer.len(), 3);
    let batch = buffer.sample(30, &mut rng_from_seed(4)).unwrap();
    for (k, &i) in batch.indices.iter().enumerate() {
        let (reward, discount, terminated) = [(1.9, 0.81, 0.0), (1.9, 0.81, 1.0), (1.0, 0.9, 1.0)][i];
        assert!((batch.rewards[k] - reward).abs() < 1e-6);
        assert!((batch.discounts[k] - discount).abs() < 1e-6);
        assert_eq!(batch.terminated[k], terminated);
        // All priorities equal (the initial max), so every weight is 1.
        assert!((batch.weights[k] - 1.0).abs() < 1e-6);
    }
}

fn batch_bits(b: &Batch) -> Vec<u32> {
    [&b.obs, &b.actions, &b.rewards, &b.next_obs, &b.terminated, &b.truncated, &b.discounts, &b.weights]
        .iter()
        .flat_map(|v| v.iter().map(|x| x.to_bits()))
        .chain(b.indices.iter().map(|&i| i as u32))
        .collect()
}

/// A prioritized n-step buffer part-way through its ring, with steps pending, continues bit
/// for bit from a snapshot: same samples, same priorities after updates, same emitted
/// transitions when the pending steps complete.
#[test]
fn buffers_continue_bit_for_bit_from_a_snapshot() {
    use deeprl_core::snapshot::{SnapshotReader, SnapshotWriter};
    let config = PrioritizedConfig { alpha: 0.6, beta: 0.4, epsilon: 1e-3 };
    let n_step = NStepConfig { n: 3, gamma: 0.9, num_envs: 2 };
    let make = || PrioritizedReplayBuffer::with_n_step(16, 2, 1, config, n_step).unwrap();
    let mut rng = rng_from_seed(9);
    let feed = |buffer: &mut PrioritizedReplayBuffer, rng: &mut rand_chacha::ChaCha8Rng, steps: usize| {
        for t in 0..steps {
            let obs = [rng.random::<f32>(), t as f32];
            let next = [rng.random::<f32>(), t as f32 + 1.0];
            let end = rng.random::<f64>() < 0.1;
            buffer.add(t % 2, &step(&obs, &next, rng.random(), end, false)).unwrap();
        }
    };
    let mut buffer = make();
    feed(&mut buffer, &mut rng, 41);
    let b = buffer.sample(6, &mut rng).unwrap();
    buffer.update_priorities(&b.indices, &[0.3, 2.0, 0.01, 5.0, 1.0, 0.7]).unwrap();
    buffer.set_beta(0.55).unwrap();
    let mut w = SnapshotWriter::new();
    buffer.save_snapshot(&mut w);
    let bytes = w.into_bytes();
    let mut restored = make();
    let mut r = SnapshotReader::new(&bytes);
    restored.load_snapshot(&mut r).unwrap();
    r.finish().unwrap();
    for buffer in [&mut buffer, &mut restored] {
        let mut rng = rng_from_seed(10);
        feed(buffer, &mut rng, 7);
        let b = buffer.sample(8, &mut rng).unwrap();
        buffer.update_priorities(&b.indices, &[1.0; 8]).unwrap();
    }
    let mut rng_a = rng_from_seed(11);
    let mut rng_b = rng_from_seed(11);
    assert_eq!(
        batch_bits(&buffer.sample(32, &mut rng_a).unwrap()),
        batch_bits(&restored.sample(32, &mut rng_b).unwrap())
    );
    // A snapshot of another shape is refused.
    let mut other = PrioritizedReplayBuffer::with_n_step(32, 2, 1, config, n_step).unwrap();
    let err = other.load_snapshot(&mut SnapshotReader::new(&bytes)).unwrap_err().to_string();
    assert!(err.contains("capacity"), "{err}");
}

#[test]
fn transitions_with_their_own_priority_and_discount_are_sampled_by_that_priority() {
    let (alpha, epsilon) = (0.6, 0.01);
    let config = PrioritizedConfig { alpha, beta: 0.4, epsilon };
    let mut buffer = PrioritizedReplayBuffer::with_discounts(8, 1, 1, config).unwrap();
    for (i, &td) in TD_ERRORS.iter().enumerate() {
        let obs = [i as f32];
        let discount = 0.9f32.powi(i as i32 % 3 + 1);
        assert_eq!(buffer.add_with_priority(&step(&obs, &obs, 0.0, i == 3, false), discount, -td).unwrap(), i);
    }
    // Each slot's mass is (|δ| + ε)^α exactly as if update_priorities had set it.
    let expected = probabilities(alpha, epsilon);
    let total = buffer.total_priority();
    for (i, p) in expected.iter().enumerate() {
        assert!((buffer.priority(i).unwrap() / total - p).abs() < 1e-9, "slot {i}");
    }
    assert!((buffer.max_priority() - 4.01).abs() < 1e-6);
    let batch = buffer.sample(64, &mut rng_from_seed(5)).unwrap();
    for (k, &i) in batch.indices.iter().enumerate() {
        assert_eq!(batch.obs[k], i as f32);
        assert_eq!(batch.discounts[k], 0.9f32.powi(i as i32 % 3 + 1), "row {k} keeps its own discount");
        assert_eq!(batch.terminated[k], if i == 3 { 1.0 } else { 0.0 });
    }
    // Bad input stores nothing.
    let len = buffer.len();
    assert!(buffer.add_with_priority(&step(&[1.0], &[1.0], 0.0, false, false), 1.5, 0.1).is_err());
    assert!(buffer.add_with_priority(&step(&[1.0], &[1.0], 0.0, false, false), 0.5, f32::NAN).is_err());
    assert!(buffer.add_with_priority(&step(&[1.0, 2.0], &[1.0], 0.0, false, false), 0.5, 0.1).is_err());
    assert_eq!(buffer.len(), len);
    assert_eq!(buffer.storage().get(0).unwrap().obs, [0.0], "slot 0 not overwritten");
    // A buffer without stored discounts refuses.
    let mut plain = PrioritizedReplayBuffer::new(4, 1, 1, config).unwrap();
    assert!(plain.add_with_priority(&step(&[1.0], &[1.0], 0.0, false, false), 0.5, 0.1).is_err());
}

#[test]
fn sequence_replay_samples_by_priority_and_overwrites_the_oldest() {
    let (alpha, epsilon, beta) = (0.6, 0.01, 0.5);
    let config = PrioritizedConfig { alpha, beta, epsilon };
    let mut replay = SequenceReplayBuffer::new(8, 3, config).unwrap();
    for (i, &td) in TD_ERRORS.iter().enumerate() {
        let v = i as f32;
        assert_eq!(replay.add(&[v, v + 0.5, -v], td).unwrap(), i);
    }
    assert_eq!(replay.len(), 8);
    assert_eq!(replay.record(3).unwrap(), [3.0, 3.5, -3.0]);
    let expected = probabilities(alpha, epsilon);
    let (mut indices, mut weights) = (Vec::new(), Vec::new());
    let mut counts = [0usize; 8];
    let mut rng = rng_from_seed(7);
    let (batches, batch_size) = (200, 100);
    let max_weight = (0..8).map(|i| (8.0 * expected[i]).powf(-beta)).fold(0.0, f64::max);
    for _ in 0..batches {
        replay.sample_into(batch_size, &mut rng, &mut indices, &mut weights).unwrap();
        assert_eq!((indices.len(), weights.len()), (batch_size, batch_size));
        for (&i, &w) in indices.iter().zip(&weights) {
            counts[i] += 1;
            assert!((f64::from(w) - (8.0 * expected[i]).powf(-beta) / max_weight).abs() < 1e-5);
        }
    }
    let draws = (batches * batch_size) as f64;
    let chi_square: f64 =
        counts.iter().zip(&expected).map(|(&o, &p)| (o as f64 - draws * p).powi(2) / (draws * p)).sum();
    assert!(chi_square < 24.322, "χ² = {chi_square}, counts {counts:?}");

    // Full: the next record replaces slot 0, with its own priority.
    assert_eq!(replay.add(&[9.0, 9.5, -9.0], 0.0).unwrap(), 0);
    assert_eq!(replay.record(0).unwrap(), [9.0, 9.5, -9.0]);
    assert!((replay.priority(0).unwrap() - epsilon.powf(alpha)).abs() < 1e-12);
    replay.update_priorities(&[0], &[3.0]).unwrap();
    assert!((replay.priority(0).unwrap() - 3.01f64.powf(alpha)).abs() < 1e-9);

    // Bad input changes nothing.
    assert!(matches!(replay.add(&[1.0, 2.0], 1.0), Err(CoreError::Shape(_))));
    assert!(matches!(replay.add(&[1.0, f32::NAN, 0.0], 1.0), Err(CoreError::InvalidArgument(_))));
    assert!(matches!(replay.add(&[1.0, 2.0, 0.0], f32::INFINITY), Err(CoreError::InvalidArgument(_))));
    assert!(replay.update_priorities(&[8], &[1.0]).is_err());
    assert!(replay.update_priorities(&[1], &[f32::NAN]).is_err());
    assert_eq!(replay.record(1).unwrap(), [1.0, 1.5, -1.0]);
    assert!(SequenceReplayBuffer::new(0, 3, config).is_err());
    assert!(SequenceReplayBuffer::new(4, 3, PrioritizedConfig { alpha: 2.0, ..config }).is_err());
}
