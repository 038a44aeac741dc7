//! `--env gym:ID`: a Gymnasium environment stepped in a Python interpreter inside this binary
//! (feature `python`; Gymnasium from the active virtualenv). A run records its env as `gym:ID`,
//! so `eval`, `record`, `render` and `train --resume` make it again from the run alone.

use std::path::{Path, PathBuf};

use anyhow::{Result, bail};
use deeprl_algos::common::EnvFn;
use deeprl_algos::registry::TrainInfo;

/// The Gymnasium id `env` names (`gym:ID`), if it names one.
pub fn gym_id(env: &str) -> Option<&str> {
    env.strip_prefix("gym:")
}

/// Makes copies of Gymnasium's `id`.
#[cfg(feature = "python")]
pub fn env_fn(id: &str) -> Result<EnvFn> {
    Ok(deeprl_pyenv::gym_env_fn(id)?.0)
}

/// Without the `python` feature: what to do instead.
#[cfg(not(feature = "python"))]
pub fn env_fn(id: &str) -> Result<EnvFn> {
    bail!(
        "--env gym:{id}: this deeprl was built without Python. Build it with the `python` feature and \
         run it in the virtualenv that has Gymnasium: `bash scripts/install-python.sh && cargo build \
         --release -p deeprl-cli --features python && source .venv/bin/activate`; or train from Python: \
         deeprl.train(ALGO, env=\"gym:{id}\")"
    )
}

/// The Gymnasium env of the run that `path` is (or holds the checkpoint of), if it trained on one.
pub fn recorded_env_fn(path: &Path) -> Result<Option<EnvFn>> {
    let run = run_dir_of(path);
    match TrainInfo::read(&run) {
        Ok(info) if info.custom_env => match gym_id(&info.env_id) {
            Some(id) => Ok(Some(env_fn(id)?)),
            None => Ok(None),
        },
        // No train.json (a bare checkpoint) or not a custom env: the loader makes the env.
        _ => Ok(None),
    }
}

/// Refuses what only deeprl's own environments take.
pub fn check_no_options(id: &str, options: &[String], randomize: &[String]) -> Result<()> {
    if !options.is_empty() {
        bail!("--option: gym:{id} is a Gymnasium environment; --option sets deeprl environments' options");
    }
    if !randomize.is_empty() {
        bail!("--randomize: gym:{id} is a Gymnasium environment; its physics are not deeprl's to change");
    }
    Ok(())
}

/// The run directory of `path`: itself, or the run a checkpoint folder sits in.
pub fn run_dir_of(path: &Path) -> PathBuf {
    match path.parent().and_then(Path::parent) {
        Some(run) if !path.join(deeprl_algos::registry::TRAIN_INFO_FILE).is_file() => run.to_path_buf(),
        _ => path.to_path_buf(),
    }
}
