//! `deeprl._deeprl.VecEnv`: `num_envs` copies of a registered environment stepped in one Rust
//! loop per call, with Gymnasium 1.x's next-step autoreset: an episode's last step returns its
//! final observation, and the next call resets that copy (ignoring its action) and returns the
//! first observation of the new episode with reward 0 and both flags false. Every call returns
//! fresh numpy arrays.

use std::collections::HashMap;

use deeprl_core::{Action, Env, Space};
use deeprl_envs::registry::{EnvOptions, make_with_options};
use numpy::{PyArray1, PyArray2, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

use crate::{closed, err, space_dict};

/// What one vector step returns: observations `[N, obs_dim]`, rewards, terminated, truncated.
type StepArrays<'py> =
    (Bound<'py, PyArray2<f32>>, Bound<'py, PyArray1<f64>>, Bound<'py, PyArray1<bool>>, Bound<'py, PyArray1<bool>>);

/// The most copies one vector env holds (a typo such as 10**9 is an error, not an OOM).
const MAX_ENVS: usize = 1 << 20;

#[pyclass(name = "VecEnv", unsendable)]
pub struct PyVecEnv {
    envs: Vec<Box<dyn Env>>,
    id: String,
    obs_dim: usize,
    /// Copies whose episode ended on the last step: reset at the next one.
    pending_reset: Vec<bool>,
    ready: bool,
    closed: bool,
}

impl PyVecEnv {
    fn check_open(&self) -> PyResult<()> {
        if self.closed { Err(closed(&self.id)) } else { Ok(()) }
    }

    /// Steps every copy with `action_of(i)`, after checking every action (so a bad batch
    /// changes nothing).
    fn step_all<'py>(&mut self, py: Python<'py>, action_of: impl Fn(usize) -> Action) -> PyResult<StepArrays<'py>> {
        self.check_open()?;
        if !self.ready {
            return Err(PyValueError::new_err(format!("{}: call reset() before step()", self.id)));
        }
        let n = self.envs.len();
        let space = self.envs[0].action_space().clone();
        for i in 0..n {
            space
                .check(&action_of(i))
                .map_err(|why| PyValueError::new_err(format!("{}: action of env {i}: {why}", self.id)))?;
        }
        let mut obs = vec![0.0f32; n * self.obs_dim];
        let mut rewards = vec![0.0f64; n];
        let mut terminated = vec![false; n];
        let mut truncated = vec![false; n];
        for (i, (env, row)) in self.envs.iter_mut().zip(obs.chunks_exact_mut(self.obs_dim)).enumerate() {
            if self.pending_reset[i] {
                env.reset_into(None, row).map_err(err)?;
                self.pending_reset[i] = false;
                continue;
            }
            let outcome = env.step_into(&action_of(i), row).map_err(err)?;
            (rewards[i], terminated[i], truncated[i]) = (outcome.reward, outcome.terminated, outcome.truncated);
            self.pending_reset[i] = outcome.terminated || outcome.truncated;
        }
        Ok((
            PyArray1::from_vec(py, obs).reshape([n, self.obs_dim])?,
            PyArray1::from_vec(py, rewards),
            PyArray1::from_vec(py, terminated),
            PyArray1::from_vec(py, truncated),
        ))
    }
}

#[pymethods]
impl PyVecEnv {
    /// `num_envs` copies of the registered `env_id` (each with its time limit) with `options`.
    #[new]
    #[pyo3(signature = (env_id, num_envs, options=None))]
    fn new(env_id: &str, num_envs: usize, options: Option<HashMap<String, String>>) -> PyResult<Self> {
        if num_envs == 0 || num_envs > MAX_ENVS {
            return Err(PyValueError::new_err(format!("num_envs must be in 1..={MAX_ENVS}, got {num_envs}")));
        }
        let pairs: Vec<(String, String)> = options.unwrap_or_default().into_iter().collect();
        let options = EnvOptions::from_pairs(&pairs).map_err(err)?;
        let envs = (0..num_envs).map(|_| make_with_options(env_id, &options)).collect::<Result<Vec<_>, _>>();
        let envs = envs.map_err(err)?;
        let obs_dim = envs[0].observation_space().flat_dim();
        Ok(Self {
            envs,
            id: env_id.to_string(),
            obs_dim,
            pending_reset: vec![false; num_envs],
            ready: false,
            closed: false,
        })
    }

    /// Resets every copy (copy `i` with `seeds[i]` when given) and returns `[N, obs_dim]`.
    #[pyo3(signature = (seeds=None))]
    fn reset<'py>(&mut self, py: Python<'py>, seeds: Option<Vec<Option<u64>>>) -> PyResult<Bound<'py, PyArray2<f32>>> {
        self.check_open()?;
        let n = self.envs.len();
        if let Some(s) = &seeds
            && s.len() != n
        {
            return Err(PyValueError::new_err(format!("{}: {} seeds for {n} environments", self.id, s.len())));
        }
        let mut obs = vec![0.0f32; n * self.obs_dim];
        for (i, env) in self.envs.iter_mut().enumerate() {
            let seed = seeds.as_ref().and_then(|s| s[i]);
            env.reset_into(seed, &mut obs[i * self.obs_dim..(i + 1) * self.obs_dim]).map_err(err)?;
        }
        self.pending_reset.fill(false);
        self.ready = true;
        PyArray1::from_vec(py, obs).reshape([n, self.obs_dim])
    }

    /// One step with discrete actions `[N]` (int64).
    fn step_discrete<'py>(
        &mut self,
        py: Python<'py>,
        actions: PyReadonlyArray1<'py, i64>,
    ) -> PyResult<StepArrays<'py>> {
        let values = self.batch(actions.as_slice().map_err(err)?, 1)?;
        // A negative index cannot be a usize: map it past any space, so the check names it.
        self.step_all(py, |i| Action::Discrete(usize::try_from(values[i]).unwrap_or(usize::MAX)))
    }

    /// One step with continuous actions `[N, action_dim]` (float32).
    fn step_continuous<'py>(
        &mut self,
        py: Python<'py>,
        actions: PyReadonlyArray2<'py, f32>,
    ) -> PyResult<StepArrays<'py>> {
        let dim = actions.shape()[1];
        let values = self.batch(actions.as_slice().map_err(err)?, dim)?;
        self.step_all(py, |i| Action::Continuous(values[i * dim..(i + 1) * dim].to_vec()))
    }

    /// One step with multi-discrete or multi-binary actions `[N, k]` (int64).
    fn step_multi<'py>(&mut self, py: Python<'py>, actions: PyReadonlyArray2<'py, i64>) -> PyResult<StepArrays<'py>> {
        let dim = actions.shape()[1];
        let values = self.batch(actions.as_slice().map_err(err)?, dim)?;
        let binary = matches!(self.envs[0].action_space(), Space::MultiBinary(_));
        self.step_all(py, |i| {
            let row = &values[i * dim..(i + 1) * dim];
            if binary {
                Action::MultiBinary(row.iter().map(|&b| b != 0).collect())
            } else {
                Action::MultiDiscrete(row.iter().map(|&v| usize::try_from(v).unwrap_or(usize::MAX)).collect())
            }
        })
    }

    /// The observation space of one copy as a dict.
    fn observation_space<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, pyo3::types::PyDict>> {
        space_dict(py, self.envs[0].observation_space())
    }

    /// The action space of one copy as a dict.
    fn action_space<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, pyo3::types::PyDict>> {
        space_dict(py, self.envs[0].action_space())
    }

    /// Frees the environments; later calls raise.
    fn close(&mut self) {
        self.closed = true;
        self.envs.truncate(1);
    }
}

impl PyVecEnv {
    /// Checks a flat batch holds `num_envs` rows of `dim` values.
    fn batch<'a, T>(&self, values: &'a [T], dim: usize) -> PyResult<&'a [T]> {
        self.check_open()?;
        let n = self.envs.len();
        if values.len() != n * dim {
            return Err(PyValueError::new_err(format!(
                "{}: {} action values for {n} environments of {dim} each",
                self.id,
                values.len()
            )));
        }
        Ok(values)
    }
}
