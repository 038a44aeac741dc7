//! TRPO / NPG: Fisher-vector products against the closed-form Fisher and finite differences of
//! the KL, conjugate gradient against a direct solve, the trust region of the line search,
//! checkpoints, and learning CartPole-v1 with RL-Zoo's preset.

use deeprl_algos::harness::callbacks::{TrainContext, TrainOptions, train};
use deeprl_algos::harness::config::zoo_preset;
use deeprl_algos::harness::evaluate::evaluate_agent;
use deeprl_algos::harness::{Agent, AlgoConfig, ProgressMode, Result, load_config};
use deeprl_algos::nets::actor_critic::PolicyHead;
use deeprl_algos::pg::trpo::{
    NaturalGradient, PolicyBatch, StepOptions, StepRule, Trpo, TrpoConfig, conjugate_gradient,
};
use deeprl_core::seeding::{DeepRng, rng_from_seed};
use deeprl_nn::fast::FastMlp;
use deeprl_nn::{Activation, MlpConfig};
use rand::RngExt;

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

fn normal(rng: &mut DeepRng) -> f32 {
    let u1: f64 = 1.0 - rng.random::<f64>();
    let u2: f64 = rng.random::<f64>();
    ((-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()) as f32
}

/// A policy network with weights of order one (so the policy is far from uniform) and a batch
/// of random observations, actions and advantages.
struct Problem {
    net: FastMlp,
    head: PolicyHead,
    log_std: Vec<f32>,
    obs: Vec<f32>,
    actions: Vec<f32>,
    advantages: Vec<f32>,
}

impl Problem {
    fn new(head: PolicyHead, obs_dim: usize, hidden: &[usize], rows: usize, seed: u64) -> Self {
        let mut rng = rng_from_seed(seed);
        let config = MlpConfig::new(obs_dim, hidden, head.out_dim()).activation(Activation::Tanh).torch_default_init();
        let mut net = match FastMlp::new(&config, &mut rng) {
            Ok(n) => n,
            Err(e) => panic!("building the test network: {e}"),
        };
        for p in net.params_mut() {
            *p = 0.8 * normal(&mut rng);
        }
        let log_std = match head {
            PolicyHead::Gaussian { dim } => (0..dim).map(|d| -0.3 + 0.2 * d as f32).collect(),
            PolicyHead::Categorical { .. } => Vec::new(),
        };
        let obs = (0..rows * obs_dim).map(|_| normal(&mut rng)).collect();
        let actions = match head {
            PolicyHead::Categorical { n } => (0..rows).map(|_| rng.random_range(0..n) as f32).collect(),
            PolicyHead::Gaussian { dim } => (0..rows * dim).map(|_| normal(&mut rng)).collect(),
        };
        let advantages = (0..rows).map(|_| normal(&mut rng)).collect();
        Self { net, head, log_std, obs, actions, advantages }
    }

    fn batch(&self) -> PolicyBatch<'_> {
        PolicyBatch { obs: &self.obs, actions: &self.actions, advantages: &self.advantages }
    }

    fn prepared(&self) -> Result<NaturalGradient> {
        let mut ng = NaturalGradient::new(&self.net, self.head, self.advantages.len())?;
        ng.prepare(&self.net, &self.log_std, &self.batch())?;
        Ok(ng)
    }

    /// Mean KL(π_old ‖ π_θ) over the batch, in f64 from the networks' outputs.
    fn kl_f64(&self, theta: &[f32]) -> f64 {
        let np = self.net.num_params();
        let mut other = self.net.clone();
        if let Err(e) = other.set_params(&theta[..np]) {
            panic!("{e}");
        }
        let (old, new) = (forward(&self.net, &self.obs), forward(&other, &self.obs));
        let k = self.head.out_dim();
        let rows = self.advantages.len();
        let mut total = 0.0;
        for i in 0..rows {
            let (a, b) = (&old[i * k..(i + 1) * k], &new[i * k..(i + 1) * k]);
            total += match self.head {
                PolicyHead::Categorical { .. } => {
                    let (la, lb) = (log_softmax(a), log_softmax(b));
                    la.iter().zip(&lb).map(|(x, y)| x.exp() * (x - y)).sum::<f64>()
                }
                PolicyHead::Gaussian { .. } => (0..k)
                    .map(|d| {
                        let (s0, s1) = (f64::from(self.log_std[d]), f64::from(theta[np + d]));
                        let diff = f64::from(a[d]) - f64::from(b[d]);
                        (s1 - s0) + ((2.0 * s0).exp() + diff * diff) / (2.0 * (2.0 * s1).exp()) - 0.5
                    })
                    .sum(),
            };
        }
        total / rows as f64
    }
}

fn forward(net: &FastMlp, obs: &[f32]) -> Vec<f32> {
    let rows = obs.len() / net.input_dim();
    let mut ws = match net.workspace(rows) {
        Ok(w) => w,
        Err(e) => panic!("{e}"),
    };
    let mut out = vec![0.0; rows * net.output_dim()];
    if let Err(e) = net.forward(obs, rows, &mut ws, &mut out) {
        panic!("{e}");
    }
    out
}

fn log_softmax(z: &[f32]) -> Vec<f64> {
    let z: Vec<f64> = z.iter().map(|&x| f64::from(x)).collect();
    let max = z.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let lse = max + z.iter().map(|x| (x - max).exp()).sum::<f64>().ln();
    z.iter().map(|x| x - lse).collect()
}

/// The dense matrix of `(F + damping·I)` from products with the unit vectors (column-major).
fn dense_fisher(ng: &mut NaturalGradient, damping: f64) -> Result<Vec<Vec<f64>>> {
    let p = ng.num_params();
    let mut columns = Vec::with_capacity(p);
    let (mut e, mut out) = (vec![0.0f32; p], vec![0.0f32; p]);
    for j in 0..p {
        e.fill(0.0);
        e[j] = 1.0;
        ng.fisher_vector_product(&e, damping, &mut out)?;
        columns.push(out.iter().map(|&x| f64::from(x)).collect());
    }
    Ok(columns)
}

/// Solves the symmetric positive-definite system `A x = b` by Cholesky (A given as columns).
fn cholesky_solve(a: &[Vec<f64>], b: &[f64]) -> Vec<f64> {
    let n = b.len();
    let mut l = vec![vec![0.0f64; n]; n];
    for i in 0..n {
        for j in 0..=i {
            // Symmetrise: a[j][i] is A_ij.
            let aij = 0.5 * (a[j][i] + a[i][j]);
            let s: f64 = (0..j).map(|k| l[i][k] * l[j][k]).sum();
            if i == j {
                assert!(aij - s > 0.0, "the damped Fisher is not positive definite");
                l[i][j] = (aij - s).sqrt();
            } else {
                l[i][j] = (aij - s) / l[j][j];
            }
        }
    }
    let mut y = vec![0.0; n];
    for i in 0..n {
        y[i] = (b[i] - (0..i).map(|k| l[i][k] * y[k]).sum::<f64>()) / l[i][i];
    }
    let mut x = vec![0.0; n];
    for i in (0..n).rev() {
        x[i] = (y[i] - (i + 1..n).map(|k| l[k][i] * x[k]).sum::<f64>()) / l[i][i];
    }
    x
}

fn rel_err(got: &[f64], want: &[f64]) -> f64 {
    let diff: f64 = got.iter().zip(want).map(|(a, b)| (a - b) * (a - b)).sum::<f64>().sqrt();
    let norm: f64 = want.iter().map(|b| b * b).sum::<f64>().sqrt();
    diff / norm
}

fn heads() -> [PolicyHead; 2] {
    [PolicyHead::Categorical { n: 3 }, PolicyHead::Gaussian { dim: 2 }]
}

#[test]
fn fisher_vector_product_equals_the_closed_form_fisher_of_a_linear_policy() -> Result<()> {
    // A linear policy z = W x + b: J maps (dW, db) to dW x + db, so the mean Fisher is
    // F[(j,i),(j',i')] = mean_s M_s[j,j'] x̃_i x̃_i' with x̃ = (x, 1), M = diag(p) − ppᵀ for a
    // categorical head and diag(1/σ²) for Gaussian means; each log-std adds 2 on the diagonal.
    let (d, rows) = (3usize, 7usize);
    for head in heads() {
        let problem = Problem::new(head, d, &[], rows, 11);
        let mut ng = problem.prepared()?;
        let dense = dense_fisher(&mut ng, 0.0)?;
        let k = head.out_dim();
        let logits = forward(&problem.net, &problem.obs);
        let p = ng.num_params();
        let index = |j: usize, i: usize| if i < d { j * d + i } else { k * d + j };
        let mut want = vec![vec![0.0f64; p]; p];
        for s in 0..rows {
            let x: Vec<f64> = problem.obs[s * d..(s + 1) * d].iter().map(|&v| f64::from(v)).chain([1.0]).collect();
            let m: Vec<Vec<f64>> = match head {
                PolicyHead::Categorical { .. } => {
                    let probs: Vec<f64> = log_softmax(&logits[s * k..(s + 1) * k]).iter().map(|l| l.exp()).collect();
                    (0..k)
                        .map(|j| (0..k).map(|jj| if j == jj { probs[j] } else { 0.0 } - probs[j] * probs[jj]).collect())
                        .collect()
                }
                PolicyHead::Gaussian { .. } => (0..k)
                    .map(|j| {
                        (0..k)
                            .map(|jj| if j == jj { (-2.0 * f64::from(problem.log_std[j])).exp() } else { 0.0 })
                            .collect()
                    })
                    .collect(),
            };
            for j in 0..k {
                for i in 0..=d {
                    for jj in 0..k {
                        for ii in 0..=d {
                            want[index(jj, ii)][index(j, i)] += m[j][jj] * x[i] * x[ii] / rows as f64;
                        }
                    }
                }
            }
        }
        for (l, column) in want.iter_mut().enumerate().skip(k * (d + 1)) {
            column[l] = 2.0;
        }
        for c in 0..p {
            for r in 0..p {
                let (got, exp) = (dense[c][r], want[c][r]);
                assert!(
                    (got - exp).abs() < 1e-5 * (1.0 + exp.abs()),
                    "{head:?}: F[{r},{c}] = {got}, closed form {exp}"
                );
            }
        }
    }
    Ok(())
}

#[test]
fn fisher_quadratic_form_is_the_second_derivative_of_the_mean_kl() -> Result<()> {
    // On a tanh network: vᵀFv = d²/dh² mean KL(π_old ‖ π_{θ+hv}) at h = 0, by the symmetric
    // difference (KL(+h) + KL(−h) − 2·0)/h² (error O(h²)); the KL is computed in f64 here.
    for head in heads() {
        let problem = Problem::new(head, 4, &[6, 5], 12, 3);
        let mut ng = problem.prepared()?;
        let p = ng.num_params();
        let theta = ng.theta_old().to_vec();
        let mut rng = rng_from_seed(99);
        let mut fv = vec![0.0f32; p];
        for trial in 0..4 {
            let v: Vec<f32> = (0..p).map(|_| normal(&mut rng)).collect();
            ng.fisher_vector_product(&v, 0.0, &mut fv)?;
            let quad: f64 = v.iter().zip(&fv).map(|(&a, &b)| f64::from(a) * f64::from(b)).sum();
            let h = 1e-2f32;
            let shifted = |sign: f32| -> Vec<f32> { theta.iter().zip(&v).map(|(t, x)| t + sign * h * x).collect() };
            let fd = (problem.kl_f64(&shifted(1.0)) + problem.kl_f64(&shifted(-1.0))) / f64::from(h * h);
            assert!(
                (quad - fd).abs() < 2e-3 * quad.abs(),
                "{head:?} trial {trial}: vᵀFv = {quad}, finite difference {fd}"
            );
        }
        // The damping adds λ‖v‖².
        let v: Vec<f32> = (0..p).map(|_| normal(&mut rng)).collect();
        let mut damped = vec![0.0f32; p];
        ng.fisher_vector_product(&v, 0.0, &mut fv)?;
        ng.fisher_vector_product(&v, 0.1, &mut damped)?;
        for ((a, b), x) in damped.iter().zip(&fv).zip(&v) {
            assert!((a - b - 0.1 * x).abs() < 1e-5, "damping: {a} vs {b} + 0.1·{x}");
        }
    }
    Ok(())
}

#[test]
fn conjugate_gradient_matches_a_direct_solve_of_the_damped_fisher_system() -> Result<()> {
    for head in heads() {
        let problem = Problem::new(head, 3, &[5], 16, 7);
        let mut ng = problem.prepared()?;
        let p = ng.num_params();
        let dense = dense_fisher(&mut ng, 0.1)?;
        for (c, column) in dense.iter().enumerate() {
            for (r, value) in column.iter().enumerate().take(c) {
                assert!((value - dense[r][c]).abs() < 1e-6, "{head:?}: F is not symmetric at ({r}, {c})");
            }
        }
        let mut g = vec![0.0f32; p];
        ng.surrogate_gradient(&mut g)?;
        let g64: Vec<f64> = g.iter().map(|&x| f64::from(x)).collect();
        let direct = cholesky_solve(&dense, &g64);
        let mut x = vec![0.0f32; p];
        let iters = conjugate_gradient(|v, out| ng.fisher_vector_product(v, 0.1, out), &g, 4 * p, 1e-24, &mut x)?;
        let x64: Vec<f64> = x.iter().map(|&v| f64::from(v)).collect();
        let err = rel_err(&x64, &direct);
        assert!(err < 1e-5, "{head:?}: CG ({iters} iterations) vs Cholesky relative error {err}");
        // A single iteration is only the steepest-descent step: far from the solution.
        let mut x1 = vec![0.0f32; p];
        conjugate_gradient(|v, out| ng.fisher_vector_product(v, 0.1, out), &g, 1, 0.0, &mut x1)?;
        let x1: Vec<f64> = x1.iter().map(|&v| f64::from(v)).collect();
        assert!(rel_err(&x1, &direct) > 1e-2, "{head:?}: one CG iteration should not solve the system");
    }
    Ok(())
}

#[test]
fn surrogate_gradient_matches_finite_differences_of_the_surrogate() -> Result<()> {
    for head in heads() {
        let problem = Problem::new(head, 4, &[6], 10, 5);
        let mut ng = problem.prepared()?;
        let p = ng.num_params();
        let theta = ng.theta_old().to_vec();
        let mut g = vec![0.0f32; p];
        ng.surrogate_gradient(&mut g)?;
        let mut rng = rng_from_seed(4);
        let v: Vec<f32> = (0..p).map(|_| normal(&mut rng)).collect();
        let h = 1e-3f32;
        let plus: Vec<f32> = theta.iter().zip(&v).map(|(t, x)| t + h * x).collect();
        let minus: Vec<f32> = theta.iter().zip(&v).map(|(t, x)| t - h * x).collect();
        let fd = (ng.evaluate(&plus)?.surrogate - ng.evaluate(&minus)?.surrogate) / f64::from(2.0 * h);
        let dir: f64 = g.iter().zip(&v).map(|(&a, &b)| f64::from(a) * f64::from(b)).sum();
        assert!((dir - fd).abs() < 2e-3 * (1.0 + dir.abs()), "{head:?}: gᵀv = {dir}, finite difference {fd}");
        // At θ_old every ratio is 1: the surrogate is the mean advantage and the KL zero.
        let at_old = ng.evaluate(&theta)?;
        let mean_adv = problem.advantages.iter().map(|&a| f64::from(a)).sum::<f64>() / 10.0;
        assert!((at_old.surrogate - mean_adv).abs() < 1e-6 && at_old.kl.abs() < 1e-7, "{at_old:?}");
    }
    Ok(())
}

fn trpo_options(max_kl: f64) -> StepOptions {
    StepOptions {
        rule: StepRule::Trpo,
        max_kl,
        cg_iters: 10,
        cg_damping: 0.1,
        line_search_max_iter: 10,
        line_search_shrink: 0.8,
        npg_learning_rate: 0.0,
        step_scale: 1.0,
    }
}

#[test]
fn trpo_steps_stay_inside_the_trust_region_and_improve_the_surrogate() -> Result<()> {
    for head in heads() {
        let mut problem = Problem::new(head, 4, &[8], 64, 21);
        let mut rng = rng_from_seed(8);
        let np = problem.net.num_params();
        for update in 0..5 {
            let mut ng = problem.prepared()?;
            let step = ng.step(&trpo_options(0.01))?;
            assert!(step.accepted, "{head:?} update {update}: {step:?}");
            let measured = problem.kl_f64(ng.theta_new());
            assert!(measured <= 0.01, "{head:?} update {update}: KL {measured} > ε");
            assert!((measured - step.kl).abs() < 1e-4, "{head:?}: reported KL {} vs {measured}", step.kl);
            assert!(step.surrogate_improvement > 0.0, "{head:?} update {update}: {step:?}");
            // The quadratic model puts the full step on the boundary; the measured KL is close.
            assert!(measured > 1e-3, "{head:?} update {update}: KL {measured} far inside the region");
            let theta = ng.theta_new().to_vec();
            problem
                .net
                .set_params(&theta[..np])
                .map_err(|e| deeprl_algos::harness::HarnessError::algorithm("test", e))?;
            problem.log_std.copy_from_slice(&theta[np..]);
            for a in problem.advantages.iter_mut() {
                *a = normal(&mut rng);
            }
        }
    }
    Ok(())
}

#[test]
fn line_search_backtracks_from_a_too_large_step_and_rejects_what_it_cannot_fix() -> Result<()> {
    for head in heads() {
        let problem = Problem::new(head, 4, &[8], 64, 13);
        let mut ng = problem.prepared()?;
        let theta_old = ng.theta_old().to_vec();
        // A step 30× the trust-region step with one candidate: its KL is far above ε.
        let too_big = StepOptions { step_scale: 30.0, line_search_max_iter: 1, ..trpo_options(0.01) };
        let step = ng.step(&too_big)?;
        assert!(!step.accepted && step.line_search_steps == 1 && step.kl == 0.0, "{head:?}: {step:?}");
        assert_eq!(ng.theta_new(), theta_old.as_slice(), "a rejected step keeps the old parameters");
        // With enough halvings the same step is shrunk back inside the region.
        let backtracking = StepOptions { line_search_max_iter: 30, line_search_shrink: 0.5, ..too_big };
        let step = ng.step(&backtracking)?;
        assert!(step.accepted && step.line_search_steps > 1 && step.step_fraction < 1.0, "{head:?}: {step:?}");
        assert!(problem.kl_f64(ng.theta_new()) <= 0.01, "{head:?}: {step:?}");
        // A step against the gradient lowers the surrogate: every candidate is rejected.
        let uphill = StepOptions { step_scale: -1.0, ..trpo_options(0.01) };
        let step = ng.step(&uphill)?;
        assert!(!step.accepted && step.line_search_steps == 10, "{head:?}: {step:?}");
        assert_eq!(ng.theta_new(), theta_old.as_slice());
        // NPG has no line search: a fixed large step is taken even outside the region.
        let npg = StepOptions { rule: StepRule::Npg, npg_learning_rate: 50.0, ..trpo_options(0.01) };
        let step = ng.step(&npg)?;
        assert!(step.accepted && step.line_search_steps == 1 && step.kl > 0.01, "{head:?}: {step:?}");
        // NPG with the KL step size √(2ε / sᵀFs) puts the quadratic model of the KL on ε, so
        // with little damping the measured KL is close to ε (up to third-order terms).
        let npg = StepOptions { rule: StepRule::Npg, cg_damping: 1e-4, ..trpo_options(0.01) };
        let step = ng.step(&npg)?;
        assert!(step.accepted && (step.kl - 0.01).abs() < 0.003, "{head:?}: {step:?}");
    }
    Ok(())
}

fn cartpole_preset() -> Result<TrpoConfig> {
    let preset = zoo_preset("trpo", "CartPole-v1")?;
    assert!(preset.is_some(), "zoo/trpo.toml has a CartPole-v1 preset");
    load_config(preset.as_ref(), None, &[])
}

#[test]
fn zoo_presets_parse_and_validate() -> Result<()> {
    for env in ["CartPole-v1", "Acrobot-v1", "Pendulum-v1", "MountainCarContinuous-v0"] {
        let preset = zoo_preset("trpo", env)?;
        assert!(preset.is_some(), "no TRPO preset for {env}");
        let config: TrpoConfig = load_config(preset.as_ref(), None, &[])?;
        assert!(config.validate().is_ok(), "{env}");
    }
    let bad: Result<TrpoConfig> = load_config(None, None, &["mode=\"sgd\"".to_string()]);
    assert!(bad.is_err(), "an unknown mode is rejected");
    let unknown: Result<TrpoConfig> = load_config(None, None, &["max_kll=0.1".to_string()]);
    assert!(unknown.is_err(), "an unknown key is rejected");
    Ok(())
}

#[test]
fn agent_updates_respect_max_kl_and_checkpoints_restore_the_policy() -> Result<()> {
    one_thread();
    let config = TrpoConfig { n_envs: 2, n_steps: 128, batch_size: 64, normalize_obs: true, ..cartpole_preset()? };
    let mut agent = Trpo::new(config, deeprl_envs::make("CartPole-v1")?, 3)?;
    let mut ctx = TrainContext::in_memory(quiet(6 * 256));
    for update in 1..=6u64 {
        agent.learn(update * 256, &mut ctx)?;
        let Some(stats) = agent.last_update() else { panic!("no update after learn") };
        assert!(stats.policy.kl <= 0.01, "update {update}: KL {}", stats.policy.kl);
        assert!(stats.value_loss.is_finite());
    }
    let dir = std::env::temp_dir().join(format!("deeprl-trpo-ckpt-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    agent.save(&dir)?;
    let mut loaded = Trpo::load(&dir, deeprl_envs::make("CartPole-v1")?)?;
    assert_eq!(loaded.step(), agent.step());
    assert_eq!(loaded.actor_critic().nets()[0].params(), agent.actor_critic().nets()[0].params());
    assert_eq!(loaded.actor_critic().nets()[1].params(), agent.actor_critic().nets()[1].params());
    assert!(agent.obs_normalizer().is_some() && agent.obs_normalizer() == loaded.obs_normalizer());
    for k in 0..20 {
        let x = k as f32 * 0.02;
        let obs = [x - 0.2, 0.5 - x, 0.1 * x, x - 0.25];
        assert_eq!(agent.act(&obs, true)?, loaded.act(&obs, true)?, "observation {obs:?}");
    }
    std::fs::remove_dir_all(&dir).ok();
    Ok(())
}

#[test]
fn trpo_solves_cartpole_with_the_zoo_preset() -> Result<()> {
    one_thread();
    let mut agent = Trpo::new(cartpole_preset()?, deeprl_envs::make("CartPole-v1")?, 0)?;
    let mut ctx = TrainContext::in_memory(quiet(100_000));
    let start = std::time::Instant::now();
    let summary = train(&mut agent, &mut ctx)?;
    eprintln!("TRPO CartPole 100k: {:.2} s, {} episodes", start.elapsed().as_secs_f64(), summary.episodes);
    let mut eval_env = deeprl_envs::make("CartPole-v1")?;
    let report = evaluate_agent(eval_env.as_mut(), &mut agent, 20, 10_000)?;
    eprintln!("TRPO CartPole eval mean return {}", report.mean);
    assert!(report.mean >= 475.0, "TRPO CartPole eval return {} < 475", report.mean);
    Ok(())
}

#[test]
fn natural_policy_gradient_learns_cartpole() -> Result<()> {
    one_thread();
    // NPG: the same preset with the natural-gradient step and no line search; untuned, so the
    // threshold is well below solving (a random policy scores about 22).
    let config = TrpoConfig { mode: deeprl_algos::pg::trpo::StepRule::Npg, ..cartpole_preset()? };
    let mut agent = Trpo::new(config, deeprl_envs::make("CartPole-v1")?, 2)?;
    let mut ctx = TrainContext::in_memory(quiet(100_000));
    let start = std::time::Instant::now();
    train(&mut agent, &mut ctx)?;
    let mut eval_env = deeprl_envs::make("CartPole-v1")?;
    let report = evaluate_agent(eval_env.as_mut(), &mut agent, 20, 10_000)?;
    eprintln!("NPG CartPole 100k: {:.2} s, eval mean return {}", start.elapsed().as_secs_f64(), report.mean);
    assert!(report.mean >= 200.0, "NPG CartPole eval return {} < 200", report.mean);
    Ok(())
}

#[test]
fn trpo_learns_pendulum_with_the_zoo_preset() -> Result<()> {
    one_thread();
    // The continuous path: a diagonal Gaussian with a state-independent log-std (RL-Zoo adds
    // gSDE here, which deeprl does not implement). A random policy scores about −1200.
    let preset = zoo_preset("trpo", "Pendulum-v1")?;
    let config: TrpoConfig = load_config(preset.as_ref(), None, &[])?;
    let mut agent = Trpo::new(config, deeprl_envs::make("Pendulum-v1")?, 0)?;
    let mut ctx = TrainContext::in_memory(quiet(100_000));
    let start = std::time::Instant::now();
    train(&mut agent, &mut ctx)?;
    let mut eval_env = deeprl_envs::make("Pendulum-v1")?;
    let report = evaluate_agent(eval_env.as_mut(), &mut agent, 10, 10_000)?;
    eprintln!("TRPO Pendulum 100k: {:.2} s, eval mean return {}", start.elapsed().as_secs_f64(), report.mean);
    assert!(report.mean >= -400.0, "TRPO Pendulum eval return {} < -400", report.mean);
    Ok(())
}

#[test]
fn a_nan_advantage_is_an_error_and_training_is_deterministic() -> Result<()> {
    one_thread();
    let mut problem = Problem::new(PolicyHead::Categorical { n: 3 }, 4, &[8], 16, 1);
    problem.advantages[3] = f32::NAN;
    let mut ng = problem.prepared()?;
    let err = match ng.step(&trpo_options(0.01)) {
        Ok(step) => panic!("a NaN advantage gave a step: {step:?}"),
        Err(e) => e.to_string(),
    };
    assert!(err.contains("NaN"), "the error names the NaN: {err}");
    // Same seed, same config: bit-identical networks after two updates.
    let config = TrpoConfig { n_envs: 2, n_steps: 64, batch_size: 32, ..cartpole_preset()? };
    let run = |seed: u64| -> Result<Vec<f32>> {
        let mut agent = Trpo::new(config.clone(), deeprl_envs::make("CartPole-v1")?, seed)?;
        agent.learn(256, &mut TrainContext::in_memory(quiet(256)))?;
        let nets = agent.actor_critic().nets();
        Ok(nets[0].params().iter().chain(nets[1].params()).copied().collect())
    };
    let (a, b, c) = (run(4)?, run(4)?, run(5)?);
    assert_eq!(a, b, "same seed, same result");
    assert_ne!(a, c, "another seed, another result");
    Ok(())
}
