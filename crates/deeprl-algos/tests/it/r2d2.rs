//! R2D2 in-process: value rescaling, the sequence targets and priorities against hand-computed
//! values, the sequences message's refusals, and the memory task: on CartPoleNoVel-v1 (no
//! velocities) R2D2 learns where a feed-forward DQN cannot, reproducibly. (Across processes
//! over Redis: `deeprl-cli/tests/it/distributed.rs`.)

use std::sync::Arc;

use crate::common;

use common::{one_thread, quiet_options as quiet};
use deeprl_algos::common::EnvFn;
use deeprl_algos::distributed::message::{Params, UnrollEpisode};
use deeprl_algos::distributed::sequences::{Sequences, TargetSettings, sequence_priority, sequence_targets};
use deeprl_algos::distributed::{R2d2, R2d2Config};
use deeprl_algos::harness::Result;
use deeprl_algos::harness::callbacks::{TrainContext, train};
use deeprl_algos::harness::config::{load_config, zoo_preset};
use deeprl_algos::harness::evaluate::evaluate_agent;
use deeprl_algos::nets::q_loss::{value_rescale, value_rescale_inv};
use deeprl_algos::value::{Dqn, DqnConfig};

fn no_velocity() -> EnvFn {
    Arc::new(|| deeprl_envs::make("CartPoleNoVel-v1"))
}

#[test]
fn value_rescaling_matches_hand_values_and_inverts() {
    // h(3) = √4 − 1 + 0.003, h(−8) = −(√9 − 1) − 0.008, h(0) = 0.
    assert!((value_rescale(3.0, 1e-3) - 1.003).abs() < 1e-6);
    assert!((value_rescale(-8.0, 1e-3) + 2.008).abs() < 1e-6);
    assert_eq!(value_rescale(0.0, 1e-3), 0.0);
    // Without the linear term: h⁻¹(x) = (|x| + 1)² − 1.
    assert!((value_rescale_inv(2.0, 0.0) - 8.0).abs() < 1e-6);
    for x in [-500.0f32, -3.5, -0.01, 0.0, 0.2, 7.0, 99.0, 1000.0] {
        let back = value_rescale_inv(value_rescale(x, 1e-3), 1e-3);
        assert!((back - x).abs() <= 1e-4 * x.abs().max(1.0), "h⁻¹(h({x})) = {back}");
    }
}

#[test]
fn sequence_targets_stop_at_terminals_and_skip_truncations() {
    let settings = TargetSettings { burn_in: 1, n_steps: 2, gamma: 0.5, rescale: None };
    let rewards = [1.0, 2.0, 4.0, 8.0];
    let bootstrap = |p: usize| 10.0 * p as f32;
    let (mut y, mut valid) = ([0.0f32; 3], [false; 3]);
    let none = [false; 4];
    sequence_targets(&rewards, &none, &none, settings, bootstrap, &mut y, &mut valid);
    // j = 1: 2 + ½·4 + ¼·B(3); j = 2: 4 + ½·8 + ¼·B(4); j = 3 meets the end: 8 + ½·B(4).
    assert_eq!(y, [2.0 + 2.0 + 7.5, 4.0 + 4.0 + 10.0, 8.0 + 20.0]);
    assert_eq!(valid, [true; 3]);
    let terminal = [false, false, true, false];
    sequence_targets(&rewards, &terminal, &none, settings, bootstrap, &mut y, &mut valid);
    assert_eq!(y, [2.0 + 2.0, 4.0, 8.0 + 20.0]);
    let truncated = [false, true, false, false];
    sequence_targets(&rewards, &none, &truncated, settings, bootstrap, &mut y, &mut valid);
    assert_eq!(valid, [false, true, true]);
    assert_eq!(y[1..], [18.0, 28.0]);
    // With rescaling the bootstrap is unscaled, the target scaled: h(8 + ½·h⁻¹(40)).
    let rescaled = TargetSettings { rescale: Some(1e-3), ..settings };
    sequence_targets(&rewards, &none, &none, rescaled, bootstrap, &mut y, &mut valid);
    let want = value_rescale(8.0 + 0.5 * value_rescale_inv(40.0, 1e-3), 1e-3);
    assert!((y[2] - want).abs() < 1e-6, "{} vs {want}", y[2]);
    // η·max + (1 − η)·mean over the valid steps only.
    assert!((sequence_priority(&[1.0, -3.0, 9.0], &[true, true, false], 0.9) - 2.9).abs() < 1e-6);
    assert_eq!(sequence_priority(&[1.0], &[false], 0.9), 0.0);
}

fn two_sequences() -> Sequences {
    Sequences {
        actor: 1,
        sequence: 3,
        params_version: 2,
        frames: 8,
        num_envs: 2,
        obs_dim: 1,
        hidden_dim: 2,
        length: 2,
        epsilon: 0.4,
        obs: vec![0.0, 1.0, 2.0, 5.0, 6.0, 7.0],
        states: vec![0.1, 0.2, 0.3, 0.4],
        actions: vec![0, 1, 1, 0],
        rewards: vec![1.0; 4],
        terminated: vec![false, true, false, false],
        truncated: vec![false; 4],
        priorities: vec![0.5, 1.5],
        episodes: vec![UnrollEpisode { row: 1, episode_return: 12.0, length: 12 }],
    }
}

#[test]
fn sequences_messages_round_trip_and_refuse_bad_values() -> Result<()> {
    let good = two_sequences();
    assert_eq!(Sequences::decode(&good.encode(), 1, 2, 2, 2)?, good);
    let err = |bytes: &[u8], d: usize, h: usize, l: usize| {
        Sequences::decode(bytes, d, h, l, 2).err().map(|e| e.to_string()).unwrap_or_default()
    };
    assert!(err(&good.encode(), 2, 2, 2).contains("obs_dim 1"));
    assert!(err(&good.encode(), 1, 3, 2).contains("hidden_dim 2"));
    assert!(err(&good.encode(), 1, 2, 4).contains("length 2"));
    type Breakage = Box<dyn Fn(&mut Sequences)>;
    let cases: Vec<(Breakage, &str)> = vec![
        (Box::new(|s| s.actions[3] = 2), "not an action of Discrete(2)"),
        (Box::new(|s| s.states[1] = f32::NAN), "states[1]"),
        (Box::new(|s| s.priorities[0] = f32::INFINITY), "priorities[0]"),
        (Box::new(|s| s.obs.truncate(5)), "obs: 5 values"),
        (Box::new(|s| s.truncated.push(true)), "truncated"),
        (Box::new(|s| s.epsilon = 2.0), "epsilon"),
        (Box::new(|s| s.frames = 0), "0 frames"),
    ];
    for (break_it, needle) in cases {
        let mut s = good.clone();
        break_it(&mut s);
        let e = err(&s.encode(), 1, 2, 2);
        assert!(e.contains(needle), "{needle}: {e}");
    }
    let mut torn = good.encode();
    torn.truncate(torn.len() - 1);
    assert!(err(&torn, 1, 2, 2).contains("truncated"));
    let params = Params { version: 1, values: vec![0.0; 3] }.encode();
    assert!(err(&params, 1, 2, 2).contains("kind"));
    Ok(())
}

#[test]
fn r2d2_learns_cart_pole_without_velocities_where_feed_forward_dqn_cannot() -> Result<()> {
    one_thread();
    let preset = zoo_preset("r2d2", "CartPoleNoVel-v1")?;
    let config: R2d2Config = load_config(preset.as_ref(), None, &[])?;
    assert_eq!((config.n_actors, config.burn_in, config.train_length, config.sequence_stride), (2, 8, 16, 12));
    // The CI budget: 60k frames (the 150k preset is a benchmark row).
    let mut agent = R2d2::from_factory(config.clone(), &no_velocity(), 0)?;
    let start = std::time::Instant::now();
    train(&mut agent, &mut TrainContext::in_memory(quiet(60_000)))?;
    eprintln!("R2D2 CartPoleNoVel 60k frames: {:.2} s", start.elapsed().as_secs_f64());
    // 938 messages of 4 envs × 16 steps, 469 per actor: each stream holds 7,504 steps, cut
    // every 12 steps into sequences of 24 (+ the next observation): ⌊(7504 − 25)/12⌋ + 1 = 624
    // per stream, 8 streams.
    assert_eq!(agent.replay_len(), 624 * 8);
    assert!(agent.updates() > 3000, "{} gradient steps", agent.updates());
    let mut env = deeprl_envs::make("CartPoleNoVel-v1")?;
    let report = evaluate_agent(env.as_mut(), &mut agent, 20, 10_000)?;
    assert!(report.mean >= 120.0, "R2D2 CartPoleNoVel eval return {} < 120", report.mean);

    // A feed-forward DQN (its CartPole-v1 preset) sees aliased states and stays near the
    // reactive policy's ~50 with the same budget.
    let dqn_preset = zoo_preset("dqn", "CartPole-v1")?;
    let dqn_config: DqnConfig = load_config(dqn_preset.as_ref(), None, &[])?;
    let mut dqn = Dqn::from_factory(dqn_config, &no_velocity(), 0)?;
    train(&mut dqn, &mut TrainContext::in_memory(quiet(60_000)))?;
    let ff = evaluate_agent(env.as_mut(), &mut dqn, 20, 10_000)?;
    eprintln!("CartPoleNoVel-v1 at 60k frames: R2D2 {}, feed-forward DQN {}", report.mean, ff.mean);
    assert!(ff.mean < 100.0 && ff.mean < report.mean / 1.5, "DQN {} vs R2D2 {}", ff.mean, report.mean);

    // The learner reads the actors in turn and they act exactly one round behind: a short run
    // repeats bit for bit.
    let short = |seed| -> Result<Vec<u8>> {
        let mut a = R2d2::from_factory(config.clone(), &no_velocity(), seed)?;
        train(&mut a, &mut TrainContext::in_memory(quiet(5_000)))?;
        assert!(a.updates() > 0);
        a.params_message()
    };
    assert_eq!(short(4)?, short(4)?, "two R2D2 runs of one seed end with different weights");
    Ok(())
}

#[test]
fn r2d2_refuses_continuous_actions_and_bad_configs() {
    let pendulum: EnvFn = Arc::new(|| deeprl_envs::make("Pendulum-v1"));
    let err = R2d2::from_factory(R2d2Config::default(), &pendulum, 0).err().map(|e| e.to_string());
    assert!(err.unwrap_or_default().contains("discrete actions"));
    let d = R2d2Config::default;
    for (config, needle) in [
        (R2d2Config { train_length: 0, ..d() }, "train_length"),
        (R2d2Config { sequence_stride: 25, ..d() }, "sequence_stride"),
        (R2d2Config { priority_eta: 1.5, ..d() }, "priority_eta"),
        (R2d2Config { hidden_dim: 0, ..d() }, "hidden_dim"),
        (R2d2Config { prioritized_alpha: 2.0, ..d() }, "alpha"),
        (R2d2Config { buffer_size: 4, ..d() }, "buffer_size"),
    ] {
        let err = R2d2::from_factory(config, &no_velocity(), 0).err().map(|e| e.to_string()).unwrap_or_default();
        assert!(err.contains(needle), "{needle}: {err}");
    }
}
