//! Model-based RL version 2.0 (notes §11.2): the backpropagated gradient of the model return
//! against finite differences, config checks, the checkpoint round trip, and learning
//! Pendulum-v1 with a fixed seed.

use crate::common;

use common::{check_rejects_discrete_actions, one_thread, quiet};
use deeprl_algos::harness::Agent;
use deeprl_algos::harness::evaluate::evaluate_agent;
use deeprl_algos::model_based::{ModelBackprop, ModelBackpropConfig};
use deeprl_core::Env;

fn pendulum() -> Box<dyn Env> {
    deeprl_envs::make("Pendulum-v1").unwrap()
}

fn small_config() -> ModelBackpropConfig {
    ModelBackpropConfig {
        initial_random_steps: 200,
        train_freq: 100,
        ensemble_size: 2,
        model_hidden: vec![16, 16],
        policy_hidden: vec![8],
        batch_size: 4,
        horizon: 5,
        policy_updates: 3,
        ..ModelBackpropConfig::default()
    }
}

#[test]
fn backpropagated_model_return_gradient_matches_finite_differences() {
    one_thread();
    let mut agent = ModelBackprop::new(small_config(), pendulum(), 3).unwrap();
    agent.learn(300, &mut quiet(300)).unwrap();
    let starts = [1.0f32, 0.0, 0.5, 0.6, -0.8, -1.0, -0.9, 0.4, 2.0, 0.0, -1.0, 0.0];
    for member in 0..2 {
        agent.model_return_and_grad(&starts, member).unwrap();
        let analytic = agent.policy_grad().to_vec();
        let n = analytic.len();
        // Small enough not to cross the ReLUs' kinks (1e-2 does, and misses by 20%).
        let h = 1e-3f32;
        let mut checked = 0;
        for i in (0..n).step_by(3) {
            agent.policy_params_mut()[i] += h;
            let up = agent.model_return_and_grad(&starts, member).unwrap();
            agent.policy_params_mut()[i] -= 2.0 * h;
            let down = agent.model_return_and_grad(&starts, member).unwrap();
            agent.policy_params_mut()[i] += h;
            let numeric = (up - down) / (2.0 * f64::from(h));
            let err = (numeric - f64::from(analytic[i])).abs();
            assert!(err < 5e-3 + 3e-2 * numeric.abs(), "member {member} param {i}: {} vs {numeric}", analytic[i]);
            checked += usize::from(numeric.abs() > 1e-3);
        }
        assert!(checked > 3, "the gradient is not trivially zero");
    }
}

#[test]
fn rejects_discrete_actions_bad_configs_and_round_trips() {
    one_thread();
    check_rejects_discrete_actions("model_backprop", |env| ModelBackprop::new(small_config(), env, 0));
    for (config, key) in [
        (ModelBackpropConfig { horizon: 0, ..small_config() }, "horizon"),
        (ModelBackpropConfig { gamma: 1.5, ..small_config() }, "gamma"),
        (ModelBackpropConfig { learning_rate: 0.0, ..small_config() }, "learning_rate"),
    ] {
        let err = ModelBackprop::new(config, pendulum(), 0).err().expect("refused").to_string();
        assert!(err.contains(key), "{key}: {err}");
    }
    let mut agent = ModelBackprop::new(small_config(), pendulum(), 5).unwrap();
    agent.learn(400, &mut quiet(400)).unwrap();
    let dir = std::env::temp_dir().join(format!("deeprl-model-backprop-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    agent.save(&dir).unwrap();
    let mut loaded = ModelBackprop::load(&dir, pendulum()).unwrap();
    assert_eq!((loaded.steps(), loaded.policy_params()), (400, agent.policy_params()));
    let obs = [0.3f32, -0.9, 0.5];
    assert_eq!(loaded.act(&obs, true).unwrap(), agent.act(&obs, true).unwrap());
    assert!(agent.act(&[0.0; 2], true).is_err(), "a wrong observation width is refused");
    loaded.learn(500, &mut quiet(500)).unwrap();
    assert_eq!(loaded.steps(), 500);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn model_backprop_learns_pendulum() {
    one_thread();
    let steps = 3_000;
    let mut agent = ModelBackprop::new(ModelBackpropConfig::default(), pendulum(), 0).unwrap();
    agent.learn(steps, &mut quiet(steps)).unwrap();
    let mut env = pendulum();
    let report = evaluate_agent(env.as_mut(), &mut agent, 10, 10_001).unwrap();
    eprintln!("model_backprop Pendulum-v1 {steps} steps: eval {:.1} ± {:.1}", report.mean, report.std);
    // A random policy scores about −1200.
    assert!(report.mean >= THRESHOLD, "model_backprop Pendulum-v1 evaluation {} after {steps} steps", report.mean);
}

/// Seed 0 measured about −200 (horizon 20–40 gave −224 to −196); the margin covers CPUs
/// whose kernels round differently.
const THRESHOLD: f64 = -500.0;
