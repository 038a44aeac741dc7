//! SAC: the squashed-Gaussian log-probability and its gradients against closed forms and
//! finite differences, the temperature loss, save/load, and learning on Pendulum-v1.

use std::time::Instant;

use deeprl_algos::continuous::sac::{
    LOG_STD_MAX, Sac, SacConfig, SquashedSample, actor_output_grad, squashed_gaussian_sample, temperature_loss_and_grad,
};
use deeprl_algos::harness::Agent;
use deeprl_algos::harness::callbacks::{TrainContext, TrainOptions};
use deeprl_algos::harness::evaluate::evaluate_agent;
use deeprl_algos::harness::progress::ProgressMode;
use deeprl_nn::candle_core::{Device, Tensor};
use deeprl_nn::{Distribution, TanhGaussian};

fn one_thread() {
    // SAFETY: called before any other thread of this test touches the environment.
    unsafe { deeprl_nn::set_num_threads(1) }.unwrap();
}

fn quiet(total: u64) -> TrainContext {
    let mut options = TrainOptions::new(total);
    options.progress = ProgressMode::Silent;
    options.stop_on_ctrl_c = false;
    options.save_final = false;
    TrainContext::in_memory(options)
}

#[test]
fn log_prob_at_the_mode_is_the_gaussian_density() {
    // μ = 0, log σ = 0, ε = 0: u = 0, a = 0, the tanh correction log(1 − 0) vanishes, so
    // log π = −½ log 2π.
    let (mut a, mut s, mut lp) = ([9.0f32], [9.0f32], [9.0f32]);
    squashed_gaussian_sample(&[0.0, 0.0], &[0.0], 1, &mut a, &mut s, &mut lp);
    assert_eq!(a[0], 0.0);
    assert_eq!(s[0], 1.0);
    assert!((lp[0] - (-0.918_938_5)).abs() < 1e-6, "{}", lp[0]);
}

#[test]
fn log_prob_matches_tanh_gaussian_distribution() {
    // Rows [μ₁ μ₂ | log σ₁ log σ₂] and draws ε; compare with deeprl_nn::TanhGaussian::log_prob of
    // the same actions (which inverts the squash), and with the hand formula.
    let out = [0.3f32, -1.2, -0.5, 0.4, 1.5, 0.2, -2.0, -0.1];
    let eps = [0.7f32, -0.3, -1.1, 0.9];
    let (mut a, mut s, mut lp) = ([0.0f32; 4], [0.0f32; 4], [0.0f32; 2]);
    squashed_gaussian_sample(&out, &eps, 2, &mut a, &mut s, &mut lp);
    let mean = Tensor::from_vec(vec![0.3f32, -1.2, 1.5, 0.2], (2, 2), &Device::Cpu).unwrap();
    let log_std = Tensor::from_vec(vec![-0.5f32, 0.4, -2.0, -0.1], (2, 2), &Device::Cpu).unwrap();
    let dist = TanhGaussian::new(&mean, &log_std).unwrap();
    let actions = Tensor::from_vec(a.to_vec(), (2, 2), &Device::Cpu).unwrap();
    let reference: Vec<f32> = dist.log_prob(&actions).unwrap().to_vec1().unwrap();
    for r in 0..2 {
        let mut hand = 0.0f64;
        for j in 0..2 {
            let (m, ls, e) = (f64::from(out[4 * r + j]), f64::from(out[4 * r + 2 + j]), f64::from(eps[2 * r + j]));
            let u = m + ls.exp() * e;
            hand += -0.5 * e * e - ls - 0.5 * (2.0 * std::f64::consts::PI).ln() - (1.0 - u.tanh().powi(2)).ln();
        }
        assert!((f64::from(lp[r]) - hand).abs() < 1e-4, "row {r}: {} vs hand {hand}", lp[r]);
        assert!((lp[r] - reference[r]).abs() < 2e-3, "row {r}: {} vs TanhGaussian {}", lp[r], reference[r]);
    }
}

/// The actor loss mean_b(α log π − c·a) for a linear critic Q = c·a, in f64.
fn actor_loss(out: &[f32], eps: &[f32], c: &[f32], alpha: f32) -> f64 {
    let (mut a, mut s, mut lp) = (vec![0.0f32; eps.len()], vec![0.0f32; eps.len()], vec![0.0f32; eps.len()]);
    squashed_gaussian_sample(out, eps, 1, &mut a, &mut s, &mut lp);
    let rows = eps.len();
    (0..rows).map(|r| f64::from(alpha * lp[r] - c[r] * a[r])).sum::<f64>() / rows as f64
}

#[test]
fn actor_gradient_matches_finite_differences() {
    // One action dimension, three rows; the last row's log σ is above the clamp, so its
    // gradient must be zero.
    let out = [0.4f32, -0.7, -1.0, 0.2, 0.1, LOG_STD_MAX + 0.5];
    let eps = [0.8f32, -0.4, 1.3];
    let c = [1.5f32, -0.5, 2.0];
    let alpha = 0.3f32;
    let (mut a, mut s, mut lp) = ([0.0f32; 3], [0.0f32; 3], [0.0f32; 3]);
    squashed_gaussian_sample(&out, &eps, 1, &mut a, &mut s, &mut lp);
    let mut grad = [0.0f32; 6];
    actor_output_grad(&SquashedSample { actor_out: &out, eps: &eps, actions: &a, stds: &s }, &c, alpha, 1, &mut grad);
    let h = 1e-3f32;
    for k in 0..6 {
        let (mut plus, mut minus) = (out, out);
        plus[k] += h;
        minus[k] -= h;
        let numeric = (actor_loss(&plus, &eps, &c, alpha) - actor_loss(&minus, &eps, &c, alpha)) / (2.0 * f64::from(h));
        assert!((f64::from(grad[k]) - numeric).abs() < 2e-3, "output {k}: analytic {} vs numeric {numeric}", grad[k]);
    }
    assert_eq!(grad[5], 0.0, "a clamped log σ gets no gradient");
}

#[test]
fn temperature_gradient_raises_alpha_when_entropy_is_too_low() {
    // Entropy −mean log π = −2 is below the target −1: the gradient on log α is
    // −mean(log π + H̄) = −1, negative, so gradient descent raises α.
    let (loss, grad) = temperature_loss_and_grad(0.2, &[2.5, 1.5], -1.0);
    assert!((grad - (-1.0)).abs() < 1e-6, "{grad}");
    assert!((loss - (-0.2)).abs() < 1e-6, "{loss}");
    // Entropy 3 is above the target: gradient −(−3 − 1) = 4, positive, so α shrinks.
    let (_, grad) = temperature_loss_and_grad(0.0, &[-3.0, -3.0], -1.0);
    assert!((grad - 4.0).abs() < 1e-6, "{grad}");
}

fn ci_config() -> SacConfig {
    SacConfig {
        learning_rate: 1e-3,
        learning_starts: 1000,
        batch_size: 128,
        buffer_size: 20_000,
        actor_hidden: vec![64, 64],
        critic_hidden: vec![64, 64],
        ..SacConfig::default()
    }
}

fn train_and_eval(config: SacConfig, steps: u64, seed: u64) -> (f64, f64, Sac) {
    one_thread();
    let env = deeprl_envs::make("Pendulum-v1").unwrap();
    let mut agent = Sac::new(config, env, seed).unwrap();
    let mut ctx = quiet(steps);
    let start = Instant::now();
    agent.learn(steps, &mut ctx).unwrap();
    let secs = start.elapsed().as_secs_f64();
    let mut eval_env = deeprl_envs::make("Pendulum-v1").unwrap();
    let report = evaluate_agent(eval_env.as_mut(), &mut agent, 10, 1000).unwrap();
    eprintln!("sac {steps} steps: {secs:.1} s, eval mean {:.1} ± {:.1}", report.mean, report.std);
    (report.mean, secs, agent)
}

#[test]
fn sac_learns_pendulum() {
    let steps: u64 = std::env::var("SAC_STEPS").ok().and_then(|s| s.parse().ok()).unwrap_or(8000);
    let (mean, _, _) = train_and_eval(ci_config(), steps, 1);
    assert!(mean >= -250.0, "SAC Pendulum-v1 eval mean return {mean} < -250");
}
