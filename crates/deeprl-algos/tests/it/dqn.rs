//! DQN: learning on CartPole with fixed seeds, every variant learning something, truncation
//! bootstrapping, checkpoints and resume, the CNN encoder on a tiny image task, config errors.

use crate::common;

use common::quiet;
use std::sync::Once;

use deeprl_algos::harness::callbacks::{EvalCallback, StopReason, TrainContext, TrainOptions, train};
use deeprl_algos::harness::config::{load_config, zoo_preset};
use deeprl_algos::harness::evaluate::evaluate_agent;
use deeprl_algos::harness::{Agent, HarnessError, ProgressMode};
use deeprl_algos::value::dqn::{DoubleQ, Dqn, DqnConfig, Exploration};
use deeprl_core::space::BoxSpace;
use deeprl_core::{Action, Env, EnvSpec, Space, StepOutcome, env::check_action};

fn init_threads() {
    static ONCE: Once = Once::new();
    // SAFETY: run before any candle work in this test binary; tests share the setting.
    ONCE.call_once(|| unsafe { deeprl_nn::set_num_threads(1) }.expect("thread count"));
}

fn cartpole() -> Box<dyn Env> {
    deeprl_envs::make("CartPole-v1").expect("CartPole-v1")
}

/// The RL-Zoo CartPole preset with a smaller network (and budget), cheap enough for CI.
fn cheap_cartpole_config(overrides: &[&str]) -> DqnConfig {
    let preset = zoo_preset("dqn", "CartPole-v1").expect("zoo").expect("CartPole preset");
    let mut sets: Vec<String> = vec!["hidden_sizes=[64, 64]".into()];
    sets.extend(overrides.iter().map(|s| s.to_string()));
    load_config(Some(&preset), None, &sets).expect("config")
}

fn train_and_eval(config: DqnConfig, steps: u64, seed: u64) -> (Dqn, f64) {
    init_threads();
    let mut agent = Dqn::new(config, cartpole(), seed).expect("agent");
    let mut ctx = quiet(steps);
    train(&mut agent, &mut ctx).expect("training");
    let mut env = cartpole();
    let report = evaluate_agent(env.as_mut(), &mut agent, 20, 10_000 + seed).expect("evaluation");
    (agent, report.mean)
}

#[test]
fn dqn_solves_cartpole_with_the_zoo_preset() {
    // What `deeprl bench value --only dqn` runs: the zoo preset ([256, 256], 3-step returns, the
    // learning rate falling to 0), 50k steps, seed 0. The final 20-episode evaluation is 500
    // (the preset ends at 500 on 4 of seeds 0-4, the fifth at about 160).
    let preset = zoo_preset("dqn", "CartPole-v1").expect("zoo").expect("CartPole preset");
    let config: DqnConfig = load_config(Some(&preset), None, &[]).expect("config");
    let (agent, mean) = train_and_eval(config, 50_000, 0);
    assert!(mean >= 475.0, "evaluation return {mean} after {} steps", agent.steps());
}

#[test]
fn dqn_reaches_475_in_evaluation_within_50k_steps() {
    // The RL-Zoo criterion: an evaluation (10 episodes every 2k steps) reaches 475 within 50k.
    init_threads();
    let mut agent = Dqn::new(cheap_cartpole_config(&[]), cartpole(), 2).expect("agent");
    let mut ctx = quiet(50_000);
    ctx.add_callback(EvalCallback::new(cartpole(), 2_000, 10, 123).stop_at(475.0));
    let summary = train(&mut agent, &mut ctx).expect("training");
    let best = ctx.logger().latest("eval/mean_return").unwrap_or(f64::NAN);
    assert!(
        matches!(summary.stop_reason, Some(StopReason::RewardThreshold { .. })),
        "no evaluation reached 475 in 50k steps (last {best})"
    );
    assert!(best >= 475.0 && agent.steps() <= 50_000);
}

#[test]
fn every_variant_learns_on_cartpole() {
    // Each variant, 12k steps: well above a random policy (about 22) in evaluation.
    let variants: &[(&str, &[&str])] = &[
        ("double-target", &["double_q=\"target\""]),
        ("two-network", &["double_q=\"two-network\""]),
        ("n-step 3", &["n_steps=3"]),
        ("prioritized", &["prioritized_replay=true"]),
        ("dueling", &["dueling=true"]),
        ("polyak", &["tau=0.1", "target_update_interval=1"]),
        ("boltzmann", &["exploration=\"boltzmann\"", "boltzmann_final_temperature=0.05"]),
        ("mse", &["loss=\"mse\"", "max_grad_norm=0"]),
    ];
    for (name, overrides) in variants {
        let (_, mean) = train_and_eval(cheap_cartpole_config(overrides), 12_000, 2);
        assert!(mean >= 100.0, "{name}: evaluation return {mean}");
    }
}

#[test]
fn same_seed_gives_identical_runs() {
    let config = cheap_cartpole_config(&["double_q=\"target\"", "prioritized_replay=true", "n_steps=2"]);
    let (mut a, ra) = train_and_eval(config.clone(), 4_000, 7);
    let (mut b, rb) = train_and_eval(config, 4_000, 7);
    assert_eq!(ra, rb);
    let obs = [0.01f32, -0.2, 0.03, 0.1];
    let qa = a.q_network().q_values(&obs, 1).expect("q").to_vec();
    assert_eq!(b.q_network().q_values(&obs, 1).expect("q"), qa.as_slice());
}

/// Observation = the step index; truncated after 3 steps, never terminated; reward 1.
struct Counter {
    spec: EnvSpec,
    obs_space: Space,
    act_space: Space,
    t: usize,
}

impl Counter {
    fn new() -> Self {
        Self {
            spec: EnvSpec { id: "Counter-v0".into(), max_episode_steps: Some(3), reward_threshold: None },
            obs_space: Space::Box(BoxSpace::uniform(0.0, 10.0, &[1])),
            act_space: Space::Discrete(2),
            t: 0,
        }
    }
}

impl Env for Counter {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }
    fn observation_space(&self) -> &Space {
        &self.obs_space
    }
    fn action_space(&self) -> &Space {
        &self.act_space
    }
    fn reset_into(&mut self, _seed: Option<u64>, obs: &mut [f32]) -> deeprl_core::Result<()> {
        self.t = 0;
        obs[0] = 0.0;
        Ok(())
    }
    fn step_into(&mut self, action: &Action, obs: &mut [f32]) -> deeprl_core::Result<StepOutcome> {
        check_action(&self.spec.id, &self.act_space, action)?;
        self.t += 1;
        obs[0] = self.t as f32;
        Ok(StepOutcome { reward: 1.0, terminated: false, truncated: self.t == 3 })
    }
}

#[test]
fn truncated_transitions_keep_the_real_final_observation() {
    init_threads();
    let config: DqnConfig =
        load_config(None, None, &["learning_starts=1000".into(), "buffer_size=64".into()]).expect("config");
    let mut agent = Dqn::new(config, Box::new(Counter::new()), 0).expect("agent");
    train(&mut agent, &mut quiet(6)).expect("training");
    assert_eq!(agent.replay_len(), 6);
    for slot in 0..6 {
        let t = agent.replay_transition(slot).expect("slot");
        let k = (slot % 3) as f32;
        assert_eq!(t.obs, &[k]);
        // The successor of step 3 is the final observation 3, not the reset observation 0.
        assert_eq!(t.next_obs, &[k + 1.0], "slot {slot}");
        assert!(!t.terminated);
        assert_eq!(t.truncated, slot % 3 == 2);
    }
}

#[test]
fn target_network_changes_only_at_its_interval() {
    init_threads();
    // Updates happen, but the target interval is never reached: the target keeps the initial weights.
    let config = cheap_cartpole_config(&["target_update_interval=100000", "learning_starts=100", "train_freq=50"]);
    let mut agent = Dqn::new(config, cartpole(), 3).expect("agent");
    let obs = [0.02f32, 0.1, -0.03, 0.2];
    let initial = agent.q_network().q_values(&obs, 1).expect("q").to_vec();
    train(&mut agent, &mut quiet(1_000)).expect("training");
    assert!(agent.updates() > 0);
    let online = agent.q_network().q_values(&obs, 1).expect("q").to_vec();
    assert_ne!(online, initial);
    let target = agent.target_network().expect("target").q_values(&obs, 1).expect("q").to_vec();
    assert_eq!(target, initial);
    // Interval = train_freq: the copy at the end of each collection phase takes the online
    // network as the previous training phase left it. So the target after 1500 steps equals the
    // online network of the same run stopped at 1000 steps (ε fixed, so budgets do not matter).
    let overrides = [
        "exploration_fraction=0",
        "target_update_interval=500",
        "train_freq=500",
        "learning_starts=500",
        "gradient_steps=8",
    ];
    // A constant learning rate too (the preset's falls with progress, which depends on the budget).
    let constant_lr = || DqnConfig { learning_rate_end: None, ..cheap_cartpole_config(&overrides) };
    let mut long = Dqn::new(constant_lr(), cartpole(), 3).expect("agent");
    train(&mut long, &mut quiet(1_500)).expect("training");
    let mut short = Dqn::new(constant_lr(), cartpole(), 3).expect("agent");
    train(&mut short, &mut quiet(1_000)).expect("training");
    let target = long.target_network().expect("target").q_values(&obs, 1).expect("q").to_vec();
    assert_eq!(short.q_network().q_values(&obs, 1).expect("q"), target.as_slice());
    assert_ne!(long.q_network().q_values(&obs, 1).expect("q"), target.as_slice());
}

#[test]
fn checkpoints_round_trip_and_resume_continues() {
    init_threads();
    let config = cheap_cartpole_config(&["double_q=\"two-network\"", "dueling=true"]);
    let mut agent = Dqn::new(config, cartpole(), 4).expect("agent");
    train(&mut agent, &mut quiet(3_000)).expect("training");
    let dir = std::env::temp_dir().join(format!("deeprl-dqn-ckpt-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("dir");
    agent.save(&dir).expect("save");
    let mut loaded = Dqn::load(&dir, cartpole()).expect("load");
    assert_eq!(loaded.steps(), 3_000);
    assert_eq!(loaded.updates(), agent.updates());
    for obs in [[0.0f32, 0.0, 0.0, 0.0], [0.1, -0.5, 0.05, 0.3]] {
        assert_eq!(loaded.act(&obs, true).expect("act"), agent.act(&obs, true).expect("act"));
        let q = agent.q_network().q_values(&obs, 1).expect("q").to_vec();
        assert_eq!(loaded.q_network().q_values(&obs, 1).expect("q"), q.as_slice());
    }
    let mut options = TrainOptions::new(4_000);
    options.start_step = 3_000;
    options.progress = ProgressMode::Silent;
    options.stop_on_ctrl_c = false;
    options.save_final = false;
    train(&mut loaded, &mut TrainContext::in_memory(options)).expect("resume");
    assert_eq!(loaded.steps(), 4_000);
    assert!(loaded.updates() > agent.updates());
    // Loading on another environment is refused with both ids named.
    let err = Dqn::load(&dir, deeprl_envs::make("Acrobot-v1").expect("Acrobot")).expect_err("wrong env");
    assert!(err.to_string().contains("CartPole-v1") && err.to_string().contains("Acrobot-v1"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A one-step image task: a 1×6×6 image with one lit pixel; reward 1 for the action naming
/// the half (0 left, 1 right) it is in.
struct LitPixel {
    spec: EnvSpec,
    obs_space: Space,
    act_space: Space,
    rng: deeprl_core::seeding::DeepRng,
    right: bool,
}

impl LitPixel {
    fn new() -> Self {
        Self {
            spec: EnvSpec { id: "LitPixel-v0".into(), max_episode_steps: Some(1), reward_threshold: None },
            obs_space: Space::Box(BoxSpace::uniform(0.0, 1.0, &[1, 6, 6])),
            act_space: Space::Discrete(2),
            rng: deeprl_core::seeding::rng_from_seed(0),
            right: false,
        }
    }
}

impl Env for LitPixel {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }
    fn observation_space(&self) -> &Space {
        &self.obs_space
    }
    fn action_space(&self) -> &Space {
        &self.act_space
    }
    fn reset_into(&mut self, seed: Option<u64>, obs: &mut [f32]) -> deeprl_core::Result<()> {
        use rand::RngExt;
        if let Some(s) = seed {
            self.rng = deeprl_core::seeding::rng_from_seed(s);
        }
        let (row, col) = (self.rng.random_range(0..6usize), self.rng.random_range(0..6usize));
        self.right = col >= 3;
        obs.fill(0.0);
        obs[row * 6 + col] = 1.0;
        Ok(())
    }
    fn step_into(&mut self, action: &Action, obs: &mut [f32]) -> deeprl_core::Result<StepOutcome> {
        check_action(&self.spec.id, &self.act_space, action)?;
        let correct = action.as_discrete() == Some(usize::from(self.right));
        obs.fill(0.0);
        Ok(StepOutcome { reward: if correct { 1.0 } else { 0.0 }, terminated: true, truncated: false })
    }
}

#[test]
fn cnn_encoder_learns_a_tiny_image_task() {
    init_threads();
    let config: DqnConfig = load_config(
        None,
        None,
        &[
            "learning_rate=1e-3".into(),
            "learning_starts=200".into(),
            "train_freq=4".into(),
            "batch_size=32".into(),
            "exploration_fraction=0.3".into(),
            "target_update_interval=100".into(),
            "dueling=true".into(),
        ],
    )
    .expect("config");
    let mut agent = Dqn::new(config, Box::new(LitPixel::new()), 5).expect("agent");
    train(&mut agent, &mut quiet(2_000)).expect("training");
    let mut env = LitPixel::new();
    let report = evaluate_agent(&mut env, &mut agent, 50, 77).expect("evaluation");
    assert!(report.mean >= 0.9, "CNN DQN evaluation {}", report.mean);
}

#[test]
fn one_hot_observations_solve_deterministic_frozen_lake() {
    init_threads();
    let make = || deeprl_envs::registry::make_with("FrozenLake-v1", &[("is_slippery", "false")]).expect("FrozenLake");
    let config: DqnConfig = load_config(
        None,
        None,
        &[
            "learning_rate=1e-3".into(),
            "learning_starts=500".into(),
            "exploration_fraction=0.5".into(),
            "target_update_interval=200".into(),
            "gamma=0.9".into(),
            "hidden_sizes=[32]".into(),
        ],
    )
    .expect("config");
    let mut agent = Dqn::new(config, make(), 6).expect("agent");
    train(&mut agent, &mut quiet(6_000)).expect("training");
    let mut env = make();
    let report = evaluate_agent(env.as_mut(), &mut agent, 5, 0).expect("evaluation");
    assert_eq!(report.mean, 1.0);
}

#[test]
fn bad_configs_and_spaces_are_clear_errors() {
    init_threads();
    let err = load_config::<DqnConfig>(None, None, &["gamma=1.5".into()]).expect_err("gamma");
    assert!(err.to_string().contains("gamma"), "{err}");
    let err = load_config::<DqnConfig>(None, None, &["gradient_steps=0".into()]).expect_err("gradient_steps");
    assert!(err.to_string().contains("gradient_steps"), "{err}");
    let err = load_config::<DqnConfig>(None, None, &["double_q=\"triple\"".into()]).expect_err("double_q");
    assert!(err.to_string().contains("triple") || err.to_string().contains("double_q"), "{err}");
    let pendulum = deeprl_envs::make("Pendulum-v1").expect("Pendulum");
    let err = Dqn::new(DqnConfig::default(), pendulum, 0).expect_err("continuous actions");
    assert!(matches!(err, HarnessError::InvalidArgument(_)) && err.to_string().contains("discrete"), "{err}");
    // Exploration enum parses from the config.
    let c: DqnConfig = load_config(None, None, &["exploration=\"boltzmann\"".into()]).expect("boltzmann");
    assert_eq!(c.exploration, Exploration::Boltzmann);
    assert_eq!(DqnConfig::default().double_q, DoubleQ::None);
}
