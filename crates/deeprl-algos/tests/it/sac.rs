//! SAC: the squashed-Gaussian log-probability and its gradients against closed forms and
//! finite differences, the temperature loss, save/load, and learning on Pendulum-v1.

use crate::common;

use common::quiet;
use std::time::Instant;

use deeprl_algos::continuous::sac::{
    LOG_STD_MAX, Sac, SacConfig, SdeSample, SquashedSample, actor_output_grad, bc_loss_and_grad, sde_actor_grads,
    sde_sample, squashed_gaussian_sample, temperature_loss_and_grad,
};
use deeprl_algos::harness::Agent;
use deeprl_algos::harness::evaluate::evaluate_agent;
use deeprl_core::Action;
use deeprl_nn::candle_core::{Device, Tensor};
use deeprl_nn::{Distribution, TanhGaussian};

fn one_thread() {
    // SAFETY: called before any other thread of this test touches the environment.
    unsafe { deeprl_nn::set_num_threads(1) }.unwrap();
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

/// gSDE's actor loss mean_b(α log π − c·a) for a linear critic, with W = exp(L) ⊙ ε, in f64.
fn sde_loss(mean: &[f32], latent: &[f32], log_std: &[f32], eps: &[f32], c: &[f32], alpha: f32, act_dim: usize) -> f64 {
    let w: Vec<f32> = log_std.iter().zip(eps).map(|(l, e)| l.exp() * e).collect();
    let s2: Vec<f32> = log_std.iter().map(|l| (2.0 * l).exp()).collect();
    let rows = mean.len() / act_dim;
    let mut sample = SdeSample::new(rows, act_dim);
    sde_sample(mean, latent, &w, &s2, act_dim, &mut sample);
    let mut total = 0.0f64;
    for r in 0..rows {
        total += f64::from(alpha * sample.log_probs[r]);
        for j in 0..act_dim {
            total -= f64::from(c[r * act_dim + j] * sample.actions[r * act_dim + j]);
        }
    }
    total / rows as f64
}

#[test]
fn sde_log_prob_is_the_gaussian_of_the_feature_noise() {
    // One feature h = 2, L = ln 0.5 (σ = 1 after scaling by h), ε = 0.3, μ = 0.1: the noise is
    // h·σ_L·ε = 0.3, u = 0.4, σ² = h² σ_L² + 1e-6 = 1 + 1e-6.
    let (mean, latent, log_std, eps) = ([0.1f32], [2.0f32], [0.5f32.ln()], [0.3f32]);
    let w = [0.5 * eps[0]];
    let s2 = [0.25f32];
    let mut sample = SdeSample::new(1, 1);
    sde_sample(&mean, &latent, &w, &s2, 1, &mut sample);
    let u = 0.4f64;
    let var = 1.0 + 1e-6;
    let hand = -0.5 * 0.09 / var
        - 0.5 * f64::ln(var)
        - 0.5 * (2.0 * std::f64::consts::PI).ln()
        - (1.0 - u.tanh().powi(2)).ln();
    assert!((f64::from(sample.actions[0]) - u.tanh()).abs() < 1e-6);
    assert!((f64::from(sample.log_probs[0]) - hand).abs() < 1e-5, "{} vs {hand}", sample.log_probs[0]);
    assert!((sample.noise[0] - 0.3).abs() < 1e-6);
    let _ = log_std;
    // A mean beyond ±2 is clipped before the squash.
    sde_sample(&[5.0], &latent, &w, &s2, 1, &mut sample);
    assert!((sample.actions[0] - 2.3f32.tanh()).abs() < 1e-6);
}

#[test]
fn sde_gradients_match_finite_differences() {
    // Two rows, three features, two action dimensions; the second row's first mean is clipped.
    let act_dim = 2;
    let mean = [0.3f32, -0.6, 2.5, 0.1];
    let latent = [0.5f32, 0.0, 1.2, 0.8, 0.3, 0.6];
    let log_std = [-0.5f32, -1.0, 0.2, -0.3, -0.8, 0.1];
    let eps = [0.7f32, -1.1, 0.4, 0.9, -0.2, 1.3];
    let c = [1.5f32, -0.5, 0.7, 2.0];
    let alpha = 0.2f32;
    let w: Vec<f32> = log_std.iter().zip(&eps).map(|(l, e)| l.exp() * e).collect();
    let s2: Vec<f32> = log_std.iter().map(|l| (2.0 * l).exp()).collect();
    let mut sample = SdeSample::new(2, act_dim);
    sde_sample(&mean, &latent, &w, &s2, act_dim, &mut sample);
    let (mut grad_mean, mut grad_log_std) = ([0.0f32; 4], [0.0f32; 6]);
    sde_actor_grads(&mean, &latent, &w, &s2, &sample, &c, alpha, act_dim, &mut grad_mean, &mut grad_log_std);
    let h = 1e-3f32;
    for k in 0..4 {
        let (mut plus, mut minus) = (mean, mean);
        plus[k] += h;
        minus[k] -= h;
        let numeric = (sde_loss(&plus, &latent, &log_std, &eps, &c, alpha, act_dim)
            - sde_loss(&minus, &latent, &log_std, &eps, &c, alpha, act_dim))
            / (2.0 * f64::from(h));
        assert!((f64::from(grad_mean[k]) - numeric).abs() < 2e-3, "mean {k}: {} vs {numeric}", grad_mean[k]);
    }
    assert_eq!(grad_mean[2], 0.0, "a clipped mean gets no gradient");
    for k in 0..6 {
        let (mut plus, mut minus) = (log_std, log_std);
        plus[k] += h;
        minus[k] -= h;
        let numeric = (sde_loss(&mean, &latent, &plus, &eps, &c, alpha, act_dim)
            - sde_loss(&mean, &latent, &minus, &eps, &c, alpha, act_dim))
            / (2.0 * f64::from(h));
        assert!((f64::from(grad_log_std[k]) - numeric).abs() < 3e-3, "L {k}: {} vs {numeric}", grad_log_std[k]);
    }
}

/// RL-Zoo's gSDE preset on MountainCarContinuous-v0 (zoo/sac.toml; its full run is a
/// `deeprl bench` row) with a CI-sized minibatch: the `train_freq = gradient_steps = 32` rounds
/// start once the buffer holds a minibatch, the fixed temperature stays fixed, and the
/// exploration noise h(s) W is a deterministic function of the state between resamplings.
#[test]
fn sac_gsde_preset_trains_in_rounds_with_state_dependent_noise() {
    one_thread();
    let preset = deeprl_algos::harness::config::zoo_preset("sac", "MountainCarContinuous-v0").unwrap().unwrap();
    let mut config: SacConfig = deeprl_algos::harness::config::load_config(Some(&preset), None, &[]).unwrap();
    assert!(config.use_sde && !config.auto_ent_coef && config.train_freq == 32 && config.gradient_steps == 32);
    config.batch_size = 64;
    let env = deeprl_envs::make("MountainCarContinuous-v0").unwrap();
    let mut agent = Sac::new(config, env, 3).unwrap();
    agent.learn(640, &mut quiet(640)).unwrap();
    // Rounds at steps 64, 96, …, 640 (the one at 32 finds 32 < 64 transitions): 19 × 32.
    assert_eq!(agent.steps(), 640);
    assert_eq!(agent.updates(), 19 * 32);
    assert!((agent.alpha() - 0.1).abs() < 1e-6, "alpha {}", agent.alpha());
    let (obs, other) = ([-0.5f32, 0.01], [0.3f32, -0.04]);
    let noisy = agent.act(&obs, false).unwrap();
    assert_eq!(agent.act(&obs, false).unwrap(), noisy, "same state, same matrix W: same action");
    let mode = agent.act(&obs, true).unwrap();
    assert_ne!(noisy, mode, "the exploration noise is not zero");
    assert_ne!(agent.act(&other, false).unwrap(), noisy);
    let (Action::Continuous(a), Action::Continuous(m)) = (&noisy, &mode) else { panic!("continuous actions") };
    assert!(a[0].abs() <= 1.0 && m[0].abs() <= 1.0, "{a:?} {m:?} outside the bounds");
}

#[test]
fn demo_buffer_keeps_successors_and_fills_its_share_of_the_minibatch() {
    use deeprl_algos::imitation::{DemoStep, Demonstrations};
    use deeprl_algos::nets::critic::ActionScaler;
    use deeprl_algos::off_policy::collect::{DemoBuffer, demo_rows};
    use deeprl_core::buffers::Batch;
    let env = deeprl_envs::make("Pendulum-v1").unwrap();
    let mut demos = Demonstrations::for_env(env.as_ref(), "test");
    // Episode 1: three steps, truncated after the third (its successor is unknown: left out);
    // episode 2: two steps, terminated after the second.
    let rows: [(f32, bool, bool, bool); 5] = [
        (0.0, true, false, false),
        (1.0, false, false, false),
        (2.0, false, false, true),
        (3.0, true, false, false),
        (4.0, false, true, false),
    ];
    for (k, start, terminated, truncated) in rows {
        let action = deeprl_core::Action::Continuous(vec![k / 2.0 - 1.0]);
        let obs = [k, 0.0, 0.0];
        demos
            .push(DemoStep {
                obs: &obs,
                action: &action,
                reward: -k as f64,
                episode_start: start,
                terminated,
                truncated,
            })
            .unwrap();
    }
    let scaler = ActionScaler::from_space(env.action_space(), "sac", "Pendulum-v1").unwrap();
    let mut buffer = DemoBuffer::from_demonstrations(&demos, &scaler).unwrap();
    assert_eq!(buffer.len(), 4);
    let stored: Vec<(f32, f32, f32, bool)> = (0..4)
        .map(|i| {
            let t = buffer.buffer().get(i).unwrap();
            (t.obs[0], t.next_obs[0], t.action[0], t.terminated)
        })
        .collect();
    // Actions in the unit box: env action k/2 − 1 over bounds ±2.
    assert_eq!(
        stored,
        vec![(0.0, 1.0, -0.5, false), (1.0, 2.0, -0.25, false), (3.0, 4.0, 0.25, false), (4.0, 4.0, 0.5, true)]
    );
    assert_eq!(demo_rows(256, 0.25), 64);
    assert_eq!(demo_rows(4, 0.99), 3, "the agent's own data always takes part");
    // Appending: the batch keeps its agent rows and gains `rows` demonstration rows at the end.
    let mut batch = Batch::new();
    let agent_buffer = {
        let mut b = deeprl_core::buffers::ReplayBuffer::new(8, 3, 1).unwrap();
        b.add(&deeprl_core::buffers::Transition {
            obs: &[9.0, 9.0, 9.0],
            action: &[0.0],
            reward: 0.0,
            next_obs: &[9.0, 9.0, 9.0],
            terminated: false,
            truncated: false,
        })
        .unwrap();
        b
    };
    let mut rng = deeprl_core::seeding::SeedSequence::new(0).rng("t");
    agent_buffer.sample_into(3, &mut rng, &mut batch).unwrap();
    buffer.append_sample(5, &mut rng, &mut batch).unwrap();
    assert_eq!(batch.obs.len(), 8 * 3);
    assert_eq!(batch.rewards.len(), 8);
    assert!(batch.obs[..9].iter().all(|&v| v == 9.0));
    assert!(batch.obs.chunks(3).skip(3).all(|o| [0.0, 1.0, 3.0, 4.0].contains(&o[0])));
    // A demonstration file for another env is refused, naming the mismatch.
    let path = std::env::temp_dir().join(format!("deeprl-sac-demo-check-{}.safetensors", std::process::id()));
    demos.save(&path).unwrap();
    let mcc = deeprl_envs::make("MountainCarContinuous-v0").unwrap();
    let config = SacConfig { demo_path: Some(path.to_string_lossy().into_owned()), ..ci_config() };
    let err = Sac::new(config, mcc, 0).err().unwrap();
    assert!(err.to_string().contains("Pendulum-v1"), "{err}");
    std::fs::remove_file(&path).unwrap();
}

/// The BC loss of one row, for finite differences.
fn bc_loss_of(out: &[f32], actions: &[f32]) -> f64 {
    let mut grad = vec![0.0f32; out.len()];
    bc_loss_and_grad(out, actions, 1, 1.0, &mut grad)
}

#[test]
fn bc_loss_is_the_negative_log_likelihood_and_its_gradient_matches_finite_differences() {
    // −log π(a) at μ = atanh(a), log σ = 0: ½ log 2π + log(1 − a²).
    let a = 0.5f32;
    let loss = bc_loss_of(&[a.atanh(), 0.0], &[a]);
    let hand = 0.5 * (2.0 * std::f64::consts::PI).ln() + (1.0 - 0.25f64).ln();
    assert!((loss - hand).abs() < 1e-5, "{loss} vs {hand}");
    let out = [0.3f32, -0.4, -1.2, 0.5];
    let actions = [0.8f32, -0.3];
    let mut grad = [0.0f32; 4];
    let loss = bc_loss_and_grad(&out, &actions, 1, 2.0, &mut grad);
    assert!(loss.is_finite());
    let h = 1e-3f32;
    for k in 0..4 {
        let (mut plus, mut minus) = (out, out);
        plus[k] += h;
        minus[k] -= h;
        let numeric = 2.0 * (bc_loss_of(&plus, &actions) - bc_loss_of(&minus, &actions)) / (2.0 * f64::from(h));
        assert!((f64::from(grad[k]) - numeric).abs() < 2e-3, "output {k}: {} vs {numeric}", grad[k]);
    }
}

/// Energy-shaping swing-up for Pendulum-v1 (θ̈ = 15 sin θ + 3u): pump the energy
/// E = θ̇²/2 + 15 (cos θ − 1) towards 0 (dE/dt = 3uθ̇) with u = −E θ̇, then a PD balance near
/// the top; mean return about −120 to −136.
fn swing_up(obs: &[f32]) -> deeprl_algos::harness::Result<deeprl_core::Action> {
    let (c, s, theta_dot) = (obs[0], obs[1], obs[2]);
    let theta = s.atan2(c);
    let u = if c > 0.8 {
        -(10.0 * theta + 2.0 * theta_dot)
    } else {
        let energy = 0.5 * theta_dot * theta_dot + 15.0 * (c - 1.0);
        -energy * theta_dot
    };
    Ok(deeprl_core::Action::Continuous(vec![u.clamp(-2.0, 2.0)]))
}

#[test]
fn sac_learns_pendulum_with_swing_up_demonstrations() {
    // Measured (seed 1, learning_starts 200, demo_ratio 0.5): 2k steps plain −1074 / demos
    // −1055 (bc 1); 3k: −615 / −1199; 4k: −135 / −160. The demonstrations do not speed SAC up
    // here (plain SAC already learns Pendulum in ~4k steps), and bc_coef 0.1 gave −372 ± 447 at
    // 4k; this checks that training on a half-demonstration minibatch still learns (the BC term
    // is checked by the gradient test above).
    let mut env = deeprl_envs::make("Pendulum-v1").unwrap();
    let demos =
        deeprl_algos::imitation::record_episodes(env.as_mut(), 10, 500, "scripted:swing-up", &mut swing_up).unwrap();
    let returns = demos.episode_returns();
    let expert = returns.iter().sum::<f64>() / returns.len() as f64;
    assert!(expert > -200.0, "the scripted expert returns {expert}");
    let path = std::env::temp_dir().join(format!("deeprl-sac-demos-{}.safetensors", std::process::id()));
    demos.save(&path).unwrap();
    let config = SacConfig {
        learning_starts: 200,
        demo_path: Some(path.to_string_lossy().into_owned()),
        demo_ratio: 0.5,
        ..ci_config()
    };
    let (mean, _, agent) = train_and_eval(config, 4000, 1);
    std::fs::remove_file(&path).unwrap();
    assert_eq!(agent.demo_transitions(), 1990);
    assert!(mean >= -400.0, "SAC with demonstrations: eval {mean} after 4000 steps");
}
