//! Distributed RL in-process: IMPALA learning CartPole-v1 with actors exactly `policy_lag`
//! updates behind (reproducible runs, on-policy importance weights of 1 at lag 0), A3C
//! learning it from worker gradients, and the message format's refusal of corrupt, foreign
//! and wrong-shape bytes. (Across processes over Redis: `deeprl-cli/tests/it/distributed.rs`.)

use std::sync::Arc;

use crate::common;

use common::{one_thread, quiet_options as quiet};
use deeprl_algos::common::EnvFn;
use deeprl_algos::distributed::message::{Gradients, Params, Unroll, UnrollEpisode};
use deeprl_algos::distributed::{A3c, A3cConfig, Impala, ImpalaConfig};
use deeprl_algos::harness::Result;
use deeprl_algos::harness::callbacks::{TrainContext, train};
use deeprl_algos::harness::config::{load_config, zoo_preset};
use deeprl_algos::harness::evaluate::evaluate_agent;
use deeprl_core::Space;

fn cartpole() -> EnvFn {
    Arc::new(|| deeprl_envs::make("CartPole-v1"))
}

fn trained(config: ImpalaConfig, steps: u64, seed: u64) -> Result<Impala> {
    let mut agent = Impala::from_factory(config, &cartpole(), seed)?;
    let mut ctx = TrainContext::in_memory(quiet(steps));
    train(&mut agent, &mut ctx)?;
    Ok(agent)
}

#[test]
fn impala_solves_cart_pole_in_300k_frames_with_two_actor_threads() -> Result<()> {
    one_thread();
    let preset = zoo_preset("impala", "CartPole-v1")?;
    let config: ImpalaConfig = load_config(preset.as_ref(), None, &[])?;
    assert_eq!((config.n_actors, config.policy_lag, config.total_steps), (2, 1, 300_000));
    let start = std::time::Instant::now();
    let mut agent = trained(config, 300_000, 0)?;
    eprintln!("IMPALA CartPole 300k frames: {:.2} s", start.elapsed().as_secs_f64());
    let update = agent.last_update().expect("updates ran");
    assert_eq!(update.policy_lag, 1.0, "in-process actors act exactly one update behind");
    assert!(update.mean_rho < 1.0, "a stale behaviour policy gives importance weights below ρ̄");
    let mut env = deeprl_envs::make("CartPole-v1")?;
    let report = evaluate_agent(env.as_mut(), &mut agent, 20, 10_000)?;
    assert!(report.mean >= 475.0, "IMPALA CartPole eval return {} < 475", report.mean);
    Ok(())
}

#[test]
fn lockstep_actors_reproduce_a_run_and_are_on_policy_at_lag_zero() -> Result<()> {
    one_thread();
    let config = ImpalaConfig { policy_lag: 0, n_actors: 2, batch_unrolls: 4, ..ImpalaConfig::default() };
    let a = trained(config.clone(), 20_000, 3)?;
    let b = trained(config, 20_000, 3)?;
    let (ua, ub) = (a.last_update().expect("updates"), b.last_update().expect("updates"));
    assert_eq!(ua, ub, "two runs of one seed differ");
    assert_eq!(a.params_message(), b.params_message(), "two runs of one seed end with different weights");
    // π = μ: every importance weight is 1 up to the rounding of two forward passes.
    assert_eq!(ua.policy_lag, 0.0);
    assert!((ua.mean_rho - 1.0).abs() < 1e-5, "on-policy mean ρ = {}", ua.mean_rho);
    let lagged = trained(ImpalaConfig { policy_lag: 3, ..ImpalaConfig::default() }, 20_000, 3)?;
    assert_eq!(lagged.last_update().expect("updates").policy_lag, 3.0);
    Ok(())
}

#[test]
fn bad_configs_are_refused() {
    for (config, needle) in [
        (ImpalaConfig { n_actors: 3, batch_unrolls: 4, ..ImpalaConfig::default() }, "multiple of n_actors"),
        (ImpalaConfig { unroll_length: 0, ..ImpalaConfig::default() }, "at least 1"),
        (ImpalaConfig { rho_bar: 0.0, ..ImpalaConfig::default() }, "rho_bar"),
    ] {
        let err = Impala::from_factory(config, &cartpole(), 0).err().map(|e| e.to_string()).unwrap_or_default();
        assert!(err.contains(needle), "{err}");
    }
}

fn unroll() -> Unroll {
    Unroll {
        actor: 1,
        sequence: 7,
        params_version: 3,
        n_steps: 2,
        num_envs: 2,
        obs_dim: 1,
        act_dim: 1,
        obs: vec![0.1, 0.2, 0.3, 0.4],
        next_obs: vec![0.5, 0.6],
        actions: vec![0.0, 1.0, 1.0, 0.0],
        behaviour_log_probs: vec![-0.7, -0.6, -0.8, -0.7],
        rewards: vec![1.0, 1.0, 1.0, 0.0],
        terminated: vec![false, false, false, true],
        truncated: vec![false, false, true, false],
        final_index: vec![2],
        final_obs: vec![0.9],
        episodes: vec![UnrollEpisode { row: 1, episode_return: 9.0, length: 9 }],
    }
}

#[test]
fn messages_round_trip_and_bad_bytes_are_refused_with_the_reason() {
    let space = Space::Discrete(2);
    let good = unroll();
    let bytes = good.encode();
    assert_eq!(Unroll::decode(&bytes, 1, &space).expect("decodes"), good);
    let err = |b: &[u8]| Unroll::decode(b, 1, &space).expect_err("refused").to_string();
    assert!(err(&bytes[..bytes.len() - 1]).contains("truncated"));
    assert!(err(&bytes[..10]).contains("shorter than"));
    assert!(err(b"GET / HTTP/1.1\r\nHost: x\r\n\r\n").contains("does not start with"));
    let mut flipped = bytes.clone();
    let last = flipped.len() - 3;
    flipped[last] ^= 0x40;
    assert!(err(&flipped).contains("checksum"));
    let mut version = bytes.clone();
    version[4] = 9;
    assert!(err(&version).contains("format version 9"));
    let params = Params { version: 4, values: vec![1.0, 2.0] }.encode();
    assert!(err(&params).contains("kind"), "a parameters message is not an unroll");
    assert_eq!(Params::decode(&params, 2).expect("decodes").version, 4);
    assert!(Params::decode(&params, 3).expect_err("refused").to_string().contains("3"));
    // Well-framed but wrong for this learner: shape, values, actions, bookkeeping.
    assert!(Unroll::decode(&bytes, 4, &space).expect_err("refused").to_string().contains("4"));
    type Breakage = Box<dyn Fn(&mut Unroll)>;
    let cases: Vec<(Breakage, &str)> = vec![
        (Box::new(|u| u.rewards[1] = f32::NAN), "rewards[1]"),
        (Box::new(|u| u.actions[0] = 2.0), "Discrete(2)"),
        (Box::new(|u| u.obs.pop().map(drop).unwrap_or(())), "obs"),
        (Box::new(|u| u.behaviour_log_probs[0] = 0.5), "log-probability"),
        (Box::new(|u| u.final_index[0] = 1), "not a truncated step"),
        (Box::new(|u| u.episodes[0].row = 5), "episode"),
    ];
    for (break_it, needle) in cases {
        let mut u = unroll();
        break_it(&mut u);
        let e = err(&u.encode());
        assert!(e.contains(needle), "{needle}: {e}");
    }
}

#[test]
fn a3c_solves_cart_pole_from_two_workers_gradients_and_reproduces_its_run() -> Result<()> {
    one_thread();
    let preset = zoo_preset("a3c", "CartPole-v1")?;
    let config: A3cConfig = load_config(preset.as_ref(), None, &[])?;
    assert_eq!((config.n_workers, config.policy_lag), (2, 1));
    let mut agent = A3c::from_factory(config.clone(), &cartpole(), 0)?;
    let mut ctx = TrainContext::in_memory(quiet(300_000));
    let start = std::time::Instant::now();
    train(&mut agent, &mut ctx)?;
    eprintln!("A3C CartPole 300k frames: {:.2} s", start.elapsed().as_secs_f64());
    assert_eq!(agent.updates(), 300_000 / 32, "one update per worker gradient of 4 envs × 8 steps");
    let mut env = deeprl_envs::make("CartPole-v1")?;
    let report = evaluate_agent(env.as_mut(), &mut agent, 20, 10_000)?;
    assert!(report.mean >= 475.0, "A3C CartPole eval return {} < 475", report.mean);
    // The workers' gradients are applied in a fixed order: a short run repeats exactly.
    let short = |seed| -> Result<Vec<u8>> {
        let mut a = A3c::from_factory(config.clone(), &cartpole(), seed)?;
        train(&mut a, &mut TrainContext::in_memory(quiet(5_000)))?;
        Ok(a.params_message())
    };
    assert_eq!(short(4)?, short(4)?, "two A3C runs of one seed end with different weights");
    Ok(())
}

#[test]
fn gradient_messages_round_trip_and_refuse_bad_values() {
    let g = Gradients {
        worker: 1,
        sequence: 2,
        params_version: 3,
        frames: 32,
        values: vec![0.5, -1.0, 2.0],
        losses: vec![0.1, 0.2, 0.6, 1.5],
        episodes: vec![UnrollEpisode { row: 3, episode_return: 20.0, length: 20 }],
    };
    assert_eq!(Gradients::decode(&g.encode(), 3).expect("decodes"), g);
    assert!(Gradients::decode(&g.encode(), 4).expect_err("wrong length").to_string().contains("3 values"));
    let mut nan = g.clone();
    nan.values[1] = f32::INFINITY;
    assert!(Gradients::decode(&nan.encode(), 3).expect_err("inf").to_string().contains("not finite"));
    let params = Params { version: 1, values: vec![0.0; 3] }.encode();
    assert!(Gradients::decode(&params, 3).expect_err("kind").to_string().contains("kind"));
}
