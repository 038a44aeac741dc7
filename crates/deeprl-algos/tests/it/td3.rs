//! TD3 and the shared continuous-control pieces: the clipped double-Q target and the Bellman
//! target on hand examples, Polyak averaging, the critic's input gradient against the full
//! backward pass, action scaling, the schedule, save/load, and learning on Pendulum-v1.

use crate::common;

use common::quiet;
use std::time::Instant;

use deeprl_algos::continuous::td3::{Td3, Td3Config};
use deeprl_algos::harness::Agent;
use deeprl_algos::harness::evaluate::evaluate_agent;
use deeprl_algos::nets::critic;
use deeprl_algos::nets::critic::{ActionScaler, InputGradScratch};
use deeprl_algos::off_policy::collect::{ScheduleState, TrainFreqUnit, TrainSchedule};
use deeprl_core::seeding::rng_from_seed;
use deeprl_core::space::BoxSpace;
use deeprl_core::{Action, Space};
use deeprl_nn::fast::FastMlp;
use deeprl_nn::{Activation, MlpConfig};

fn one_thread() {
    // SAFETY: called before any other thread of this test touches the environment.
    unsafe { deeprl_nn::set_num_threads(1) }.unwrap();
}

#[test]
fn clipped_double_q_target_on_a_hand_example() {
    // y = r + γ (1 − d) min(Q₁', Q₂'): row 0 takes Q₂' = 1, row 1 is terminal (no bootstrap),
    // row 2 takes Q₁' = −2 (a truncated row still bootstraps: only `terminated` is passed).
    let (q1, q2) = ([3.0f32, 5.0, -2.0], [1.0f32, 4.0, 0.5]);
    let mut v = [0.0f32; 3];
    critic::clipped_double_q(&q1, &q2, 0.0, &[], &mut v);
    assert_eq!(v, [1.0, 4.0, -2.0]);
    let mut y = [0.0f32; 3];
    critic::bellman_target(&[0.5, 1.0, -1.0], &[0.0, 1.0, 0.0], &v, 0.9, &mut y);
    let expected = [0.5 + 0.9 * 1.0, 1.0, -1.0 + 0.9 * -2.0];
    for (a, e) in y.iter().zip(expected) {
        assert!((a - e).abs() < 1e-6, "{y:?} vs {expected:?}");
    }
    // SAC's soft value subtracts α log π: min(3, 1) − 0.5·(−2) = 2.
    critic::clipped_double_q(&q1[..1], &q2[..1], 0.5, &[-2.0], &mut v[..1]);
    assert_eq!(v[0], 2.0);
}

#[test]
fn mse_gradient_is_two_diff_over_n() {
    let mut g = [0.0f32; 2];
    let loss = critic::mse_and_grad(&[1.0, 3.0], &[0.0, 1.0], 1.0, &mut g);
    assert!((loss - 2.5).abs() < 1e-12);
    assert_eq!(g, [1.0, 2.0]);
    critic::mse_and_grad(&[1.0, 3.0], &[0.0, 1.0], 0.5, &mut g);
    assert_eq!(g, [0.5, 1.0]);
}

#[test]
fn lane_squared_errors_average_over_the_whole_minibatch() {
    // Rows 0..2 of a 4-row minibatch: ∂L/∂q = 2 (q − y) / 4, and Σ (q − y)² = 1 + 4.
    let mut g = [0.0f32; 2];
    let sum = critic::squared_error_and_grad(&[1.0, 3.0], &[0.0, 1.0], 1.0, 4, &mut g);
    assert_eq!(sum, 5.0);
    assert_eq!(g, [0.5, 1.0]);
    // Over every row: mse_and_grad's gradient bit for bit, and its loss times the rows.
    let (q, y) = ([0.3f32, -1.7, 2.9], [0.1f32, 0.4, -0.6]);
    let (mut whole, mut lane) = ([0.0f32; 3], [0.0f32; 3]);
    let mean = critic::mse_and_grad(&q, &y, 0.5, &mut whole);
    let sum = critic::squared_error_and_grad(&q, &y, 0.5, 3, &mut lane);
    assert_eq!(whole.map(f32::to_bits), lane.map(f32::to_bits));
    assert_eq!(sum / 3.0, mean);
}

#[test]
fn polyak_update_mixes_by_tau() {
    let mut target = FastMlp::zeros(&[2, 1], Activation::Relu, Activation::Identity).unwrap();
    let mut source = target.clone();
    source.params_mut().copy_from_slice(&[1.0, 2.0, 4.0]);
    target.params_mut().copy_from_slice(&[3.0, 0.0, 4.0]);
    critic::polyak(&mut target, &source, 0.25).unwrap();
    assert_eq!(target.params(), &[2.5, 0.5, 4.0]);
    critic::polyak(&mut target, &source, 1.0).unwrap();
    assert_eq!(target.params(), source.params());
    assert!(critic::polyak(&mut target, &source, 1.5).is_err());
}

#[test]
fn input_gradient_matches_full_backward() {
    let config = MlpConfig::new(5, &[16, 8], 1).activation(Activation::Relu);
    let net = FastMlp::new(&config, &mut rng_from_seed(3)).unwrap();
    let batch = 7;
    let mut x = vec![0.0f32; batch * 5];
    critic::fill_standard_normal(&mut rng_from_seed(4), &mut x);
    let grad_out: Vec<f32> = (0..batch).map(|i| 0.1 * i as f32 - 0.3).collect();
    let mut ws = net.workspace(batch).unwrap();
    net.forward_ws(&x, batch, &mut ws).unwrap();
    let mut full = vec![0.0f32; batch * 5];
    let mut grads = net.zero_grads();
    net.backward(&mut ws, &grad_out, &mut grads, Some(&mut full)).unwrap();
    let mut only = vec![0.0f32; batch * 5];
    critic::input_gradient(&net, &ws, &grad_out, &mut only, &mut InputGradScratch::default()).unwrap();
    for (a, b) in only.iter().zip(&full) {
        assert!((a - b).abs() < 1e-5, "{only:?} vs {full:?}");
    }
    assert!(full.iter().any(|v| v.abs() > 1e-3), "the test gradient is not trivially zero");
}

#[test]
fn action_scaler_maps_unit_box_to_bounds_and_rejects_bad_spaces() {
    let space = Space::Box(BoxSpace::new(vec![-2.0, 0.0], vec![2.0, 10.0]));
    let s = ActionScaler::from_space(&space, "td3", "Test-v0").unwrap();
    let mut out = [0.0f32; 2];
    s.to_env(&[0.5, -1.0], &mut out);
    assert_eq!(out, [1.0, 0.0]);
    s.to_env(&[3.0, 1.0], &mut out);
    assert_eq!(out, [2.0, 10.0], "outside the unit box is clipped");
    let mut back = [0.0f32; 2];
    s.to_unit(&[1.0, 5.0], &mut back);
    assert_eq!(back, [0.5, 0.0]);
    let err = ActionScaler::from_space(&Space::Discrete(3), "td3", "Test-v0").unwrap_err().to_string();
    assert!(err.contains("Box") && err.contains("Test-v0"), "{err}");
    let unbounded = Space::Box(BoxSpace::new(vec![f32::NEG_INFINITY], vec![1.0]));
    assert!(ActionScaler::from_space(&unbounded, "td3", "Test-v0").is_err());
}

#[test]
fn schedule_counts_steps_and_episodes() {
    let per_step = TrainSchedule { every: 2, unit: TrainFreqUnit::Step, gradient_steps: 3 };
    let mut st = ScheduleState::default();
    assert_eq!(per_step.on_env_step(&mut st, false), 0);
    assert_eq!(per_step.on_env_step(&mut st, false), 3);
    let episodic = TrainSchedule { every: 1, unit: TrainFreqUnit::Episode, gradient_steps: -1 };
    let mut st = ScheduleState::default();
    for _ in 0..4 {
        assert_eq!(episodic.on_env_step(&mut st, false), 0);
    }
    assert_eq!(episodic.on_env_step(&mut st, true), 5, "one gradient step per step of the episode");
    assert!(TrainSchedule { every: 1, unit: TrainFreqUnit::Step, gradient_steps: 0 }.validate().is_err());
}

#[test]
fn rejects_discrete_action_spaces() {
    let env = deeprl_envs::make("CartPole-v1").unwrap();
    let err = Td3::new(Td3Config::default(), env, 0).err().unwrap().to_string();
    assert!(err.contains("CartPole-v1") && err.contains("Box"), "{err}");
}

fn ci_config() -> Td3Config {
    Td3Config {
        gamma: 0.98,
        learning_starts: 1000,
        batch_size: 128,
        buffer_size: 20_000,
        actor_hidden: vec![64, 64],
        critic_hidden: vec![64, 64],
        ..Td3Config::default()
    }
}

fn train(config: Td3Config, steps: u64, seed: u64) -> (f64, Td3) {
    one_thread();
    let env = deeprl_envs::make("Pendulum-v1").unwrap();
    let mut agent = Td3::new(config, env, seed).unwrap();
    let mut ctx = quiet(steps);
    let start = Instant::now();
    agent.learn(steps, &mut ctx).unwrap();
    let secs = start.elapsed().as_secs_f64();
    let mut eval_env = deeprl_envs::make("Pendulum-v1").unwrap();
    let report = evaluate_agent(eval_env.as_mut(), &mut agent, 10, 1000).unwrap();
    eprintln!(
        "td3 {steps} steps: {secs:.1} s, {} updates, eval mean {:.1} ± {:.1}",
        agent.updates(),
        report.mean,
        report.std
    );
    (report.mean, agent)
}

#[test]
fn td3_learns_pendulum() {
    let steps: u64 = std::env::var("TD3_STEPS").ok().and_then(|s| s.parse().ok()).unwrap_or(8000);
    let (mean, _) = train(ci_config(), steps, 1);
    assert!(mean >= -250.0, "TD3 Pendulum-v1 eval mean return {mean} < -250");
}

#[test]
fn save_and_load_round_trip() {
    one_thread();
    let config = Td3Config {
        learning_starts: 300,
        batch_size: 32,
        actor_hidden: vec![16],
        critic_hidden: vec![16],
        ..ci_config()
    };
    let mut agent = Td3::new(config, deeprl_envs::make("Pendulum-v1").unwrap(), 5).unwrap();
    agent.learn(400, &mut quiet(400)).unwrap();
    let dir = std::env::temp_dir().join(format!("deeprl-td3-ckpt-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    agent.save(&dir).unwrap();
    let mut loaded = Td3::load(&dir, deeprl_envs::make("Pendulum-v1").unwrap()).unwrap();
    assert_eq!(loaded.steps(), 400);
    assert_eq!(loaded.updates(), agent.updates());
    assert_eq!(loaded.actor().params(), agent.actor().params());
    let obs = [0.3f32, -0.9, 0.5];
    let (a, b) = (agent.act(&obs, true).unwrap(), loaded.act(&obs, true).unwrap());
    assert_eq!(a, b);
    // The exploration generator resumes where it was: the noisy actions agree too.
    assert_eq!(agent.act(&obs, false).unwrap(), loaded.act(&obs, false).unwrap());
    assert!(matches!(a, Action::Continuous(ref v) if v.len() == 1 && v[0].abs() <= 2.0));
    // Training continues from the saved step.
    loaded.learn(450, &mut quiet(450)).unwrap();
    assert_eq!(loaded.steps(), 450);
    // A wrong algorithm's checkpoint is refused by name.
    let err = deeprl_algos::continuous::Sac::load(&dir, deeprl_envs::make("Pendulum-v1").unwrap()).err().unwrap();
    assert!(err.to_string().contains("td3"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn ou_noise_reverts_to_zero_with_the_closed_form_moments() {
    use deeprl_algos::continuous::noise::{OU_DT, OU_THETA, OrnsteinUhlenbeck};
    // 4000 independent coordinates are 4000 chains: x ← a x + σ √dt ε with a = 1 − θ dt, from 0.
    let (n, sigma) = (4000, 0.5);
    let mut ou = OrnsteinUhlenbeck::new(n, sigma, OU_THETA, OU_DT).unwrap();
    let mut rng = rng_from_seed(11);
    let a = 1.0 - OU_THETA * OU_DT;
    let step_var = sigma * sigma * OU_DT;
    let var_after = |t: i32| step_var * (1.0 - a.powi(2 * t)) / (1.0 - a * a);
    for _ in 0..300 {
        ou.sample(&mut rng);
    }
    let x0: Vec<f64> = ou.state().iter().map(|&v| f64::from(v)).collect();
    let mean = x0.iter().sum::<f64>() / n as f64;
    let var = x0.iter().map(|v| v * v).sum::<f64>() / n as f64;
    assert!(mean.abs() < 0.05, "mean {mean}");
    assert!((var / var_after(300) - 1.0).abs() < 0.1, "variance {var} vs {}", var_after(300));
    // Mean reversion: E[x_{t+k} | x_t] = a^k x_t, the slope of x_{t+k} on x_t across chains.
    for _ in 0..200 {
        ou.sample(&mut rng);
    }
    let x1 = ou.state();
    let slope = x0.iter().zip(x1).map(|(p, &q)| p * f64::from(q)).sum::<f64>() / (var * n as f64);
    assert!((slope - a.powi(200)).abs() < 0.05, "slope {slope} vs {}", a.powi(200));
    ou.reset();
    assert!(ou.state().iter().all(|&v| v == 0.0));
    assert!(OrnsteinUhlenbeck::new(1, -1.0, OU_THETA, OU_DT).is_err());
    assert!(OrnsteinUhlenbeck::new(1, 0.5, 200.0, 0.01).is_err());
}

#[test]
fn mountain_car_preset_explores_with_ou_noise() {
    use deeprl_algos::continuous::noise::NoiseType;
    one_thread();
    let preset = deeprl_algos::harness::config::zoo_preset("td3", "MountainCarContinuous-v0").unwrap().unwrap();
    let mut config: Td3Config = deeprl_algos::harness::config::load_config(Some(&preset), None, &[]).unwrap();
    assert_eq!(config.noise_type, NoiseType::OrnsteinUhlenbeck);
    assert_eq!(config.exploration_noise, 0.5);
    config.actor_hidden = vec![16];
    config.critic_hidden = vec![16];
    config.learning_starts = 50;
    config.batch_size = 32;
    let mut agent = Td3::new(config, deeprl_envs::make("MountainCarContinuous-v0").unwrap(), 2).unwrap();
    agent.learn(120, &mut quiet(120)).unwrap();
    assert_eq!(agent.updates(), 120 - 50);
    // Consecutive noisy actions at one state share most of their noise (a = 0.9985 per step).
    let obs = [-0.5f32, 0.0];
    let Action::Continuous(mode) = agent.act(&obs, true).unwrap() else { panic!("continuous") };
    let noise: Vec<f32> = (0..2)
        .map(|_| match agent.act(&obs, false).unwrap() {
            Action::Continuous(v) => v[0] - mode[0],
            other => panic!("{other:?}"),
        })
        .collect();
    assert!(noise[0] != noise[1] && (noise[1] - noise[0]).abs() < 0.2, "{noise:?}");
}
