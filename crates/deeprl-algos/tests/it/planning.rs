//! Acceptance tests of the planners (notes §9): LQR against an independent Riccati
//! solver and brute force, iLQR swing-ups, collocation against LQR, CEM-MPC on Pendulum-v1,
//! MCTS on CartPole-v1.

use std::f64::consts::PI;

use deeprl_algos::planning::collocation::{Collocation, CollocationOptions};
use deeprl_algos::planning::ilqr::{IlqrMpc, IlqrOptions};
use deeprl_algos::planning::lqr::{LqrProblem, LqrStage, solve_infinite_horizon};
use deeprl_algos::planning::mcts::{Mcts, MctsOptions};
use deeprl_algos::planning::models::LinearQuadraticModel;
use deeprl_algos::planning::models::{CartPoleSwingUp, PendulumModel, angle_normalize};
use deeprl_algos::planning::shooting::{Cem, CemOptions, Mpc, SequenceOptimizer};
use deeprl_algos::planning::{
    CostDerivatives, DifferentiableDynamics, DynamicsModel, FiniteDifference, Mat, SimulatorModel,
};
use deeprl_core::seeding::DeepRng;
use deeprl_core::{Action, Env};
use rand::{RngExt, SeedableRng};

/// `[[A, B]]` and the block-diagonal `[[Q, N], [Nᵀ, R]]` as one LQR stage.
fn stage(a: &Mat, b: &Mat, q: &Mat, r: &Mat) -> LqrStage {
    let (n, m) = (a.rows(), b.cols());
    let mut f = Mat::zeros(n, n + m);
    f.set_block(0, 0, a);
    f.set_block(0, n, b);
    let mut c = Mat::zeros(n + m, n + m);
    c.set_block(0, 0, q);
    c.set_block(n, n, r);
    LqrStage { f_mat: f, f_vec: vec![0.0; n], c_mat: c, c_vec: vec![0.0; n + m], noise_cov: None }
}

/// The stabilising DARE solution `P = Q + AᵀPA − AᵀPB (R + BᵀPB)⁻¹ BᵀPA` by the
/// structure-preserving doubling algorithm (a different method from the LQR recursion:
/// `A_{k+1} = A_k W⁻¹ A_k`, `G_{k+1} = G_k + A_k W⁻¹ G_k A_kᵀ`,
/// `H_{k+1} = H_k + A_kᵀ H_k W⁻¹ A_k`, `W = I + G_k H_k`, `H_k → P`).
fn dare_by_doubling(a: &Mat, b: &Mat, q: &Mat, r: &Mat) -> Mat {
    let n = a.rows();
    let mut ak = a.clone();
    let mut gk = b.matmul(&r.inverse().unwrap()).matmul(&b.transpose());
    let mut hk = q.clone();
    for _ in 0..60 {
        let w = Mat::identity(n).add(&gk.matmul(&hk));
        let w_inv_a = w.solve(&ak).unwrap();
        let w_inv_g = w.solve(&gk).unwrap();
        let next_h = hk.add(&ak.transpose().matmul(&hk).matmul(&w_inv_a));
        let next_g = gk.add(&ak.matmul(&w_inv_g).matmul(&ak.transpose()));
        let next_a = ak.matmul(&w_inv_a);
        let change = next_h.max_abs_diff(&hk);
        hk = next_h;
        gk = next_g;
        ak = next_a;
        if change < 1e-13 {
            break;
        }
    }
    hk
}

#[test]
fn long_horizon_lqr_gain_matches_dare_by_doubling() {
    // An open-loop unstable 3-state, 2-control system with coupled costs.
    let a = Mat::from_rows(&[&[1.02, 0.1, 0.0], &[0.0, 0.99, 0.1], &[0.05, 0.0, 1.01]]).unwrap();
    let b = Mat::from_rows(&[&[0.0, 0.05], &[0.1, 0.0], &[0.02, 0.1]]).unwrap();
    let q = Mat::from_rows(&[&[1.0, 0.1, 0.0], &[0.1, 0.5, 0.05], &[0.0, 0.05, 0.2]]).unwrap();
    let r = Mat::from_rows(&[&[0.3, 0.05], &[0.05, 0.2]]).unwrap();
    let p = dare_by_doubling(&a, &b, &q, &r);
    // K = −(R + BᵀPB)⁻¹ BᵀPA.
    let bt_p = b.transpose().matmul(&p);
    let k_dare = r.add(&bt_p.matmul(&b)).solve(&bt_p.matmul(&a)).unwrap().scale(-1.0);
    // The DARE residual is ~0, so the reference itself is right.
    let residual =
        q.add(&a.transpose().matmul(&p).matmul(&a)).add(&bt_p.matmul(&a).transpose().matmul(&k_dare)).sub(&p);
    assert!(residual.data().iter().all(|v| v.abs() < 1e-9), "DARE residual {residual:?}");

    let problem = LqrProblem::time_invariant(3, 2, stage(&a, &b, &q, &r), 600).unwrap();
    let sol = problem.solve().unwrap();
    let scale = 1.0 + p.data().iter().fold(0.0f64, |m, v| m.max(v.abs()));
    assert!(sol.value_mats[0].max_abs_diff(&p) < 1e-6 * scale, "V_0 {:?} vs P {p:?}", sol.value_mats[0]);
    assert!(sol.gains[0].max_abs_diff(&k_dare) < 1e-6, "K_0 {:?} vs {k_dare:?}", sol.gains[0]);
    // The gain near the end differs (finite horizon), so the check is not vacuous.
    assert!(sol.gains[599].max_abs_diff(&k_dare) > 1e-2);

    let inf = solve_infinite_horizon(3, 2, &stage(&a, &b, &q, &r), 1e-12, 10_000).unwrap();
    assert!(inf.value_mat.max_abs_diff(&p) < 1e-6 * scale);
    assert!(inf.gain.max_abs_diff(&k_dare) < 1e-6);
    assert!(inf.offset.iter().all(|v| v.abs() < 1e-12));
}

/// A scalar stage `x' = a x + b u + f`, cost `½(q x² + 2 s x u + r u²) + cx x + cu u`.
#[allow(clippy::too_many_arguments)] // one argument per coefficient reads best here
fn scalar_stage(a: f64, b: f64, f: f64, q: f64, s: f64, r: f64, cx: f64, cu: f64) -> LqrStage {
    LqrStage {
        f_mat: Mat::from_rows(&[&[a, b]]).unwrap(),
        f_vec: vec![f],
        c_mat: Mat::from_rows(&[&[q, s], &[s, r]]).unwrap(),
        c_vec: vec![cx, cu],
        noise_cov: None,
    }
}

fn scalar_cost(stages: &[LqrStage], x0: f64, us: &[f64]) -> f64 {
    let mut x = x0;
    let mut cost = 0.0;
    for (st, &u) in stages.iter().zip(us) {
        let c = &st.c_mat;
        cost +=
            0.5 * (c[(0, 0)] * x * x + 2.0 * c[(0, 1)] * x * u + c[(1, 1)] * u * u) + st.c_vec[0] * x + st.c_vec[1] * u;
        x = st.f_mat[(0, 0)] * x + st.f_mat[(0, 1)] * u + st.f_vec[0];
    }
    cost
}

#[test]
fn lqr_cost_equals_brute_force_grid_optimum_on_two_steps() {
    let stages = vec![
        scalar_stage(1.2, 0.5, 0.3, 1.0, 0.2, 0.5, 0.1, -0.2),
        scalar_stage(0.9, 1.0, -0.1, 2.0, 0.0, 0.3, 0.0, 0.4),
    ];
    let problem = LqrProblem::new(1, 1, stages.clone()).unwrap();
    let sol = problem.solve().unwrap();
    let x0 = 1.5;
    // Brute force: a 41×41 grid over (u1, u2), zoomed around the best point 12 times.
    let (mut c1, mut c2, mut half) = (0.0, 0.0, 8.0);
    let mut best = f64::INFINITY;
    for _ in 0..12 {
        let (mut b1, mut b2) = (c1, c2);
        for i in 0..=40 {
            for j in 0..=40 {
                let u1 = c1 - half + half * f64::from(i) / 20.0;
                let u2 = c2 - half + half * f64::from(j) / 20.0;
                let cost = scalar_cost(&stages, x0, &[u1, u2]);
                if cost < best {
                    (best, b1, b2) = (cost, u1, u2);
                }
            }
        }
        (c1, c2, half) = (b1, b2, half / 8.0);
    }
    let lqr_cost = sol.cost_to_go(0, &[x0]);
    assert!((lqr_cost - best).abs() < 1e-9, "LQR {lqr_cost} vs brute force {best}");
    let (_, us, rollout_cost) = sol.rollout(&problem, &[x0]);
    assert!((rollout_cost - best).abs() < 1e-9);
    assert!((us[0][0] - c1).abs() < 1e-5 && (us[1][0] - c2).abs() < 1e-5, "{us:?} vs ({c1}, {c2})");
}

#[test]
fn lqr_cost_equals_batch_least_squares_optimum_on_three_steps() {
    // Shooting form: J(u) is a quadratic in (u1, u2, u3); recover its Hessian and
    // gradient exactly by differences (J is quadratic) and solve H u = −g.
    let stages = vec![
        scalar_stage(0.8, 1.0, 0.5, 1.0, 0.3, 0.4, -0.3, 0.1),
        scalar_stage(1.1, -0.7, 0.0, 0.6, -0.1, 1.0, 0.2, 0.0),
        scalar_stage(1.0, 0.4, -0.2, 3.0, 0.5, 0.2, 0.0, -0.5),
    ];
    let x0 = -0.7;
    let j = |u: &[f64]| scalar_cost(&stages, x0, u);
    let e = |i: usize| {
        let mut v = [0.0; 3];
        v[i] = 1.0;
        v
    };
    let j0 = j(&[0.0; 3]);
    let mut h = Mat::zeros(3, 3);
    let mut g = Mat::zeros(3, 1);
    for i in 0..3 {
        let (ei, mi) = (e(i), e(i).map(|v| -v));
        g[(i, 0)] = 0.5 * (j(&ei) - j(&mi));
        for k in 0..3 {
            let ek = e(k);
            let both: Vec<f64> = (0..3).map(|t| ei[t] + ek[t]).collect();
            h[(i, k)] = j(&both) - j(&ei) - j(&ek) + j0;
        }
    }
    let u_star = h.solve(&g).unwrap().scale(-1.0);
    let best = j(u_star.data());
    let problem = LqrProblem::new(1, 1, stages.clone()).unwrap();
    let sol = problem.solve().unwrap();
    assert!((sol.cost_to_go(0, &[x0]) - best).abs() < 1e-10, "{} vs {best}", sol.cost_to_go(0, &[x0]));
    let (_, us, _) = sol.rollout(&problem, &[x0]);
    for t in 0..3 {
        assert!((us[t][0] - u_star[(t, 0)]).abs() < 1e-9);
    }
}

#[test]
fn linear_gaussian_lqr_keeps_gains_and_adds_exact_noise_cost() {
    let (a, b, sigma2) = (1.1, 0.6, 0.25);
    let mk = |noise: Option<f64>| {
        (0..3)
            .map(|t| LqrStage {
                noise_cov: noise.map(|s| Mat::diag(&[s])),
                ..scalar_stage(a, b, 0.1, 1.0 + t as f64, 0.1, 0.5, 0.2, -0.1)
            })
            .collect::<Vec<_>>()
    };
    let det = LqrProblem::new(1, 1, mk(None)).unwrap().solve().unwrap();
    let stoch_problem = LqrProblem::new(1, 1, mk(Some(sigma2))).unwrap();
    let stoch = stoch_problem.solve().unwrap();
    assert_eq!(det.gains, stoch.gains);
    assert_eq!(det.offsets, stoch.offsets);
    // Exact expected cost of the policy by propagating mean and variance of x.
    let x0 = 0.8;
    let (mut mean, mut var, mut expected) = (x0, 0.0, 0.0);
    for (t, st) in stoch_problem.stages().iter().enumerate() {
        let (k, kk) = (stoch.gains[t][(0, 0)], stoch.offsets[t][0]);
        let c = &st.c_mat;
        // cost(x) = ½(q x² + 2 s x (kx+κ) + r (kx+κ)²) + cx x + cu (kx+κ) = α x² + β x + γ.
        let alpha = 0.5 * (c[(0, 0)] + 2.0 * c[(0, 1)] * k + c[(1, 1)] * k * k);
        let beta = c[(0, 1)] * kk + c[(1, 1)] * k * kk + st.c_vec[0] + st.c_vec[1] * k;
        let gamma = 0.5 * c[(1, 1)] * kk * kk + st.c_vec[1] * kk;
        expected += alpha * (mean * mean + var) + beta * mean + gamma;
        let closed = a + b * k;
        mean = closed * mean + b * kk + 0.1;
        var = closed * closed * var + sigma2;
    }
    assert!((stoch.cost_to_go(0, &[x0]) - expected).abs() < 1e-10, "{} vs {expected}", stoch.cost_to_go(0, &[x0]));
    let noise_term: f64 = (1..=3).map(|t| 0.5 * sigma2 * det.value_mats[t][(0, 0)]).sum();
    assert!(noise_term > 0.1);
    assert!((stoch.cost_to_go(0, &[x0]) - det.cost_to_go(0, &[x0]) - noise_term).abs() < 1e-10);
}

#[test]
fn lqr_rejects_bad_shapes_and_indefinite_control_cost() {
    let bad = LqrStage { f_vec: vec![0.0; 2], ..scalar_stage(1.0, 1.0, 0.0, 1.0, 0.0, 1.0, 0.0, 0.0) };
    assert!(LqrProblem::new(1, 1, vec![bad]).unwrap_err().to_string().contains("f_t"));
    let indefinite = scalar_stage(1.0, 0.0, 0.0, 1.0, 0.0, -1.0, 0.0, 0.0);
    let err = LqrProblem::new(1, 1, vec![indefinite]).unwrap().solve().unwrap_err().to_string();
    assert!(err.contains("stage 0") && err.contains("positive definite"), "{err}");
}

#[test]
fn pendulum_model_matches_the_env_and_finite_differences() {
    let mut model = PendulumModel::new();
    let mut fd = FiniteDifference::new(PendulumModel::new());
    let mut next = [0.0; 2];
    let (mut fx, mut fu, mut fx_fd, mut fu_fd) =
        (Mat::zeros(2, 2), Mat::zeros(2, 1), Mat::zeros(2, 2), Mat::zeros(2, 1));
    let (mut d, mut d_fd) = (CostDerivatives::zeros(2, 1), CostDerivatives::zeros(2, 1));
    for (i, &(th, thd, u)) in
        [(0.3, -1.0, 0.5), (3.0, 2.0, -1.9), (-2.5, 0.1, 1.2), (7.0, -3.0, 0.0)].iter().enumerate()
    {
        let tr = model.step(&[th, thd], &[u], &mut next).unwrap();
        let env_next = deeprl_envs::classic::Pendulum::dynamics([th, thd], u);
        assert_eq!(next, env_next, "case {i}");
        assert_eq!(-tr.reward, deeprl_envs::classic::Pendulum::cost([th, thd], u), "case {i}");
        model.dynamics_jacobians(&[th, thd], &[u], &mut fx, &mut fu).unwrap();
        fd.dynamics_jacobians(&[th, thd], &[u], &mut fx_fd, &mut fu_fd).unwrap();
        assert!(fx.max_abs_diff(&fx_fd) < 1e-7 && fu.max_abs_diff(&fu_fd) < 1e-7, "case {i}: {fx:?} {fx_fd:?}");
        model.cost_derivatives(&[th, thd], &[u], &mut d).unwrap();
        fd.cost_derivatives(&[th, thd], &[u], &mut d_fd).unwrap();
        for (a, b) in d.lx.iter().chain(&d.lu).zip(d_fd.lx.iter().chain(&d_fd.lu)) {
            assert!((a - b).abs() < 1e-6, "case {i}: gradient {a} vs {b}");
        }
        assert!(d.lxx.max_abs_diff(&d_fd.lxx) < 1e-4 && d.luu.max_abs_diff(&d_fd.luu) < 1e-4, "case {i}");
        assert!(d.lux.max_abs_diff(&d_fd.lux) < 1e-4, "case {i}");
    }
    assert!(model.step(&[0.0], &[0.0], &mut next).is_err());
}

#[test]
fn simulator_model_reproduces_the_env_step() {
    let env = deeprl_envs::make("Pendulum-v1").unwrap();
    let mut model = SimulatorModel::from_env(env.as_ref()).unwrap();
    let mut next = [0.0; 2];
    let tr = model.step(&[1.0, 0.5], &[1.5], &mut next).unwrap();
    assert_eq!(next, deeprl_envs::classic::Pendulum::dynamics([1.0, 0.5], 1.5));
    assert_eq!(-tr.reward, deeprl_envs::classic::Pendulum::cost([1.0, 0.5], 1.5));
    assert!(!tr.done);
    assert!(model.step(&[1.0, 0.5], &[f64::NAN], &mut next).is_err());
}

#[test]
fn mpc_ilqr_swings_up_and_holds_the_real_pendulum() {
    let mut env = deeprl_envs::make("Pendulum-v1").unwrap();
    let mut obs = env.reset(Some(0)).unwrap();
    env.set_state(&[PI, 0.0], &mut obs).unwrap();
    let options = IlqrOptions {
        horizon: 60,
        max_iterations: 100,
        control_bounds: Some((vec![-2.0], vec![2.0])),
        restarts: 8,
        seed: 1,
        ..Default::default()
    };
    let mut mpc = IlqrMpc::new(2, 1, options, 3).unwrap();
    let mut model = PendulumModel::new();
    let mut angles = Vec::new();
    let mut total = 0.0;
    for _ in 0..200 {
        let x = env.state().unwrap();
        let u = mpc.act(&mut model, &x).unwrap()[0];
        assert!(u.abs() <= 2.0);
        let step = env.step(&Action::Continuous(vec![u as f32])).unwrap();
        total += step.reward;
        angles.push(angle_normalize(env.state().unwrap()[0]));
    }
    let worst = angles[150..].iter().fold(0.0f64, |m, a| m.max(a.abs()));
    assert!(worst < 0.1, "last 50 steps reach |θ| = {worst}; return {total}");
}

#[test]
fn mpc_ilqr_swings_up_a_cart_pole_with_finite_difference_derivatives() {
    let mut plant = CartPoleSwingUp::new();
    let mut model = FiniteDifference::new(CartPoleSwingUp::new());
    let options = IlqrOptions {
        horizon: 80,
        max_iterations: 200,
        control_bounds: Some((vec![-10.0], vec![10.0])),
        restarts: 8,
        seed: 1,
        ..Default::default()
    };
    let mut mpc = IlqrMpc::new(4, 1, options, 3).unwrap();
    let mut x = CartPoleSwingUp::hanging_down().to_vec();
    let mut next = vec![0.0; 4];
    let mut angles = Vec::new();
    let mut max_x = 0.0f64;
    for _ in 0..300 {
        let u = mpc.act(&mut model, &x).unwrap()[0];
        plant.step(&x, &[u], &mut next).unwrap();
        std::mem::swap(&mut x, &mut next);
        angles.push(angle_normalize(x[2]));
        max_x = max_x.max(x[0].abs());
    }
    let worst = angles[250..].iter().fold(0.0f64, |m, a| m.max(a.abs()));
    assert!(worst < 0.1, "last 50 steps reach |θ| = {worst}");
    assert!(x[0].abs() < 0.5 && max_x < 5.0, "cart at {} (max {max_x})", x[0]);
}

#[test]
fn cem_mpc_solves_pendulum_from_random_starts() {
    let mut env = deeprl_envs::make("Pendulum-v1").unwrap();
    let mut model = SimulatorModel::new(deeprl_envs::registry::make_unwrapped("Pendulum-v1").unwrap()).unwrap();
    let options = CemOptions { horizon: 20, population: 60, iterations: 3, seed: 7, ..Default::default() };
    let mut mpc = Mpc::new(Cem::new(env.action_space(), options).unwrap());
    let mut returns = Vec::new();
    for episode in 0..10 {
        env.reset(Some(episode)).unwrap();
        mpc.reset();
        let mut total = 0.0;
        loop {
            let x = env.state().unwrap();
            let u = mpc.act(&mut model, &x).unwrap()[0];
            let step = env.step(&Action::Continuous(vec![u as f32])).unwrap();
            total += step.reward;
            if step.terminated || step.truncated {
                break;
            }
        }
        returns.push(total);
    }
    let mean = returns.iter().sum::<f64>() / returns.len() as f64;
    assert!(mean >= -200.0, "mean return {mean}: {returns:?}");
    assert_eq!(mpc.optimizer().horizon(), 20);
}

/// A weak default policy: push toward the side the pole leans to (ignoring velocities),
/// with a random action a quarter of the time.
fn lean_rollout(state: &[f64], n: usize, rng: &mut DeepRng) -> usize {
    if rng.random::<f64>() < 0.25 { rng.random_range(0..n) } else { usize::from(state[2] > 0.0) }
}

#[test]
fn mcts_balances_cart_pole() {
    // The default policy alone fails quickly, so the search is what balances the pole.
    let mut env = deeprl_envs::make("CartPole-v1").unwrap();
    env.reset(Some(11)).unwrap();
    let mut rng = DeepRng::seed_from_u64(11);
    let mut alone = 0.0;
    loop {
        let x = env.state().unwrap();
        let step = env.step(&Action::Discrete(lean_rollout(&x, 2, &mut rng))).unwrap();
        alone += step.reward;
        if step.terminated || step.truncated {
            break;
        }
    }
    assert!(alone < 100.0, "the rollout policy alone gets {alone}");

    let mut model = SimulatorModel::new(deeprl_envs::registry::make_unwrapped("CartPole-v1").unwrap()).unwrap();
    let options = MctsOptions { simulations: 64, rollout_depth: 100, exploration: 20.0, discount: 1.0, seed: 3 };
    let mut mcts = Mcts::with_policy(2, options, lean_rollout).unwrap();
    env.reset(Some(11)).unwrap();
    let mut total = 0.0;
    loop {
        let x = env.state().unwrap();
        let a = mcts.plan(&mut model, &x).unwrap();
        let step = env.step(&Action::Discrete(a)).unwrap();
        total += step.reward;
        if step.terminated || step.truncated {
            break;
        }
    }
    assert!(total >= 475.0, "return {total}");
    assert_eq!(mcts.root_visits().iter().sum::<f64>(), 64.0);
    assert!(Mcts::new(2, MctsOptions { simulations: 0, ..Default::default() }).is_err());
}

#[test]
fn run_planner_validates_names_options_and_spaces() {
    use deeprl_algos::planning::{PlanReport, PlannerOptions, run_planner};
    let opts = PlannerOptions { horizon: 10, budget: 20, iterations: 2, max_steps: Some(15), ..Default::default() };
    let err = run_planner("cme", "Pendulum-v1", &opts).unwrap_err().to_string();
    assert!(err.contains("unknown planner 'cme'") && err.contains("cem"), "{err}");
    let err = run_planner("cem", "Pendulum-v1", &PlannerOptions { budget: 0, ..opts.clone() }).unwrap_err().to_string();
    assert!(err.contains("budget"), "{err}");
    let err = run_planner("mcts", "Pendulum-v1", &opts).unwrap_err().to_string();
    assert!(err.contains("Discrete"), "{err}");
    let err = run_planner("cem", "CartPole-v1", &opts).unwrap_err().to_string();
    assert!(err.contains("Box"), "{err}");
    for name in ["random-shooting", "cem", "mppi", "ilqr"] {
        let report = run_planner(name, "Pendulum-v1", &opts).unwrap();
        assert_eq!(report.episode_lengths, vec![15], "{name}");
        assert!(report.mean_return < 0.0 && report.seconds_per_step > 0.0, "{name}: {report:?}");
        assert_eq!(
            report,
            PlanReport {
                seconds_per_step: report.seconds_per_step,
                ..run_planner(name, "Pendulum-v1", &opts).unwrap()
            }
        );
    }
    let report = run_planner("mcts", "CartPole-v1", &PlannerOptions { episodes: 2, ..opts }).unwrap();
    assert_eq!(report.episode_returns.len(), 2);
    assert_eq!(report.episode_lengths, vec![15, 15]);
}

/// The open-loop unstable 3-state, 2-control system of the DARE test as a model.
fn coupled_linear_model() -> LinearQuadraticModel {
    let a = Mat::from_rows(&[&[1.02, 0.1, 0.0], &[0.0, 0.99, 0.1], &[0.05, 0.0, 1.01]]).unwrap();
    let b = Mat::from_rows(&[&[0.0, 0.05], &[0.1, 0.0], &[0.02, 0.1]]).unwrap();
    let q = Mat::from_rows(&[&[1.0, 0.1, 0.0], &[0.1, 0.5, 0.05], &[0.0, 0.05, 0.2]]).unwrap();
    let r = Mat::from_rows(&[&[0.3, 0.05], &[0.05, 0.2]]).unwrap();
    LinearQuadraticModel::new(a, b, q, r).unwrap()
}

fn max_abs_diff(a: &[f64], b: &[f64]) -> f64 {
    assert_eq!(a.len(), b.len());
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).fold(0.0, f64::max)
}

#[test]
fn collocation_on_a_linear_quadratic_system_equals_lqr() {
    let horizon = 40;
    let mut model = coupled_linear_model();
    let x0 = [1.0, -0.5, 0.3];
    let (xs, us, lqr_cost) = {
        let problem = model.lqr_problem(horizon, None).unwrap();
        let sol = problem.solve().unwrap();
        assert!((sol.cost_to_go(0, &x0) - sol.rollout(&problem, &x0).2).abs() < 1e-10);
        sol.rollout(&problem, &x0)
    };
    let lqr_states: Vec<f64> = xs.concat();
    let lqr_controls: Vec<f64> = us.concat();
    let options = CollocationOptions { horizon, ..Default::default() };
    // From a shooting rollout of zero controls, and from an infeasible random guess.
    let mut rng = DeepRng::seed_from_u64(3);
    let guess_states: Vec<f64> = (0..(horizon + 1) * 3).map(|_| rng.random_range(-2.0..2.0)).collect();
    let guess_controls: Vec<f64> = (0..horizon * 2).map(|_| rng.random_range(-1.0..1.0)).collect();
    for from_rollout in [true, false] {
        let mut solver = Collocation::new(3, 2, options.clone()).unwrap();
        if from_rollout {
            let start = solver.initialize_with_rollout(&mut model, &x0, &vec![0.0; horizon * 2]).unwrap();
            assert!(start > lqr_cost + 1.0 && solver.max_defect() == 0.0);
        } else {
            solver.set_trajectory(&guess_states, &guess_controls).unwrap();
        }
        let summary = solver.solve(&mut model, &x0).unwrap();
        assert!(summary.converged && summary.iterations <= 5, "from_rollout {from_rollout}: {summary:?}");
        assert!(summary.max_defect < 1e-12, "{summary:?}");
        assert!((summary.cost - lqr_cost).abs() < 1e-10 * lqr_cost, "{} vs LQR {lqr_cost}", summary.cost);
        assert!(max_abs_diff(solver.controls(), &lqr_controls) < 1e-8, "from_rollout {from_rollout}");
        assert!(max_abs_diff(solver.states(), &lqr_states) < 1e-8, "from_rollout {from_rollout}");
    }
}

/// `LinearGaussian-v0` without process noise, as the registry builds it.
fn noiseless_linear_gaussian() -> Box<dyn Env> {
    deeprl_envs::registry::make_with("LinearGaussian-v0", &[("noise_std", "0")]).unwrap()
}

#[test]
fn linear_gaussian_model_predicts_the_registered_env_step_for_step() {
    use deeprl_algos::planning::linear_gaussian_model;
    let mut model = linear_gaussian_model().unwrap();
    let mut env = noiseless_linear_gaussian();
    assert_eq!((model.state_dim(), model.b().cols()), (2, 1));
    // Q and R symmetric and positive: the LQR below needs them so.
    assert_eq!(model.q().max_abs_diff(&model.q().transpose()), 0.0);
    assert!(model.q()[(0, 0)] > 0.0 && model.q()[(1, 1)] > 0.0 && model.r()[(0, 0)] > 0.0);
    let mut rng = DeepRng::seed_from_u64(11);
    let mut obs = env.reset(Some(5)).unwrap();
    let mut next = [0.0; 2];
    for t in 0..60 {
        let x = env.state().unwrap();
        let u: f32 = rng.random_range(-3.0..3.0);
        let reward = model.step(&x, &[f64::from(u)], &mut next).unwrap().reward;
        let outcome = env.step_into(&Action::Continuous(vec![u]), &mut obs).unwrap();
        let env_next = env.state().unwrap();
        assert!(max_abs_diff(&env_next, &next) < 1e-12, "step {t}: env {env_next:?}, model {next:?}");
        assert!((outcome.reward - reward).abs() < 1e-12 * (1.0 + reward.abs()), "step {t}");
    }
    // With the registry's noise the residual x' − (A x + B u) is that noise: zero mean,
    // covariance noise_std² I (the Σ_w of the closed forms below).
    let mut noisy = deeprl_envs::make("LinearGaussian-v0").unwrap();
    noisy.reset(Some(6)).unwrap();
    let (mut sum, mut sum_sq, mut cross, mut count) = ([0.0f64; 2], [0.0f64; 2], 0.0, 0.0);
    for _ in 0..40 {
        noisy.reset(None).unwrap();
        for _ in 0..100 {
            let x = noisy.state().unwrap();
            model.step(&x, &[0.0], &mut next).unwrap();
            noisy.step_into(&Action::Continuous(vec![0.0]), &mut obs).unwrap();
            let w: Vec<f64> = noisy.state().unwrap().iter().zip(&next).map(|(a, b)| a - b).collect();
            (0..2).for_each(|i| (sum[i], sum_sq[i]) = (sum[i] + w[i], sum_sq[i] + w[i] * w[i]));
            cross += w[0] * w[1];
            count += 1.0;
        }
    }
    for i in 0..2 {
        // 4000 draws: the mean's standard error is 1.6e-4, the variance's about 2.2 %.
        assert!((sum[i] / count).abs() < 8e-4, "noise mean {i}: {}", sum[i] / count);
        let var = sum_sq[i] / count;
        assert!((var / 1e-4 - 1.0).abs() < 0.1, "noise variance {i}: {var}");
    }
    assert!((cross / count).abs() < 1e-5, "noise covariance {}", cross / count);
}

#[test]
fn identify_rejects_noisy_and_nonlinear_envs() {
    let mut noisy = deeprl_envs::make("LinearGaussian-v0").unwrap();
    let err = LinearQuadraticModel::identify(noisy.as_mut()).unwrap_err().to_string();
    assert!(err.contains("LinearGaussian-v0 is not x' = A x + B u"), "{err}");
    let mut pendulum = deeprl_envs::make("Pendulum-v1").unwrap();
    let err = LinearQuadraticModel::identify(pendulum.as_mut()).unwrap_err().to_string();
    assert!(err.contains("Pendulum-v1 is not"), "{err}");
    let mut cartpole = deeprl_envs::make("CartPole-v1").unwrap();
    let err = LinearQuadraticModel::identify(cartpole.as_mut()).unwrap_err().to_string();
    assert!(err.contains("Discrete"), "{err}");
    // The noiseless env is identified exactly: A x + B u at a point off the probes.
    let mut env = noiseless_linear_gaussian();
    let model = LinearQuadraticModel::identify(env.as_mut()).unwrap();
    let mut obs = [0.0f32; 2];
    env.set_state(&[0.3, -1.7], &mut obs).unwrap();
    env.step_into(&Action::Continuous(vec![0.9]), &mut obs).unwrap();
    let predicted: Vec<f64> = model
        .a()
        .mul_vec(&[0.3, -1.7])
        .iter()
        .zip(model.b().mul_vec(&[f64::from(0.9f32)]))
        .map(|(a, b)| a + b)
        .collect();
    assert!(max_abs_diff(&env.state().unwrap(), &predicted) < 1e-12);
}

/// Mean and standard error of `values`.
fn mean_and_standard_error(values: &[f64]) -> (f64, f64) {
    let n = values.len() as f64;
    let mean = values.iter().sum::<f64>() / n;
    let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / (n - 1.0);
    (mean, (var / n).sqrt())
}

#[test]
fn lqr_planner_on_linear_gaussian_matches_the_closed_form_and_beats_zero_control() {
    use deeprl_algos::planning::{PlannerOptions, linear_gaussian_model, run_planner};
    use deeprl_core::seeding::SeedSequence;
    let env = deeprl_envs::make("LinearGaussian-v0").unwrap();
    let horizon = env.spec().max_episode_steps.unwrap();
    assert_eq!(horizon, 100);
    let model = linear_gaussian_model().unwrap();
    let noise_cov = Mat::diag(&[1e-4, 1e-4]);
    let sol = model.lqr_problem(horizon, Some(noise_cov.clone())).unwrap().solve().unwrap();
    // §9.4, linear-Gaussian case: E[cost | x₀] = ½ x₀ᵀ V₀ x₀ + Σ_t ½ tr(V_{t+1} Σ_w); over
    // x₀ ~ N(0, I) the first term averages ½ tr(V₀).
    let noise_cost: f64 = (0..horizon).map(|t| 0.5 * sol.value_mats[t + 1].matmul(&noise_cov).trace()).sum();
    assert!((sol.value_consts[0] - noise_cost).abs() < 1e-12, "{} vs {noise_cost}", sol.value_consts[0]);
    assert!(noise_cost > 0.0);
    let expected_return = -(0.5 * sol.value_mats[0].trace() + noise_cost);
    // Zero control: E[cost] = Σ_t ½ tr(Q P_t), P₀ = I, P_{t+1} = A P_t Aᵀ + Σ_w.
    let (mut p, mut zero_expected_return) = (Mat::identity(2), 0.0);
    for _ in 0..horizon {
        zero_expected_return -= 0.5 * model.q().matmul(&p).trace();
        p = model.a().matmul(&p).matmul(&model.a().transpose()).add(&noise_cov);
    }

    let episodes = 800;
    let options = PlannerOptions { episodes, seed: 4, ..Default::default() };
    let report = run_planner("lqr", "LinearGaussian-v0", &options).unwrap();
    assert_eq!(report.episode_lengths, vec![horizon; episodes]);
    let (mean, se) = mean_and_standard_error(&report.episode_returns);
    assert!((mean - expected_return).abs() < 4.0 * se, "LQR: mean {mean} ± {se}, closed form {expected_return}");
    // Given each episode's start state (run_planner resets episode i with env_seed(i)) the
    // spread left is the process noise's, so this pins the policy's cost much tighter.
    let seeds = SeedSequence::new(options.seed);
    let mut probe = deeprl_envs::make("LinearGaussian-v0").unwrap();
    let residuals: Vec<f64> = (0..episodes)
        .map(|i| {
            probe.reset(Some(seeds.env_seed(i))).unwrap();
            report.episode_returns[i] + sol.cost_to_go(0, &probe.state().unwrap())
        })
        .collect();
    let (residual_mean, residual_se) = mean_and_standard_error(&residuals);
    assert!(residual_mean.abs() < 4.0 * residual_se && residual_se < 0.05 * se, "{residual_mean} ± {residual_se}");

    // The zero-control policy from the same start states, against its own closed form.
    let mut zero_env = deeprl_envs::make("LinearGaussian-v0").unwrap();
    let mut obs = [0.0f32; 2];
    let zero_returns: Vec<f64> = (0..episodes)
        .map(|i| {
            zero_env.reset_into(Some(seeds.env_seed(i)), &mut obs).unwrap();
            let mut total = 0.0;
            loop {
                let outcome = zero_env.step_into(&Action::Continuous(vec![0.0]), &mut obs).unwrap();
                total += outcome.reward;
                if outcome.done() {
                    return total;
                }
            }
        })
        .collect();
    let (zero_mean, zero_se) = mean_and_standard_error(&zero_returns);
    assert!(
        (zero_mean - zero_expected_return).abs() < 4.0 * zero_se,
        "{zero_mean} ± {zero_se} vs {zero_expected_return}"
    );
    assert!(expected_return > 0.1 * zero_expected_return, "LQR {expected_return}, zero control {zero_expected_return}");
    assert!(mean > 0.1 * zero_mean, "LQR {mean}, zero control {zero_mean}");
    for (i, (lqr, zero)) in report.episode_returns.iter().zip(&zero_returns).enumerate() {
        assert!(lqr >= zero, "episode {i}: LQR {lqr} < zero control {zero}");
    }
    // Same seed, same returns; planning on another env is refused by name.
    assert_eq!(run_planner("lqr", "LinearGaussian-v0", &options).unwrap().episode_returns, report.episode_returns);
    let err = run_planner("lqr", "Pendulum-v1", &options).unwrap_err().to_string();
    assert!(err.contains("LinearGaussian-v0") && err.contains("Pendulum-v1"), "{err}");
}

/// Every planner preset reaches the return it claims with its settings alone (seed 0, as
/// `deeprl plan PLANNER --env ID` runs it).
#[test]
fn planner_presets_reach_their_stated_returns() {
    use deeprl_algos::planning::{PLANNER_PRESETS, PlannerOptions, planner_preset, run_planner};
    assert!(planner_preset("mcts", "CartPole-v1").is_some() && planner_preset("ilqr", "Pendulum-v1").is_some());
    for preset in PLANNER_PRESETS {
        let options = PlannerOptions { episodes: 3, ..PlannerOptions::from_preset(preset) };
        let report = run_planner(preset.planner, preset.env_id, &options).unwrap();
        assert!(
            report.mean_return >= preset.reaches,
            "{} on {}: mean return {} over {:?}, the preset claims {}",
            preset.planner,
            preset.env_id,
            report.mean_return,
            report.episode_returns,
            preset.reaches
        );
    }
}
