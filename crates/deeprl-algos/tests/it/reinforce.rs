//! REINFORCE: learning on CartPole, variance reduction of reward-to-go + baseline, the
//! pseudo-loss gradient, rewards-to-go, checkpoints and resume.

use std::sync::Arc;

use deeprl_algos::common::EnvFn;
use deeprl_algos::harness::config::zoo_preset;
use deeprl_algos::harness::{Agent, TrainContext, TrainOptions, evaluate_agent, load_config, train};
use deeprl_algos::harness::{ProgressMode, Result};
use deeprl_algos::nets::policy::PolicyNet;
use deeprl_algos::pg::reinforce::{
    Baseline, Reinforce, ReinforceConfig, episode_returns, per_decision_weights, pseudo_loss, rewards_to_go,
};
use deeprl_core::Space;
use deeprl_core::seeding::SeedSequence;
use deeprl_nn::{Activation, MlpInit, ParamStore};

fn threads() {
    // SAFETY: called before any other thread of this test binary touches the environment
    // variables candle reads (the call is idempotent).
    let _ = unsafe { deeprl_nn::set_num_threads(1) };
}

fn cartpole() -> EnvFn {
    Arc::new(|| deeprl_envs::make("CartPole-v1"))
}

fn quiet(total: u64) -> TrainOptions {
    let mut o = TrainOptions::new(total);
    o.progress = ProgressMode::Silent;
    o.stop_on_ctrl_c = false;
    o
}

#[test]
fn reinforce_solves_cartpole_with_reward_to_go_and_value_baseline() -> Result<()> {
    threads();
    let preset = zoo_preset("reinforce", "CartPole-v1")?;
    let config: ReinforceConfig = load_config(preset.as_ref(), None, &[])?;
    assert!(config.reward_to_go);
    assert_eq!(config.baseline, Baseline::Value);
    let total = config.total_steps;
    let mut agent = Reinforce::new(config, &cartpole(), 1)?;
    let mut ctx = TrainContext::in_memory(quiet(total));
    train(&mut agent, &mut ctx)?;
    let mut env = deeprl_envs::make("CartPole-v1")?;
    let report = evaluate_agent(env.as_mut(), &mut agent, 10, 12_345)?;
    assert!(report.mean >= 475.0, "evaluation return {} after {} steps", report.mean, agent.num_steps());
    Ok(())
}

#[test]
fn rewards_to_go_discount_within_episodes_and_bootstrap_cuts() {
    // Two episodes: [1, 1, 1] ends at a terminal state; [1, 1] is cut and bootstrapped from 2.
    let rewards = [1.0, 1.0, 1.0, 1.0, 1.0];
    let ends = [false, false, true, false, true];
    let bootstrap = [0.0, 0.0, 0.0, 0.0, 2.0];
    let mut rtg = [0.0; 5];
    rewards_to_go(&rewards, &ends, &bootstrap, 0.5, &mut rtg);
    // 1 + 0.5 (1 + 0.5·1) = 1.75; 1 + 0.5·2 = 2; 1 + 0.5·2 = 2.
    assert_eq!(rtg, [1.75, 1.5, 1.0, 2.0, 2.0]);
    let mut whole = [0.0; 5];
    episode_returns(&rtg, &ends, &mut whole);
    assert_eq!(whole, [1.75, 1.75, 1.75, 2.0, 2.0]);
}

#[test]
fn per_decision_importance_weights_multiply_ratios_within_an_episode() {
    let ln = |x: f32| x.ln();
    // Ratios 2, 2, 1 in the first episode, 3 in the second; clipped at 3.5.
    let log_new = [ln(2.0), ln(2.0), 0.0, ln(3.0)];
    let log_old = [0.0; 4];
    let ends = [false, false, true, true];
    let mut w = [0.0; 4];
    per_decision_weights(&log_new, &log_old, &ends, 3.5, &mut w);
    let expected = [2.0, 3.5, 3.5, 3.0];
    for (a, b) in w.iter().zip(expected) {
        assert!((a - b).abs() < 1e-5, "{w:?} vs {expected:?}");
    }
}

/// softmax of a row.
fn softmax(z: &[f32]) -> Vec<f64> {
    let m = z.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let e: Vec<f64> = z.iter().map(|&x| f64::from(x - m).exp()).collect();
    let s: f64 = e.iter().sum();
    e.into_iter().map(|x| x / s).collect()
}

#[test]
fn pseudo_loss_gradient_equals_hand_computed_sum_of_grad_log_pi_times_advantage() -> Result<()> {
    threads();
    // A linear categorical policy: logits = W s + b, W [2, 3].
    let mut store = ParamStore::cpu();
    let mut rng = SeedSequence::new(7).rng("test");
    let init = MlpInit::Orthogonal { hidden_gain: 1.0, output_gain: 1.0 };
    let policy = PolicyNet::new(&mut store, "pi", 3, &Space::Discrete(2), &[], Activation::Tanh, init, &mut rng)?;
    let obs = [0.5f32, -1.0, 2.0, 1.5, 0.25, -0.75, -2.0, 1.0, 0.5];
    let actions = [0.0f32, 1.0, 1.0];
    let adv = [1.5f32, -0.5, 2.0];
    let obs_t = policy.obs_tensor(&obs, 3)?;
    let act_t = policy.actions_tensor(&actions, 3)?;
    let loss = pseudo_loss(&policy.log_prob(&obs_t, &act_t)?, &adv)?;
    let grads = loss.backward().map_err(|e| deeprl_algos::harness::HarnessError::algorithm("backward", e))?;
    let w_var = store.get("pi.0.weight").expect("weight registered");
    let b_var = store.get("pi.0.bias").expect("bias registered");
    let w: Vec<Vec<f32>> = w_var.as_tensor().to_vec2().expect("weight values");
    let b: Vec<f32> = b_var.as_tensor().to_vec1().expect("bias values");
    let gw: Vec<Vec<f32>> = grads.get(w_var.as_tensor()).expect("weight gradient").to_vec2().expect("values");
    let gb: Vec<f32> = grads.get(b_var.as_tensor()).expect("bias gradient").to_vec1().expect("values");
    // d/dθ of −(1/B) Σ_t A_t log π(a_t|s_t) with ∂ log π(a|s)/∂z_k = 1[k = a] − p_k.
    let mut ew = [[0.0f64; 3]; 2];
    let mut eb = [0.0f64; 2];
    for t in 0..3 {
        let s = &obs[t * 3..t * 3 + 3];
        let z: Vec<f32> = (0..2).map(|k| (0..3).map(|j| w[k][j] * s[j]).sum::<f32>() + b[k]).collect();
        let p = softmax(&z);
        for k in 0..2 {
            let dz = (if actions[t] as usize == k { 1.0 } else { 0.0 }) - p[k];
            let c = -f64::from(adv[t]) * dz / 3.0;
            eb[k] += c;
            for j in 0..3 {
                ew[k][j] += c * f64::from(s[j]);
            }
        }
    }
    for k in 0..2 {
        assert!((f64::from(gb[k]) - eb[k]).abs() < 1e-5, "bias {k}: {} vs {}", gb[k], eb[k]);
        for j in 0..3 {
            assert!((f64::from(gw[k][j]) - ew[k][j]).abs() < 1e-5, "W[{k}][{j}]: {} vs {}", gw[k][j], ew[k][j]);
        }
    }
    Ok(())
}

#[test]
fn pseudo_loss_gradient_of_a_gaussian_policy_matches_the_closed_form() -> Result<()> {
    threads();
    // A linear Gaussian policy over one action: μ = w·s + b, log σ a parameter (0 at init).
    let mut store = ParamStore::cpu();
    let mut rng = SeedSequence::new(3).rng("test");
    let space = Space::Box(deeprl_core::space::BoxSpace::uniform(-1.0, 1.0, &[1]));
    let init = MlpInit::Orthogonal { hidden_gain: 1.0, output_gain: 1.0 };
    let policy = PolicyNet::new(&mut store, "pi", 2, &space, &[], Activation::Tanh, init, &mut rng)?;
    let obs = [1.0f32, -0.5, 0.25, 2.0];
    let actions = [0.3f32, -1.2];
    let adv = [2.0f32, -1.0];
    let loss =
        pseudo_loss(&policy.log_prob(&policy.obs_tensor(&obs, 2)?, &policy.actions_tensor(&actions, 2)?)?, &adv)?;
    let grads = loss.backward().map_err(|e| deeprl_algos::harness::HarnessError::algorithm("backward", e))?;
    let w: Vec<Vec<f32>> = store.get("pi.0.weight").expect("weight").as_tensor().to_vec2().expect("values");
    let b: Vec<f32> = store.get("pi.0.bias").expect("bias").as_tensor().to_vec1().expect("values");
    let log_std = store.get("pi.log_std").expect("log_std");
    let g_log_std: Vec<f32> = grads.get(log_std.as_tensor()).expect("log_std gradient").to_vec1().expect("values");
    let g_b: Vec<f32> =
        grads.get(store.get("pi.0.bias").expect("bias").as_tensor()).expect("bias gradient").to_vec1().expect("values");
    // σ = 1: ∂ log N/∂μ = (a − μ), ∂ log N/∂ log σ = (a − μ)² − 1.
    let (mut eb, mut es) = (0.0f64, 0.0f64);
    for t in 0..2 {
        let mu = w[0][0] * obs[2 * t] + w[0][1] * obs[2 * t + 1] + b[0];
        let d = f64::from(actions[t] - mu);
        eb += -f64::from(adv[t]) * d / 2.0;
        es += -f64::from(adv[t]) * (d * d - 1.0) / 2.0;
    }
    assert!((f64::from(g_b[0]) - eb).abs() < 1e-5, "bias: {} vs {eb}", g_b[0]);
    assert!((f64::from(g_log_std[0]) - es).abs() < 1e-5, "log_std: {} vs {es}", g_log_std[0]);
    Ok(())
}

/// Trace of the covariance of gradient samples (sum of per-coordinate variances).
fn covariance_trace(samples: &[Vec<f32>]) -> f64 {
    let n = samples.len() as f64;
    let dim = samples[0].len();
    (0..dim)
        .map(|j| {
            let mean = samples.iter().map(|s| f64::from(s[j])).sum::<f64>() / n;
            samples.iter().map(|s| (f64::from(s[j]) - mean).powi(2)).sum::<f64>() / (n - 1.0)
        })
        .sum()
}

fn estimator(reward_to_go: bool, baseline: Baseline) -> ReinforceConfig {
    ReinforceConfig {
        num_envs: 4,
        steps_per_batch: 400,
        reward_to_go,
        baseline,
        normalize_advantages: false,
        value_steps: 50,
        value_learning_rate: 0.01,
        ..ReinforceConfig::default()
    }
}

#[test]
fn reward_to_go_with_baseline_has_lower_gradient_variance_than_the_plain_estimator() -> Result<()> {
    threads();
    // Same seed: the same initial policy and, batch k, the same episodes for every estimator.
    let samples = |config: ReinforceConfig, warmup_value: usize| -> Result<Vec<Vec<f32>>> {
        let mut agent = Reinforce::new(config, &cartpole(), 5)?;
        for _ in 0..warmup_value {
            agent.sample_gradient()?;
            agent.fit_value()?;
        }
        (0..40).map(|_| agent.sample_gradient()).collect()
    };
    let plain = covariance_trace(&samples(estimator(false, Baseline::None), 0)?);
    let mean_baseline = covariance_trace(&samples(estimator(true, Baseline::Mean), 0)?);
    let value_baseline = covariance_trace(&samples(estimator(true, Baseline::Value), 20)?);
    eprintln!("covariance traces: plain {plain}, rtg+mean {mean_baseline}, rtg+value {value_baseline}");
    assert!(mean_baseline / plain < 0.7, "reward-to-go + mean baseline: {mean_baseline} vs plain {plain}");
    assert!(value_baseline / plain < 0.7, "reward-to-go + value baseline: {value_baseline} vs plain {plain}");
    Ok(())
}

#[test]
fn resumed_training_matches_uninterrupted_training_bit_for_bit() -> Result<()> {
    threads();
    let config = || ReinforceConfig { num_envs: 4, steps_per_batch: 1000, ..ReinforceConfig::default() };
    let mut straight = Reinforce::new(config(), &cartpole(), 11)?;
    train(&mut straight, &mut TrainContext::in_memory(quiet(4000)))?;

    let dir = std::env::temp_dir().join(format!("deeprl-reinforce-resume-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("temp dir");
    let mut first = Reinforce::new(config(), &cartpole(), 11)?;
    train(&mut first, &mut TrainContext::in_memory(quiet(2000)))?;
    first.save(&dir)?;
    let mut resumed = Reinforce::load(&dir, &cartpole())?;
    assert_eq!(resumed.num_steps(), 2000);
    let mut options = quiet(4000);
    options.start_step = 2000;
    train(&mut resumed, &mut TrainContext::in_memory(options))?;
    let _ = std::fs::remove_dir_all(&dir);

    assert_eq!(resumed.num_steps(), straight.num_steps());
    let (a, b) = (straight.flat_policy_params()?, resumed.flat_policy_params()?);
    assert!(a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()), "weights differ after resume");
    // The value baseline and the optimiser state went through the checkpoint too: one more
    // update from each gives identical weights again.
    train(&mut straight, &mut TrainContext::in_memory(quiet(5000)))?;
    let mut options = quiet(5000);
    options.start_step = 4000;
    train(&mut resumed, &mut TrainContext::in_memory(options))?;
    let (a, b) = (straight.flat_policy_params()?, resumed.flat_policy_params()?);
    assert!(a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()), "weights differ one update later");
    Ok(())
}

#[test]
fn gaussian_policy_trains_on_whole_episode_batches() -> Result<()> {
    threads();
    // Pendulum takes far longer than a unit test to solve with REINFORCE: this checks that a
    // Box action space trains end to end in whole-episode batches with off-policy epochs, that
    // the log-std parameter is trained, and that the deterministic policy evaluates.
    let env: EnvFn = Arc::new(|| deeprl_envs::make("Pendulum-v1"));
    let config = ReinforceConfig { num_envs: 2, episodes_per_batch: 2, policy_epochs: 2, ..ReinforceConfig::default() };
    let mut agent = Reinforce::new(config, &env, 2)?;
    train(&mut agent, &mut TrainContext::in_memory(quiet(1600)))?;
    assert_eq!(agent.num_steps(), 1600, "4 batches of 2 episodes of 200 steps");
    let log_std: Vec<f32> = agent.params().get("pi.log_std").expect("log_std").as_tensor().to_vec1().expect("values");
    assert!(log_std[0] != 0.0, "log-std did not move");
    let mut env = deeprl_envs::make("Pendulum-v1")?;
    let report = evaluate_agent(env.as_mut(), &mut agent, 1, 0)?;
    assert!(report.mean.is_finite() && report.lengths == vec![200]);
    Ok(())
}
