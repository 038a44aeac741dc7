//! NAF: the quadratic head's closed-form argmax against a brute-force grid search, A ≤ 0 with
//! A(μ) = 0, its hand-written gradient against finite differences, the noise processes, config
//! checks, save/load, determinism, and learning on Pendulum-v1.

use crate::common;

use std::path::Path;
use std::time::Instant;

use common::{one_thread, quiet};
use deeprl_algos::continuous::Td3;
use deeprl_algos::harness::evaluate::evaluate_agent;
use deeprl_algos::harness::{Agent, AlgoConfig};
use deeprl_algos::value::naf::{DiagonalTransform, ExplorationNoise, Naf, NafConfig, NafHead, NoiseKind};
use deeprl_core::seeding::rng_from_seed;
use deeprl_nn::fast::FastMlp;
use deeprl_nn::{Activation, MlpConfig};

impl common::Inspect for Naf {
    fn steps(&self) -> u64 {
        Naf::steps(self)
    }

    fn updates(&self) -> u64 {
        Naf::updates(self)
    }

    fn params(&self) -> Vec<f32> {
        self.network().params().to_vec()
    }
}

/// Raw head outputs of a random network at a few observations (2-D actions: 1 + 2 + 3 = 6).
fn random_raw_rows(act_dim: usize, seed: u64) -> Vec<Vec<f32>> {
    let raw_dim = NafHead::raw_dim(act_dim);
    let net = FastMlp::new(&MlpConfig::new(3, &[16], raw_dim).activation(Activation::Relu), &mut rng_from_seed(seed))
        .unwrap();
    let mut ws = net.workspace(1).unwrap();
    [[0.5f32, -1.0, 2.0], [-1.5, 0.3, 0.1], [2.0, 2.0, -2.0]]
        .iter()
        .map(|obs| {
            let mut raw = net.forward_ws(obs, 1, &mut ws).unwrap().to_vec();
            // Spread the means so that they are not all near the centre of the box.
            for m in &mut raw[1..1 + act_dim] {
                *m *= 3.0;
            }
            raw
        })
        .collect()
}

#[test]
fn raw_dim_counts_value_mean_and_triangle() {
    assert_eq!(NafHead::raw_dim(1), 3);
    assert_eq!(NafHead::raw_dim(2), 6);
    assert_eq!(NafHead::raw_dim(3), 10);
}

#[test]
fn closed_form_argmax_matches_a_grid_search_and_advantage_is_nonpositive() {
    for diagonal in [DiagonalTransform::Exp, DiagonalTransform::Softplus] {
        let mut head = NafHead::new(2, diagonal);
        for raw in random_raw_rows(2, 7) {
            let mut mu = [0.0f32; 2];
            head.mean_action(&raw, &mut mu);
            assert!(mu.iter().all(|m| m.abs() < 1.0));
            // A(μ) = 0 and Q(μ) = V.
            assert!(head.advantage(&raw, &mu).abs() < 1e-6);
            assert!((head.q_value(&raw, &mu) - NafHead::value(&raw)).abs() < 1e-6);
            // Brute force over a 401 × 401 grid of the unit box.
            let n = 401;
            let (mut best, mut best_a) = (f32::NEG_INFINITY, [0.0f32; 2]);
            for i in 0..n {
                for j in 0..n {
                    let a = [-1.0 + 2.0 * i as f32 / (n - 1) as f32, -1.0 + 2.0 * j as f32 / (n - 1) as f32];
                    let adv = head.advantage(&raw, &a);
                    assert!(adv <= 0.0, "A({a:?}) = {adv} > 0");
                    let q = head.q_value(&raw, &a);
                    if q > best {
                        best = q;
                        best_a = a;
                    }
                }
            }
            let spacing = 2.0 / (n - 1) as f32;
            for k in 0..2 {
                assert!((best_a[k] - mu[k]).abs() <= spacing, "grid argmax {best_a:?} vs μ {mu:?} ({diagonal:?})");
            }
            assert!(best <= NafHead::value(&raw) + 1e-6, "no grid point beats V");
        }
    }
}

#[test]
fn advantage_matches_the_hand_computed_quadratic() {
    // A = 1: raw [v, m, l] = [2, atanh(0.5), ln 3]: μ = 0.5, L = 3, P = 9;
    // A(a = −0.5) = −½ · 9 · 1² = −4.5, Q = 2 − 4.5.
    let mut head = NafHead::new(1, DiagonalTransform::Exp);
    let raw = [2.0f32, 0.5f32.atanh(), 3.0f32.ln()];
    assert!((head.advantage(&raw, &[-0.5]) + 4.5).abs() < 1e-5);
    assert!((head.q_value(&raw, &[-0.5]) + 2.5).abs() < 1e-5);
    // A = 2: L = [[1, 0], [2, 1]] (diagonal raw 0 → exp 0 = 1), μ = 0, d = a = (1, 1):
    // w = Lᵀ d = (1 + 2, 1) = (3, 1), A = −½ (9 + 1) = −5.
    let mut head = NafHead::new(2, DiagonalTransform::Exp);
    let raw = [0.0f32, 0.0, 0.0, 0.0, 2.0, 0.0];
    assert!((head.advantage(&raw, &[1.0, 1.0]) + 5.0).abs() < 1e-5);
}

#[test]
fn head_gradient_matches_finite_differences() {
    for diagonal in [DiagonalTransform::Exp, DiagonalTransform::Softplus] {
        let mut head = NafHead::new(2, diagonal);
        for raw in random_raw_rows(2, 11) {
            let action = [0.3f32, -0.7];
            let dq = 0.7f32;
            let mut grad = vec![0.0f32; raw.len()];
            let q = head.q_and_grad(&raw, &action, dq, &mut grad);
            assert!((q - head.q_value(&raw, &action)).abs() < 1e-6);
            for k in 0..raw.len() {
                let h = 1e-2f32;
                let (mut plus, mut minus) = (raw.clone(), raw.clone());
                plus[k] += h;
                minus[k] -= h;
                let numeric = dq * (head.q_value(&plus, &action) - head.q_value(&minus, &action)) / (2.0 * h);
                let tol = 2e-2 * (1.0 + numeric.abs());
                assert!((numeric - grad[k]).abs() < tol, "{diagonal:?} raw[{k}]: {numeric} vs {}", grad[k]);
            }
            assert!(grad.iter().skip(1).any(|g| g.abs() > 1e-3), "non-trivial gradient");
        }
    }
}

#[test]
fn ou_noise_with_full_reversion_is_gaussian_and_otherwise_correlated() {
    // θ = 1: x ← x − x + σε = σε, the Gaussian draw.
    let (mut g, mut ou) = (
        ExplorationNoise::new(NoiseKind::Gaussian, 0.3, 1.0, 2),
        ExplorationNoise::new(NoiseKind::OrnsteinUhlenbeck, 0.3, 1.0, 2),
    );
    let (mut rg, mut ro) = (rng_from_seed(5), rng_from_seed(5));
    for _ in 0..5 {
        let (mut a, mut b) = ([0.1f32, -0.2], [0.1f32, -0.2]);
        g.perturb(&mut rg, &mut a);
        ou.perturb(&mut ro, &mut b);
        assert_eq!(a, b);
    }
    // θ = 0.1: the state is 0.9 x + σε: consecutive noises are positively correlated.
    let mut ou = ExplorationNoise::new(NoiseKind::OrnsteinUhlenbeck, 0.05, 0.1, 1);
    let mut rng = rng_from_seed(6);
    let samples: Vec<f32> = (0..4000)
        .map(|_| {
            let mut a = [0.0f32];
            ou.perturb(&mut rng, &mut a);
            a[0]
        })
        .collect();
    let mean = samples.iter().sum::<f32>() / samples.len() as f32;
    let var = samples.iter().map(|x| (x - mean).powi(2)).sum::<f32>() / samples.len() as f32;
    let cov = samples.windows(2).map(|w| (w[0] - mean) * (w[1] - mean)).sum::<f32>() / (samples.len() - 1) as f32;
    let rho = cov / var;
    assert!((rho - 0.9).abs() < 0.05, "lag-1 autocorrelation {rho}, AR(1) coefficient 1 − θ = 0.9");
    // Reset zeroes the state: the next draw is σε again.
    ou.reset();
    let (mut a, mut eps) = ([0.0f32], [0.0f32]);
    let mut r2 = rng.clone();
    ou.perturb(&mut rng, &mut a);
    deeprl_algos::nets::critic::fill_standard_normal(&mut r2, &mut eps);
    assert!((a[0] - 0.05 * eps[0]).abs() < 1e-7);
}

#[test]
fn config_checks_name_the_key() {
    let bad = NafConfig { tau: 1.5, ..NafConfig::default() };
    assert!(bad.validate().unwrap_err().contains("tau"));
    let bad = NafConfig { ou_theta: 0.0, ..NafConfig::default() };
    assert!(bad.validate().unwrap_err().contains("ou_theta"));
    let bad = NafConfig { hidden: vec![64, 0], ..NafConfig::default() };
    assert!(bad.validate().unwrap_err().contains("hidden"));
    assert!(NafConfig::default().validate().is_ok());
    let err = toml::from_str::<NafConfig>("hiden = [3]").unwrap_err().to_string();
    assert!(err.contains("hiden"), "{err}");
}

#[test]
fn rejects_discrete_action_spaces() {
    common::check_rejects_discrete_actions("naf", |env| Naf::new(NafConfig::default(), env, 0));
}

fn ci_config() -> NafConfig {
    NafConfig { buffer_size: 20_000, learning_starts: 1000, ..NafConfig::default() }
}

#[test]
fn same_seed_gives_identical_training() {
    one_thread();
    let config = NafConfig { learning_starts: 200, batch_size: 32, hidden: vec![16], ..ci_config() };
    let make = || Naf::new(config.clone(), deeprl_envs::make("Pendulum-v1").unwrap(), 9).unwrap();
    common::check_same_seed_gives_identical_training(make, 500, 300);
}

#[test]
fn save_and_load_round_trip() {
    one_thread();
    let config = NafConfig { learning_starts: 300, batch_size: 32, hidden: vec![16], ..ci_config() };
    let mut agent = Naf::new(config, deeprl_envs::make("Pendulum-v1").unwrap(), 5).unwrap();
    agent.learn(400, &mut quiet(400)).unwrap();
    let load = |dir: &Path| Naf::load(dir, deeprl_envs::make("Pendulum-v1").unwrap());
    let load_td3 = |dir: &Path| Td3::load(dir, deeprl_envs::make("Pendulum-v1").unwrap()).err().map(|e| e.to_string());
    common::check_pendulum_round_trip("naf", &mut agent, load, load_td3);
}

#[test]
fn naf_learns_pendulum() {
    one_thread();
    let steps: u64 = std::env::var("NAF_STEPS").ok().and_then(|s| s.parse().ok()).unwrap_or(10_000);
    let mut agent = Naf::new(ci_config(), deeprl_envs::make("Pendulum-v1").unwrap(), 1).unwrap();
    let start = Instant::now();
    agent.learn(steps, &mut quiet(steps)).unwrap();
    let secs = start.elapsed().as_secs_f64();
    let mut eval_env = deeprl_envs::make("Pendulum-v1").unwrap();
    let report = evaluate_agent(eval_env.as_mut(), &mut agent, 10, 1000).unwrap();
    eprintln!(
        "naf {steps} steps: {secs:.1} s, {} updates, eval {:.1} ± {:.1}",
        agent.updates(),
        report.mean,
        report.std
    );
    assert!(report.mean >= -250.0, "NAF Pendulum-v1 eval mean return {} < -250", report.mean);
}
