//! Ape-X in-process: the ε ladder, the actors' n-step windows and initial priorities against
//! hand-computed values, the transitions message's refusals, and learning CartPole-v1 from two
//! actor threads reproducibly. (Across processes over Redis: `deeprl-cli/tests/it/distributed.rs`.)

use std::sync::Arc;

use crate::common;

use common::{one_thread, quiet_options as quiet};
use deeprl_algos::common::EnvFn;
use deeprl_algos::distributed::message::{Params, Unroll, UnrollEpisode};
use deeprl_algos::distributed::transitions::{Transitions, n_step_windows, pack_transitions};
use deeprl_algos::distributed::{Apex, ApexConfig};
use deeprl_algos::harness::Result;
use deeprl_algos::harness::callbacks::{TrainContext, train};
use deeprl_algos::harness::config::{load_config, zoo_preset};
use deeprl_algos::harness::evaluate::evaluate_agent;

fn cartpole() -> EnvFn {
    Arc::new(|| deeprl_envs::make("CartPole-v1"))
}

#[test]
fn the_epsilon_ladder_runs_from_epsilon_to_epsilon_to_the_one_plus_alpha() {
    let c = ApexConfig { n_actors: 8, epsilon: 0.4, epsilon_alpha: 7.0, ..ApexConfig::default() };
    assert!((c.actor_epsilon(0) - 0.4).abs() < 1e-15);
    assert!((c.actor_epsilon(7) - 0.4f64.powi(8)).abs() < 1e-15);
    // Actor 3 of 8: ε^(1 + 7·3/7) = ε^4.
    assert!((c.actor_epsilon(3) - 0.4f64.powi(4)).abs() < 1e-15);
    let one = ApexConfig { n_actors: 1, ..c };
    assert_eq!(one.actor_epsilon(0), 0.4);
}

/// Three steps of one environment; the first is truncated (its final observation 9), so the
/// next row starts a new episode.
fn truncated_unroll() -> Unroll {
    Unroll {
        actor: 1,
        sequence: 4,
        params_version: 2,
        n_steps: 3,
        num_envs: 1,
        obs_dim: 1,
        act_dim: 1,
        obs: vec![0.0, 1.0, 2.0],
        next_obs: vec![3.0],
        actions: vec![0.0, 1.0, 0.0],
        behaviour_log_probs: vec![-0.1; 3],
        rewards: vec![1.0, 2.0, 4.0],
        terminated: vec![false; 3],
        truncated: vec![true, false, false],
        final_index: vec![0],
        final_obs: vec![9.0],
        episodes: vec![UnrollEpisode { row: 0, episode_return: 30.0, length: 30 }],
    }
}

#[test]
fn n_step_windows_stop_at_episode_and_unroll_ends() {
    // γ = 0.5, n = 2: row 0 ends its episode (one step), row 1 sums two steps, row 2 meets the
    // unroll's end after one.
    let w = n_step_windows(&truncated_unroll(), 0.5, 2);
    assert_eq!(w, vec![(0, 1.0, 0.5), (2, 2.0 + 0.5 * 4.0, 0.25), (2, 4.0, 0.5)]);
    let mut terminal = truncated_unroll();
    terminal.truncated = vec![false; 3];
    terminal.final_index.clear();
    terminal.final_obs.clear();
    terminal.terminated = vec![false, true, false];
    let w = n_step_windows(&terminal, 0.5, 3);
    assert_eq!(w, vec![(1, 1.0 + 0.5 * 2.0, 0.25), (1, 2.0, 0.5), (2, 4.0, 0.5)]);
}

#[test]
fn packed_transitions_carry_the_actors_priorities() -> Result<()> {
    let u = truncated_unroll();
    let q_obs = [0.5, 0.1, 0.2, 0.3, 1.0, 0.0];
    let q_succ = [2.0, 1.0, 0.0, 0.0, 4.0, 6.0];
    let t = pack_transitions(&u, 0.5, 2, 0.25, &q_obs, &q_succ, 2);
    assert_eq!(t.actions, vec![0, 1, 0]);
    assert_eq!(t.returns, vec![1.0, 4.0, 4.0]);
    assert_eq!(t.discounts, vec![0.5, 0.25, 0.5]);
    assert_eq!(t.terminated, vec![false; 3]);
    // Row 0 bootstraps from the truncated episode's final observation, rows 1-2 from the state
    // after the unroll.
    assert_eq!(t.next_obs, vec![9.0, 3.0, 3.0]);
    // |Q(s,a) − (R + γ^k max Q(s'))|: |0.5 − (1 + 0.5·2)|, |0.3 − (4 + 0.25·6)|, |1 − (4 + 0.5·6)|.
    let expected = [1.5f32, 5.2, 6.0];
    for (got, want) in t.priorities.iter().zip(expected) {
        assert!((got - want).abs() < 1e-6, "{:?} vs {expected:?}", t.priorities);
    }
    assert_eq!((t.frames, t.num_envs, t.epsilon), (3, 1, 0.25));
    // A terminal window does not bootstrap: priority |Q(s,a) − R|.
    let mut terminal = truncated_unroll();
    terminal.truncated = vec![false; 3];
    terminal.final_index.clear();
    terminal.final_obs.clear();
    terminal.terminated = vec![true, false, false];
    let t = pack_transitions(&terminal, 0.5, 2, 0.25, &q_obs, &q_succ, 2);
    assert!(t.terminated[0] && (t.priorities[0] - 0.5).abs() < 1e-6, "{:?}", t.priorities);

    assert_eq!(Transitions::decode(&t.encode(), 1, 2)?, t);
    Ok(())
}

#[test]
fn transitions_messages_refuse_bad_values_and_foreign_bytes() {
    let u = truncated_unroll();
    let good = pack_transitions(&u, 0.5, 2, 0.25, &[0.0; 6], &[0.0; 6], 2);
    let err = |bytes: &[u8], d: usize, a: usize| {
        Transitions::decode(bytes, d, a).err().map(|e| e.to_string()).unwrap_or_default()
    };
    assert!(err(&good.encode(), 2, 2).contains("observations of 1 values"));
    assert!(err(&good.encode(), 1, 1).contains("not an action of Discrete(1)"));
    type Breakage = Box<dyn Fn(&mut Transitions)>;
    let cases: Vec<(Breakage, &str)> = vec![
        (Box::new(|t| t.discounts[1] = 1.5), "discounts[1]"),
        (Box::new(|t| t.priorities[2] = f32::NAN), "priorities[2]"),
        (Box::new(|t| t.returns[0] = f32::INFINITY), "returns[0]"),
        (Box::new(|t| t.next_obs.pop().map_or((), drop)), "next_obs"),
        (Box::new(|t| t.terminated.push(true)), "terminated"),
        (Box::new(|t| t.epsilon = -0.1), "epsilon"),
        (Box::new(|t| t.frames = 0), "0 frames"),
    ];
    for (break_it, needle) in cases {
        let mut t = good.clone();
        break_it(&mut t);
        let e = err(&t.encode(), 1, 2);
        assert!(e.contains(needle), "{needle}: {e}");
    }
    let mut torn = good.encode();
    torn.truncate(torn.len() - 3);
    assert!(err(&torn, 1, 2).contains("truncated"));
    let params = Params { version: 1, values: vec![0.0; 3] }.encode();
    assert!(err(&params, 1, 2).contains("kind"));
}

#[test]
fn apex_solves_cart_pole_from_two_epsilon_greedy_actors_and_reproduces_its_run() -> Result<()> {
    one_thread();
    let preset = zoo_preset("apex", "CartPole-v1")?;
    let config: ApexConfig = load_config(preset.as_ref(), None, &[])?;
    assert_eq!((config.n_actors, config.policy_lag, config.total_steps), (2, 1, 250_000));
    // The CI budget: 150k frames (the 250k preset solves 8 of 8 seeds, a benchmark row).
    let mut agent = Apex::from_factory(config.clone(), &cartpole(), 0)?;
    let start = std::time::Instant::now();
    train(&mut agent, &mut TrainContext::in_memory(quiet(150_000)))?;
    eprintln!("Ape-X CartPole 150k frames: {:.2} s", start.elapsed().as_secs_f64());
    // 150,016 frames in messages of 4 envs × 32 steps; 32 gradient steps per message once the
    // replay holds 2,000 transitions (from the 16th message on).
    let messages = 150_016 / 128;
    assert_eq!(agent.updates(), (messages - 15) * 32);
    assert_eq!(agent.replay_len(), 100_000, "the replay is full and bounded");
    let mut env = deeprl_envs::make("CartPole-v1")?;
    let report = evaluate_agent(env.as_mut(), &mut agent, 20, 10_000)?;
    assert!(report.mean >= 475.0, "Ape-X CartPole eval return {} < 475", report.mean);
    // The learner reads the actors in turn and they act exactly one round behind: a short run
    // repeats bit for bit.
    let short = |seed| -> Result<Vec<u8>> {
        let mut a = Apex::from_factory(config.clone(), &cartpole(), seed)?;
        train(&mut a, &mut TrainContext::in_memory(quiet(6_000)))?;
        assert!(a.updates() > 0);
        a.params_message()
    };
    assert_eq!(short(4)?, short(4)?, "two Ape-X runs of one seed end with different weights");
    Ok(())
}

#[test]
fn apex_refuses_continuous_actions_and_bad_configs() {
    let pendulum: EnvFn = Arc::new(|| deeprl_envs::make("Pendulum-v1"));
    let err = Apex::from_factory(ApexConfig::default(), &pendulum, 0).err().map(|e| e.to_string());
    assert!(err.unwrap_or_default().contains("discrete actions"));
    for (config, needle) in [
        (ApexConfig { n_actors: 0, ..ApexConfig::default() }, "n_actors"),
        (ApexConfig { buffer_size: 10, ..ApexConfig::default() }, "buffer_size"),
        (ApexConfig { epsilon: 1.5, ..ApexConfig::default() }, "epsilon"),
        (ApexConfig { prioritized_alpha: 2.0, ..ApexConfig::default() }, "alpha"),
        (ApexConfig { target_update_interval: 0, ..ApexConfig::default() }, "target_update_interval"),
    ] {
        let err = Apex::from_factory(config, &cartpole(), 0).err().map(|e| e.to_string()).unwrap_or_default();
        assert!(err.contains(needle), "{needle}: {err}");
    }
}
