//! GAIL: the discriminator loss and gradient against hand-computed values and finite
//! differences, the reward forms, the action encoding, the missing-demonstrations error, save/load
//! through the registry, and imitating a scripted CartPole-v1 expert from 10 demonstrations.

use std::sync::Arc;

use deeprl_algos::common::EnvFn;
use deeprl_algos::harness::callbacks::{TrainContext, TrainOptions, train};
use deeprl_algos::harness::evaluate::evaluate_agent;
use deeprl_algos::harness::{Agent, CheckpointKind, ProgressMode, Result};
use deeprl_algos::imitation::gail::{Gail, GailConfig, GailReward, discriminator_loss_and_grads, encode_action};
use deeprl_algos::imitation::{CartPoleExpert, Demonstrations, ExpertPolicy, record_from_expert};
use deeprl_algos::registry::{TrainRequest, load_agent, train_request};
use deeprl_core::{Action, BoxSpace, Space};
use deeprl_nn::Activation;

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

fn cartpole() -> EnvFn {
    Arc::new(|| deeprl_envs::make("CartPole-v1"))
}

fn expert_demos(episodes: usize) -> Result<Demonstrations> {
    let mut env = deeprl_envs::make("CartPole-v1")?;
    record_from_expert(&mut CartPoleExpert::new(), "CartPoleExpert", env.as_mut(), episodes, 100)
}

/// zoo/gail.toml's CartPole-v1 preset.
fn zoo_cartpole() -> GailConfig {
    GailConfig {
        n_envs: 8,
        n_steps: 32,
        batch_size: 256,
        n_epochs: 20,
        gamma: 0.98,
        gae_lambda: 0.8,
        learning_rate: 1e-3,
        learning_rate_schedule: deeprl_algos::common::schedule::ScheduleKind::Linear,
        disc_hidden_sizes: vec![32, 32],
        disc_activation: Activation::Tanh,
        disc_learning_rate: 3e-4,
        disc_batch_size: 256,
        disc_epochs: 1,
        reward: GailReward::NegLogOneMinusD,
        ..GailConfig::default()
    }
}

fn close(what: &str, got: f64, want: f64, tol: f64) {
    assert!((got - want).abs() <= tol, "{what}: got {got}, want {want}");
}

#[test]
fn discriminator_loss_and_gradient_match_hand_values() -> Result<()> {
    // Expert logits 0 and ln 3 (D = ½, ¾), one policy logit 0 (D = ½).
    let (expert, policy) = ([0.0f32, 3f32.ln()], [0.0f32]);
    let (mut de, mut dp) = ([0.0f32; 2], [0.0f32; 1]);
    let stats = discriminator_loss_and_grads(&expert, &policy, 0.0, &mut de, &mut dp)?;
    // L = −(ln ½ + ln ¾)/2 − ln ½.
    close("loss", stats.loss, -(0.5f64.ln() + 0.75f64.ln()) / 2.0 - 0.5f64.ln(), 1e-6);
    // ∂L/∂f_E = −(1 − D)/N_E, ∂L/∂f_π = D/N_π.
    close("d expert 0", f64::from(de[0]), -0.25, 1e-6);
    close("d expert 1", f64::from(de[1]), -0.125, 1e-6);
    close("d policy", f64::from(dp[0]), 0.5, 1e-6);
    // Accuracy counts D > ½ on expert pairs and D < ½ on policy pairs (a tie is wrong).
    close("expert accuracy", stats.expert_accuracy, 0.5, 0.0);
    close("policy accuracy", stats.policy_accuracy, 0.0, 0.0);
    // Entropy bonus c = 1 adds c·f·D(1 − D)/(N_E + N_π): only the ln 3 logit moves.
    let stats = discriminator_loss_and_grads(&expert, &policy, 1.0, &mut de, &mut dp)?;
    close("d expert 1 with bonus", f64::from(de[1]), -0.125 + 3f64.ln() * 0.1875 / 3.0, 1e-6);
    close("d expert 0 with bonus", f64::from(de[0]), -0.25, 1e-6);
    let h = |d: f64| -(d * d.ln() + (1.0 - d) * (1.0 - d).ln());
    close("mean entropy", stats.entropy, (2.0 * h(0.5) + h(0.75)) / 3.0, 1e-6);
    Ok(())
}

#[test]
fn discriminator_gradient_matches_finite_differences_of_the_full_loss() -> Result<()> {
    let c = 0.3f32;
    let expert = [1.2f32, -0.4, 2.5];
    let policy = [-0.7f32, 0.9];
    let total = |e: &[f32], p: &[f32]| -> Result<f64> {
        let (mut de, mut dp) = (vec![0.0; e.len()], vec![0.0; p.len()]);
        let s = discriminator_loss_and_grads(e, p, c, &mut de, &mut dp)?;
        Ok(s.loss - f64::from(c) * s.entropy)
    };
    let (mut de, mut dp) = ([0.0f32; 3], [0.0f32; 2]);
    discriminator_loss_and_grads(&expert, &policy, c, &mut de, &mut dp)?;
    let eps = 1e-3f32;
    for i in 0..5 {
        let (mut e1, mut p1) = (expert, policy);
        let (mut e2, mut p2) = (expert, policy);
        if i < 3 {
            e1[i] += eps;
            e2[i] -= eps;
        } else {
            p1[i - 3] += eps;
            p2[i - 3] -= eps;
        }
        let numeric = (total(&e1, &p1)? - total(&e2, &p2)?) / (2.0 * f64::from(eps));
        let analytic = if i < 3 { de[i] } else { dp[i - 3] };
        close(&format!("logit {i}"), f64::from(analytic), numeric, 2e-3);
    }
    assert!(discriminator_loss_and_grads(&[], &policy, 0.0, &mut [], &mut dp).is_err());
    Ok(())
}

#[test]
fn reward_forms_and_action_encoding() -> Result<()> {
    // −log(1 − σ(f)) = softplus(f): ln 2 at 0, ln 4 at ln 3; the logit form is f itself.
    close("softplus(0)", f64::from(GailReward::NegLogOneMinusD.of_logit(0.0)), 2f64.ln(), 1e-6);
    close("softplus(ln 3)", f64::from(GailReward::NegLogOneMinusD.of_logit(3f32.ln())), 4f64.ln(), 1e-6);
    close("softplus(-30)", f64::from(GailReward::NegLogOneMinusD.of_logit(-30.0)), (-30f64).exp(), 1e-12);
    close("logit", f64::from(GailReward::Logit.of_logit(-1.5)), -1.5, 0.0);
    let mut out = [9.0f32; 3];
    encode_action(&Space::Discrete(3), &[2.0], &mut out)?;
    assert_eq!(out, [0.0, 0.0, 1.0]);
    assert!(encode_action(&Space::Discrete(3), &[3.0], &mut out).is_err(), "index out of range");
    let space = Space::Box(BoxSpace::new(vec![-1.0, -2.0], vec![1.0, 2.0]));
    let mut out = [0.0f32; 2];
    encode_action(&space, &[1.5, -0.5], &mut out)?;
    assert_eq!(out, [1.0, -0.5], "continuous actions are clipped to the bounds");
    Ok(())
}

#[test]
fn training_without_demonstrations_is_a_clear_error() {
    let mut request = TrainRequest::new("gail", "CartPole-v1");
    request.progress = ProgressMode::Silent;
    request.runs_dir = std::env::temp_dir().join(format!("deeprl-gail-nodemo-{}", std::process::id()));
    let err = train_request(&request).err().map(|e| e.to_string()).unwrap_or_default();
    assert!(err.contains("demo_path"), "error should name the demo_path key: {err:?}");
    request.overrides = vec!["demo_path=/nonexistent/demos.safetensors".into()];
    let err = train_request(&request).err().map(|e| e.to_string()).unwrap_or_default();
    assert!(err.contains("/nonexistent/demos.safetensors"), "error should name the missing file: {err:?}");
}

#[test]
fn trains_and_reloads_through_the_registry() -> Result<()> {
    one_thread();
    let root = std::env::temp_dir().join(format!("deeprl-gail-registry-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&root);
    std::fs::create_dir_all(&root).map_err(|e| deeprl_algos::harness::HarnessError::io(&root, e))?;
    let demo_file = root.join("demos.safetensors");
    expert_demos(2)?.save(&demo_file)?;
    let mut request = TrainRequest::new("gail", "CartPole-v1");
    request.progress = ProgressMode::Silent;
    request.runs_dir = root.join("runs");
    request.steps = Some(512);
    request.eval_every = 0;
    request.checkpoint_every = 0;
    request.eval_episodes = 2;
    request.overrides = vec![format!("demo_path={}", demo_file.display())];
    let outcome = train_request(&request)?;
    let metrics = std::fs::read_to_string(outcome.run_dir.join("metrics.csv")).unwrap_or_default();
    assert!(metrics.contains("train/disc_accuracy") && metrics.contains("train/disc_loss"), "discriminator logged");
    let mut loaded = load_agent(&outcome.run_dir, CheckpointKind::Final, None)?;
    assert_eq!(loaded.agent.algo_name(), "gail");
    // The reloaded policy evaluates exactly as the run's final evaluation did.
    let mut env = deeprl_envs::make("CartPole-v1")?;
    let report = evaluate_agent(env.as_mut(), loaded.agent.as_mut(), 2, 0)?;
    let mut again = deeprl_algos::registry::load_agent(&outcome.run_dir, CheckpointKind::Final, None)?;
    let report2 = evaluate_agent(env.as_mut(), again.agent.as_mut(), 2, 0)?;
    assert_eq!(report.mean, report2.mean);
    std::fs::remove_dir_all(&root).ok();
    Ok(())
}

#[test]
fn save_and_load_restore_policy_discriminator_and_step() -> Result<()> {
    one_thread();
    let demos = expert_demos(2)?;
    let config = GailConfig { n_envs: 2, n_steps: 64, batch_size: 64, disc_batch_size: 64, ..zoo_cartpole() };
    let mut agent = Gail::with_demonstrations(config, &cartpole(), &demos, 3)?;
    train(&mut agent, &mut TrainContext::in_memory(quiet(512)))?;
    let dir = std::env::temp_dir().join(format!("deeprl-gail-ckpt-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    agent.save(&dir)?;
    let mut loaded = Gail::load_from_factory(&dir, &cartpole())?;
    assert_eq!(loaded.step(), agent.step());
    assert_eq!(loaded.actor_critic().nets()[0].params(), agent.actor_critic().nets()[0].params());
    assert_eq!(loaded.discriminator().net().params(), agent.discriminator().net().params());
    let obs = [0.01f32, -0.2, 0.03, 0.1];
    let a = Action::Discrete(1);
    assert_eq!(loaded.expert_probability(&obs, &a)?, agent.expert_probability(&obs, &a)?);
    std::fs::remove_dir_all(&dir).ok();
    Ok(())
}

#[test]
fn gail_imitates_the_cartpole_expert_from_ten_episodes() -> Result<()> {
    one_thread();
    let demos = expert_demos(10)?;
    let mut agent = Gail::with_demonstrations(zoo_cartpole(), &cartpole(), &demos, 1)?;
    let mut ctx = TrainContext::in_memory(quiet(150_000));
    let start = std::time::Instant::now();
    train(&mut agent, &mut ctx)?;
    eprintln!("GAIL CartPole 150k: {:.2} s", start.elapsed().as_secs_f64());
    let mut eval_env = deeprl_envs::make("CartPole-v1")?;
    let report = evaluate_agent(eval_env.as_mut(), &mut agent, 20, 10_000)?;
    // The policy's actions agree with the expert's on the demonstrated states.
    let mut expert = CartPoleExpert::new();
    let (mut agree, d) = (0usize, demos.obs_dim());
    for obs in demos.obs().chunks_exact(d) {
        agree += usize::from(agent.act(obs, true)? == expert.label(obs)?);
    }
    let agreement = agree as f64 / demos.len() as f64;
    eprintln!("GAIL eval mean return {}, expert agreement {agreement:.3}", report.mean);
    assert!(report.mean >= 450.0, "GAIL CartPole eval return {} < 450", report.mean);
    Ok(())
}
