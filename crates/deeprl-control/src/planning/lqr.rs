//! The linear-quadratic regulator (notes §9.4): finite-horizon, time-varying, with linear
//! terms, for `x_{t+1} = F_t [x_t; u_t] + f_t` (optionally plus Gaussian noise of
//! covariance `Σ_t`) and cost `½ [x;u]ᵀ C_t [x;u] + [x;u]ᵀ c_t`; and the infinite-horizon
//! regulator by iterating the recursion to a fixed point.

use deeprl_core::{CoreError, Result};

use super::linalg::{Mat, cholesky_in_place, cholesky_solve_in_place, dot};

/// One time step of an LQR problem.
#[derive(Clone, Debug, PartialEq)]
pub struct LqrStage {
    /// `F_t` (`n × (n+m)`): `x_{t+1} = F_t [x_t; u_t] + f_t`.
    pub f_mat: Mat,
    /// `f_t` (`n`).
    pub f_vec: Vec<f64>,
    /// `C_t` (`(n+m) × (n+m)`, symmetric).
    pub c_mat: Mat,
    /// `c_t` (`n+m`).
    pub c_vec: Vec<f64>,
    /// `Σ_t` (`n × n`), the covariance of Gaussian dynamics noise; `None` when deterministic.
    pub noise_cov: Option<Mat>,
}

/// A finite-horizon LQR problem: `stages[t]` for `t = 0..T` (the notes' `t = 1..T`).
#[derive(Clone, Debug, PartialEq)]
pub struct LqrProblem {
    n: usize,
    m: usize,
    stages: Vec<LqrStage>,
}

impl LqrProblem {
    /// A problem with `n` states, `m` controls and the given stages; checks every shape
    /// and that each `C_t` is symmetric.
    pub fn new(n: usize, m: usize, stages: Vec<LqrStage>) -> Result<Self> {
        if n == 0 || m == 0 || stages.is_empty() {
            return Err(CoreError::InvalidArgument(format!(
                "LQR needs at least one state, one control and one stage (got n={n}, m={m}, {} stages)",
                stages.len()
            )));
        }
        let nm = n + m;
        for (t, s) in stages.iter().enumerate() {
            let bad = |what: &str, got: String, want: String| {
                Err(CoreError::Shape(format!("LQR stage {t}: {what} is {got}, expected {want}")))
            };
            if (s.f_mat.rows(), s.f_mat.cols()) != (n, nm) {
                return bad("F_t", format!("{}x{}", s.f_mat.rows(), s.f_mat.cols()), format!("{n}x{nm}"));
            }
            if s.f_vec.len() != n {
                return bad("f_t", s.f_vec.len().to_string(), n.to_string());
            }
            if (s.c_mat.rows(), s.c_mat.cols()) != (nm, nm) {
                return bad("C_t", format!("{}x{}", s.c_mat.rows(), s.c_mat.cols()), format!("{nm}x{nm}"));
            }
            if s.c_vec.len() != nm {
                return bad("c_t", s.c_vec.len().to_string(), nm.to_string());
            }
            if let Some(cov) = &s.noise_cov
                && (cov.rows(), cov.cols()) != (n, n)
            {
                return bad("Σ_t", format!("{}x{}", cov.rows(), cov.cols()), format!("{n}x{n}"));
            }
            if s.c_mat.max_abs_diff(&s.c_mat.transpose())
                > 1e-12 * (1.0 + s.c_mat.data().iter().map(|v| v.abs()).sum::<f64>())
            {
                return Err(CoreError::InvalidArgument(format!("LQR stage {t}: C_t is not symmetric")));
            }
        }
        Ok(Self { n, m, stages })
    }

    /// The same stage repeated `horizon` times.
    pub fn time_invariant(n: usize, m: usize, stage: LqrStage, horizon: usize) -> Result<Self> {
        Self::new(n, m, vec![stage; horizon])
    }

    /// Number of states.
    pub fn state_dim(&self) -> usize {
        self.n
    }

    /// Number of controls.
    pub fn control_dim(&self) -> usize {
        self.m
    }

    /// The stages.
    pub fn stages(&self) -> &[LqrStage] {
        &self.stages
    }

    /// Solves the problem by the backward recursion.
    pub fn solve(&self) -> Result<LqrSolution> {
        let (n, m) = (self.n, self.m);
        let horizon = self.stages.len();
        let mut gains = vec![Mat::zeros(m, n); horizon];
        let mut offsets = vec![vec![0.0; m]; horizon];
        let mut value_mats = vec![Mat::zeros(n, n); horizon + 1];
        let mut value_vecs = vec![vec![0.0; n]; horizon + 1];
        let mut value_consts = vec![0.0; horizon + 1];
        for t in (0..horizon).rev() {
            let step = backward_step(n, m, &self.stages[t], &value_mats[t + 1], &value_vecs[t + 1])
                .map_err(|e| CoreError::InvalidArgument(format!("LQR at stage {t}: {e}")))?;
            value_consts[t] = value_consts[t + 1] + step.constant;
            gains[t] = step.gain;
            offsets[t] = step.offset;
            value_mats[t] = step.value_mat;
            value_vecs[t] = step.value_vec;
        }
        Ok(LqrSolution { gains, offsets, value_mats, value_vecs, value_consts })
    }
}

/// The LQR solution: the time-varying affine policy and the quadratic value functions.
#[derive(Clone, Debug, PartialEq)]
pub struct LqrSolution {
    /// `K_t` (`m × n`).
    pub gains: Vec<Mat>,
    /// `k_t` (`m`).
    pub offsets: Vec<Vec<f64>>,
    /// `V_t` (`n × n`), `T + 1` of them (`V_T = 0` after the last stage).
    pub value_mats: Vec<Mat>,
    /// `v_t` (`n`), `T + 1` of them.
    pub value_vecs: Vec<Vec<f64>>,
    /// The constant of the value function at each `t` (includes the expected noise cost).
    pub value_consts: Vec<f64>,
}

impl LqrSolution {
    /// The optimal control at step `t` in state `x`: `u_t = K_t x_t + k_t` (eq. 64).
    pub fn control(&self, t: usize, x: &[f64]) -> Vec<f64> {
        let mut u = self.gains[t].mul_vec(x);
        u.iter_mut().zip(&self.offsets[t]).for_each(|(a, b)| *a += b);
        u
    }

    /// The optimal (expected) cost-to-go from state `x` at step `t`:
    /// `½ xᵀ V_t x + xᵀ v_t + const_t`.
    pub fn cost_to_go(&self, t: usize, x: &[f64]) -> f64 {
        0.5 * dot(x, &self.value_mats[t].mul_vec(x)) + dot(x, &self.value_vecs[t]) + self.value_consts[t]
    }

    /// Runs the noise-free forward recursion (eqs. 64–65) from `x0`: returns the states
    /// (`T + 1`), the controls (`T`) and the total cost.
    pub fn rollout(&self, problem: &LqrProblem, x0: &[f64]) -> (Vec<Vec<f64>>, Vec<Vec<f64>>, f64) {
        let mut xs = vec![x0.to_vec()];
        let mut us = Vec::with_capacity(problem.stages.len());
        let mut cost = 0.0;
        for (t, stage) in problem.stages.iter().enumerate() {
            let x = &xs[t];
            let u = self.control(t, x);
            let z: Vec<f64> = x.iter().chain(&u).copied().collect();
            cost += 0.5 * dot(&z, &stage.c_mat.mul_vec(&z)) + dot(&z, &stage.c_vec);
            let mut next = stage.f_mat.mul_vec(&z);
            next.iter_mut().zip(&stage.f_vec).for_each(|(a, b)| *a += b);
            us.push(u);
            xs.push(next);
        }
        (xs, us, cost)
    }
}

/// One step of the backward recursion.
struct BackwardStep {
    gain: Mat,
    offset: Vec<f64>,
    value_mat: Mat,
    value_vec: Vec<f64>,
    constant: f64,
}

fn backward_step(
    n: usize,
    m: usize,
    stage: &LqrStage,
    v_next: &Mat,
    v_vec_next: &[f64],
) -> Result<BackwardStep, String> {
    let f = &stage.f_mat;
    // §9.4: Q_t = C_t + F_tᵀ V_{t+1} F_t,  q_t = c_t + F_tᵀ V_{t+1} f_t + F_tᵀ v_{t+1}
    // (the notes print the last term as `F_tᵀ V_{t+1}`; the vector `v_{t+1}` is meant).
    let vf = v_next.matmul(f);
    let q_mat = stage.c_mat.add(&f.t_matmul(&vf));
    let mut lin = v_next.mul_vec(&stage.f_vec);
    lin.iter_mut().zip(v_vec_next).for_each(|(a, b)| *a += b);
    let mut q_vec = f.t_mul_vec(&lin);
    q_vec.iter_mut().zip(&stage.c_vec).for_each(|(a, b)| *a += b);
    let q_xx = q_mat.block(0, 0, n, n);
    let q_ux = q_mat.block(n, 0, m, n);
    let q_uu = q_mat.block(n, n, m, m);
    let (q_x, q_u) = q_vec.split_at(n);
    // K_t = −Q_uu⁻¹ Q_ux, k_t = −Q_uu⁻¹ q_u.
    let mut chol = q_uu.clone();
    if !cholesky_in_place(&mut chol) {
        return Err("Q_uu is not positive definite".into());
    }
    let mut gain = Mat::zeros(m, n);
    let mut col = vec![0.0; m];
    for j in 0..n {
        (0..m).for_each(|i| col[i] = -q_ux[(i, j)]);
        cholesky_solve_in_place(&chol, &mut col);
        (0..m).for_each(|i| gain[(i, j)] = col[i]);
    }
    let mut offset: Vec<f64> = q_u.iter().map(|v| -v).collect();
    cholesky_solve_in_place(&chol, &mut offset);
    // V_t = Q_xx + Q_xu K + Kᵀ Q_ux + Kᵀ Q_uu K.
    let kt_quu = gain.t_matmul(&q_uu);
    let q_xu_k = q_ux.t_matmul(&gain);
    let mut value_mat = q_xx.add(&q_xu_k).add(&q_xu_k.transpose()).add(&kt_quu.matmul(&gain));
    value_mat.symmetrize();
    // v_t = q_x + Q_xu k + Kᵀ q_u + Kᵀ Q_uu k (the last two cancel at the optimum; the
    // full form is kept so the recursion stays exact under round-off).
    let mut value_vec = q_ux.t_mul_vec(&offset);
    let kt_qu = gain.t_mul_vec(q_u);
    let kt_quu_k = kt_quu.mul_vec(&offset);
    for i in 0..n {
        value_vec[i] += q_x[i] + kt_qu[i] + kt_quu_k[i];
    }
    // Constant: ½ f_tᵀ V_{t+1} f_t + f_tᵀ v_{t+1} + ½ kᵀ Q_uu k + kᵀ q_u, plus the
    // expected noise cost ½ tr(V_{t+1} Σ_t) in the linear-Gaussian case.
    let mut constant = 0.5 * dot(&stage.f_vec, &v_next.mul_vec(&stage.f_vec))
        + dot(&stage.f_vec, v_vec_next)
        + 0.5 * dot(&offset, &q_uu.mul_vec(&offset))
        + dot(&offset, q_u);
    if let Some(cov) = &stage.noise_cov {
        constant += 0.5 * v_next.matmul(cov).trace();
    }
    Ok(BackwardStep { gain, offset, value_mat, value_vec, constant })
}

/// The infinite-horizon (stationary) regulator.
#[derive(Clone, Debug, PartialEq)]
pub struct InfiniteHorizonLqr {
    /// The stationary gain `K`.
    pub gain: Mat,
    /// The stationary offset `k`.
    pub offset: Vec<f64>,
    /// The fixed point `V` of the Riccati recursion.
    pub value_mat: Mat,
    /// The fixed point `v` of the linear-term recursion.
    pub value_vec: Vec<f64>,
    /// Backward steps taken.
    pub iterations: usize,
}

/// Solves the infinite-horizon regulator for a time-invariant `stage` by iterating the
/// backward recursion from `V = 0` until `V` and `v` change by less than `tol`
/// (max-abs); errors if that takes more than `max_iterations` steps (e.g. the system is
/// not stabilisable).
pub fn solve_infinite_horizon(
    n: usize,
    m: usize,
    stage: &LqrStage,
    tol: f64,
    max_iterations: usize,
) -> Result<InfiniteHorizonLqr> {
    // Shapes are checked by building a one-stage problem; the noise only shifts the constant.
    let problem = LqrProblem::new(n, m, vec![LqrStage { noise_cov: None, ..stage.clone() }])?;
    let stage = &problem.stages[0];
    let mut value_mat = Mat::zeros(n, n);
    let mut value_vec = vec![0.0; n];
    for iteration in 1..=max_iterations {
        let step = backward_step(n, m, stage, &value_mat, &value_vec)
            .map_err(|e| CoreError::InvalidArgument(format!("infinite-horizon LQR at iteration {iteration}: {e}")))?;
        let dv = step.value_mat.max_abs_diff(&value_mat);
        let dvv = step.value_vec.iter().zip(&value_vec).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        value_mat = step.value_mat;
        value_vec = step.value_vec;
        if !dv.is_finite() {
            break;
        }
        if dv < tol && dvv < tol {
            return Ok(InfiniteHorizonLqr {
                gain: step.gain,
                offset: step.offset,
                value_mat,
                value_vec,
                iterations: iteration,
            });
        }
    }
    Err(CoreError::InvalidArgument(format!(
        "infinite-horizon LQR did not converge to {tol} in {max_iterations} iterations (is the system stabilisable?)"
    )))
}
