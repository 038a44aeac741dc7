//! `deeprl._deeprl`: the Rust half of the Python package. The Python half
//! (`python/deeprl/__init__.py`) wraps the `Env` class here into a `gymnasium.Env` and adds the spaces,
//! registration and argument conversion; everything here takes and returns plain Python and
//! numpy values, and every Rust error comes back as a Python `ValueError` naming the problem
//! (panics become `pyo3_runtime.PanicException`, never an abort).

mod vec_env;

use std::collections::HashMap;
use std::fmt::Display;
use std::path::{Path, PathBuf};

use deeprl_algos::common::EnvFn;
use deeprl_algos::distributed::{BrokerSettings, run_remote_actor};
use deeprl_algos::harness::{Agent, CheckpointKind, ProgressMode, evaluate_agent};
use deeprl_algos::registry::{TrainRequest, eval_seed, load_agent, train_request};
use deeprl_core::{Action, Env, Space};
use deeprl_envs::registry::{EnvOptions, entries, make_with_options};
use deeprl_pyenv::python_env_fn;
use numpy::{PyArray1, PyArray2, PyArrayMethods, PyReadonlyArray2, PyUntypedArrayMethods};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::PyDict;

fn err(e: impl Display) -> PyErr {
    PyValueError::new_err(e.to_string())
}

/// A space as a dict the Python side turns into a Gymnasium space.
fn space_dict<'py>(py: Python<'py>, space: &Space) -> PyResult<Bound<'py, PyDict>> {
    let d = PyDict::new(py);
    match space {
        Space::Discrete(n) => {
            d.set_item("kind", "discrete")?;
            d.set_item("n", *n)?;
        }
        Space::Box(b) => {
            d.set_item("kind", "box")?;
            d.set_item("low", b.low.clone())?;
            d.set_item("high", b.high.clone())?;
            d.set_item("shape", b.shape.clone())?;
        }
        Space::MultiDiscrete(nvec) => {
            d.set_item("kind", "multi_discrete")?;
            d.set_item("nvec", nvec.clone())?;
        }
        Space::MultiBinary(n) => {
            d.set_item("kind", "multi_binary")?;
            d.set_item("n", *n)?;
        }
    }
    Ok(d)
}

/// Reads an action for `space` from a Python value: an int for `Discrete`, a sequence of
/// floats for `Box`, of ints for `MultiDiscrete`, of 0/1 for `MultiBinary`.
fn action_from_py(space: &Space, value: &Bound<'_, PyAny>) -> PyResult<Action> {
    let what = |e: PyErr| PyValueError::new_err(format!("action for {space}: {e}"));
    Ok(match space {
        Space::Discrete(_) => {
            let i: i64 = value.extract().map_err(what)?;
            let i =
                usize::try_from(i).map_err(|_| PyValueError::new_err(format!("action {i} for {space}: negative")))?;
            Action::Discrete(i)
        }
        Space::Box(_) => Action::Continuous(value.extract::<Vec<f32>>().map_err(what)?),
        Space::MultiDiscrete(_) => Action::MultiDiscrete(value.extract::<Vec<usize>>().map_err(what)?),
        Space::MultiBinary(_) => {
            Action::MultiBinary(value.extract::<Vec<i64>>().map_err(what)?.into_iter().map(|b| b != 0).collect())
        }
    })
}

fn closed(id: &str) -> PyErr {
    PyValueError::new_err(format!("{id}: the environment is closed"))
}

/// One registered environment, stepped in Rust.
#[pyclass(name = "Env", unsendable)]
struct PyEnv {
    env: Option<Box<dyn Env>>,
    id: String,
    obs: Vec<f32>,
}

impl PyEnv {
    fn env(&mut self) -> PyResult<&mut Box<dyn Env>> {
        self.env.as_mut().ok_or_else(|| closed(&self.id))
    }
}

#[pymethods]
impl PyEnv {
    /// Makes the registered environment `env_id` (with its time limit) with `options`
    /// (Gymnasium keyword arguments as strings).
    #[new]
    #[pyo3(signature = (env_id, options=None))]
    fn new(env_id: &str, options: Option<HashMap<String, String>>) -> PyResult<Self> {
        let pairs: Vec<(String, String)> = options.unwrap_or_default().into_iter().collect();
        let options = EnvOptions::from_pairs(&pairs).map_err(err)?;
        let env = make_with_options(env_id, &options).map_err(err)?;
        let obs = vec![0.0; env.observation_space().flat_dim()];
        Ok(Self { env: Some(env), id: env_id.to_string(), obs })
    }

    /// `reset(seed=None)`: the first observation (flat float32).
    #[pyo3(signature = (seed=None))]
    fn reset<'py>(&mut self, py: Python<'py>, seed: Option<u64>) -> PyResult<Bound<'py, PyArray1<f32>>> {
        let env = self.env.as_mut().ok_or_else(|| closed(&self.id))?;
        env.reset_into(seed, &mut self.obs).map_err(err)?;
        Ok(PyArray1::from_slice(py, &self.obs))
    }

    /// `step(action)`: `(observation, reward, terminated, truncated)`.
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        action: &Bound<'py, PyAny>,
    ) -> PyResult<(Bound<'py, PyArray1<f32>>, f64, bool, bool)> {
        let env = self.env.as_mut().ok_or_else(|| closed(&self.id))?;
        let action = action_from_py(env.action_space(), action)?;
        let outcome = env.step_into(&action, &mut self.obs).map_err(err)?;
        Ok((PyArray1::from_slice(py, &self.obs), outcome.reward, outcome.terminated, outcome.truncated))
    }

    /// The current frame as an `H × W × 3` uint8 array, or `None` if the env cannot draw.
    fn render<'py>(&mut self, py: Python<'py>) -> PyResult<Option<Bound<'py, PyAny>>> {
        let Some(frame) = self.env()?.render() else { return Ok(None) };
        let array = PyArray1::from_vec(py, frame.pixels).reshape([frame.height, frame.width, 3])?;
        Ok(Some(array.into_any()))
    }

    /// Whether `render` draws this env (tried on a copy, so this env's state is untouched).
    fn can_render(&mut self) -> PyResult<bool> {
        let Some(mut copy) = self.env()?.boxed_clone() else { return Ok(false) };
        let mut obs = vec![0.0; copy.observation_space().flat_dim()];
        Ok(copy.reset_into(Some(0), &mut obs).is_ok() && copy.render().is_some())
    }

    /// The observation space as a dict (`kind` and its parameters).
    fn observation_space<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let space = self.env()?.observation_space().clone();
        space_dict(py, &space)
    }

    /// The action space as a dict.
    fn action_space<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let space = self.env()?.action_space().clone();
        space_dict(py, &space)
    }

    /// `{"id", "max_episode_steps", "reward_threshold"}`.
    fn spec<'py>(&mut self, py: Python<'py>) -> PyResult<Bound<'py, PyDict>> {
        let spec = self.env()?.spec().clone();
        let d = PyDict::new(py);
        d.set_item("id", spec.id)?;
        d.set_item("max_episode_steps", spec.max_episode_steps)?;
        d.set_item("reward_threshold", spec.reward_threshold)?;
        Ok(d)
    }

    /// Frees the environment; later calls raise.
    fn close(&mut self) {
        self.env = None;
    }
}

/// Every registered environment id.
#[pyfunction]
fn env_ids() -> Vec<&'static str> {
    entries().iter().map(|e| e.id).collect()
}

/// The registered algorithm names.
#[pyfunction]
fn algorithms() -> Vec<&'static str> {
    deeprl_algos::registry::algorithms().iter().map(|e| e.name).collect()
}

/// Trains as `deeprl train` does (zoo preset, config overrides as `key=value` strings, run
/// directory under `runs_dir`), with the GIL released; returns what it produced. As the CLI,
/// it first asks glibc to keep freed memory for reuse (`deeprl_nn::retain_freed_memory`:
/// candle's per-operation buffers otherwise go back to the kernel and fault in again, which
/// doubled RL²'s training time); the setting holds for the rest of the process.
#[pyfunction]
#[pyo3(signature = (algo, env, steps=None, seed=0, overrides=Vec::new(), env_options=None, runs_dir="runs".into(),
    eval_every=0, eval_episodes=10, checkpoint_every=0, use_zoo=true, progress=false, env_factory=None,
    redis=None, run="deeprl".into(), max_len=8, init_from=None, reinit=Vec::new(), randomize=Vec::new(), context=false,
    stop_at=None))]
#[allow(clippy::too_many_arguments)]
fn train<'py>(
    py: Python<'py>,
    algo: &str,
    env: &str,
    steps: Option<u64>,
    seed: u64,
    overrides: Vec<String>,
    env_options: Option<HashMap<String, String>>,
    runs_dir: PathBuf,
    eval_every: u64,
    eval_episodes: usize,
    checkpoint_every: u64,
    use_zoo: bool,
    progress: bool,
    env_factory: Option<Py<PyAny>>,
    redis: Option<String>,
    run: String,
    max_len: usize,
    init_from: Option<PathBuf>,
    reinit: Vec<String>,
    randomize: Vec<String>,
    context: bool,
    stop_at: Option<f64>,
) -> PyResult<Bound<'py, PyDict>> {
    deeprl_nn::retain_freed_memory();
    let mut request = TrainRequest::new(algo, env);
    request.init_from = init_from;
    request.reinit = reinit;
    request.randomize = deeprl_algos::registry::transfer::parse_ranges(&randomize).map_err(err)?;
    request.randomize_context = context;
    if let Some(url) = redis {
        // A learner over Redis (`deeprl learner`): actors join with `actor(...)`.
        request.broker = Some(broker_settings(&url, &run, max_len)?);
    }
    if let Some(factory) = env_factory {
        let (env_fn, id) = python_env_fn(py, factory)?;
        request.env_fn = Some(env_fn);
        request.env_id = id;
    }
    let pairs: Vec<(String, String)> = env_options.unwrap_or_default().into_iter().collect();
    request.env_options = EnvOptions::from_pairs(&pairs).map_err(err)?;
    request.steps = steps;
    request.seed = seed;
    request.overrides = overrides;
    request.runs_dir = runs_dir;
    request.eval_every = eval_every;
    request.eval_episodes = eval_episodes.max(1);
    request.stop_at = stop_at;
    request.checkpoint_every = checkpoint_every;
    request.use_zoo = use_zoo;
    request.progress = if progress { ProgressMode::Bar } else { ProgressMode::Silent };
    let outcome = py.detach(|| train_request(&request)).map_err(err)?;
    let d = PyDict::new(py);
    d.set_item("run_dir", outcome.run_dir.display().to_string())?;
    d.set_item("steps", outcome.summary.steps)?;
    d.set_item("episodes", outcome.summary.episodes)?;
    d.set_item("eval_mean", outcome.eval.mean)?;
    d.set_item("eval_std", outcome.eval.std)?;
    d.set_item("eval_returns", outcome.eval.returns.clone())?;
    if let Some(record) = &outcome.transfer {
        d.set_item("zero_shot_mean", record.zero_shot.as_ref().map(|r| r.mean))?;
        d.set_item("transferred", record.weights.copied.clone())?;
    }
    Ok(d)
}

/// Meta-trains as `deeprl meta FAMILY --method METHOD` does, with the GIL released; returns
/// the record `{"family", "method", "config", "outcome"}` as JSON text (the Python side parses it).
#[pyfunction]
#[pyo3(signature = (family, method=None, seed=0, iterations=None, overrides=Vec::new()))]
fn meta(
    py: Python<'_>,
    family: &str,
    method: Option<String>,
    seed: u64,
    iterations: Option<usize>,
    overrides: Vec<String>,
) -> PyResult<String> {
    deeprl_nn::retain_freed_memory();
    let record = py
        .detach(|| deeprl_algos::meta::job::run_meta_job(family, method.as_deref(), seed, iterations, &overrides))
        .map_err(err)?;
    Ok(record.to_string())
}

fn broker_settings(url: &str, run: &str, max_len: usize) -> PyResult<BrokerSettings> {
    let mut settings = BrokerSettings::new(url, run).map_err(err)?;
    if max_len == 0 {
        return Err(PyValueError::new_err("max_len must be at least 1"));
    }
    settings.max_len = max_len;
    Ok(settings)
}

/// Runs an actor (`deeprl actor`) for the learner of `run` on the Redis server at `redis`,
/// with the GIL released, until the learner finishes or `max_messages` are sent; returns the
/// number sent. Waits up to `wait_s` seconds for the learner to publish its run.
#[pyfunction]
#[pyo3(signature = (redis, run="deeprl", actor_id=0, seed=0, max_messages=None, wait_s=30.0))]
fn actor(
    py: Python<'_>,
    redis: &str,
    run: &str,
    actor_id: u64,
    seed: u64,
    max_messages: Option<u64>,
    wait_s: f64,
) -> PyResult<u64> {
    if !(wait_s.is_finite() && wait_s >= 0.0) {
        return Err(PyValueError::new_err(format!("wait_s must be >= 0 seconds, got {wait_s}")));
    }
    let settings = broker_settings(redis, run, 16)?;
    let wait = std::time::Duration::from_secs_f64(wait_s);
    py.detach(|| run_remote_actor(&settings, actor_id, seed, max_messages, wait)).map_err(err)
}

/// A trained agent loaded from a run directory or a checkpoint folder.
#[pyclass(name = "Agent", unsendable)]
struct PyAgent {
    agent: Box<dyn Agent>,
    env_fn: EnvFn,
    obs_dim: usize,
    action_dim: usize,
    seed: u64,
}

#[pymethods]
impl PyAgent {
    /// Loads the `best` checkpoint of a run (falling back to `final`, then the newest complete
    /// one), or the checkpoint folder `path`.
    #[staticmethod]
    #[pyo3(signature = (path, env_factory=None))]
    fn load(py: Python<'_>, path: PathBuf, env_factory: Option<Py<PyAny>>) -> PyResult<Self> {
        let env_fn = match env_factory {
            Some(factory) => Some(python_env_fn(py, factory)?.0),
            None => None,
        };
        let loaded = load_agent(Path::new(&path), CheckpointKind::Best, env_fn).map_err(err)?;
        let env = (loaded.env_fn)().map_err(err)?;
        let action_dim = match env.action_space() {
            Space::Discrete(_) => 1,
            other => other.flat_dim(),
        };
        Ok(Self {
            obs_dim: env.observation_space().flat_dim(),
            action_dim,
            seed: loaded.info.as_ref().map_or(0, |i| i.seed),
            agent: loaded.agent,
            env_fn: loaded.env_fn,
        })
    }

    /// The algorithm name.
    #[getter]
    fn algo(&self) -> &'static str {
        self.agent.algo_name()
    }

    /// Actions for a batch of observations `[N, obs_dim]` (float32): `[N, action_dim]` float32
    /// (a discrete action as its index).
    #[pyo3(signature = (obs, deterministic=true))]
    fn predict<'py>(
        &mut self,
        py: Python<'py>,
        obs: PyReadonlyArray2<'py, f32>,
        deterministic: bool,
    ) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let shape = obs.shape().to_vec();
        if shape[1] != self.obs_dim {
            return Err(PyValueError::new_err(format!(
                "observations of {} values, the agent takes {}",
                shape[1], self.obs_dim
            )));
        }
        let rows = obs.as_slice().map_err(err)?;
        let mut out = vec![0.0f32; shape[0] * self.action_dim];
        for (row, dst) in rows.chunks_exact(self.obs_dim).zip(out.chunks_exact_mut(self.action_dim)) {
            let action = self.agent.act(row, deterministic).map_err(err)?;
            if action.flat_len() != self.action_dim {
                return Err(PyValueError::new_err(format!(
                    "the agent returned {action}, not {} values",
                    self.action_dim
                )));
            }
            action.write_flat(dst);
        }
        PyArray1::from_vec(py, out).reshape([shape[0], self.action_dim])
    }

    /// Evaluates over `episodes` episodes of the run's environment (seeded as `deeprl eval`
    /// does unless `seed` is given): `{"mean", "std", "returns", "lengths"}`.
    #[pyo3(signature = (episodes=10, seed=None))]
    fn evaluate<'py>(&mut self, py: Python<'py>, episodes: usize, seed: Option<u64>) -> PyResult<Bound<'py, PyDict>> {
        let mut env = (self.env_fn)().map_err(err)?;
        let seed = seed.unwrap_or_else(|| eval_seed(self.seed));
        let report = evaluate_agent(env.as_mut(), self.agent.as_mut(), episodes.max(1), seed).map_err(err)?;
        let d = PyDict::new(py);
        d.set_item("mean", report.mean)?;
        d.set_item("std", report.std)?;
        d.set_item("returns", report.returns)?;
        d.set_item("lengths", report.lengths)?;
        Ok(d)
    }
}

#[pymodule]
fn _deeprl(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyEnv>()?;
    m.add_class::<vec_env::PyVecEnv>()?;
    m.add_class::<PyAgent>()?;
    m.add_function(wrap_pyfunction!(env_ids, m)?)?;
    m.add_function(wrap_pyfunction!(algorithms, m)?)?;
    m.add_function(wrap_pyfunction!(train, m)?)?;
    m.add_function(wrap_pyfunction!(actor, m)?)?;
    m.add_function(wrap_pyfunction!(meta, m)?)?;
    Ok(())
}
