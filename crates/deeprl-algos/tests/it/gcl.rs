//! Guided cost learning: the self-normalised importance weights on hand values, the
//! importance-weighted MaxEnt gradient against the exact gradient by enumeration of a small
//! trajectory space, save/load through the registry, and imitating a scripted CartPole-v1 expert.

use deeprl_algos::harness::callbacks::{TrainContext, TrainOptions, train};
use deeprl_algos::harness::config::{load_config, zoo_preset};
use deeprl_algos::harness::evaluate::evaluate_agent;
use deeprl_algos::harness::{Agent, CheckpointKind, HarnessError, ProgressMode, Result};
use deeprl_algos::imitation::gcl::{Gcl, GclConfig, importance_weighted_gradient, self_normalized_weights};
use deeprl_algos::imitation::{CartPoleExpert, Demonstrations, record_from_expert};
use deeprl_algos::registry::{TrainRequest, load_agent, train_request};
use deeprl_core::seeding::SeedSequence;
use rand::RngExt;

fn quiet(total: u64) -> TrainOptions {
    let mut options = TrainOptions::new(total);
    options.progress = ProgressMode::Silent;
    options.stop_on_ctrl_c = false;
    options.save_final = false;
    options
}

fn one_thread() {
    // SAFETY: called at the start of each test, before any candle operation of this test.
    let _ = unsafe { deeprl_nn::set_num_threads(1) };
}

fn expert_demos(episodes: usize) -> Result<Demonstrations> {
    let mut env = deeprl_envs::make("CartPole-v1")?;
    record_from_expert(&mut CartPoleExpert::new(), "CartPoleExpert", env.as_mut(), episodes, 100)
}

#[test]
fn self_normalized_weights_are_a_stable_softmax() -> Result<()> {
    let mut w = [0.0; 2];
    let log_sum = self_normalized_weights(&[0.0, 3f64.ln()], &mut w)?;
    assert!((w[0] - 0.25).abs() < 1e-12 && (w[1] - 0.75).abs() < 1e-12, "{w:?}");
    assert!((log_sum - 4f64.ln()).abs() < 1e-12);
    // Log-weights of a 500-step trajectory overflow exp; the normalised weights do not.
    let log_sum = self_normalized_weights(&[1000.0, 1000.0 + 3f64.ln()], &mut w)?;
    assert!((w[1] - 0.75).abs() < 1e-12 && (log_sum - 1000.0 - 4f64.ln()).abs() < 1e-9);
    assert!(self_normalized_weights(&[], &mut []).is_err());
    Ok(())
}

/// Trajectories of 3 binary actions with deterministic dynamics, so p(τ) is the same for all 8
/// and p(τ | O, ψ) ∝ exp(ψ·F(τ)). Features: number of 1-actions, number of repeated 1s, first action.
fn features(tau: [u8; 3]) -> [f64; 3] {
    let a = tau.map(f64::from);
    [a[0] + a[1] + a[2], a[0] * a[1] + a[1] * a[2], a[0]]
}

fn all_trajectories() -> Vec<[u8; 3]> {
    (0..8u8).map(|k| [k & 1, (k >> 1) & 1, (k >> 2) & 1]).collect()
}

const PSI: [f64; 3] = [0.5, -1.0, 0.3];

fn expert_features() -> Vec<f64> {
    [[1, 0, 1], [1, 1, 0]].iter().flat_map(|t| features(*t)).collect()
}

/// The exact gradient (notes §14.4): mean expert F − Σ_τ p(τ | O, ψ) F(τ), by enumeration.
fn exact_gradient() -> [f64; 3] {
    let trajectories = all_trajectories();
    let unnorm: Vec<f64> =
        trajectories.iter().map(|t| features(*t).iter().zip(PSI).map(|(f, p)| f * p).sum::<f64>().exp()).collect();
    let z: f64 = unnorm.iter().sum();
    let e = expert_features();
    let mut grad = [0.0; 3];
    for k in 0..3 {
        grad[k] = (e[k] + e[3 + k]) / 2.0;
        for (t, u) in trajectories.iter().zip(&unnorm) {
            grad[k] -= u / z * features(*t)[k];
        }
    }
    grad
}

#[test]
fn importance_weighted_gradient_equals_the_exact_gradient_on_the_enumerated_space() -> Result<()> {
    // Every trajectory once, q uniform (1/8): the self-normalised estimate is exact.
    let trajectories = all_trajectories();
    let sample_features: Vec<f64> = trajectories.iter().flat_map(|t| features(*t)).collect();
    let log_q = vec![(1.0f64 / 8.0).ln(); 8];
    let grad = importance_weighted_gradient(&PSI, &expert_features(), &sample_features, &log_q)?;
    let exact = exact_gradient();
    for k in 0..3 {
        assert!((grad[k] - exact[k]).abs() < 1e-12, "feature {k}: {} vs exact {}", grad[k], exact[k]);
    }
    Ok(())
}

#[test]
fn importance_weighted_gradient_from_policy_samples_converges_to_the_exact_gradient() -> Result<()> {
    // Samples from a policy that plays 1 with probability 0.8, far from p(τ | O, ψ).
    let p1 = 0.8f64;
    let mut rng = SeedSequence::new(7).rng("gcl-test");
    let m = 40_000;
    let (mut sample_features, mut log_q) = (Vec::with_capacity(3 * m), Vec::with_capacity(m));
    for _ in 0..m {
        let tau = [0u8; 3].map(|_| u8::from(rng.random::<f64>() < p1));
        sample_features.extend(features(tau));
        log_q.push(tau.iter().map(|&a| if a == 1 { p1.ln() } else { (1.0 - p1).ln() }).sum());
    }
    let grad = importance_weighted_gradient(&PSI, &expert_features(), &sample_features, &log_q)?;
    let exact = exact_gradient();
    // The unweighted average (GCL's first estimator with the wrong sampler) is far off, so the
    // weights are doing the work.
    let e = expert_features();
    let mut naive_error = 0.0f64;
    for k in 0..3 {
        let naive = (e[k] + e[3 + k]) / 2.0 - sample_features.iter().skip(k).step_by(3).sum::<f64>() / m as f64;
        naive_error = naive_error.max((naive - exact[k]).abs());
        assert!((grad[k] - exact[k]).abs() < 0.03, "feature {k}: {} vs exact {}", grad[k], exact[k]);
    }
    assert!(naive_error > 0.3, "the unweighted estimate should be biased here, error {naive_error}");
    Ok(())
}

#[test]
fn trains_and_reloads_through_the_registry() -> Result<()> {
    one_thread();
    let root = std::env::temp_dir().join(format!("deeprl-gcl-registry-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    std::fs::create_dir_all(&root).map_err(|e| HarnessError::io(&root, e))?;
    let demo_file = root.join("demos.safetensors");
    expert_demos(2)?.save(&demo_file)?;
    let mut request = TrainRequest::new("gcl", "CartPole-v1");
    request.progress = ProgressMode::Silent;
    request.runs_dir = root.join("runs");
    request.steps = Some(600);
    request.eval_every = 0;
    request.checkpoint_every = 0;
    request.eval_episodes = 2;
    request.overrides = vec![format!("demo_path={}", demo_file.display()), "steps_per_iter=300".into()];
    let outcome = train_request(&request)?;
    let metrics = std::fs::read_to_string(outcome.run_dir.join("metrics.csv")).unwrap_or_default();
    assert!(metrics.contains("train/irl_loss") && metrics.contains("train/effective_sample_size"));
    let mut loaded = load_agent(&outcome.run_dir, CheckpointKind::Final, None)?;
    assert_eq!(loaded.agent.algo_name(), "gcl");
    let mut env = deeprl_envs::make("CartPole-v1")?;
    let report = evaluate_agent(env.as_mut(), loaded.agent.as_mut(), 2, deeprl_algos::registry::eval_seed(0))?;
    assert_eq!(report.mean, outcome.eval.mean, "the reloaded policy evaluates as the run's final evaluation");
    // Without a demonstrations file the error names the key.
    request.overrides.clear();
    let err = train_request(&request).err().map(|e| e.to_string()).unwrap_or_default();
    assert!(err.contains("demo_path"), "{err:?}");
    std::fs::remove_dir_all(&root).ok();
    Ok(())
}

#[test]
fn save_and_load_restore_policy_reward_and_step() -> Result<()> {
    one_thread();
    let demos = expert_demos(2)?;
    let config = GclConfig { steps_per_iter: 256, ..GclConfig::default() };
    let mut agent = Gcl::with_demonstrations(config, deeprl_envs::make("CartPole-v1")?, &demos, 3)?;
    train(&mut agent, &mut TrainContext::in_memory(quiet(700)))?;
    let dir = std::env::temp_dir().join(format!("deeprl-gcl-ckpt-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    agent.save(&dir)?;
    let env_fn: deeprl_algos::common::EnvFn = std::sync::Arc::new(|| deeprl_envs::make("CartPole-v1"));
    let mut loaded = Gcl::load_from_factory(&dir, &env_fn)?;
    assert_eq!(loaded.step(), agent.step());
    assert_eq!(loaded.actor_critic().nets()[0].params(), agent.actor_critic().nets()[0].params());
    let obs = [0.01f32, -0.2, 0.03, 0.1];
    for a in [deeprl_core::Action::Discrete(0), deeprl_core::Action::Discrete(1)] {
        assert_eq!(loaded.learned_reward(&obs, &a)?, agent.learned_reward(&obs, &a)?);
    }
    std::fs::remove_dir_all(&dir).ok();
    Ok(())
}

#[test]
fn gcl_imitates_the_cartpole_expert() -> Result<()> {
    one_thread();
    let demos = expert_demos(10)?;
    // The zoo preset (`deeprl train gcl --env CartPole-v1`): the defaults and a 100k budget.
    let preset = zoo_preset("gcl", "CartPole-v1")?;
    let config: GclConfig = load_config(preset.as_ref(), None, &[])?;
    assert_eq!(config, GclConfig { total_steps: 100_000, ..GclConfig::default() });
    let mut agent = Gcl::with_demonstrations(config.clone(), deeprl_envs::make("CartPole-v1")?, &demos, 1)?;
    let mut ctx = TrainContext::in_memory(quiet(config.total_steps));
    let start = std::time::Instant::now();
    train(&mut agent, &mut ctx)?;
    eprintln!("GCL CartPole 100k: {:.2} s", start.elapsed().as_secs_f64());
    let mut eval_env = deeprl_envs::make("CartPole-v1")?;
    let report = evaluate_agent(eval_env.as_mut(), &mut agent, 20, 10_000)?;
    // Diagnostic: the learned reward of both actions in the first demonstrated state. On CartPole
    // most of what MaxEnt IRL learns is a positive per-step reward (longer trajectories are more
    // likely under exp(Σ r)), which the expert's 500-step episodes demand.
    let (obs, expert_action) = (&demos.obs()[..4], demos.actions()[0] as usize);
    let r_expert = agent.learned_reward(obs, &deeprl_core::Action::Discrete(expert_action))?;
    let r_other = agent.learned_reward(obs, &deeprl_core::Action::Discrete(1 - expert_action))?;
    eprintln!("GCL eval mean return {}; r(expert action) {r_expert:.3}, r(other) {r_other:.3}", report.mean);
    // Seeds 1, 2, 3 reach 500, 389 and 345 at 100k steps; 300 leaves room for platform noise.
    assert!(report.mean >= 300.0, "GCL CartPole eval return {} < 300", report.mean);
    Ok(())
}
