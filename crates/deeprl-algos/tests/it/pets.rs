//! PETS and its probabilistic ensemble: the Gaussian likelihood and its gradient against hand
//! values and finite differences, the log-variance bounds, a fit of a known linear system, the
//! particle model's shapes and averaging, determinism, checkpoints and learning Pendulum-v1
//! with a fixed seed.

use crate::common;

use std::time::Instant;

use common::{check_rejects_discrete_actions, one_thread, quiet};
use deeprl_algos::harness::Agent;
use deeprl_algos::harness::evaluate::evaluate_agent;
use deeprl_algos::model_based::{EnsembleSettings, ModelData, ParticleModel, Pets, PetsConfig, ProbabilisticEnsemble};
use deeprl_algos::nets::ensemble::{bernoulli_bce_and_grad, bounded_logvar, bounded_variance, gaussian_nll_and_grad};
use deeprl_algos::planning::DynamicsModel;
use deeprl_core::seeding::SeedSequence;
use deeprl_core::{Action, BoxSpace, Space};
use deeprl_nn::Activation;
use rand::RngExt;

fn pendulum() -> Box<dyn deeprl_core::Env> {
    deeprl_envs::make("Pendulum-v1").unwrap()
}

#[test]
fn gaussian_nll_matches_hand_values_and_finite_differences() {
    // One row, one target: μ = 1, raw log-variance 0 (inside wide bounds, so lv ≈ 0), y = 3:
    // ½ ((1 − 3)² e^{−lv} + lv).
    let (lv, _) = bounded_logvar(0.0, -20.0, 20.0);
    let hand = 0.5 * (4.0 * (-lv).exp() + lv);
    let mut grad = [0.0f32; 2];
    let (nll, mse) = gaussian_nll_and_grad(&[1.0, 0.0], &[3.0], 1, -20.0, 20.0, &mut grad);
    assert!((nll - f64::from(hand)).abs() < 1e-5, "{nll} vs {hand}");
    assert!((mse - 4.0).abs() < 1e-6);
    // Gradients of a 3-row, 2-target batch against central differences.
    let out = [0.3f32, -0.2, 0.5, -1.0, 1.2, 0.1, -0.4, 0.9, -0.7, 0.4, 2.0, -3.0];
    let y = [0.1f32, 0.4, 1.0, -0.5, -0.2, 0.3];
    let mut grad = [0.0f32; 12];
    gaussian_nll_and_grad(&out, &y, 2, -4.0, 1.0, &mut grad);
    for i in 0..out.len() {
        let (mut plus, mut minus) = (out, out);
        plus[i] += 1e-3;
        minus[i] -= 1e-3;
        let mut scratch = [0.0f32; 12];
        let fd = (gaussian_nll_and_grad(&plus, &y, 2, -4.0, 1.0, &mut scratch).0
            - gaussian_nll_and_grad(&minus, &y, 2, -4.0, 1.0, &mut scratch).0)
            / 2e-3;
        assert!((fd - f64::from(grad[i])).abs() < 2e-3, "output {i}: fd {fd} vs {}", grad[i]);
    }
}

#[test]
fn bounded_variance_is_petss_two_softplus_bounds() {
    let softplus = |x: f64| (1.0 + x.exp()).ln();
    let (min, max) = (-10.0f64, 0.5f64);
    for raw in [-30.0f32, -8.0, -1.0, 0.0, 0.3, 2.0, 9.0] {
        let upper = max - softplus(max - f64::from(raw));
        let logvar = min + softplus(upper - min);
        let var = f64::from(bounded_variance(raw, min as f32, max as f32));
        assert!((var.ln() - logvar).abs() < 1e-5, "raw {raw}: {} vs {logvar}", var.ln());
        assert!((f64::from(bounded_logvar(raw, min as f32, max as f32).0) - logvar).abs() < 1e-5);
    }
}

#[test]
fn log_variance_stays_inside_its_bounds() {
    for raw in [-100.0f32, -12.0, -3.0, 0.0, 0.4, 3.0, 100.0] {
        let (lv, d) = bounded_logvar(raw, -10.0, 0.5);
        // The outer softplus may overshoot the upper bound by at most log(1 + e^(min − max)) ≈ 3e-5.
        assert!((-10.0..0.5 + 1e-4).contains(&lv), "raw {raw}: {lv}");
        let fd = (bounded_logvar(raw + 1e-2, -10.0, 0.5).0 - bounded_logvar(raw - 1e-2, -10.0, 0.5).0) / 2e-2;
        assert!((fd - d).abs() < 1e-3, "raw {raw}: fd {fd} vs {d}");
    }
    // Far inside the bounds the squashing is the identity.
    assert!((bounded_logvar(-5.0, -30.0, 30.0).0 + 5.0).abs() < 1e-4);
}

fn settings(members: usize) -> EnsembleSettings {
    EnsembleSettings {
        members,
        hidden_sizes: vec![32, 32],
        activation: Activation::Relu,
        learning_rate: 3e-3,
        weight_decay: 0.0,
        batch_size: 64,
        max_logvar: 0.5,
        min_logvar: -10.0,
    }
}

/// Transitions of `s' = s + 0.1 a`, `r = −s²` for states and actions drawn in [−1, 1].
fn linear_system_data(n: usize) -> ModelData {
    let mut rng = SeedSequence::new(1).rng("data");
    let mut data = ModelData::new(1, 1);
    for _ in 0..n {
        let s: f32 = rng.random_range(-1.0..1.0);
        let a: f32 = rng.random_range(-1.0..1.0);
        data.push(&[s], &[a], -s * s, &[s + 0.1 * a], false).unwrap();
    }
    data
}

#[test]
fn ensemble_learns_a_known_linear_system() {
    one_thread();
    let data = linear_system_data(2000);
    let seeds = SeedSequence::new(0);
    let mut ensemble = ProbabilisticEnsemble::new(settings(2), 1, 1, &mut seeds.rng("init")).unwrap();
    let mut rng = seeds.rng("fit");
    let first = ensemble.fit(&data, 1, &mut rng, 0).unwrap();
    let mut last = first;
    for _ in 0..30 {
        last = ensemble.fit(&data, 1, &mut rng, 0).unwrap();
    }
    assert!(last.nll < first.nll - 1.0, "likelihood improves: {first:?} -> {last:?}");
    // Both members predict Δs = 0.1 a and r = −s² at fresh points, with a small spread.
    let inputs = [0.5f32, -1.0, -0.3, 0.8, 0.0, 0.2];
    let (mut mean, mut std, mut done) = ([0.0f32; 6], [0.0f32; 6], [0.0f32; 3]);
    for k in 0..2 {
        ensemble.predict(k, &inputs, 3, &mut mean, &mut std, &mut done).unwrap();
        assert!(done.iter().all(|&p| p < 0.05), "no transition terminated: {done:?}");
        for (row, x) in inputs.chunks(2).enumerate() {
            let (s, a) = (x[0], x[1]);
            assert!((mean[2 * row] - 0.1 * a).abs() < 0.02, "member {k} Δs at {x:?}: {}", mean[2 * row]);
            assert!((mean[2 * row + 1] + s * s).abs() < 0.05, "member {k} r at {x:?}: {}", mean[2 * row + 1]);
            assert!(std[2 * row] < 0.05, "member {k} σ(Δs) at {x:?}: {}", std[2 * row]);
        }
    }
}

#[test]
fn bernoulli_cross_entropy_matches_hand_values_and_finite_differences() {
    // z = 0: log 2 whatever the flag; gradient σ(0) − y = ±½.
    let mut grad = [0.0f32; 2];
    let bce = bernoulli_bce_and_grad(&[0.0, 0.0], &[1.0, 0.0], 1.0, &mut grad);
    assert!((bce - std::f64::consts::LN_2).abs() < 1e-6);
    assert_eq!(grad, [-0.5, 0.5]);
    let (logits, flags) = ([1.5f32, -2.0, 0.3], [1.0f32, 1.0, 0.0]);
    let mut grad = [0.0f32; 3];
    bernoulli_bce_and_grad(&logits, &flags, 1.0 / 3.0, &mut grad);
    for i in 0..3 {
        let (mut plus, mut minus) = (logits, logits);
        plus[i] += 1e-3;
        minus[i] -= 1e-3;
        let mut scratch = [0.0f32; 3];
        let fd = (bernoulli_bce_and_grad(&plus, &flags, 1.0, &mut scratch)
            - bernoulli_bce_and_grad(&minus, &flags, 1.0, &mut scratch))
            / 2e-3;
        assert!((fd - f64::from(grad[i])).abs() < 1e-3, "logit {i}: fd {fd} vs {}", grad[i]);
    }
}

#[test]
fn ensemble_learns_where_episodes_terminate() {
    one_thread();
    // s' = s + 0.1 a terminates when |s'| > 0.8.
    let mut rng = SeedSequence::new(2).rng("data");
    let mut data = ModelData::new(1, 1);
    for _ in 0..3000 {
        let s: f32 = rng.random_range(-1.0..1.0);
        let a: f32 = rng.random_range(-1.0..1.0);
        let next = s + 0.1 * a;
        data.push(&[s], &[a], 1.0, &[next], next.abs() > 0.8).unwrap();
    }
    let seeds = SeedSequence::new(0);
    let mut ensemble = ProbabilisticEnsemble::new(settings(1), 1, 1, &mut seeds.rng("init")).unwrap();
    let mut fit_rng = seeds.rng("fit");
    for _ in 0..20 {
        ensemble.fit(&data, 1, &mut fit_rng, 0).unwrap();
    }
    let inputs = [0.95f32, 1.0, 0.0, 0.0, -0.5, -1.0, -0.9, -0.5];
    let (mut mean, mut std, mut done) = ([0.0f32; 8], [0.0f32; 8], [0.0f32; 4]);
    ensemble.predict(0, &inputs, 4, &mut mean, &mut std, &mut done).unwrap();
    assert!(done[0] > 0.5 && done[3] > 0.5, "ends past ±0.8: {done:?}");
    assert!(done[1] < 0.2 && done[2] < 0.2, "continues inside: {done:?}");
}

#[test]
fn particle_model_shapes_averages_and_errors() {
    one_thread();
    let data = linear_system_data(500);
    let seeds = SeedSequence::new(0);
    let mut ensemble = ProbabilisticEnsemble::new(settings(2), 1, 1, &mut seeds.rng("init")).unwrap();
    ensemble.fit(&data, 5, &mut seeds.rng("fit"), 0).unwrap();
    let space = Space::Box(BoxSpace::uniform(-1.0, 1.0, &[1]));
    assert!(ParticleModel::new(&mut ensemble, &space, 3, None).is_err(), "3 particles on 2 members");
    // Mean propagation: the reward is the mean of the members' predicted rewards.
    let (mut mean, mut std, mut done) = ([0.0f32; 2], [0.0f32; 2], [0.0f32; 1]);
    let (mut by_member, mut next_by_member, mut done_by_member) = ([0.0f64; 2], [0.0f64; 2], [0.0f64; 2]);
    for k in 0..2 {
        ensemble.predict(k, &[0.4, 0.5], 1, &mut mean, &mut std, &mut done).unwrap();
        by_member[k] = f64::from(mean[1]);
        next_by_member[k] = 0.4 + f64::from(mean[0]);
        done_by_member[k] = f64::from(done[0]);
    }
    let mut model = ParticleModel::new(&mut ensemble, &space, 4, None).unwrap();
    // Four particles of (observation, alive flag).
    assert_eq!(model.state_dim(), 8);
    let start = model.start_state(&[0.4]);
    assert_eq!(start, [f64::from(0.4f32), 1.0].repeat(4));
    let mut next = [0.0f64; 8];
    let t = model.step(&start, &[0.5], &mut next).unwrap();
    let expected = (by_member[0] + by_member[1]) / 2.0;
    assert!((t.reward - expected).abs() < 1e-5, "{} vs {expected}", t.reward);
    // Particles 0 and 2 follow member 0, 1 and 3 member 1; their running probability is
    // multiplied by 1 − the member's termination probability, 0 while no transition ever
    // terminated.
    for (p, s) in next.chunks(2).enumerate() {
        let k = p % 2;
        assert!((s[0] - next_by_member[k]).abs() < 1e-5, "particle {p}: {} vs {}", s[0], next_by_member[k]);
        assert_eq!(done_by_member[k], 0.0, "member {k}: no termination in the data");
        assert_eq!(s[1], 1.0, "particle {p} running");
    }
    assert!(!t.done);
    // Rewards are weighted by the running probability; ended particles stay put and earn
    // nothing; a row with none left is done.
    let mut half_dead = start.clone();
    half_dead[1] = 0.0;
    half_dead[3] = 0.0;
    let t = model.step(&half_dead, &[0.5], &mut next).unwrap();
    assert!((t.reward - expected / 2.0).abs() < 1e-5, "{} vs {}", t.reward, expected / 2.0);
    assert_eq!(&next[..4], &half_dead[..4]);
    assert!(!t.done);
    let mut halved = start.clone();
    halved.iter_mut().skip(1).step_by(2).for_each(|v| *v = 0.5);
    let t = model.step(&halved, &[0.5], &mut next).unwrap();
    assert!((t.reward - expected / 2.0).abs() < 1e-5, "{} vs {}", t.reward, expected / 2.0);
    let all_dead: Vec<f64> = [0.4, 0.0].repeat(4);
    let t = model.step(&all_dead, &[0.5], &mut next).unwrap();
    assert!(t.done && t.reward == 0.0, "{t:?}");
    let err = model.step(&start[..7], &[0.5], &mut next).unwrap_err();
    assert!(err.to_string().contains("particle model"), "{err}");
}

#[test]
fn rejects_discrete_actions_bad_configs_and_wrong_observations() {
    one_thread();
    check_rejects_discrete_actions("pets", |env| Pets::new(PetsConfig::default(), env, 0));
    let err = Pets::new(PetsConfig { particles: 7, ..PetsConfig::default() }, pendulum(), 0).unwrap_err();
    assert!(err.to_string().contains("multiple of ensemble_size"), "{err}");
    let err = Pets::new(PetsConfig { min_logvar: 1.0, ..PetsConfig::default() }, pendulum(), 0).unwrap_err();
    assert!(err.to_string().contains("min_logvar"), "{err}");
    let mut agent = Pets::new(PetsConfig::default(), pendulum(), 0).unwrap();
    let err = agent.act(&[0.0; 2], true).unwrap_err();
    assert!(err.to_string().contains("2 values") && err.to_string().contains("Pendulum-v1"), "{err}");
    let mut data = ModelData::new(3, 1);
    assert!(data.push(&[0.0, f32::NAN, 0.0], &[0.0], 0.0, &[0.0; 3], false).is_err(), "NaN refused");
    assert!(data.push(&[0.0; 3], &[0.0, 1.0], 0.0, &[0.0; 3], false).is_err(), "wrong action width refused");
}

fn small_config() -> PetsConfig {
    PetsConfig { population: 50, cem_iterations: 2, horizon: 8, train_freq: 100, ..PetsConfig::default() }
}

#[test]
fn same_seed_gives_identical_runs_and_checkpoints_round_trip() {
    one_thread();
    let run = || {
        let mut agent = Pets::new(small_config(), pendulum(), 3).unwrap();
        agent.learn(400, &mut quiet(400)).unwrap();
        agent
    };
    let (mut a, mut b) = (run(), run());
    assert_eq!(a.fits(), 3, "fits at steps 200, 300 and 400");
    assert_eq!(a.data(), b.data());
    let obs = [0.6f32, -0.8, 0.3];
    let (Action::Continuous(x), Action::Continuous(y)) = (a.act(&obs, true).unwrap(), b.act(&obs, true).unwrap())
    else {
        panic!("continuous actions")
    };
    assert_eq!(x, y);
    let dir = std::env::temp_dir().join(format!("deeprl-pets-ckpt-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    a.save(&dir).unwrap();
    let mut loaded = Pets::load(&dir, pendulum()).unwrap();
    assert_eq!(loaded.steps(), 400);
    assert_eq!(loaded.fits(), 3);
    assert_eq!(loaded.data(), a.data());
    // The same model: the same mean prediction.
    let (mut m1, mut s1, mut d1) = ([0.0f32; 4], [0.0f32; 4], [0.0f32; 1]);
    let (mut m2, mut s2, mut d2) = ([0.0f32; 4], [0.0f32; 4], [0.0f32; 1]);
    a.ensemble_mut().predict(1, &[0.6, -0.8, 0.3, 1.5], 1, &mut m1, &mut s1, &mut d1).unwrap();
    loaded.ensemble_mut().predict(1, &[0.6, -0.8, 0.3, 1.5], 1, &mut m2, &mut s2, &mut d2).unwrap();
    assert_eq!((m1, s1, d1), (m2, s2, d2));
    // Training resumes from the checkpoint.
    loaded.learn(500, &mut quiet(500)).unwrap();
    assert_eq!((loaded.steps(), loaded.fits()), (500, 4));
    let err = Pets::load(&dir, deeprl_envs::make("MountainCarContinuous-v0").unwrap()).unwrap_err();
    assert!(err.to_string().contains("Pendulum-v1"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn pets_learns_pendulum() {
    one_thread();
    let steps: u64 = std::env::var("PETS_STEPS").ok().and_then(|s| s.parse().ok()).unwrap_or(2_000);
    let seed: u64 = std::env::var("PETS_SEED").ok().and_then(|s| s.parse().ok()).unwrap_or(0);
    let mut agent = Pets::new(PetsConfig::default(), pendulum(), seed).unwrap();
    let start = Instant::now();
    agent.learn(steps, &mut quiet(steps)).unwrap();
    let train_secs = start.elapsed().as_secs_f64();
    let mut env = pendulum();
    let report = evaluate_agent(env.as_mut(), &mut agent, 5, 10_001).unwrap();
    eprintln!(
        "pets Pendulum-v1 {steps} steps seed {seed}: train {train_secs:.1} s, eval {:.1} ± {:.1} {:?} ({:.1} s total)",
        report.mean,
        report.std,
        report.returns,
        start.elapsed().as_secs_f64()
    );
    // A random policy scores about −1200; the planner with the true model about −150.
    assert!(report.mean >= -300.0, "PETS Pendulum-v1 evaluation {} after {steps} steps", report.mean);
}

#[test]
fn ladder_versions_fit_once_or_replan_open_loop() {
    one_thread();
    // Version 0.5: one fit on the random data, however long the run.
    let v05 = PetsConfig { refit: false, replan_every: 8, ..small_config() };
    let mut agent = Pets::new(v05, pendulum(), 3).unwrap();
    agent.learn(400, &mut quiet(400)).unwrap();
    assert_eq!(agent.fits(), 1, "version 0.5 fits once");
    let err = Pets::new(PetsConfig { replan_every: 9, ..small_config() }, pendulum(), 0).unwrap_err();
    assert!(err.to_string().contains("replan_every"), "{err}");
    // Open loop: between re-plans the actions are the plan's, shifted (the model is not
    // consulted, so a changed model changes nothing until the next re-plan).
    let mut agent = Pets::new(PetsConfig { replan_every: 8, ..small_config() }, pendulum(), 3).unwrap();
    agent.learn(300, &mut quiet(300)).unwrap();
    let obs = [0.6f32, -0.8, 0.3];
    agent.start_episode();
    let first: Vec<Action> = (0..8).map(|_| agent.act(&obs, true).unwrap()).collect();
    agent.start_episode();
    let again: Vec<Action> = (0..8).map(|_| agent.act(&[-0.6, 0.8, -2.0], true).unwrap()).collect();
    assert_ne!(first[0], again[0], "a new plan from another state");
    let mut replanned = Pets::new(PetsConfig { replan_every: 8, ..small_config() }, pendulum(), 3).unwrap();
    replanned.learn(300, &mut quiet(300)).unwrap();
    replanned.start_episode();
    let first_again: Vec<Action> =
        (0..8).map(|i| replanned.act(if i == 0 { &obs } else { &[-0.6, 0.8, -2.0] }, true).unwrap()).collect();
    assert_eq!(first, first_again, "steps 2–8 follow the plan made at step 1, whatever the state");
}
