//! Python (Gymnasium) environments as deeprl [`Env`]s. The Rust learners step a
//! `gymnasium.Env` through the adapter in `_gym_bridge.py` (shipped in the Python package as
//! `deeprl._gym_bridge`), which flattens observations to float32 and converts actions back to
//! the env's space. The Python package hands in its own adapters ([`python_env_fn`]); the
//! `deeprl` binary built with the `python` feature starts an interpreter and makes them from a
//! Gymnasium id ([`gym_env_fn`], feature `embed`).

mod python_env;

use std::sync::Arc;

use deeprl_core::{BoxSpace, CoreError, Env, EnvSpec, Space};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;

pub use python_env::PythonEnv;

/// Makes one environment; the same type as `deeprl_algos::common::EnvFn`.
pub type EnvFn = Arc<dyn Fn() -> deeprl_core::Result<Box<dyn Env>> + Send + Sync>;

/// The adapter's source: it imports only numpy and Gymnasium.
pub const BRIDGE_SOURCE: &str = include_str!("../../deeprl-py/python/deeprl/_gym_bridge.py");

/// Reads a space from the dict the adapter made of a Gymnasium space.
pub fn space_from_dict(d: &Bound<'_, PyAny>) -> PyResult<Space> {
    let kind: String = d.get_item("kind")?.extract()?;
    Ok(match kind.as_str() {
        "discrete" => Space::Discrete(d.get_item("n")?.extract()?),
        "box" => {
            let low: Vec<f32> = d.get_item("low")?.extract()?;
            let high: Vec<f32> = d.get_item("high")?.extract()?;
            let shape: Vec<usize> = d.get_item("shape")?.extract()?;
            if low.len() != high.len() || shape.iter().product::<usize>() != low.len() {
                return Err(PyValueError::new_err(format!(
                    "a Box space with {} low and {} high values for shape {shape:?}",
                    low.len(),
                    high.len()
                )));
            }
            Space::Box(BoxSpace { low, high, shape })
        }
        "multi_discrete" => Space::MultiDiscrete(d.get_item("nvec")?.extract()?),
        "multi_binary" => Space::MultiBinary(d.get_item("n")?.extract()?),
        other => return Err(PyValueError::new_err(format!("unsupported space kind {other}"))),
    })
}

/// An environment factory over a Python callable that returns adapters, with the id and
/// spaces of a first copy (made here, so a bad env fails before training).
pub fn python_env_fn(py: Python<'_>, factory: Py<PyAny>) -> PyResult<(EnvFn, String)> {
    let probe = factory.call0(py)?;
    let probe = probe.bind(py);
    let mut spec = EnvSpec::new(probe.getattr("id")?.extract::<String>()?);
    spec.max_episode_steps = probe.getattr("max_episode_steps")?.extract()?;
    spec.reward_threshold = probe.getattr("reward_threshold")?.extract()?;
    let observation_space = space_from_dict(&probe.getattr("observation_space_dict")?)?;
    let action_space = space_from_dict(&probe.getattr("action_space_dict")?)?;
    let id = spec.id.clone();
    let env_fn: EnvFn = Arc::new(move || {
        Python::attach(|py| {
            let adapter = factory
                .call0(py)
                .map_err(|e| CoreError::InvalidArgument(format!("{}: making the Python environment: {e}", spec.id)))?;
            let env = PythonEnv::new(adapter, spec.clone(), observation_space.clone(), action_space.clone());
            Ok(Box::new(env) as Box<dyn Env>)
        })
    });
    Ok((env_fn, id))
}

/// Where the embedded interpreter looks for packages, run once before the bridge loads: the
/// active virtualenv's site-packages (`VIRTUAL_ENV`, as `source .venv/bin/activate` sets it),
/// since an interpreter inside another program does not find it by itself.
#[cfg(feature = "embed")]
const EMBED_SETUP: &std::ffi::CStr = cr#"
import os, site, sys
if not getattr(sys, "argv", None):
    sys.argv = ["deeprl"]
_venv = os.environ.get("VIRTUAL_ENV")
if _venv:
    _site = os.path.join(_venv, "lib", "python%d.%d" % sys.version_info[:2], "site-packages")
    if not os.path.isdir(_site):
        raise RuntimeError(
            "VIRTUAL_ENV=%s has no %s: it was made with another Python than the one this binary "
            "embeds (%s)" % (_venv, _site, sys.version.split()[0]))
    site.addsitedir(_site)
"#;

/// An environment factory over `gymnasium.make(gym_id)` in an interpreter started inside this
/// process (once), with the id Gymnasium gives the env. Fails with what to do when the
/// interpreter has no Gymnasium or Gymnasium has no such id.
#[cfg(feature = "embed")]
pub fn gym_env_fn(gym_id: &str) -> deeprl_core::Result<(EnvFn, String)> {
    use std::ffi::CString;
    use std::sync::OnceLock;

    static BRIDGE: OnceLock<Result<Py<PyModule>, String>> = OnceLock::new();
    let what = |e: PyErr| CoreError::InvalidArgument(format!("gym:{gym_id}: {e}"));
    Python::initialize();
    Python::attach(|py| {
        let bridge = BRIDGE.get_or_init(|| {
            let load = || -> PyResult<Py<PyModule>> {
                py.run(EMBED_SETUP, None, None)?;
                let source = CString::new(BRIDGE_SOURCE).map_err(|e| PyValueError::new_err(e.to_string()))?;
                Ok(PyModule::from_code(py, &source, c"deeprl/_gym_bridge.py", c"deeprl_gym_bridge")?.unbind())
            };
            load().map_err(|e| {
                let version = Python::version_str().split_whitespace().next().unwrap_or("?").to_string();
                if e.is_instance_of::<pyo3::exceptions::PyImportError>(py) {
                    format!(
                        "{e}: the Python {version} inside deeprl needs numpy and gymnasium; activate a \
                         virtualenv that has them (bash scripts/install-python.sh && source .venv/bin/activate) \
                         or put them on PYTHONPATH"
                    )
                } else {
                    format!("starting the Python {version} inside deeprl: {e}")
                }
            })
        });
        let bridge = bridge.as_ref().map_err(|e| CoreError::InvalidArgument(format!("gym:{gym_id}: {e}")))?;
        let factory = bridge.bind(py).call_method1("gym_factory", (gym_id,)).map_err(what)?;
        python_env_fn(py, factory.unbind()).map_err(what)
    })
}
