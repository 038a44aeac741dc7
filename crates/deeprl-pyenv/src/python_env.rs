//! A Python environment as a deeprl [`Env`], through its adapter (`_gym_bridge.PythonEnvAdapter`).
//! Each call takes the GIL for the duration of one `reset` or `step`; an exception inside the
//! env comes back as a [`CoreError`] naming the env and the Python error.

use deeprl_core::{Action, CoreError, Env, EnvSpec, Space, StepOutcome};
use numpy::{PyArray1, PyReadonlyArray1, PyUntypedArrayMethods};
use pyo3::prelude::*;

/// One Python env, through its adapter.
pub struct PythonEnv {
    adapter: Py<PyAny>,
    spec: EnvSpec,
    observation_space: Space,
    action_space: Space,
}

fn python_error(id: &str, what: &str, e: PyErr) -> CoreError {
    CoreError::InvalidArgument(format!("{id}: the Python environment raised in {what}: {e}"))
}

impl PythonEnv {
    /// Wraps `adapter` (a `PythonEnvAdapter`) whose spaces are `observation_space`
    /// and `action_space` (as the adapter's `space_dicts` reported them).
    pub fn new(adapter: Py<PyAny>, spec: EnvSpec, observation_space: Space, action_space: Space) -> Self {
        Self { adapter, spec, observation_space, action_space }
    }

    fn write_obs(&self, value: &Bound<'_, PyAny>, obs: &mut [f32], what: &str) -> deeprl_core::Result<()> {
        let id = &self.spec.id;
        let array: PyReadonlyArray1<'_, f32> = value.extract().map_err(|e| python_error(id, what, e))?;
        if array.len() != obs.len() {
            return Err(CoreError::Shape(format!(
                "{id}: {what} returned an observation of {} values, the space holds {}",
                array.len(),
                obs.len()
            )));
        }
        obs.copy_from_slice(array.as_slice().map_err(|e| CoreError::InvalidArgument(format!("{id}: {e}")))?);
        Ok(())
    }
}

impl Env for PythonEnv {
    fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    fn observation_space(&self) -> &Space {
        &self.observation_space
    }

    fn action_space(&self) -> &Space {
        &self.action_space
    }

    fn reset_into(&mut self, seed: Option<u64>, obs: &mut [f32]) -> deeprl_core::Result<()> {
        Python::attach(|py| {
            let out =
                self.adapter.call_method1(py, "reset", (seed,)).map_err(|e| python_error(&self.spec.id, "reset", e))?;
            self.write_obs(out.bind(py), obs, "reset")
        })
    }

    fn step_into(&mut self, action: &Action, obs: &mut [f32]) -> deeprl_core::Result<StepOutcome> {
        deeprl_core::env::check_action(&self.spec.id, &self.action_space, action)?;
        Python::attach(|py| {
            let id = &self.spec.id;
            let action = match action {
                Action::Discrete(i) => i.into_pyobject(py).map_err(|e| python_error(id, "step", e.into()))?.into_any(),
                Action::Continuous(v) => PyArray1::from_slice(py, v).into_any(),
                Action::MultiDiscrete(v) => PyArray1::from_vec(py, v.iter().map(|&x| x as i64).collect()).into_any(),
                Action::MultiBinary(v) => PyArray1::from_vec(py, v.iter().map(|&b| i64::from(b)).collect()).into_any(),
            };
            let out = self.adapter.call_method1(py, "step", (action,)).map_err(|e| python_error(id, "step", e))?;
            let out = out.bind(py);
            let (next, reward, terminated, truncated): (Bound<'_, PyAny>, f64, bool, bool) =
                out.extract().map_err(|e| python_error(id, "step", e))?;
            self.write_obs(&next, obs, "step")?;
            if !reward.is_finite() {
                return Err(CoreError::InvalidArgument(format!("{id}: step returned a non-finite reward {reward}")));
            }
            Ok(StepOutcome { reward, terminated, truncated })
        })
    }
}
