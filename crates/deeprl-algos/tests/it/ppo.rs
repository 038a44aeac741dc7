//! PPO: the clipped objective's gradients against hand-computed values and candle autograd,
//! checkpoints, and learning CartPole-v1 with RL-Zoo's preset.

use deeprl_algos::harness::callbacks::{TrainContext, TrainOptions, train};
use deeprl_algos::harness::evaluate::evaluate_agent;
use deeprl_algos::harness::{Agent, ProgressMode, Result};
use deeprl_algos::nets::actor_critic::{
    ActorCritic, LossCoefs, LossGrads, MinibatchView, NetOutputs, NetSpec, PolicyHead, PolicyObjective,
    actor_critic_gradients, bc_gradients,
};
use deeprl_algos::pg::ppo::{Ppo, PpoConfig};
use deeprl_nn::candle_core::{Device, Tensor, Var};
use deeprl_nn::{Categorical, DiagGaussian, Distribution};

fn quiet(total: u64) -> TrainOptions {
    let mut options = TrainOptions::new(total);
    options.progress = ProgressMode::Silent;
    options.stop_on_ctrl_c = false;
    options.save_final = false;
    options
}

fn one_thread() {
    // SAFETY: called at the start of each test, before any candle operation of this test; the
    // variables it sets are only read by candle.
    let _ = unsafe { deeprl_nn::set_num_threads(1) };
}

const NO_VALUE: LossCoefs = LossCoefs { vf_coef: 0.0, ent_coef: 0.0, clip_range_vf: None };

#[test]
fn clipped_objective_has_zero_gradient_where_the_ratio_is_clipped_in_the_advantage_direction() -> Result<()> {
    // Two actions, logits 0 (p = ½ each). old log-probs chosen so that the ratios are
    // r = ½ / p_old: 1.5 (A > 0, clipped), 1.5 (A < 0, not clipped), 0.5 (A < 0, clipped),
    // 0.5 (A > 0, not clipped), 1.1 (inside the range).
    let ratios = [1.5f32, 1.5, 0.5, 0.5, 1.1];
    let advantages = [2.0f32, -2.0, -1.0, 1.0, 3.0];
    let logits = vec![0.0f32; 10];
    let actions = [0.0f32, 1.0, 0.0, 1.0, 0.0];
    let old: Vec<f32> = ratios.iter().map(|r| 0.5f32.ln() - r.ln()).collect();
    let zeros = [0.0f32; 5];
    let batch = MinibatchView {
        actions: &actions,
        old_log_probs: &old,
        advantages: &advantages,
        old_values: &zeros,
        returns: &zeros,
    };
    let (mut d_head, mut d_values) = (vec![0.0f32; 10], vec![0.0f32; 5]);
    let stats = actor_critic_gradients(
        PolicyHead::Categorical { n: 2 },
        NetOutputs { head: &logits, log_std: &[], values: &zeros },
        &batch,
        PolicyObjective::Clipped { clip: 0.2 },
        &NO_VALUE,
        LossGrads { head: &mut d_head, log_std: &mut [], values: &mut d_values },
    )?;
    // Frozen samples: exactly zero gradient.
    assert_eq!(&d_head[0..2], &[0.0, 0.0]);
    assert_eq!(&d_head[4..6], &[0.0, 0.0]);
    // Others: ∂L/∂z_j = −(r A / B)(1[j = a] − ½).
    for (i, a) in [(1usize, 1usize), (3, 1), (4, 0)] {
        let g = -ratios[i] * advantages[i] / 5.0;
        for j in 0..2 {
            let expected = g * (if j == a { 1.0 } else { 0.0 } - 0.5);
            assert!(
                (d_head[i * 2 + j] - expected).abs() < 1e-6,
                "sample {i} logit {j}: {} vs {expected}",
                d_head[i * 2 + j]
            );
        }
    }
    // Loss: −mean(min(rA, clip(r)A)) = −(1.2·2 − 1.5·2 − 0.8·1 + 0.5·1 + 1.1·3)/5.
    let expected_loss = -(2.4 - 3.0 - 0.8 + 0.5 + 3.3) / 5.0;
    assert!((stats.policy_loss - expected_loss).abs() < 1e-6, "{} vs {expected_loss}", stats.policy_loss);
    assert!((stats.clip_fraction - 0.8).abs() < 1e-12, "4 of 5 ratios are outside 1 ± 0.2");
    Ok(())
}

/// Autograd's gradients w.r.t. the head outputs, the log-std and the values, and the loss.
type ReferenceGrads = (Vec<f32>, Vec<f32>, Vec<f32>, f32);

/// The same loss built from candle ops, differentiated by autograd.
fn candle_reference(
    head: PolicyHead,
    head_out: &[f32],
    log_std: &[f32],
    values: &[f32],
    batch: &MinibatchView<'_>,
    clip: f32,
    coefs: &LossCoefs,
) -> candle_core_result::R<ReferenceGrads> {
    let dev = Device::Cpu;
    let b = batch.old_log_probs.len();
    let k = head.out_dim();
    let out = Var::from_tensor(&Tensor::from_slice(head_out, (b, k), &dev)?)?;
    let v = Var::from_tensor(&Tensor::from_slice(values, b, &dev)?)?;
    let ls = Var::from_tensor(&Tensor::from_slice(
        if log_std.is_empty() { &[0.0f32] } else { log_std },
        log_std.len().max(1),
        &dev,
    )?)?;
    let (log_prob, entropy) = match head {
        PolicyHead::Categorical { .. } => {
            let dist = Categorical::from_logits(out.as_tensor()).map_err(candle_core_result::nn)?;
            let acts = Tensor::from_slice(batch.actions, b, &dev)?;
            (dist.log_prob(&acts).map_err(candle_core_result::nn)?, dist.entropy().map_err(candle_core_result::nn)?)
        }
        PolicyHead::Gaussian { dim } => {
            let dist = DiagGaussian::new(out.as_tensor(), ls.as_tensor()).map_err(candle_core_result::nn)?;
            let acts = Tensor::from_slice(batch.actions, (b, dim), &dev)?;
            (dist.log_prob(&acts).map_err(candle_core_result::nn)?, dist.entropy().map_err(candle_core_result::nn)?)
        }
    };
    let old = Tensor::from_slice(batch.old_log_probs, b, &dev)?;
    let adv = Tensor::from_slice(batch.advantages, b, &dev)?;
    let ratio = (log_prob - old)?.exp()?;
    let surr1 = (&ratio * &adv)?;
    let surr2 = (ratio.clamp(1.0 - clip, 1.0 + clip)? * &adv)?;
    let policy_loss = surr1.minimum(&surr2)?.mean_all()?.neg()?;
    let ret = Tensor::from_slice(batch.returns, b, &dev)?;
    let old_v = Tensor::from_slice(batch.old_values, b, &dev)?;
    let err = (v.as_tensor() - &ret)?.sqr()?;
    let value_loss = match coefs.clip_range_vf {
        Some(c) => {
            let clipped = (&old_v + (v.as_tensor() - &old_v)?.clamp(-c, c)?)?;
            err.maximum(&(clipped - &ret)?.sqr()?)?.mean_all()?
        }
        None => err.mean_all()?,
    };
    let loss = ((policy_loss + (value_loss * f64::from(coefs.vf_coef))?)?
        - (entropy.mean_all()? * f64::from(coefs.ent_coef))?)?;
    let grads = loss.backward()?;
    let read = |var: &Var| -> candle_core_result::R<Vec<f32>> {
        Ok(grads
            .get(var.as_tensor())
            .map(|g| g.flatten_all().and_then(|g| g.to_vec1()))
            .transpose()?
            .unwrap_or_default())
    };
    Ok((read(&out)?, read(&ls)?, read(&v)?, loss.to_scalar::<f32>()?))
}

mod candle_core_result {
    pub type R<T> = std::result::Result<T, Box<dyn std::error::Error>>;
    pub fn nn(e: deeprl_nn::NnError) -> Box<dyn std::error::Error> {
        Box::new(e)
    }
}

fn assert_close(what: &str, got: &[f32], want: &[f32], tol: f32) {
    assert_eq!(got.len(), want.len(), "{what}: lengths");
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        assert!((g - w).abs() <= tol * (1.0 + w.abs()), "{what}[{i}]: hand-derived {g}, autograd {w}");
    }
}

#[test]
fn hand_derived_gradients_match_candle_autograd() -> candle_core_result::R<()> {
    // A batch whose ratios fall on both sides of the clip range, with entropy and value clipping.
    let b = 6;
    let advantages = [1.5f32, -0.7, 0.3, -2.0, 0.9, -0.1];
    let old_values = [0.2f32, -0.4, 1.0, 0.0, 0.5, -1.0];
    let values = [0.5f32, -0.3, 0.2, 0.9, 0.45, -1.6];
    let returns = [1.0f32, 0.0, 0.1, -0.5, 0.4, -0.2];
    let old_log_probs = [-0.9f32, -0.2, -1.6, -0.7, -1.2, -0.4];
    let coefs = LossCoefs { vf_coef: 0.5, ent_coef: 0.03, clip_range_vf: Some(0.2) };
    // Categorical with 3 actions.
    let logits: Vec<f32> = (0..b * 3).map(|i| ((i * 7 % 11) as f32 - 5.0) * 0.3).collect();
    let actions = [0.0f32, 2.0, 1.0, 1.0, 0.0, 2.0];
    let batch = MinibatchView {
        actions: &actions,
        old_log_probs: &old_log_probs,
        advantages: &advantages,
        old_values: &old_values,
        returns: &returns,
    };
    let head = PolicyHead::Categorical { n: 3 };
    let (mut dh, mut dv) = (vec![0.0f32; b * 3], vec![0.0f32; b]);
    let stats = actor_critic_gradients(
        head,
        NetOutputs { head: &logits, log_std: &[], values: &values },
        &batch,
        PolicyObjective::Clipped { clip: 0.2 },
        &coefs,
        LossGrads { head: &mut dh, log_std: &mut [], values: &mut dv },
    )?;
    let (rh, _, rv, loss) = candle_reference(head, &logits, &[], &values, &batch, 0.2, &coefs)?;
    assert_close("categorical logits", &dh, &rh, 1e-5);
    assert_close("values", &dv, &rv, 1e-5);
    assert!((stats.total as f32 - loss).abs() < 1e-5, "loss {} vs {loss}", stats.total);
    assert!(stats.clip_fraction > 0.0 && stats.clip_fraction < 1.0, "the batch must exercise both branches");

    // Diagonal Gaussian with 2 action dims and a state-independent log-std.
    let means: Vec<f32> = (0..b * 2).map(|i| ((i * 5 % 7) as f32 - 3.0) * 0.4).collect();
    let log_std = [-0.3f32, 0.2];
    let actions: Vec<f32> = (0..b * 2).map(|i| ((i * 3 % 5) as f32 - 2.0) * 0.5).collect();
    let batch = MinibatchView { actions: &actions, ..batch };
    let head = PolicyHead::Gaussian { dim: 2 };
    let (mut dh, mut dl, mut dv) = (vec![0.0f32; b * 2], vec![0.0f32; 2], vec![0.0f32; b]);
    let stats = actor_critic_gradients(
        head,
        NetOutputs { head: &means, log_std: &log_std, values: &values },
        &batch,
        PolicyObjective::Clipped { clip: 0.2 },
        &coefs,
        LossGrads { head: &mut dh, log_std: &mut dl, values: &mut dv },
    )?;
    let (rh, rl, rv, loss) = candle_reference(head, &means, &log_std, &values, &batch, 0.2, &coefs)?;
    assert_close("gaussian means", &dh, &rh, 1e-4);
    assert_close("gaussian log_std", &dl, &rl, 1e-4);
    assert_close("values", &dv, &rv, 1e-5);
    assert!((stats.total as f32 - loss).abs() < 1e-4, "loss {} vs {loss}", stats.total);
    Ok(())
}

/// RL-Zoo's PPO preset for CartPole-v1.
fn zoo_cartpole() -> PpoConfig {
    PpoConfig {
        n_envs: 8,
        n_steps: 32,
        batch_size: 256,
        n_epochs: 20,
        gamma: 0.98,
        gae_lambda: 0.8,
        learning_rate: 1e-3,
        learning_rate_schedule: deeprl_algos::common::schedule::ScheduleKind::Linear,
        clip_range: 0.2,
        clip_range_schedule: deeprl_algos::common::schedule::ScheduleKind::Linear,
        ent_coef: 0.0,
        ..PpoConfig::default()
    }
}

#[test]
fn ppo_solves_cartpole_with_the_zoo_preset() -> Result<()> {
    one_thread();
    let env = deeprl_envs::make("CartPole-v1")?;
    let mut agent = Ppo::new(zoo_cartpole(), env, 1)?;
    let mut ctx = TrainContext::in_memory(quiet(100_000));
    let start = std::time::Instant::now();
    let summary = train(&mut agent, &mut ctx)?;
    eprintln!("PPO CartPole 100k: {:.2} s, {} episodes", start.elapsed().as_secs_f64(), summary.episodes);
    let mut eval_env = deeprl_envs::make("CartPole-v1")?;
    let report = evaluate_agent(eval_env.as_mut(), &mut agent, 20, 10_000)?;
    eprintln!("eval mean return {}", report.mean);
    assert!(report.mean >= 475.0, "PPO CartPole eval return {} < 475", report.mean);
    Ok(())
}

#[test]
fn checkpoint_restores_weights_normalisation_and_step() -> Result<()> {
    one_thread();
    let config =
        PpoConfig { n_envs: 2, n_steps: 64, batch_size: 64, n_epochs: 2, normalize_obs: true, ..zoo_cartpole() };
    let mut agent = Ppo::new(config, deeprl_envs::make("CartPole-v1")?, 5)?;
    let mut ctx = TrainContext::in_memory(quiet(1024));
    train(&mut agent, &mut ctx)?;
    let dir = std::env::temp_dir().join(format!("deeprl-ppo-ckpt-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    agent.save(&dir)?;
    let mut loaded = Ppo::load(&dir, deeprl_envs::make("CartPole-v1")?)?;
    assert_eq!(loaded.step(), agent.step());
    let (a, b) = (agent.obs_normalizer(), loaded.obs_normalizer());
    assert!(a.is_some() && a == b, "observation statistics restored: {a:?} vs {b:?}");
    // The normalisation is far from the identity after 1024 steps, so acting through the same
    // weights without it would differ on some of these observations.
    for k in 0..50 {
        let x = k as f32 * 0.01;
        let obs = [x - 0.2, 0.5 - x, 0.1 * x, x - 0.25];
        let (p, q) = (agent.act(&obs, true)?, loaded.act(&obs, true)?);
        assert_eq!(p, q, "observation {obs:?}");
    }
    assert_eq!(loaded.actor_critic().nets()[0].params(), agent.actor_critic().nets()[0].params());
    std::fs::remove_dir_all(&dir).ok();
    Ok(())
}

#[test]
fn kl_penalty_dual_update_raises_the_weight_when_the_kl_exceeds_its_target() -> Result<()> {
    one_thread();
    // A tiny KL target and a large learning rate: every update overshoots it, so λ grows.
    let config = PpoConfig {
        objective: deeprl_algos::pg::ppo::PpoObjective::KlPenalty,
        kl_target: 1e-6,
        kl_coef_init: 0.0,
        kl_coef_lr: 10.0,
        learning_rate: 3e-3,
        n_envs: 2,
        n_steps: 64,
        batch_size: 64,
        n_epochs: 4,
        ..PpoConfig::default()
    };
    let mut agent = Ppo::new(config, deeprl_envs::make("CartPole-v1")?, 2)?;
    let mut ctx = TrainContext::in_memory(quiet(512));
    train(&mut agent, &mut ctx)?;
    assert!(agent.kl_coef() > 0.0, "λ = {}", agent.kl_coef());
    Ok(())
}

#[test]
fn ppo_learns_pendulum_quickly() -> Result<()> {
    one_thread();
    let config = PpoConfig {
        n_envs: 4,
        n_steps: 1024,
        batch_size: 64,
        n_epochs: 10,
        gamma: 0.9,
        gae_lambda: 0.95,
        learning_rate: 1e-3,
        normalize_obs: false,
        ..PpoConfig::default()
    };
    let mut agent = Ppo::new(config, deeprl_envs::make("Pendulum-v1")?, 0)?;
    let mut ctx = TrainContext::in_memory(quiet(100_000));
    let start = std::time::Instant::now();
    train(&mut agent, &mut ctx)?;
    let mut eval_env = deeprl_envs::make("Pendulum-v1")?;
    let report = evaluate_agent(eval_env.as_mut(), &mut agent, 10, 10_000)?;
    eprintln!("PPO Pendulum 100k: {:.2} s, eval {}", start.elapsed().as_secs_f64(), report.mean);
    assert!(report.mean >= -600.0, "PPO Pendulum eval return {} < -600", report.mean);
    Ok(())
}

#[test]
fn imitation_loss_gradients_match_candle_autograd() -> candle_core_result::R<()> {
    let dev = Device::Cpu;
    let b = 5;
    let coef = 0.7f32;
    // Categorical, 3 actions.
    let logits: Vec<f32> = (0..b * 3).map(|i| ((i * 7 % 11) as f32 - 5.0) * 0.3).collect();
    let actions = [2.0f32, 0.0, 1.0, 1.0, 2.0];
    let (mut dh, mut dl) = (vec![0.0f32; b * 3], Vec::<f32>::new());
    let nll = bc_gradients(PolicyHead::Categorical { n: 3 }, &logits, &[], &actions, coef, &mut dh, &mut dl)?;
    let z = Var::from_tensor(&Tensor::from_slice(&logits, (b, 3), &dev)?)?;
    let lp = Categorical::from_logits(z.as_tensor())
        .map_err(candle_core_result::nn)?
        .log_prob(&Tensor::from_slice(&actions, b, &dev)?)
        .map_err(candle_core_result::nn)?;
    let loss = (lp.mean_all()?.neg()? * f64::from(coef))?;
    let grads = loss.backward()?;
    let want: Vec<f32> = grads.get(z.as_tensor()).ok_or("no logits gradient")?.flatten_all()?.to_vec1()?;
    assert_close("categorical imitation logits", &dh, &want, 1e-5);
    assert!((nll as f32 * coef - loss.to_scalar::<f32>()?).abs() < 1e-5, "loss {nll} vs {loss}");

    // Diagonal Gaussian, 2 dims.
    let means: Vec<f32> = (0..b * 2).map(|i| ((i * 5 % 7) as f32 - 3.0) * 0.4).collect();
    let log_std = [-0.3f32, 0.2];
    let actions: Vec<f32> = (0..b * 2).map(|i| ((i * 3 % 5) as f32 - 2.0) * 0.5).collect();
    let (mut dh, mut dl) = (vec![0.0f32; b * 2], vec![0.0f32; 2]);
    let nll = bc_gradients(PolicyHead::Gaussian { dim: 2 }, &means, &log_std, &actions, coef, &mut dh, &mut dl)?;
    let mu = Var::from_tensor(&Tensor::from_slice(&means, (b, 2), &dev)?)?;
    let ls = Var::from_tensor(&Tensor::from_slice(&log_std, 2, &dev)?)?;
    let lp = DiagGaussian::new(mu.as_tensor(), ls.as_tensor())
        .map_err(candle_core_result::nn)?
        .log_prob(&Tensor::from_slice(&actions, (b, 2), &dev)?)
        .map_err(candle_core_result::nn)?;
    let loss = (lp.mean_all()?.neg()? * f64::from(coef))?;
    let grads = loss.backward()?;
    let read = |v: &Var| -> candle_core_result::R<Vec<f32>> {
        Ok(grads.get(v.as_tensor()).ok_or("missing gradient")?.flatten_all()?.to_vec1()?)
    };
    assert_close("gaussian imitation means", &dh, &read(&mu)?, 1e-5);
    assert_close("gaussian imitation log_std", &dl, &read(&ls)?, 1e-5);
    assert!((nll as f32 * coef - loss.to_scalar::<f32>()?).abs() < 1e-4, "loss {nll} vs {loss}");
    Ok(())
}

/// The gradient buffers of `net`, copied.
fn grads_of(net: &mut ActorCritic) -> Vec<Vec<f32>> {
    let mut out = Vec::new();
    let _ = net.for_each_param(|_, _, g| {
        out.push(g.to_vec());
        Ok(())
    });
    out
}

#[test]
fn imitation_loss_backpropagates_like_finite_differences_and_adds_to_the_rl_gradient() -> Result<()> {
    let (obs_dim, b) = (3, 6);
    let obs: Vec<f32> = (0..b * obs_dim).map(|i| ((i * 5 % 13) as f32 - 6.0) * 0.2).collect();
    let coef = 0.7f32;
    for (head, actions, shared) in [
        (PolicyHead::Categorical { n: 3 }, vec![2.0f32, 0.0, 1.0, 1.0, 2.0, 0.0], false),
        (PolicyHead::Categorical { n: 3 }, vec![2.0f32, 0.0, 1.0, 1.0, 2.0, 0.0], true),
        (PolicyHead::Gaussian { dim: 2 }, (0..b * 2).map(|i| ((i * 3 % 5) as f32 - 2.0) * 0.5).collect(), false),
        (PolicyHead::Gaussian { dim: 2 }, (0..b * 2).map(|i| ((i * 3 % 5) as f32 - 2.0) * 0.5).collect(), true),
    ] {
        let spec = NetSpec {
            hidden: vec![8, 5],
            activation: deeprl_nn::Activation::Tanh,
            // torch's init: the 0.01 output gain of the orthogonal one would make the gradients tiny.
            ortho_init: false,
            log_std_init: -0.2,
            shared,
        };
        let mut net = ActorCritic::new(obs_dim, head, &spec, &mut deeprl_core::seeding::rng_from_seed(3), 1, b)?;
        net.enable_bc(b)?;
        net.zero_grads();
        let nll = net.accumulate_bc_grads(&obs, &actions, coef)?;
        let analytic = grads_of(&mut net);
        // The loss from the public log-probabilities, as a function of the parameters.
        let loss = |net: &mut ActorCritic| -> Result<f64> {
            let mut lp = vec![0.0f32; b];
            net.log_probs(&obs, &actions, &mut lp)?;
            Ok(-f64::from(coef) * lp.iter().map(|&x| f64::from(x)).sum::<f64>() / b as f64)
        };
        assert!((loss(&mut net)? - f64::from(coef) * nll).abs() < 1e-5, "{head:?}: loss and reported NLL");
        let eps = 1e-2f32;
        let mut checked = 0;
        for (k, buffer) in analytic.iter().enumerate() {
            for i in (0..buffer.len()).step_by(3) {
                let shift = |net: &mut ActorCritic, delta: f32| {
                    net.for_each_param(|kk, params, _| {
                        if kk == k {
                            params[i] += delta;
                        }
                        Ok(())
                    })
                };
                shift(&mut net, eps)?;
                let up = loss(&mut net)?;
                shift(&mut net, -2.0 * eps)?;
                let down = loss(&mut net)?;
                shift(&mut net, eps)?;
                let numeric = (up - down) / (2.0 * f64::from(eps));
                let got = f64::from(buffer[i]);
                assert!(
                    (got - numeric).abs() <= 2e-3 + 2e-2 * numeric.abs(),
                    "{head:?} shared={shared} buffer {k}[{i}]: hand {got}, finite differences {numeric}"
                );
                checked += 1;
            }
        }
        assert!(checked > 30, "checked {checked} coordinates");
        // The value network takes no gradient from the imitation term.
        let value_buffer = if shared { 2 } else { 1 };
        assert!(analytic[value_buffer].iter().all(|&g| g == 0.0), "{head:?}: value gradient");
        // A second call adds to the buffers instead of overwriting them.
        net.accumulate_bc_grads(&obs, &actions, coef)?;
        for (twice, once) in grads_of(&mut net).iter().zip(&analytic) {
            for (t, o) in twice.iter().zip(once) {
                assert!((t - 2.0 * o).abs() <= 1e-6 * (1.0 + o.abs()), "{head:?}: accumulation {t} vs 2 × {o}");
            }
        }
    }
    Ok(())
}

#[test]
fn clip_scale_measures_the_global_norm_and_clip_grad_norm_applies_it() -> Result<()> {
    let (obs_dim, b) = (3, 6);
    let obs: Vec<f32> = (0..b * obs_dim).map(|i| ((i * 5 % 13) as f32 - 6.0) * 0.2).collect();
    let actions: Vec<f32> = (0..b * 2).map(|i| ((i * 3 % 5) as f32 - 2.0) * 0.5).collect();
    let spec = NetSpec {
        hidden: vec![8, 5],
        activation: deeprl_nn::Activation::Tanh,
        ortho_init: false,
        log_std_init: -0.2,
        shared: false,
    };
    let head = PolicyHead::Gaussian { dim: 2 };
    let mut net = ActorCritic::new(obs_dim, head, &spec, &mut deeprl_core::seeding::rng_from_seed(5), 1, b)?;
    net.enable_bc(b)?;
    net.zero_grads();
    net.accumulate_bc_grads(&obs, &actions, 1.0)?;
    let before = grads_of(&mut net);
    let naive = before.iter().flatten().map(|&g| f64::from(g) * f64::from(g)).sum::<f64>().sqrt();
    assert!(naive > 0.0 && before.len() == 3, "policy, value and log-std buffers with a non-zero gradient");
    let (norm, scale) = net.clip_scale(naive * 2.0);
    assert!((norm - naive).abs() <= 1e-9 * naive, "norm {norm} vs {naive}");
    assert_eq!(scale, 1.0, "within the bound: no scaling");
    let max_norm = naive / 4.0;
    let (_, scale) = net.clip_scale(max_norm);
    assert!((f64::from(scale) - 0.25).abs() < 1e-6, "scale {scale}");
    assert_eq!(grads_of(&mut net), before, "clip_scale leaves the gradients alone");
    let reported = net.clip_grad_norm(max_norm);
    assert_eq!(reported, norm, "clip_grad_norm returns the norm before clipping");
    for (after, was) in grads_of(&mut net).iter().flatten().zip(before.iter().flatten()) {
        assert_eq!(after.to_bits(), (was * scale).to_bits(), "each value scaled by the factor");
    }
    let clipped = grads_of(&mut net).iter().flatten().map(|&g| f64::from(g) * f64::from(g)).sum::<f64>().sqrt();
    assert!((clipped - max_norm).abs() <= 1e-5 * max_norm, "clipped norm {clipped} vs {max_norm}");
    Ok(())
}
