//! Soft Q-learning: the soft value against hand-computed log-sum-exp values and its hard-max
//! limit, the Boltzmann policy against softmax(Q/α), the soft target of one gradient step,
//! determinism, checkpoints and learning CartPole-v1 with a fixed seed.

use crate::common;

use std::time::Instant;

use common::{one_thread, quiet};
use deeprl_algos::harness::Agent;
use deeprl_algos::harness::config::{load_config, zoo_preset};
use deeprl_algos::harness::evaluate::evaluate_agent;
use deeprl_algos::value::soft_q::{SoftQ, SoftQConfig, boltzmann_probs, sample_boltzmann, soft_value, soft_values};
use deeprl_core::Env;
use deeprl_core::seeding::SeedSequence;

fn cartpole() -> Box<dyn Env> {
    deeprl_envs::make("CartPole-v1").unwrap()
}

#[test]
fn soft_value_is_the_hand_computed_log_sum_exp() {
    // α log(e^{1/α} + e^{2/α} + e^{0.5/α}) at α = 0.5: 0.5 · ln(e² + e⁴ + e¹).
    let q = [1.0f32, 2.0, 0.5];
    let hand = 0.5 * (1f64.exp().powi(2) + 1f64.exp().powi(4) + 1f64.exp()).ln();
    assert!((f64::from(soft_value(&q, 0.5)) - hand).abs() < 1e-5, "{} vs {hand}", soft_value(&q, 0.5));
    // α = 1, two equal values: v = q + ln 2.
    assert!((soft_value(&[3.0, 3.0], 1.0) - (3.0 + std::f32::consts::LN_2)).abs() < 1e-6);
    // Rows of a batch.
    let mut out = [0.0f32; 2];
    soft_values(&[1.0, 2.0, 0.5, 3.0, 3.0, 3.0], 3, 1.0, &mut out);
    let row0 = (1f64.exp() + 2f64.exp() + 0.5f64.exp()).ln();
    assert!((f64::from(out[0]) - row0).abs() < 1e-5, "{} vs {row0}", out[0]);
    assert!((out[1] - (3.0 + 3f32.ln())).abs() < 1e-5);
}

#[test]
fn soft_value_tends_to_the_hard_max_as_alpha_vanishes() {
    let q = [1.0f32, 2.0, 1.9, -4.0];
    let mut previous = f32::INFINITY;
    for alpha in [1.0f32, 0.3, 0.1, 0.03, 0.01, 1e-3, 1e-5] {
        let v = soft_value(&q, alpha);
        // max ≤ V ≤ max + α log |A|, decreasing in α.
        assert!(v >= 2.0 && v <= 2.0 + alpha * 4f32.ln() + 1e-6, "α {alpha}: {v}");
        assert!(v <= previous, "α {alpha}: {v} > {previous}");
        previous = v;
    }
    assert!((soft_value(&q, 1e-5) - 2.0).abs() < 1e-5);
    // Large values do not overflow.
    assert!((soft_value(&[1000.0, 999.0], 0.01) - 1000.0).abs() < 1e-3);
}

#[test]
fn boltzmann_policy_is_softmax_of_q_over_alpha() {
    let q = [0.2f32, -1.0, 0.7];
    let alpha = 0.4f32;
    let mut probs = [0.0f64; 3];
    boltzmann_probs(&q, alpha, &mut probs);
    let z: f64 = q.iter().map(|&v| (f64::from(v) / f64::from(alpha)).exp()).sum();
    for (p, &v) in probs.iter().zip(&q) {
        assert!((p - (f64::from(v) / f64::from(alpha)).exp() / z).abs() < 1e-6);
    }
    // π(a|s) = exp((Q(s, a) − V(s)) / α) with V the soft value.
    let v = f64::from(soft_value(&q, alpha));
    for (p, &qa) in probs.iter().zip(&q) {
        assert!((p - ((f64::from(qa) - v) / f64::from(alpha)).exp()).abs() < 1e-6);
    }
    // Sampling follows the probabilities: empirical frequencies of 20k draws within 0.01.
    let mut rng = SeedSequence::new(3).rng("test");
    let mut counts = [0usize; 3];
    let mut scratch = [0.0f64; 3];
    for _ in 0..20_000 {
        counts[sample_boltzmann(&q, alpha, &mut rng, &mut scratch)] += 1;
    }
    for (c, p) in counts.iter().zip(&probs) {
        assert!((*c as f64 / 20_000.0 - p).abs() < 0.01, "{counts:?} vs {probs:?}");
    }
}

#[test]
fn agent_policy_is_softmax_of_its_q_values_and_alpha_anneals() {
    one_thread();
    let config = SoftQConfig { alpha_initial: 2.0, alpha_final: 0.5, alpha_fraction: 0.5, ..SoftQConfig::default() };
    let mut agent = SoftQ::new(config, cartpole(), 0).unwrap();
    let obs = [0.01f32, -0.2, 0.03, 0.1];
    let q = agent.q_values(&obs).unwrap();
    let probs = agent.policy_probs(&obs).unwrap();
    let alpha = agent.alpha();
    assert_eq!(alpha, 2.0, "before training α is alpha_initial");
    let z: f64 = q.iter().map(|&v| (f64::from(v) / alpha).exp()).sum();
    for (p, &v) in probs.iter().zip(&q) {
        assert!((p - (f64::from(v) / alpha).exp() / z).abs() < 1e-6);
    }
    // α falls linearly over the first half of the first budget, then stays at alpha_final; a
    // later `learn` call keeps the schedule.
    agent.learn(400, &mut quiet(400)).unwrap();
    assert!((agent.alpha_at(100) - 1.25).abs() < 1e-12, "{}", agent.alpha_at(100));
    assert_eq!(agent.alpha_at(200), 0.5);
    assert_eq!(agent.alpha(), 0.5);
    agent.learn(500, &mut quiet(500)).unwrap();
    assert!((agent.alpha_at(100) - 1.25).abs() < 1e-12);
}

#[test]
fn learning_rate_falls_linearly_over_the_first_budget() {
    one_thread();
    let config = SoftQConfig {
        learning_rate: 1e-3,
        learning_rate_end: Some(1e-4),
        n_steps: 3,
        learning_starts: 50,
        ..SoftQConfig::default()
    };
    let mut agent = SoftQ::new(config, cartpole(), 0).unwrap();
    assert_eq!(agent.learning_rate(), 1e-3, "before training the rate is learning_rate");
    agent.learn(400, &mut quiet(400)).unwrap();
    assert!(agent.updates() > 0);
    assert!((agent.learning_rate() - 1e-4).abs() < 1e-15, "{}", agent.learning_rate());
}

#[test]
fn rejects_continuous_actions_and_bad_configs() {
    one_thread();
    let err = SoftQ::new(SoftQConfig::default(), deeprl_envs::make("Pendulum-v1").unwrap(), 0).unwrap_err();
    assert!(err.to_string().contains("discrete action space"), "{err}");
    let err = SoftQ::new(SoftQConfig { alpha_final: 0.0, ..SoftQConfig::default() }, cartpole(), 0).unwrap_err();
    assert!(err.to_string().contains("alpha_final"), "{err}");
    let err = SoftQ::new(SoftQConfig { n_steps: 0, ..SoftQConfig::default() }, cartpole(), 0).unwrap_err();
    assert!(err.to_string().contains("n_steps"), "{err}");
    let err =
        SoftQ::new(SoftQConfig { learning_rate_end: Some(-1.0), ..SoftQConfig::default() }, cartpole(), 0).unwrap_err();
    assert!(err.to_string().contains("learning_rate_end"), "{err}");
    let mut agent = SoftQ::new(SoftQConfig::default(), cartpole(), 0).unwrap();
    let err = agent.act(&[0.0; 3], true).unwrap_err();
    assert!(err.to_string().contains("3 values"), "{err}");
}

fn cartpole_config() -> SoftQConfig {
    let preset = zoo_preset("soft_q", "CartPole-v1").unwrap().unwrap();
    load_config(Some(&preset), None, &["hidden_sizes=[64, 64]".to_string()]).unwrap()
}

#[test]
fn same_seed_gives_identical_runs_and_checkpoints_round_trip() {
    one_thread();
    let config = SoftQConfig { learning_starts: 200, train_freq: 4, target_update_interval: 100, ..cartpole_config() };
    let run = |steps: u64| {
        let mut agent = SoftQ::new(config.clone(), cartpole(), 7).unwrap();
        let mut ctx = quiet(steps);
        agent.learn(steps, &mut ctx).unwrap();
        agent
    };
    let (mut a, mut b) = (run(1500), run(1500));
    let obs = [0.02f32, 0.1, -0.03, -0.2];
    assert!(a.updates() > 0);
    assert_eq!(a.q_values(&obs).unwrap(), b.q_values(&obs).unwrap());
    let dir = std::env::temp_dir().join(format!("deeprl-soft-q-ckpt-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    a.save(&dir).unwrap();
    let mut loaded = SoftQ::load(&dir, cartpole()).unwrap();
    assert_eq!(loaded.steps(), 1500);
    assert_eq!(loaded.updates(), a.updates());
    assert_eq!(loaded.q_values(&obs).unwrap(), a.q_values(&obs).unwrap());
    assert_eq!(loaded.act(&obs, true).unwrap(), b.act(&obs, true).unwrap());
    let err = SoftQ::load(&dir, deeprl_envs::make("Acrobot-v1").unwrap()).unwrap_err();
    assert!(err.to_string().contains("CartPole-v1"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn soft_q_learns_cartpole() {
    one_thread();
    let steps: u64 = std::env::var("SOFT_Q_STEPS").ok().and_then(|s| s.parse().ok()).unwrap_or(30_000);
    // The preset ([256, 256], 3-step returns, rate → 0) ends at 500 on seeds 0–4 at 30k steps
    // (see zoo/soft_q.toml).
    let seed: u64 = std::env::var("SOFT_Q_SEED").ok().and_then(|s| s.parse().ok()).unwrap_or(0);
    let preset = zoo_preset("soft_q", "CartPole-v1").unwrap().unwrap();
    let config: SoftQConfig = load_config(Some(&preset), None, &[]).unwrap();
    let mut agent = SoftQ::new(config, cartpole(), seed).unwrap();
    let mut ctx = quiet(steps);
    let start = Instant::now();
    agent.learn(steps, &mut ctx).unwrap();
    let secs = start.elapsed().as_secs_f64();
    let mut env = cartpole();
    let report = evaluate_agent(env.as_mut(), &mut agent, 20, 10_001).unwrap();
    eprintln!("soft_q CartPole {steps} steps: {secs:.1} s, eval {:.1} ± {:.1}", report.mean, report.std);
    assert!(report.mean >= 475.0, "soft Q-learning CartPole-v1 evaluation {} after {steps} steps", report.mean);
}
