//! DDPG: its config maps onto TD3 with one critic, no smoothing and no delay; save/load; and
//! learning on Pendulum-v1.

use crate::common;

use common::quiet;
use std::time::Instant;

use deeprl_algos::continuous::ddpg::{Ddpg, DdpgConfig};
use deeprl_algos::harness::Agent;
use deeprl_algos::harness::config::ConfigBuilder;
use deeprl_algos::harness::evaluate::evaluate_agent;

#[test]
fn ddpg_is_td3_without_its_three_tricks() {
    let td3 = DdpgConfig::default().to_td3();
    assert_eq!(td3.n_critics, 1);
    assert_eq!(td3.policy_delay, 1);
    assert_eq!(td3.target_policy_noise, 0.0);
    // TD3-only keys are not DDPG keys.
    let err = ConfigBuilder::<DdpgConfig>::new().unwrap().set("policy_delay=2").err().unwrap().to_string();
    assert!(err.contains("policy_delay"), "{err}");
}

#[test]
fn ddpg_learns_pendulum() {
    // SAFETY: called before any other thread of this test touches the environment.
    unsafe { deeprl_nn::set_num_threads(1) }.unwrap();
    let config = DdpgConfig {
        gamma: 0.98,
        learning_starts: 1000,
        batch_size: 128,
        buffer_size: 20_000,
        actor_hidden: vec![64, 64],
        critic_hidden: vec![64, 64],
        ..DdpgConfig::default()
    };
    let steps = 8000;
    let mut agent = Ddpg::new(config, deeprl_envs::make("Pendulum-v1").unwrap(), 1).unwrap();
    let start = Instant::now();
    agent.learn(steps, &mut quiet(steps)).unwrap();
    let secs = start.elapsed().as_secs_f64();
    let mut eval_env = deeprl_envs::make("Pendulum-v1").unwrap();
    let report = evaluate_agent(eval_env.as_mut(), &mut agent, 10, 1000).unwrap();
    eprintln!("ddpg {steps} steps: {secs:.1} s, eval mean {:.1} ± {:.1}", report.mean, report.std);
    assert!(report.mean >= -300.0, "DDPG Pendulum-v1 eval mean return {} < -300", report.mean);

    // Save and load: same deterministic action, DDPG's own config and name.
    let dir = std::env::temp_dir().join(format!("deeprl-ddpg-ckpt-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    agent.save(&dir).unwrap();
    let mut loaded = Ddpg::load(&dir, deeprl_envs::make("Pendulum-v1").unwrap()).unwrap();
    assert_eq!(loaded.algo_name(), "ddpg");
    assert_eq!(loaded.config(), agent.config());
    let obs = [1.0f32, 0.0, 0.0];
    assert_eq!(loaded.act(&obs, true).unwrap(), agent.act(&obs, true).unwrap());
    std::fs::remove_dir_all(&dir).unwrap();
}
