//! Q-learning with a sampled or CEM argmax: the searches on known concave and linear
//! objectives (CEM finds the optimum; uniform sampling's error is ≈ 1/(N + 1) and shrinks with
//! N), the Q-network search, config checks, save/load, determinism, and learning on Pendulum-v1.

use crate::common;

use std::path::Path;
use std::time::Instant;

use common::{one_thread, quiet};
use deeprl_algos::harness::evaluate::evaluate_agent;
use deeprl_algos::harness::{Agent, AlgoConfig};
use deeprl_algos::value::cem_q::{ActionMaximizer, ArgmaxMethod, ArgmaxSettings, CemQ, CemQConfig, QArgmax};
use deeprl_algos::value::naf::Naf;
use deeprl_core::seeding::rng_from_seed;
use deeprl_nn::Activation;
use deeprl_nn::fast::FastMlp;

impl common::Inspect for CemQ {
    fn steps(&self) -> u64 {
        CemQ::steps(self)
    }

    fn updates(&self) -> u64 {
        CemQ::updates(self)
    }

    fn params(&self) -> Vec<f32> {
        self.q_network().params().to_vec()
    }
}

fn settings(method: ArgmaxMethod) -> ArgmaxSettings {
    let c = CemQConfig::default();
    ArgmaxSettings { method, ..c.argmax_settings() }
}

/// f_r(a) = −Σ_j (a_j − c_rj)², row r's optimum c_r.
fn concave(centres: &[[f32; 2]]) -> impl FnMut(&[f32], &mut [f32]) -> deeprl_algos::harness::Result<()> + '_ {
    move |cands: &[f32], values: &mut [f32]| {
        let pop = values.len() / centres.len();
        for (i, (v, a)) in values.iter_mut().zip(cands.chunks_exact(2)).enumerate() {
            let c = centres[i / pop];
            *v = -(a[0] - c[0]).powi(2) - (a[1] - c[1]).powi(2);
        }
        Ok(())
    }
}

#[test]
fn cem_finds_the_optimum_of_a_concave_function() {
    let centres = [[0.3f32, -0.6], [-0.9, 0.1], [0.0, 0.95]];
    let s = ArgmaxSettings {
        method: ArgmaxMethod::Cem,
        cem_iterations: 6,
        cem_population: 64,
        cem_elites: 6,
        cem_init_std: 1.0,
        cem_min_std: 0.0,
        n_samples: 0,
    };
    let mut m = ActionMaximizer::new(s, 2, centres.len()).unwrap();
    let (mut best, mut values) = ([0.0f32; 6], [0.0f32; 3]);
    m.maximize(3, &mut rng_from_seed(1), concave(&centres), &mut best, &mut values).unwrap();
    for (r, c) in centres.iter().enumerate() {
        let dist = ((best[2 * r] - c[0]).powi(2) + (best[2 * r + 1] - c[1]).powi(2)).sqrt();
        assert!(dist < 0.02, "row {r}: CEM found {:?}, optimum {c:?}", &best[2 * r..2 * r + 2]);
        assert!((values[r] + dist * dist).abs() < 1e-6, "the value returned is f(best)");
    }
    // An optimum outside the box: CEM (with clipping) lands on the nearest corner, (1, −1).
    let outside = [[1.5f32, -3.0]];
    let mut m = ActionMaximizer::new(s, 2, 1).unwrap();
    let (mut best, mut values) = ([0.0f32; 2], [0.0f32; 1]);
    m.maximize(1, &mut rng_from_seed(2), concave(&outside), &mut best, &mut values).unwrap();
    assert_eq!(best, [1.0, -1.0]);
}

#[test]
fn sampling_error_is_about_one_over_n_plus_one_and_shrinks_with_n() {
    // One dimension, optimum c = 0.3: the nearest of N uniform samples on [−1, 1] is farther
    // than t with probability (1 − t)^N (for t ≤ 0.7), so E[distance] ≈ ∫(1 − t)^N dt = 1/(N + 1).
    let mut errors = Vec::new();
    for n in [10usize, 100] {
        let s = ArgmaxSettings { method: ArgmaxMethod::Sampling, n_samples: n, ..settings(ArgmaxMethod::Sampling) };
        let trials = 400;
        let mut m = ActionMaximizer::new(s, 1, trials).unwrap();
        let (mut best, mut values) = (vec![0.0f32; trials], vec![0.0f32; trials]);
        let f = |cands: &[f32], values: &mut [f32]| {
            for (v, a) in values.iter_mut().zip(cands) {
                *v = -(a - 0.3).powi(2);
            }
            Ok(())
        };
        m.maximize(trials, &mut rng_from_seed(n as u64), f, &mut best, &mut values).unwrap();
        let mean_error = best.iter().map(|a| (a - 0.3).abs()).sum::<f32>() / trials as f32;
        let expected = 1.0 / (n as f32 + 1.0);
        assert!(
            (mean_error - expected).abs() < 0.2 * expected,
            "N = {n}: mean error {mean_error}, ≈ {expected} expected"
        );
        assert!(best.iter().all(|a| a.abs() <= 1.0));
        errors.push(mean_error);
    }
    assert!(errors[1] < errors[0] / 5.0, "more samples get closer: {errors:?}");
}

#[test]
fn q_search_maximises_a_linear_q_network_at_the_corner() {
    // Q(s, a) = 0.5 s + 2 a₀ − a₁ + 0.25 (a linear network: obs 1, action 2): the max over the
    // box is at a = (1, −1), Q = 0.5 s + 3.25.
    let mut net = FastMlp::zeros(&[3, 1], Activation::Relu, Activation::Identity).unwrap();
    net.params_mut().copy_from_slice(&[0.5, 2.0, -1.0, 0.25]);
    let obs = [1.0f32, -2.0];
    for (method, tol) in [(ArgmaxMethod::Cem, 0.05f32), (ArgmaxMethod::Sampling, 0.6)] {
        let mut search = QArgmax::new(settings(method), &net, 1, 2, 2).unwrap();
        let (mut best, mut values) = ([0.0f32; 4], [0.0f32; 2]);
        search.run(&net, &obs, 2, &mut rng_from_seed(3), &mut best, &mut values).unwrap();
        for r in 0..2 {
            let (a0, a1) = (best[2 * r], best[2 * r + 1]);
            let q = 0.5 * obs[r] + 2.0 * a0 - a1 + 0.25;
            assert!((values[r] - q).abs() < 1e-5, "{method:?}: the value is Q of the action returned");
            assert!(0.5 * obs[r] + 3.25 - q < tol, "{method:?} row {r}: Q {q} vs max {}", 0.5 * obs[r] + 3.25);
        }
    }
    // A network of the wrong shape is refused.
    assert!(QArgmax::new(settings(ArgmaxMethod::Cem), &net, 2, 2, 1).is_err());
}

#[test]
fn config_checks_name_the_key() {
    let bad = CemQConfig { cem_elites: 100, ..CemQConfig::default() };
    assert!(bad.validate().unwrap_err().contains("cem_elites"));
    let bad = CemQConfig { argmax: ArgmaxMethod::Sampling, n_samples: 0, ..CemQConfig::default() };
    assert!(bad.validate().unwrap_err().contains("n_samples"));
    let bad = CemQConfig { gamma: -0.1, ..CemQConfig::default() };
    assert!(bad.validate().unwrap_err().contains("gamma"));
    assert!(CemQConfig::default().validate().is_ok());
    let parsed: CemQConfig = toml::from_str("argmax = \"sampling\"\nn_samples = 8").unwrap();
    assert_eq!((parsed.argmax, parsed.n_samples), (ArgmaxMethod::Sampling, 8));
    assert!(toml::from_str::<CemQConfig>("argmax = \"grid\"").is_err());
}

#[test]
fn rejects_discrete_action_spaces() {
    common::check_rejects_discrete_actions("cem_q", |env| CemQ::new(CemQConfig::default(), env, 0));
}

fn ci_config() -> CemQConfig {
    CemQConfig { buffer_size: 20_000, learning_starts: 1000, ..CemQConfig::default() }
}

#[test]
fn same_seed_gives_identical_training() {
    one_thread();
    let config = CemQConfig { learning_starts: 200, batch_size: 32, hidden: vec![16], ..ci_config() };
    let make = || CemQ::new(config.clone(), deeprl_envs::make("Pendulum-v1").unwrap(), 9).unwrap();
    common::check_same_seed_gives_identical_training(make, 500, 300);
}

#[test]
fn save_and_load_round_trip() {
    one_thread();
    let config = CemQConfig {
        learning_starts: 300,
        batch_size: 32,
        hidden: vec![16],
        argmax: ArgmaxMethod::Sampling,
        n_samples: 16,
        ..ci_config()
    };
    let mut agent = CemQ::new(config, deeprl_envs::make("Pendulum-v1").unwrap(), 5).unwrap();
    agent.learn(400, &mut quiet(400)).unwrap();
    let load = |dir: &Path| CemQ::load(dir, deeprl_envs::make("Pendulum-v1").unwrap());
    let load_naf = |dir: &Path| Naf::load(dir, deeprl_envs::make("Pendulum-v1").unwrap()).err().map(|e| e.to_string());
    let loaded = common::check_pendulum_round_trip("cem_q", &mut agent, load, load_naf);
    assert_eq!(loaded.config().argmax, ArgmaxMethod::Sampling);
    let obs = [0.3f32, -0.9, 0.5];
    let a = agent.act(&obs, true).unwrap();
    assert_eq!(a, agent.act(&obs, true).unwrap(), "a deterministic action is a function of the observation");
}

fn learn_pendulum(config: CemQConfig, steps: u64) -> f64 {
    one_thread();
    let mut agent = CemQ::new(config, deeprl_envs::make("Pendulum-v1").unwrap(), 1).unwrap();
    let start = Instant::now();
    agent.learn(steps, &mut quiet(steps)).unwrap();
    let secs = start.elapsed().as_secs_f64();
    let mut eval_env = deeprl_envs::make("Pendulum-v1").unwrap();
    let report = evaluate_agent(eval_env.as_mut(), &mut agent, 10, 1000).unwrap();
    eprintln!(
        "cem_q ({:?}) {steps} steps: {secs:.1} s, {} updates, eval {:.1} ± {:.1}",
        agent.config().argmax,
        agent.updates(),
        report.mean,
        report.std
    );
    report.mean
}

#[test]
fn cem_q_learns_pendulum() {
    let steps: u64 = std::env::var("CEMQ_STEPS").ok().and_then(|s| s.parse().ok()).unwrap_or(10_000);
    let mean = learn_pendulum(ci_config(), steps);
    assert!(mean >= -400.0, "CEM Q-learning Pendulum-v1 eval mean return {mean} < -400");
}

#[test]
fn sampling_q_learns_pendulum() {
    let steps: u64 = std::env::var("CEMQ_STEPS").ok().and_then(|s| s.parse().ok()).unwrap_or(10_000);
    let mean = learn_pendulum(CemQConfig { argmax: ArgmaxMethod::Sampling, ..ci_config() }, steps);
    assert!(mean >= -400.0, "sampling Q-learning Pendulum-v1 eval mean return {mean} < -400");
}
