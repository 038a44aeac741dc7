//! `LinearGaussian`: the linear-Gaussian system with quadratic cost that LQR solves
//! exactly (CS285 "Optimal control and planning", linear case):
//!
//! `x' = A x + B u + w`, `w ~ N(0, Σ_w)`, cost `½ xᵀQx + ½ uᵀRu`, reward `-cost`.
//!
//! The matrices are plain row-major [`Matrix`] values so a planner can read them without
//! any linear-algebra dependency.

use std::ops::Index;

use rand::RngExt;
use rand::SeedableRng;

use deeprl_core::env::{check_action, check_state};
use deeprl_core::seeding::DeepRng;
use deeprl_core::snapshot::{SnapshotReader, SnapshotWriter};
use deeprl_core::space::{BoxSpace, Space};
use deeprl_core::{Action, CoreError, Env, EnvSpec, Result, StepOutcome};

use crate::options::{EnvOption, EnvOptions, finish};

/// A dense row-major `f64` matrix.
#[derive(Clone, Debug, PartialEq)]
pub struct Matrix {
    rows: usize,
    cols: usize,
    data: Vec<f64>,
}

impl Matrix {
    /// A `rows x cols` matrix from row-major `data`; errors if the length does not fit.
    pub fn new(rows: usize, cols: usize, data: Vec<f64>) -> Result<Self> {
        if data.len() != rows * cols {
            return Err(CoreError::Shape(format!(
                "a {rows}x{cols} matrix needs {} values, got {}",
                rows * cols,
                data.len()
            )));
        }
        Ok(Self { rows, cols, data })
    }

    /// A matrix from its rows; errors if they differ in length.
    pub fn from_rows(rows: &[&[f64]]) -> Result<Self> {
        let cols = rows.first().map_or(0, |r| r.len());
        if let Some(i) = rows.iter().position(|r| r.len() != cols) {
            return Err(CoreError::Shape(format!("row {i} has {} values, row 0 has {cols}", rows[i].len())));
        }
        Ok(Self { rows: rows.len(), cols, data: rows.concat() })
    }

    /// The `rows x cols` zero matrix.
    pub fn zeros(rows: usize, cols: usize) -> Self {
        Self { rows, cols, data: vec![0.0; rows * cols] }
    }

    /// The `n x n` identity.
    pub fn identity(n: usize) -> Self {
        Self::diagonal(&vec![1.0; n])
    }

    /// The square matrix with `diag` on its diagonal.
    pub fn diagonal(diag: &[f64]) -> Self {
        let n = diag.len();
        let mut m = Self::zeros(n, n);
        for (i, d) in diag.iter().enumerate() {
            m.data[i * n + i] = *d;
        }
        m
    }

    /// Number of rows.
    pub fn rows(&self) -> usize {
        self.rows
    }

    /// Number of columns.
    pub fn cols(&self) -> usize {
        self.cols
    }

    /// The values, row-major.
    pub fn data(&self) -> &[f64] {
        &self.data
    }

    /// Row `i` as a slice.
    ///
    /// # Panics
    /// If `i >= rows()` (an indexing error, as for slices).
    pub fn row(&self, i: usize) -> &[f64] {
        &self.data[i * self.cols..(i + 1) * self.cols]
    }

    /// `out = self · x`, without allocating. `x` has `cols()` values and `out` `rows()`.
    ///
    /// # Panics
    /// If the lengths do not fit (a programming error inside the caller).
    pub fn mul_vec_into(&self, x: &[f64], out: &mut [f64]) {
        assert!(x.len() == self.cols && out.len() == self.rows, "matrix-vector shapes do not fit");
        for (o, row) in out.iter_mut().zip(self.data.chunks_exact(self.cols.max(1))) {
            *o = row.iter().zip(x).map(|(a, b)| a * b).sum();
        }
    }

    /// The quadratic form `xᵀ M x` of a square matrix.
    ///
    /// # Panics
    /// If `x` does not have `rows()` values or the matrix is not square.
    pub fn quadratic_form(&self, x: &[f64]) -> f64 {
        assert!(self.rows == self.cols && x.len() == self.rows, "quadratic form shapes do not fit");
        (0..self.rows).map(|i| x[i] * self.row(i).iter().zip(x).map(|(a, b)| a * b).sum::<f64>()).sum()
    }

    /// A lower-triangular `L` with `L Lᵀ = self`, for a symmetric positive
    /// semi-definite matrix (zero pivots give zero columns, so singular covariances such
    /// as zero noise work). Errors say why the matrix is not one.
    pub fn cholesky_psd(&self) -> std::result::Result<Matrix, String> {
        let n = self.rows;
        if self.cols != n {
            return Err(format!("is {}x{}, not square", self.rows, self.cols));
        }
        if let Some(i) = self.data.iter().position(|v| !v.is_finite()) {
            return Err(format!("entry ({}, {}) is not finite", i / n, i % n));
        }
        let scale = self.data.iter().fold(0.0f64, |m, v| m.max(v.abs())).max(1e-300);
        let tol = 1e-10 * scale;
        for i in 0..n {
            for j in 0..i {
                if (self[(i, j)] - self[(j, i)]).abs() > tol {
                    return Err(format!("is not symmetric at ({i}, {j})"));
                }
            }
        }
        let mut l = Matrix::zeros(n, n);
        for j in 0..n {
            let d = self[(j, j)] - (0..j).map(|k| l[(j, k)] * l[(j, k)]).sum::<f64>();
            if d < -tol {
                return Err(format!("is not positive semi-definite (pivot {j} is {d})"));
            }
            if d <= tol {
                for i in j + 1..n {
                    let off = self[(i, j)] - (0..j).map(|k| l[(i, k)] * l[(j, k)]).sum::<f64>();
                    if off.abs() > 1e-8 * scale {
                        return Err(format!("is not positive semi-definite (zero pivot {j} with coupling to {i})"));
                    }
                }
                continue;
            }
            let ljj = d.sqrt();
            l.data[j * n + j] = ljj;
            for i in j + 1..n {
                let off = self[(i, j)] - (0..j).map(|k| l[(i, k)] * l[(j, k)]).sum::<f64>();
                l.data[i * n + j] = off / ljj;
            }
        }
        Ok(l)
    }
}

impl Index<(usize, usize)> for Matrix {
    type Output = f64;

    /// The entry at `(row, col)`; panics outside the matrix, as slice indexing does.
    fn index(&self, (i, j): (usize, usize)) -> &f64 {
        assert!(i < self.rows && j < self.cols, "index ({i}, {j}) outside a {}x{} matrix", self.rows, self.cols);
        &self.data[i * self.cols + j]
    }
}

/// A standard normal draw (Box-Muller, one value; the second is discarded so the stream
/// position depends only on the number of draws).
pub(crate) fn standard_normal(rng: &mut DeepRng) -> f64 {
    let u1 = 1.0 - rng.random::<f64>();
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// The system, cost, noise and start distribution of a [`LinearGaussian`].
#[derive(Clone, Debug, PartialEq)]
pub struct LinearGaussianConfig {
    /// Dynamics `A` (`n x n`).
    pub a: Matrix,
    /// Control matrix `B` (`n x m`).
    pub b: Matrix,
    /// State cost `Q` (`n x n`, symmetric positive semi-definite).
    pub q: Matrix,
    /// Control cost `R` (`m x m`, symmetric positive semi-definite).
    pub r: Matrix,
    /// Process noise covariance `Σ_w` (`n x n`, PSD; zero for a deterministic system).
    pub noise_cov: Matrix,
    /// Mean of the initial state.
    pub initial_mean: Vec<f64>,
    /// Covariance of the initial state (`n x n`, PSD).
    pub initial_cov: Matrix,
    /// Episode length; the environment truncates after this many steps (`None`: never).
    pub horizon: Option<usize>,
}

impl LinearGaussianConfig {
    /// A 2-D double integrator (position, velocity; force input) with `dt = 0.1`:
    /// `A = [[1, dt], [0, 1]]`, `B = [[dt²/2], [dt]]`, `Q = I`, `R = 0.1`,
    /// `Σ_w = 1e-4 I`, `x₀ ~ N(0, I)`, horizon 100.
    pub fn double_integrator() -> Self {
        let dt = 0.1;
        Self {
            a: Matrix { rows: 2, cols: 2, data: vec![1.0, dt, 0.0, 1.0] },
            b: Matrix { rows: 2, cols: 1, data: vec![0.5 * dt * dt, dt] },
            q: Matrix::identity(2),
            r: Matrix::diagonal(&[0.1]),
            noise_cov: Matrix::diagonal(&[1e-4, 1e-4]),
            initial_mean: vec![0.0, 0.0],
            initial_cov: Matrix::identity(2),
            horizon: Some(100),
        }
    }
}

impl Default for LinearGaussianConfig {
    fn default() -> Self {
        Self::double_integrator()
    }
}

/// A linear-Gaussian control problem as an environment (see the [module docs](self)).
///
/// Observation: the state `x` (f32, unbounded box). Action: `u` (unbounded box). The
/// reward of a step is `-(½ xᵀQx + ½ uᵀRu)` at the state before the step.
#[derive(Clone, Debug)]
pub struct LinearGaussian {
    config: LinearGaussianConfig,
    noise_factor: Matrix,
    initial_factor: Matrix,
    spec: EnvSpec,
    observation_space: Space,
    action_space: Space,
    x: Vec<f64>,
    u: Vec<f64>,
    scratch: Vec<f64>,
    z: Vec<f64>,
    t: usize,
    started: bool,
    rng: DeepRng,
}

impl LinearGaussian {
    /// Checks shapes (A `n x n`, B `n x m`, Q and Σ_w and the initial covariance `n x n`,
    /// R `m x m`, mean `n` values), finiteness, and that Q, R and both covariances are
    /// symmetric positive semi-definite.
    pub fn new(config: LinearGaussianConfig) -> Result<Self> {
        let bad = |reason: String| CoreError::InvalidArgument(format!("LinearGaussian-v0: {reason}"));
        let n = config.a.rows;
        let m = config.b.cols;
        if n == 0 || m == 0 {
            return Err(bad(format!("state and action dimensions must be positive, got n = {n}, m = {m}")));
        }
        let shapes = [
            ("A", &config.a, n, n),
            ("B", &config.b, n, m),
            ("Q", &config.q, n, n),
            ("R", &config.r, m, m),
            ("noise_cov", &config.noise_cov, n, n),
            ("initial_cov", &config.initial_cov, n, n),
        ];
        for (name, mat, rows, cols) in shapes {
            if (mat.rows, mat.cols) != (rows, cols) {
                return Err(bad(format!("{name} is {}x{}, expected {rows}x{cols}", mat.rows, mat.cols)));
            }
            if mat.data.iter().any(|v| !v.is_finite()) {
                return Err(bad(format!("{name} has a non-finite entry")));
            }
        }
        if config.initial_mean.len() != n || config.initial_mean.iter().any(|v| !v.is_finite()) {
            return Err(bad(format!("initial_mean must have {n} finite values, got {:?}", config.initial_mean)));
        }
        for (name, mat) in [("Q", &config.q), ("R", &config.r)] {
            mat.cholesky_psd().map_err(|e| bad(format!("{name} {e}")))?;
        }
        let noise_factor = config.noise_cov.cholesky_psd().map_err(|e| bad(format!("noise_cov {e}")))?;
        let initial_factor = config.initial_cov.cholesky_psd().map_err(|e| bad(format!("initial_cov {e}")))?;
        if config.horizon == Some(0) {
            return Err(bad("horizon must be at least 1 step (or None)".into()));
        }
        let spec =
            EnvSpec { id: "LinearGaussian-v0".into(), max_episode_steps: config.horizon, reward_threshold: None };
        Ok(Self {
            noise_factor,
            initial_factor,
            spec,
            observation_space: Space::Box(BoxSpace::uniform(f32::NEG_INFINITY, f32::INFINITY, &[n])),
            action_space: Space::Box(BoxSpace::uniform(f32::NEG_INFINITY, f32::INFINITY, &[m])),
            x: vec![0.0; n],
            u: vec![0.0; m],
            scratch: vec![0.0; n],
            z: vec![0.0; n],
            t: 0,
            started: false,
            rng: DeepRng::seed_from_u64(0),
            config,
        })
    }

    /// The double integrator of [`LinearGaussianConfig::double_integrator`].
    pub fn double_integrator() -> Result<Self> {
        Self::new(LinearGaussianConfig::double_integrator())
    }

    /// Replaces the spec (id, time limit, reward threshold).
    pub fn with_spec(mut self, spec: EnvSpec) -> Self {
        self.spec = spec;
        self
    }

    /// Dynamics matrix `A`.
    pub fn a(&self) -> &Matrix {
        &self.config.a
    }
    /// Control matrix `B`.
    pub fn b(&self) -> &Matrix {
        &self.config.b
    }
    /// State cost `Q`.
    pub fn q(&self) -> &Matrix {
        &self.config.q
    }
    /// Control cost `R`.
    pub fn r(&self) -> &Matrix {
        &self.config.r
    }
    /// Process noise covariance `Σ_w`.
    pub fn noise_cov(&self) -> &Matrix {
        &self.config.noise_cov
    }
    /// The whole configuration.
    pub fn config(&self) -> &LinearGaussianConfig {
        &self.config
    }
    /// State dimension `n`.
    pub fn state_dim(&self) -> usize {
        self.x.len()
    }
    /// Action dimension `m`.
    pub fn action_dim(&self) -> usize {
        self.u.len()
    }
    /// The current state `x` (f64).
    pub fn x(&self) -> &[f64] {
        &self.x
    }

    /// The stage cost `½ xᵀQx + ½ uᵀRu`.
    ///
    /// # Panics
    /// If `x` or `u` has the wrong length.
    pub fn cost(&self, x: &[f64], u: &[f64]) -> f64 {
        0.5 * self.config.q.quadratic_form(x) + 0.5 * self.config.r.quadratic_form(u)
    }

    fn write_obs(&self, obs: &mut [f32]) -> Result<()> {
        if obs.len() != self.x.len() {
            return Err(CoreError::Shape(format!(
                "{}: observation buffer has {} values, expected {}",
                self.spec.id,
                obs.len(),
                self.x.len()
            )));
        }
        obs.iter_mut().zip(&self.x).for_each(|(o, x)| *o = *x as f32);
        Ok(())
    }

    /// Adds `L z` to `out`, with `z` standard normal (drawn into `z`).
    fn sample_gaussian_into(rng: &mut DeepRng, factor: &Matrix, z: &mut [f64], out: &mut [f64]) {
        z.iter_mut().for_each(|v| *v = standard_normal(rng));
        let n = z.len();
        for (i, o) in out.iter_mut().enumerate() {
            *o += (0..=i).map(|k| factor.data[i * n + k] * z[k]).sum::<f64>();
        }
    }
}

impl Env for LinearGaussian {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }
    fn observation_space(&self) -> &Space {
        &self.observation_space
    }
    fn action_space(&self) -> &Space {
        &self.action_space
    }

    fn reset_into(&mut self, seed: Option<u64>, obs: &mut [f32]) -> Result<()> {
        if let Some(seed) = seed {
            self.rng = DeepRng::seed_from_u64(seed);
        }
        self.x.copy_from_slice(&self.config.initial_mean);
        Self::sample_gaussian_into(&mut self.rng, &self.initial_factor, &mut self.z, &mut self.x);
        self.t = 0;
        self.started = true;
        self.write_obs(obs)
    }

    fn step_into(&mut self, action: &Action, obs: &mut [f32]) -> Result<StepOutcome> {
        check_action(&self.spec.id, &self.action_space, action)?;
        if !self.started {
            return Err(CoreError::NeedsReset { env: self.spec.id.clone(), reason: "step called before reset".into() });
        }
        if let Some(u) = action.as_continuous() {
            self.u.iter_mut().zip(u).for_each(|(d, s)| *d = f64::from(*s));
        }
        let cost = self.cost(&self.x, &self.u);
        // x' = A x + B u + w
        self.config.a.mul_vec_into(&self.x, &mut self.scratch);
        for (i, next) in self.scratch.iter_mut().enumerate() {
            *next += self.config.b.row(i).iter().zip(&self.u).map(|(b, u)| b * u).sum::<f64>();
        }
        Self::sample_gaussian_into(&mut self.rng, &self.noise_factor, &mut self.z, &mut self.scratch);
        std::mem::swap(&mut self.x, &mut self.scratch);
        self.t += 1;
        self.write_obs(obs)?;
        let truncated = self.config.horizon.is_some_and(|h| self.t >= h);
        Ok(StepOutcome { reward: -cost, terminated: false, truncated })
    }

    fn state(&self) -> Option<Vec<f64>> {
        Some(self.x.clone())
    }

    /// Sets `x` (and counts as a reset: the step counter restarts).
    fn set_state(&mut self, state: &[f64], obs: &mut [f32]) -> Result<()> {
        check_state(&self.spec.id, state, self.x.len())?;
        self.x.copy_from_slice(state);
        self.t = 0;
        self.started = true;
        self.write_obs(obs)
    }

    fn save_snapshot(&self, out: &mut SnapshotWriter) -> Result<()> {
        out.section(&self.spec.id);
        out.f64s(&self.x);
        out.f64s(&self.u);
        out.usize(self.t);
        out.bool(self.started);
        out.rng(&self.rng);
        Ok(())
    }

    fn load_snapshot(&mut self, input: &mut SnapshotReader<'_>) -> Result<()> {
        input.section(&self.spec.id)?;
        input.f64s_into(&mut self.x, "x")?;
        input.f64s_into(&mut self.u, "u")?;
        self.t = input.usize()?;
        self.started = input.bool()?;
        self.rng = input.rng()?;
        Ok(())
    }

    fn boxed_clone(&self) -> Option<Box<dyn Env>> {
        Some(Box::new(self.clone()))
    }

    fn elapsed_steps(&self) -> Option<usize> {
        Some(self.t)
    }
}

/// Options of `LinearGaussian-v0` (the double integrator) in the registry.
pub(crate) const LINEAR_GAUSSIAN_OPTIONS: &[EnvOption] = &[
    EnvOption::new("horizon", "100", "steps per episode"),
    EnvOption::new("noise_std", "0.01", "standard deviation of the process noise in each coordinate"),
];

/// Registry builder of `LinearGaussian-v0`.
pub(crate) fn build_linear_gaussian(options: &EnvOptions, time_limit: bool) -> Result<Box<dyn Env>> {
    let mut config = LinearGaussianConfig::double_integrator();
    config.horizon = Some(options.usize_or("horizon", 100)?);
    let std = options.f64_or("noise_std", 0.01)?;
    if std < 0.0 {
        return Err(CoreError::InvalidArgument(format!("LinearGaussian-v0: noise_std {std} is negative")));
    }
    config.noise_cov = Matrix::diagonal(&[std * std, std * std]);
    Ok(finish(LinearGaussian::new(config)?, time_limit))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cholesky_reconstructs_and_rejects() {
        let m = Matrix::from_rows(&[&[4.0, 2.0], &[2.0, 3.0]]).unwrap();
        let l = m.cholesky_psd().unwrap();
        assert_eq!(l.data(), &[2.0, 0.0, 1.0, 2.0f64.sqrt()]);
        assert!(Matrix::zeros(2, 2).cholesky_psd().unwrap().data().iter().all(|v| *v == 0.0));
        assert!(
            Matrix::from_rows(&[&[1.0, 2.0], &[2.0, 1.0]])
                .unwrap()
                .cholesky_psd()
                .unwrap_err()
                .contains("semi-definite")
        );
        assert!(
            Matrix::from_rows(&[&[1.0, 2.0], &[0.0, 1.0]]).unwrap().cholesky_psd().unwrap_err().contains("symmetric")
        );
        assert!(Matrix::new(2, 2, vec![1.0]).is_err());
    }

    #[test]
    fn quadratic_form_and_product() {
        let m = Matrix::from_rows(&[&[1.0, 2.0], &[3.0, 4.0]]).unwrap();
        let mut out = [0.0; 2];
        m.mul_vec_into(&[1.0, -1.0], &mut out);
        assert_eq!(out, [-1.0, -1.0]);
        // [1, 2] M [1, 2]ᵀ = 1*1 + 2*1*2 + 3*2*1 + 4*2*2 = 1 + 4 + 6 + 16
        assert_eq!(m.quadratic_form(&[1.0, 2.0]), 27.0);
        assert_eq!(m[(1, 0)], 3.0);
    }
}
