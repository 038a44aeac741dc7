//! Online one-step actor-critic: the TD(0) critic step and the actor step against hand-derived
//! values, learning CartPole-v1, checkpoints.

use crate::common;

use common::{one_thread, quiet_options as quiet};
use deeprl_algos::harness::callbacks::{EvalCallback, TrainContext, train};
use deeprl_algos::harness::evaluate::evaluate_agent;
use deeprl_algos::harness::{Agent, Result};
use deeprl_algos::pg::online_ac::{OnlineAc, OnlineAcConfig, TransitionBatch};

/// Linear actor and critic with plain SGD, so one step has a closed form.
fn linear_sgd(actor_lr: f64, critic_lr: f64, gamma: f64) -> OnlineAcConfig {
    OnlineAcConfig {
        hidden_sizes: vec![],
        optimizer: deeprl_algos::pg::online_ac::OnlineAcOptimizer::Sgd,
        actor_learning_rate: actor_lr,
        critic_learning_rate: critic_lr,
        gamma,
        ..OnlineAcConfig::default()
    }
}

const S: [f32; 4] = [0.1, -0.2, 0.3, 0.05];
const S_NEXT: [f32; 4] = [0.12, -0.1, 0.25, 0.0];

fn dot(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

#[test]
fn one_sgd_step_moves_the_value_toward_the_td_target_by_the_hand_computed_amount() -> Result<()> {
    one_thread();
    let (alpha, gamma, r) = (0.05f32, 0.9f32, 1.0f32);
    for terminated in [false, true] {
        let mut agent =
            OnlineAc::new(linear_sgd(0.0, f64::from(alpha), f64::from(gamma)), deeprl_envs::make("CartPole-v1")?, 4)?;
        let (v, v_next) = (agent.value(&S)?, agent.value(&S_NEXT)?);
        let target = if terminated { r } else { r + gamma * v_next };
        let delta = target - v;
        let batch =
            TransitionBatch { obs: &S, actions: &[1.0], rewards: &[r], next_obs: &S_NEXT, terminated: &[terminated] };
        let stats = agent.update_on(&batch)?;
        assert!((stats.td_error - f64::from(delta)).abs() < 1e-6, "δ {} vs {delta}", stats.td_error);
        assert!((stats.value_loss - f64::from(delta * delta)).abs() < 1e-6);
        // V(s) = w·s + b and ∇(½δ²) = −δ·(s, 1): w += αδs, b += αδ.
        let want = v + alpha * delta * (dot(&S, &S) + 1.0);
        let got = agent.value(&S)?;
        assert!((got - want).abs() < 1e-6, "terminated {terminated}: V(s) {got}, hand-computed {want}");
        // The target is held fixed, but the step moves V(s') through the shared weights too.
        let want_next = v_next + alpha * delta * (dot(&S, &S_NEXT) + 1.0);
        let got_next = agent.value(&S_NEXT)?;
        assert!((got_next - want_next).abs() < 1e-6, "V(s') {got_next}, hand-computed {want_next}");
        // The step went toward the target: |target − V(s)| shrank.
        assert!((target - got).abs() < delta.abs());
    }
    Ok(())
}

#[test]
fn one_sgd_step_moves_the_logits_along_delta_times_the_score() -> Result<()> {
    one_thread();
    let (beta, gamma, r, action) = (0.5f32, 0.9f32, 2.0f32, 0usize);
    let mut agent =
        OnlineAc::new(linear_sgd(f64::from(beta), 0.0, f64::from(gamma)), deeprl_envs::make("CartPole-v1")?, 9)?;
    let (v, v_next) = (agent.value(&S)?, agent.value(&S_NEXT)?);
    let delta = r + gamma * v_next - v;
    let log_p = [agent.log_prob(&S, &[0.0])?, agent.log_prob(&S, &[1.0])?];
    let batch =
        TransitionBatch { obs: &S, actions: &[action as f32], rewards: &[r], next_obs: &S_NEXT, terminated: &[false] };
    agent.update_on(&batch)?;
    // Logits z = Ws + c; ∂(−δ log π(a|s))/∂z_j = −δ(1[j=a] − p_j), so each z_j moves by
    // βδ(1[j=a] − p_j)(‖s‖² + 1) and log p'_j = log p_j + Δ_j − log Σ_k p_k e^{Δ_k}.
    let scale = beta * delta * (dot(&S, &S) + 1.0);
    let shift: Vec<f32> = (0..2).map(|j| scale * (if j == action { 1.0 } else { 0.0 } - log_p[j].exp())).collect();
    let norm = log_p.iter().zip(&shift).map(|(lp, d)| lp.exp() * d.exp()).sum::<f32>().ln();
    for (j, (lp, d)) in log_p.iter().zip(&shift).enumerate() {
        let want = lp + d - norm;
        let got = agent.log_prob(&S, &[j as f32])?;
        assert!((got - want).abs() < 1e-5, "log π({j}|s) {got}, hand-computed {want}");
    }
    // The critic's learning rate is 0: it did not move.
    assert_eq!(agent.value(&S)?, v);
    assert!(delta > 0.0 && agent.log_prob(&S, &[0.0])? > log_p[0], "a positive δ makes a more likely");
    Ok(())
}

#[test]
fn update_on_rejects_mismatched_batches() -> Result<()> {
    one_thread();
    let mut agent = OnlineAc::new(OnlineAcConfig::default(), deeprl_envs::make("CartPole-v1")?, 0)?;
    let batch =
        TransitionBatch { obs: &S, actions: &[1.0, 0.0], rewards: &[1.0], next_obs: &S_NEXT, terminated: &[false] };
    assert!(agent.update_on(&batch).is_err());
    let batch =
        TransitionBatch { obs: &S[..3], actions: &[1.0], rewards: &[1.0], next_obs: &S_NEXT, terminated: &[false] };
    assert!(agent.update_on(&batch).is_err());
    Ok(())
}

/// The CartPole preset of zoo/online_ac.toml: one environment, Adam, the I-factor on.
fn cartpole_config() -> OnlineAcConfig {
    OnlineAcConfig { n_envs: 1, discount_actor: true, ..OnlineAcConfig::default() }
}

#[test]
fn online_actor_critic_solves_cartpole() -> Result<()> {
    one_thread();
    let mut agent = OnlineAc::new(cartpole_config(), deeprl_envs::make("CartPole-v1")?, 0)?;
    // Pure online updates, one per environment step; stop once a 10-episode evaluation is
    // perfect (seed 0 gets there in about 20k steps).
    let mut ctx = TrainContext::in_memory(quiet(100_000));
    ctx.add_callback(EvalCallback::new(deeprl_envs::make("CartPole-v1")?, 5_000, 10, 777).stop_at(500.0));
    let start = std::time::Instant::now();
    let summary = train(&mut agent, &mut ctx)?;
    eprintln!(
        "online AC CartPole {} steps: {:.2} s, {} episodes",
        summary.steps,
        start.elapsed().as_secs_f64(),
        summary.episodes
    );
    let mut eval_env = deeprl_envs::make("CartPole-v1")?;
    let report = evaluate_agent(eval_env.as_mut(), &mut agent, 20, 10_000)?;
    eprintln!("eval mean return {}", report.mean);
    assert!(report.mean >= 475.0, "online AC CartPole eval return {} < 475", report.mean);
    Ok(())
}

#[test]
fn checkpoint_restores_weights_optimiser_and_step() -> Result<()> {
    one_thread();
    let config = OnlineAcConfig { n_envs: 2, normalize_obs: true, ..cartpole_config() };
    let mut agent = OnlineAc::new(config.clone(), deeprl_envs::make("CartPole-v1")?, 5)?;
    let mut ctx = TrainContext::in_memory(quiet(1000));
    train(&mut agent, &mut ctx)?;
    let dir = std::env::temp_dir().join(format!("deeprl-online-ac-ckpt-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    agent.save(&dir)?;
    let mut loaded = OnlineAc::load(&dir, deeprl_envs::make("CartPole-v1")?)?;
    assert_eq!(loaded.step(), agent.step());
    assert_eq!(loaded.config(), &config);
    for (a, b) in loaded.actor_critic().nets().iter().zip(agent.actor_critic().nets()) {
        assert_eq!(a.params(), b.params());
    }
    for k in 0..50 {
        let x = k as f32 * 0.01;
        let obs = [x - 0.2, 0.5 - x, 0.1 * x, x - 0.25];
        assert_eq!(agent.act(&obs, true)?, loaded.act(&obs, true)?, "observation {obs:?}");
    }
    // Both continue identically: the same transition gives the same update (Adam moments restored).
    let batch = TransitionBatch {
        obs: &[0.1, 0.0, -0.1, 0.2, 0.0, 0.1, 0.0, -0.1],
        actions: &[1.0, 0.0],
        rewards: &[1.0, 1.0],
        next_obs: &[0.1, 0.1, -0.1, 0.1, 0.0, 0.2, 0.0, -0.2],
        terminated: &[false, true],
    };
    assert_eq!(agent.update_on(&batch)?, loaded.update_on(&batch)?);
    for (a, b) in loaded.actor_critic().nets().iter().zip(agent.actor_critic().nets()) {
        assert_eq!(a.params(), b.params());
    }
    std::fs::remove_dir_all(&dir).ok();
    Ok(())
}

#[test]
fn online_actor_critic_trains_a_gaussian_policy_on_pendulum() -> Result<()> {
    one_thread();
    let config = OnlineAcConfig { n_envs: 2, ..OnlineAcConfig::default() };
    let mut agent = OnlineAc::new(config, deeprl_envs::make("Pendulum-v1")?, 1)?;
    let mut ctx = TrainContext::in_memory(quiet(2_000));
    let summary = train(&mut agent, &mut ctx)?;
    assert_eq!(summary.steps, 2_000);
    assert_eq!(agent.actor_critic().log_std().len(), 1);
    // The log-std is trained with the actor: it moved from its initial 0.
    assert!(agent.actor_critic().log_std()[0] != 0.0);
    Ok(())
}
